"""The closed-form edit path against the autograd oracle: jets, detection on sampled paths, rows.

``torch.func.jacrev`` through ``replay`` (exact detection) is the independent implementation the
analytic kinematics (:mod:`torchhoi.motion.jets`) and the explicit event algebra
(:mod:`torchhoi.sim.linear`) must reproduce.
"""
import pytest
import torch
from torch.func import jacrev

from sim_scenes import juggler_points
from torchhoi._functional import call_with
from torchhoi.edit import BallOnPart, BallTarget, Clearance, Collision, Editor, PartTarget
from torchhoi.motion import BodyPart, body_part_states
from torchhoi.motion.jets import point_jets, point_values
from torchhoi.rotations import skew
from torchhoi.scenes import three_ball_juggling, three_paddles
from torchhoi.scenes.authoring import reach
from torchhoi.scenes.juggling import BALL_RADIUS, HAND_RADIUS
from torchhoi.sim import detect_events, replay
from torchhoi.sim.linear import Unsupported, control_columns, linearize

D = torch.float64
#: both paths difference the parts' velocities over 1e-7 s for accelerations (events sit on spline
#: knots), each in its own kinematics code: the rows agree to the roundoff of those differences
ROWS_RTOL = 1e-8


def _jacrev_rows(scene, detected, t_end, constraints):
    def f(x):
        def run():
            traj = replay(scene, detected, t_end)
            return torch.cat([c.residual(traj, scene).reshape(-1) for c in constraints])
        return call_with(scene, scene.unflatten(x), run)

    u = scene.flatten()
    return f(u).detach(), jacrev(f)(u)


def _rows_agree(scene, detected, t_end, constraints):
    """Assert that the closed-form values and rows are jacrev's through the replay; return jacrev's."""
    C0, J0 = _jacrev_rows(scene, detected, t_end, constraints)
    C1, J1 = _fast_rows(scene, detected, t_end, constraints)
    assert torch.allclose(C1, C0, atol=1e-12, rtol=0)
    assert (J1 - J0).abs().max() <= ROWS_RTOL * J0.abs().max()
    return C0, J0


def _fast_rows(scene, detected, t_end, constraints, **options):
    _, rows = linearize(scene, detected, t_end, constraints, **options)
    return torch.cat([r[0] for r in rows]), torch.cat([r[1].reshape(-1, scene.flatten().numel()) for r in rows])


@pytest.mark.parametrize("blend_is_control", [False, True])
def test_point_jets_match_autograd_through_forward_kinematics(blend_is_control):
    scene, points = juggler_points(blend_is_control)  # (the blend weight: forward mode)
    times = torch.tensor([0.5, 1.0, 3.1, 3.25, 0.9, 0.0], dtype=D)
    which = torch.tensor([0, 1, 0, 1, 2, 2])
    columns, n_u = control_columns(scene)
    jets = point_jets(points, which, times, columns, n_u, prefix="characters.juggler.")

    def states(x):
        def run():
            out = []
            for k in range(times.numel()):
                s = body_part_states([points[int(which[k])]], times[k])[0]
                out.append(torch.cat([s.position, s.velocity, s.angular_velocity, s.rotation.reshape(-1)]))
            return torch.stack(out)
        return call_with(scene, scene.unflatten(x), run)

    u = scene.flatten()
    value, J = states(u), jacrev(states)(u)
    for got, want in [(jets.position, value[:, :3]), (jets.velocity, value[:, 3:6]),
                      (jets.angular_velocity, value[:, 6:9]), (jets.rotation, value[:, 9:].reshape(-1, 3, 3)),
                      (jets.d_position, J[:, :3]), (jets.d_velocity, J[:, 3:6]),
                      (jets.d_angular_velocity, J[:, 6:9])]:
        assert torch.allclose(got, want, atol=1e-12, rtol=0)
    # dR = [dtheta]_x R for every control
    R, dR = value[:, 9:].reshape(-1, 3, 3), J[:, 9:].reshape(-1, 3, 3, u.numel())
    predicted = torch.einsum("nijp,njk->nikp", skew(jets.d_rotation.permute(0, 2, 1)).permute(0, 2, 3, 1), R)
    assert torch.allclose(predicted, dR, atol=1e-12, rtol=0)
    # accelerations (closed form on differenced DOF rates) against forward mode in time through
    # the motion and the skeleton's kinematics (t = 0 is the clip's first instant: left out, a
    # one-sided derivative there)
    for k in range(times.numel() - 1):
        def rates(t, k=k):
            s = body_part_states([points[int(which[k])]], t)[0]
            return torch.cat([s.velocity, s.angular_velocity])
        with torch.no_grad():
            want = torch.func.jacfwd(rates)(times[k])
        got = torch.cat([jets.acceleration[k], jets.angular_acceleration[k]])
        assert torch.allclose(got, want, atol=1e-6 * max(1.0, float(want.abs().max())), rtol=0), (k, got, want)
    # the detection's grid sampling gives the same values
    p, Rv, v, w = point_values(points, times)
    assert torch.allclose(p[torch.arange(6), which], jets.position, atol=1e-13)
    assert torch.allclose(w[torch.arange(6), which], jets.angular_velocity, atol=1e-13)


def test_point_jets_with_mixed_rotation_orders_match_the_skeletons_kinematics():
    """Joints with different axis sequences (three, two or one rotation channel, a translating
    root): the grouped column-mixing rotations against Skeleton.forward_kinematics, values and
    Jacobians (by jacrev through it)."""
    import torchhoi
    from torchhoi.motion import SplineMotion
    channels = [("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"),
                ("Yrotation", "Xrotation", "Zrotation"), ("Xrotation", "Zrotation"), ("Yrotation",),
                ("Zrotation", "Xrotation", "Yrotation"), ("Xrotation", "Yrotation", "Xrotation")]  # l_up as root
    offsets = torch.tensor([[0.0, 0.9, 0.0], [0.0, 0.3, 0.05], [0.2, 0.1, 0.0], [0.25, 0.0, 0.02],
                            [-0.2, 0.1, 0.0], [-0.25, 0.03, 0.0]], dtype=D)
    skel = torchhoi.Skeleton(["root", "chest", "r_up", "r_low", "l_up", "l_low"], [-1, 0, 1, 2, 1, 4], offsets,
                             channels)
    t = torch.arange(0, 121, dtype=D) / 120
    n = skel.n_dofs
    phase = torch.arange(n, dtype=D)
    frames = 0.4 * torch.sin(3.0 * t[:, None] + phase) + 0.1 * torch.cos(7.0 * t[:, None] * (1 + 0.1 * phase))
    motion = SplineMotion.fit(skel, torchhoi.Clip(frames, 1 / 120))
    points = [BodyPart.on(motion, "r_low", [0.1, 0.0, 0.02]), BodyPart.on(motion, "l_low", [0.0, -0.1, 0.0]),
              BodyPart.on(motion, "chest")]
    times = torch.tensor([0.11, 0.37, 0.52, 0.8, 0.93], dtype=D)
    which = torch.tensor([0, 1, 2, 0, 1])
    columns = {"control": slice(0, motion.control.numel())}
    jets = point_jets(points, which, times, columns, motion.control.numel(), prefix="")

    def states(c):
        def run():
            out = []
            for k in range(times.numel()):
                s = body_part_states([points[int(which[k])]], times[k])[0]
                out.append(torch.cat([s.position, s.velocity, s.angular_velocity]))
            return torch.stack(out)
        return call_with(motion, {"control": c.reshape(motion.control.shape)}, run)

    c = motion.control.detach().reshape(-1)
    value, J = states(c), jacrev(states)(c)
    for got, want in [(jets.position, value[:, :3]), (jets.velocity, value[:, 3:6]),
                      (jets.angular_velocity, value[:, 6:9]), (jets.d_position, J[:, :3]),
                      (jets.d_velocity, J[:, 3:6]), (jets.d_angular_velocity, J[:, 6:9])]:
        assert torch.allclose(got, want, atol=1e-12, rtol=0)
    p, R, v, w = point_values(points, times)
    frames = skel.forward_kinematics(motion(times).detach())
    for k in range(times.numel()):
        j = points[int(which[k])].joint
        assert torch.allclose(R[k, int(which[k])], frames.rotations[k, j], atol=1e-14)


def test_rows_match_jacrev_on_the_paddles():
    """Collider impacts on moving parts, a floor, ball states and a body-part state."""
    scene = three_paddles(1.6)
    detected = detect_events(scene, 1.6)
    assert sum(e.kind == "collider" for e in detected) >= 10
    character = next(iter(scene.characters))
    constraints = [BallTarget(f"at_{b}", ball=b, time=1.5, target=[0.0, 0.0, 0.0]) for b in scene.balls]
    constraints.append(BallTarget("speed", ball="ball0", time=0.9, quantity="velocity", axes="xy", target=[0.0, 0.0]))
    joint = scene.characters[character].skeleton.joint_names[-1]
    constraints.append(PartTarget("part", character=character, joint=joint, time=0.7, target=[0.0, 0.0, 0.0]))
    C0, J0 = _rows_agree(scene, detected, 1.6, constraints)


def _caught_juggling():
    """Juggling to 1.35 s: b0 thrown from the right hand at 0.3 s, caught by the left at ~0.9 s,
    held 0.3 s and thrown again; b1 and b2 released from the start grasps."""
    scene = three_ball_juggling()
    editor = Editor(scene, t_end=1.0)
    plan = scene.cascade[0]  # b0 from the right hand at 0.3 s to the left at 0.9 s
    pin = BallOnPart("pin", ball="b0", character="juggler", joint="LeftHand", time=plan[4],
                     separation=[0.0, BALL_RADIUS + HAND_RADIUS + 0.002, 0.0])
    for b in scene.balls:
        scene.exclude_pair(b, "ground")
    reach(editor, pin, label="throw")
    editor.add_grasp_at("catch", "b0", "lhand", hold=0.3)
    return scene, detect_events(scene, 1.35)


def test_clearance_rows_through_a_catch_match_jacrev():
    """Clearance windows whose samples are in flight, held and in flight again (each segment's
    gap rows taken without the balls' full Jacobians), between two balls and between a ball and
    a hand, against jacrev through the replay."""
    scene, detected = _caught_juggling()
    constraints = [Clearance("span", ball="b0", other="b1", start=0.8, end=1.3, distance=0.2, samples=11),
                   Clearance("other_first", ball="b1", other="b0", start=0.85, end=1.25, distance=0.2, samples=7),
                   Clearance("hand", ball="b0", character="juggler", joint="RightHand", start=0.7, end=1.3, distance=0.05,
                             samples=9)]
    C0, J0 = _rows_agree(scene, detected, 1.35, constraints)


def test_rows_match_jacrev_through_a_catch_and_a_release():
    """The juggling story: releases from held-from-start grasps, a catch (offset in the hand),
    the release of the caught ball, timed and floating collisions and a clearance."""
    scene, detected = _caught_juggling()
    kinds = [(e.kind, e.ball) for e in detected]
    assert ("catch", "b0") in kinds and kinds.count(("release", "b0")) == 2
    constraints = [Collision("keep", ball="b0", other="catch", kind="catch", time=0.9),
                   Collision("float", ball="b0", other="catch", kind="catch"),
                   BallTarget("held", ball="b0", time=1.0, target=[0.0, 1.0, 0.0]),
                   BallTarget("thrown", ball="b0", time=1.3, target=[0.0, 1.0, 0.0], quantity="velocity"),
                   BallOnPart("arrive", ball="b1", character="juggler", joint="RightHand", time=1.2),
                   Clearance("apart", ball="b1", other="b2", start=1.15, end=1.3, distance=0.2, samples=5)]
    C0, J0 = _rows_agree(scene, detected, 1.35, constraints)
    # detection on sampled paths (no exact kinematics) finds the same story; the refinement
    # passes bring the rows back to those at the exact roots
    rough = detect_events(scene, 1.35, exact=False, grid_dt=1 / 60)
    assert [(e.kind, e.ball, e.other) for e in rough] == [(e.kind, e.ball, e.other) for e in detected]
    C2, J2 = _fast_rows(scene, rough, 1.35, constraints)
    assert torch.allclose(C2, C0, atol=1e-11, rtol=0)
    assert (J2 - J0).abs().max() <= 1e-8 * J0.abs().max()


def test_a_story_within_the_tolerance_of_its_roots_takes_one_pass():
    """Every event of the juggling story 1.5e-9 or 3e-9 s from its root: one closed-form pass
    (within ``tolerance``, 1e-8 s, of its roots), the values (taken after the events' Newton
    steps) as at the roots, the rows off by the first-order offset of evaluating them that far
    from the roots (half as much at half the distance, ~5e-8 of a row per 1e-9 s); 3e-8 s takes
    a pass more."""
    from torchhoi.sim.linear import story
    scene, detected = _caught_juggling()
    constraints = [BallTarget("held", ball="b0", time=1.0, target=[0.0, 1.0, 0.0]),
                   BallTarget("thrown", ball="b0", time=1.3, target=[0.0, 1.0, 0.0], quantity="velocity"),
                   Collision("float", ball="b0", other="catch", kind="catch")]
    C0, J0 = _fast_rows(scene, detected, 1.35, constraints)
    scale = J0.abs().max(1).values
    passes = []
    made = story.LinearTrajectory.__init__

    def counted(self, *args, **kwargs):
        passes.append(1)
        made(self, *args, **kwargs)

    off = {}
    story.LinearTrajectory.__init__ = counted
    try:
        for shift in (1.5e-9, 3e-9):
            passes.clear()
            C1, J1 = _fast_rows(scene, [e.at(e.time + shift) for e in detected], 1.35, constraints)
            assert len(passes) == 1
            assert torch.allclose(C1, C0, atol=1e-11, rtol=0)
            off[shift] = float(((J1 - J0).abs().max(1).values / scale).max())
        passes.clear()
        _fast_rows(scene, [e.at(e.time + 3e-8) for e in detected], 1.35, constraints)
        assert len(passes) == 2
    finally:
        story.LinearTrajectory.__init__ = made
    assert off[3e-9] <= 3e-7 and 1.6 <= off[3e-9] / off[1.5e-9] <= 2.4, off


def test_unsupported_scenes_fall_back_to_jacrev():
    scene = three_paddles(1.0)
    next(iter(scene.balls.values())).friction = 0.3  # spin-coupled impulses are not closed form here
    detected = detect_events(scene, 1.0)
    with pytest.raises(Unsupported, match="friction"):
        linearize(scene, detected, 1.0, [])
    editor = Editor(scene, t_end=1.0)
    editor.add(BallTarget("pin", ball="ball0", time=0.8, target=[0.0, 1.0, 0.0]))
    assert editor._fast_rows(scene.flatten(), list(editor.constraints.values())) is None
    assert editor.step().accepted  # by jacrev
    with pytest.raises(Unsupported):
        Editor(scene, t_end=1.0, fast=True)._fast_rows(scene.flatten(), list(editor.constraints.values()))


def test_fast_and_jacrev_editors_take_the_same_step():
    results = []
    for fast in (False, True):
        scene = three_paddles(1.2)
        editor = Editor(scene, t_end=1.2, fast=fast)
        editor.add(BallTarget("pin", ball="ball0", time=1.1, target=[0.0, 0.0, 0.0]))
        x = editor.trajectory().state("ball0", torch.tensor(1.1, dtype=D)).position.detach()
        editor.constraints["pin"].target = (x + torch.tensor([0.02, 0.0, 0.0], dtype=D)).tolist()
        report = editor.step()
        assert report.accepted
        results.append((scene.flatten(), report.residuals["pin"]))
    assert torch.allclose(results[0][0], results[1][0], atol=1e-9, rtol=0)
    assert results[1][1] < 1e-9


def test_rows_match_jacrev_on_a_moving_capsule():
    """Balls hitting a capsule (the bat's collider) in its interior and past one end."""
    from sim_scenes import capsule_scene
    scene = capsule_scene()
    detected = detect_events(scene, 1.2)
    assert {e.ball for e in detected if e.other == "bar"} == {"high", "end"}
    constraints = [BallTarget(f"at_{b}", ball=b, time=1.15, target=[0.0, 0.0, 0.0]) for b in ("high", "end")]
    constraints.append(BallTarget("v", ball="high", time=1.1, quantity="velocity", target=[0.0, 0.0, 0.0]))
    C0, J0 = _rows_agree(scene, detected, 1.2, constraints)


def test_rows_match_jacrev_through_bounces_on_an_editable_plane():
    """A ball bouncing on a tilted plane whose normal, offset and restitution are controls."""
    from torchhoi.sim import Ball, Plane, Scene
    scene = Scene()
    scene.add_plane("ground", Plane(normal=[0.05, 1.0, 0.02], offset=-0.1, restitution=0.9))
    scene.add_ball("b", Ball([0.0, 0.8, 0.0], [0.3, 0.0, 0.1], radius=0.05, restitution=0.8))
    detected = detect_events(scene, 1.5)
    assert sum(e.kind == "plane" for e in detected) >= 2 and not any(e.rests for e in detected)
    assert any(n.startswith("planes.ground.") for n in scene.control_names())
    constraints = [BallTarget("at", ball="b", time=1.45, target=[0.0, 0.0, 0.0]),
                   BallTarget("v", ball="b", time=1.2, quantity="velocity", target=[0.0, 0.0, 0.0])]
    C0, J0 = _rows_agree(scene, detected, 1.5, constraints)


def test_display_positions_of_the_closed_form_story_are_the_replays():
    """``LinearTrajectory.positions``: every ball, in flight, held (caught and held from the
    start) and thrown again, at once; the replay's states as the oracle."""
    scene, detected = _caught_juggling()
    lin, _ = linearize(scene, detected, 1.35, [])
    t = torch.linspace(0.0, 1.35, 91, dtype=D)
    t = torch.cat([t, torch.tensor([e.time for e in detected], dtype=D)])  # on every event too
    shown = lin.positions(t)
    with torch.no_grad():
        traj = replay(scene, detected, 1.35)
        for b in scene.balls:
            torch.testing.assert_close(shown[b], traj.state(b, t).position, atol=1e-12, rtol=0)
    held = {s.kind for segs in lin.segments.values() for s in segs}
    assert held == {"free", "held"}


def test_rows_through_ball_pair_impacts_match_jacrev():
    """Two balls meeting twice over a floor (the impulse's local Jacobians by jacrev on
    contact.ball_pair's definitions, chained), against jacrev through the replay."""
    from torchhoi.sim import Ball, Plane, Scene
    scene = Scene()
    scene.add_ball("a", Ball([0.0, 1.0, 0.0], [1.0, 1.0, 0.02], radius=0.1, mass=0.2, restitution=0.9))
    scene.add_ball("b", Ball([1.0, 1.05, 0.0], [-1.0, 1.0, 0.0], radius=0.12, mass=0.5, restitution=0.7))
    scene.add_plane("floor", Plane())
    detected = detect_events(scene, 1.2)
    assert sum(e.kind == "ball" for e in detected) >= 1 and any(e.kind == "plane" for e in detected)
    constraints = [BallTarget(f"at_{b}", ball=b, time=1.1, target=[0.0, 0.0, 0.0]) for b in ("a", "b")]
    constraints.append(BallTarget("v", ball="b", time=1.1, quantity="velocity", target=[0.0, 0.0, 0.0]))
    C0, J0 = _rows_agree(scene, detected, 1.2, constraints)


def test_a_story_evaluated_level_by_level_matches_jacrev():
    """Balls in a box (bounces and ball pairs): the closed-form passes evaluate and chain a
    level's events of a kind together (a level's events touch different balls, each after its
    balls' earlier events), and values and rows are still jacrev's through the replay."""
    from torchhoi.scenes.worlds import ball_box
    scene = ball_box(9, size=1.0, radius=0.08)
    scene.freeze(*[g for g in scene.groups() if g.startswith("planes.")])
    t_end = 0.9
    detected = detect_events(scene, t_end)
    assert sum(e.kind == "ball" for e in detected) >= 2
    constraints = [BallTarget(f"at_{b}", ball=b, time=0.85, target=[0.0, 0.0, 0.0]) for b in ("b0", "b4", "b8")]
    lin, _ = linearize(scene, detected, t_end, constraints)
    levels = lin._levels()
    assert sorted(i for level in levels for i in level) == list(range(len(detected)))
    last: dict[str, int] = {}
    batched = False
    for k, level in enumerate(levels):
        touched = [b for i in level for b in ((detected[i].ball, detected[i].other) if detected[i].kind == "ball"
                                             else (detected[i].ball,))]
        assert len(touched) == len(set(touched))  # different balls
        assert all(last.get(b, -1) < k for b in touched)  # after their balls' earlier events
        last.update({b: k for b in touched})
        kinds = [detected[i].kind for i in level]
        batched |= any(kinds.count(kind) >= 2 for kind in kinds)
    assert batched and len(levels) < len(detected)  # the test takes events together
    _rows_agree(scene, detected, t_end, constraints)


def test_a_scene_without_controls_takes_rows_of_no_columns():
    """Every group frozen: the closed-form pass still gives the values, with rows of width 0
    (a batch whose every input is zero takes no product)."""
    from torchhoi.sim import Ball, Plane, Scene
    scene = Scene()
    scene.add_ball("b", Ball([0.0, 1.0, 0.0], [1.0, 2.0, 0.3], radius=0.1, restitution=0.8))
    scene.add_plane("ground", Plane())
    scene.freeze(*scene.groups())
    detected = detect_events(scene, 1.5)
    assert any(e.kind == "plane" for e in detected)
    _, rows = linearize(scene, detected, 1.5, [BallTarget("p", ball="b", time=1.2, target=[0.0, 0.0, 0.0])])
    C, J = rows[0]
    assert J.shape == (3, 0)
    x = replay(scene, detected, 1.5).state("b", torch.tensor(1.2, dtype=D)).position.detach()
    torch.testing.assert_close(C, x, atol=1e-12, rtol=0)


def _pinned_box():
    """16 balls in a box for 1.4 s (planes frozen), with the story, and a pin on b7 at 0.5 s (its
    cone: 24 of the 280 events, two of them b7's own)."""
    from torchhoi.scenes.worlds import ball_box
    scene = ball_box(16, size=1.0, radius=0.08)
    scene.freeze(*[g for g in scene.groups() if g.startswith("planes.")])
    detected = detect_events(scene, 1.4)
    return scene, detected, [BallTarget("pin", ball="b7", time=0.5, target=[0.0, 0.0, 0.0])]


def test_rows_are_chained_only_for_the_events_the_constraints_read():
    """A pin on one ball reads its earlier events and, through ball pairs, the other balls' before
    they met: only those are chained, and the rows are jacrev's; a query past them (a read the
    recording pass did not see) chains the rest first and is jacrev's too."""
    scene, detected, pin = _pinned_box()
    lin, _ = linearize(scene, detected, 1.4, pin)
    inside = [i for i, chained in enumerate(lin._inside) if chained]
    # the cone by hand: b7's events up to 0.5 s and, for each pair met, the partner's before it
    bound, cone = {"b7": 0.5}, set()
    for i in reversed(range(len(detected))):
        e = detected[i]
        balls = (e.ball, e.other) if e.kind == "ball" else (e.ball,)
        if any(e.time <= bound.get(b, -1.0) for b in balls):
            cone.add(i)
            bound.update({b: max(bound.get(b, -1.0), e.time) for b in balls})
    assert inside == sorted(cone) and 0 < len(inside) < len(detected) / 4
    assert sum(detected[i].ball != "b7" and detected[i].other != "b7" for i in inside) > 10  # partners' histories
    _rows_agree(scene, detected, 1.4, pin)
    late = BallTarget("late", ball="b7", time=1.3, target=[0.0, 0.0, 0.0])
    C, J = late.linearize(lin)  # (b7's segments past the cone: the chain for every event runs first)
    assert all(lin._inside)
    C_ref, J_ref = (r.detach() for r in _jacrev_rows(scene, detected, 1.4, [late]))
    torch.testing.assert_close(C, C_ref, atol=1e-10, rtol=0)
    torch.testing.assert_close(J, J_ref, atol=ROWS_RTOL * float(J_ref.abs().max()), rtol=0)


@pytest.mark.parametrize("which", ["box, one ball moved", "box, everything moved", "juggling"])
def test_time_shifts_along_a_step_are_the_event_time_rows_times_the_step(which):
    """The tracker's prediction: every event's first-order time shift ``dT/du @ du``, the cone's
    from its rows and the others' by the chain along du alone (leaving out the balls du does not
    reach), equals the rows of every event's time times du."""
    gen = torch.Generator().manual_seed(3)
    if which == "juggling":
        scene, t_end = three_ball_juggling(), 2.0
        detected = detect_events(scene, t_end)
        constraints = [BallTarget("pin", ball="b0", time=0.6, target=[0.0, 0.0, 0.0])]
    else:
        scene, detected, constraints = _pinned_box()
        t_end = 1.4
    lin, rows = linearize(scene, detected, t_end, constraints)
    assert not all(lin._inside)
    if which == "box, one ball moved":  # what a step for the pin moves: the columns of its rows
        du = torch.where((rows[0][1] != 0).any(0), torch.randn(lin.n_u, generator=gen, dtype=D), 0.0) * 1e-3
    else:
        du = torch.randn(lin.n_u, generator=gen, dtype=D) * 1e-3
    shifts = torch.tensor(lin.time_shifts(du), dtype=D)
    full, _ = linearize(scene, detected, t_end, constraints)
    expected = torch.stack([dt for _, _, dt in full.events]) @ du  # (every event chained)
    assert all(full._inside) and expected.abs().max() > 1e-6
    if which == "box, one ball moved":
        assert (expected == 0).any()  # balls du does not reach
    torch.testing.assert_close(shifts, expected, atol=1e-12 * float(expected.abs().max()) + 1e-16, rtol=0)
