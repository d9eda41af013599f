"""Balls against moving body parts, fast balls against thin parts, grasps and releases."""

import pytest
import torch
from torch.func import jacrev

from sim_scenes import bat_scene, catching_scene, paddle_scene, rig
from torchhoi.motion import BodyPart
from torchhoi.sim import Ball, CapsuleCollider, Grasp, Scene, SphereCollider, replay, simulate

D = torch.float64


def jacobian_and_fd(scene, t_end, times, ball="ball", eps=1e-6):
    u = scene.flatten()
    T = torch.as_tensor(times, dtype=D)

    def run(u):
        return torch.func.functional_call(scene, scene.unflatten(u), (t_end,))

    signature = simulate(scene, t_end).signature
    J = jacrev(lambda u: run(u).state(ball, T).position)(u)
    cols = []
    for e in torch.eye(u.numel(), dtype=D):
        plus, minus = run(u + eps * e), run(u - eps * e)
        # the finite differences must not cross a change of story
        assert plus.signature == signature and minus.signature == signature
        cols.append((plus.state(ball, T).position - minus.state(ball, T).position) / (2 * eps))
    return J, torch.stack(cols, -1).detach(), signature


def test_paddle_jacobian_through_several_contacts_matches_central_differences():
    s = paddle_scene()
    J, fd, signature = jacobian_and_fd(s, 1.3, [0.3, 0.8, 1.25])
    assert [k for k, _, _ in signature].count("collider") >= 3
    assert s.flatten().numel() > 100  # the paddle's spline control points are in u
    torch.testing.assert_close(J, fd, atol=1e-6 * fd.abs().max(), rtol=0)
    assert J.abs().max() > 1.0  # the motion really steers the ball


def test_capsule_bat_jacobian_matches_central_differences():
    s = bat_scene()
    J, fd, signature = jacobian_and_fd(s, 0.9, [0.6, 0.85])
    assert signature[0] == ("collider", "ball", "bat")
    torch.testing.assert_close(J, fd, atol=1e-6 * fd.abs().max(), rtol=0)


def test_impulse_is_in_the_moving_parts_frame():
    s = bat_scene()
    traj = simulate(s, 0.9)
    e = traj.events[0]
    collider = s.colliders["bat"]
    a, b = (p.state(e.time.detach()) for p in collider.points)
    x, v_before = e.before
    v_after = e.after[1]
    seg = b.position - a.position
    s_param = ((x - a.position) @ seg / (seg @ seg)).clamp(0, 1)
    q = a.position + s_param * seg
    n = (x - q) / (x - q).norm()
    vq = a.velocity + s_param * (b.velocity - a.velocity)
    e_total = s.balls["ball"].restitution * collider.restitution
    rel_before, rel_after = ((v_before - vq) @ n), ((v_after - vq) @ n)
    assert rel_before < 0 and rel_after.item() == pytest.approx(-e_total.item() * rel_before.item(), rel=1e-9)
    assert ((x - q).norm() - 0.03 - 0.04).abs() < 1e-9  # touching: gap zero at the event


def test_fast_ball_does_not_tunnel_through_a_thin_part():
    motion = rig(lambda t: torch.stack([0 * t, 1.0 + 0 * t, 0 * t, 0.2 * t], -1))
    s = Scene(gravity=(0.0, 0.0, 0.0))
    s.add_character("post", motion)
    a = BodyPart.on(motion, "arm", [0.0, -0.3, 0.0])
    s.add_collider("rod", CapsuleCollider(a, BodyPart.on(motion, "arm", [0.0, 0.3, 0.0]), 0.004))
    s.add_ball("ball", Ball([3.0, 1.05, 0.0], [-60.0, 0.0, 0.0], radius=0.01, restitution=1.0))
    traj = simulate(s, 0.2, grid_dt=1 / 120)  # the ball moves 0.5 m per grid step; the rod is 8 mm thick
    assert traj.signature == (("collider", "ball", "rod"),)
    assert traj.events[0].after[1][0] > 50.0


def test_ball_held_from_the_start_and_released():
    motion = rig(lambda t: torch.stack([0.3 * t, 1.0 + 0.5 * t, 0 * t, 2.0 * t], -1))
    s = Scene()
    s.add_character("hand", motion)
    s.add_collider("palm", SphereCollider(BodyPart.on(motion, "arm", [0.1, 0.0, 0.0]), 0.03))
    s.add_ball("ball", Ball([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], radius=0.035))
    s.add_grasp("throw", Grasp("ball", "palm", release_time=0.5, offset=[0.0, 0.05, 0.0]))
    s.exclude_pair("ball", "palm")
    traj = simulate(s, 1.0)
    assert traj.signature == (("release", "ball", "throw"),)
    t = torch.tensor([0.2, 0.45], dtype=D)
    palm = s.colliders["palm"].points[0].state(t)
    held = palm.position + (palm.rotation @ torch.tensor([0.0, 0.05, 0.0], dtype=D)[:, None]).squeeze(-1)
    torch.testing.assert_close(traj.state("ball", t).position, held)
    # after release: a ballistic flight from the hand's state
    x_r, v_r = traj.events[0].after
    later = traj.state("ball", torch.tensor(0.8, dtype=D))
    torch.testing.assert_close(later.position, x_r + 0.3 * v_r + 0.5 * s.gravity * 0.09)
    J, fd, _ = jacobian_and_fd(s, 1.0, [0.8])
    torch.testing.assert_close(J, fd, atol=1e-6 * fd.abs().max(), rtol=0)
    release_col = s.control_names().index("grasps.throw.release_time")
    assert J[..., sum(s.get_parameter(n).numel() for n in s.control_names()[:release_col])].abs().max() > 0.1


def test_ball_caught_held_and_released():
    # the palm bobs; released while decelerating faster than gravity, the ball is thrown up
    s = catching_scene(hold=0.45)
    traj = simulate(s, 1.5)
    assert [k for k, _, _ in traj.signature] == ["catch", "release", "collider"]  # lands on the palm again
    t_c, t_r, t_land = (e.time.item() for e in traj.events)
    assert t_r == pytest.approx(t_c + 0.45, abs=1e-12)
    # while held, the ball keeps its offset in the palm's frame
    t = torch.linspace(t_c + 0.01, t_r - 0.01, 5, dtype=D)
    palm = s.colliders["palm"].points[0].state(t)
    local = (palm.rotation.transpose(-1, -2) @ (traj.state("ball", t).position - palm.position)[..., None]).squeeze(-1)
    torch.testing.assert_close(local, local[:1].expand(5, 3), atol=1e-12, rtol=0)
    assert local[0].norm().item() == pytest.approx(0.075, abs=1e-9)
    # thrown: it rises above the palm after the release
    assert traj.state("ball", torch.tensor(t_r + 0.1, dtype=D)).position[1] > \
        s.colliders["palm"].points[0].state(torch.tensor(t_r + 0.1, dtype=D)).position[1] + 0.1
    J, fd, _ = jacobian_and_fd(s, 1.5, [t_r + 0.1, 1.45])
    torch.testing.assert_close(J, fd, atol=1e-6 * fd.abs().max(), rtol=0)


def test_the_same_hand_catches_a_ball_twice_with_two_grasps():
    s = catching_scene(hold=0.45)
    s.add_grasp("again", Grasp("ball", "palm", hold=0.2, catch_after=1.0))
    traj = simulate(s, 1.8)
    kinds = [(k, o) for k, _, o in traj.signature]
    assert kinds[:4] == [("catch", "catch"), ("release", "catch"), ("catch", "again"), ("release", "again")]


def test_all_balls_states_take_one_kinematics_pass_and_match_each_ball_alone(monkeypatch):
    # the juggling scene: three balls, each held and flying in turn (held segments on two hands)
    from torchhoi.scenes import three_ball_juggling
    scene = three_ball_juggling()
    traj = simulate(scene, 1.4)
    assert sum(s.kind == "held" for segs in traj.segments.values() for s in segs) >= 3
    t = torch.linspace(0.0, 1.4, 57, dtype=D)
    alone = {b: traj.state(b, t) for b in scene.balls}
    motion = scene.characters["juggler"]
    calls = []
    original = type(motion).dofs_and_rates  # (what each chain-only kinematics pass evaluates once)
    monkeypatch.setattr(type(motion), "dofs_and_rates", lambda self, *a, **k: calls.append(1) or original(self, *a, **k))
    together = traj.states(t.clone())
    assert len(calls) == 1  # every held segment of every ball from one forward-kinematics pass
    # a loss reading the balls one by one at the same times pays for that one pass too
    again = t.clone()
    ones = {b: traj.state(b, again) for b in scene.balls}
    assert len(calls) == 2
    for b in scene.balls:
        torch.testing.assert_close(ones[b].position, alone[b].position, atol=0, rtol=0)
    # ... but not across a change of grad mode (no graph kept for a later backward) or of t
    with torch.no_grad():
        traj.state("b0", again)
    assert len(calls) == 3
    again.add_(0.0)  # written in place: its version changed
    traj.state("b0", again)
    assert len(calls) == 4
    for b in scene.balls:
        for x, y in zip(together[b], alone[b]):
            torch.testing.assert_close(x, y, atol=0, rtol=0)
    # a held ball rides on its hand: x = p + R o (the part's own evaluation as the oracle)
    segs = traj.segments["b0"]
    held = next(s for s in segs if s.kind == "held")
    inside = held.t0.detach() + torch.tensor([0.01, 0.02], dtype=D)
    part = held.point.state(inside)
    expected = part.position + (part.rotation @ held.offset.detach()[:, None]).squeeze(-1)
    torch.testing.assert_close(traj.states(inside, ["b0"])["b0"].position, expected, atol=1e-12, rtol=0)
    # differentiable as each ball's own state: the same Jacobian
    u = scene.flatten()

    def positions(u, one=None):
        tr = torch.func.functional_call(scene, scene.unflatten(u), (1.4,))
        return torch.stack([tr.state(b, t[::8]).position for b in scene.balls]) if one else tr.positions(t[::8])

    torch.testing.assert_close(jacrev(positions)(u).transpose(0, 1), jacrev(lambda u: positions(u, True))(u),
                               atol=1e-12, rtol=0)
    # a display's evaluation (detached, one time a frame: the segments' fields kept) reads the
    # same states; and so does one under vmap
    for k in range(0, t.numel(), 4):
        shown = traj.states(t[k], detached=True)
        for b in scene.balls:
            for x, y in zip(shown[b], alone[b]):
                torch.testing.assert_close(x, y[k].detach(), atol=1e-12, rtol=0)  # (part_values: chain-only kinematics)
    mapped = torch.func.vmap(lambda tk: traj.positions(tk))(t)
    torch.testing.assert_close(mapped, traj.positions(t), atol=1e-15, rtol=0)
    with pytest.raises(KeyError, match="no ball"):
        traj.states(t, ["nope"])


def test_simulated_event_times_are_the_roots_after_hits_by_moving_parts():
    """simulate's story comes from the sampled paths refined by Newton steps on exact kinematics:
    each event's time is its gap's root, so the replay's implicit-function step moves none of
    them, and the story and times are the exact search's (whose polish once kept the foot's
    velocity from before it, leaving later bounces ~1e-8 s off; issue 18 item 3)."""
    from torchhoi.scenes import SCENES
    from torchhoi.sim import detect_events
    entry = SCENES["soccer"]
    scene = entry.build()
    traj = simulate(scene, entry.horizon)
    assert traj.detected[0].kind == "collider" and len(traj.detected) >= 5  # a kick, then bounces
    with torch.no_grad():
        shifts = [abs(float(e.time) - d.time) for e, d in zip(traj.events, traj.detected)]
    assert max(shifts) < 1e-12
    exact = detect_events(scene, entry.horizon)
    assert [(e.kind, e.ball, e.other) for e in exact] == list(traj.signature)
    assert max(abs(a.time - b.time) for a, b in zip(exact, traj.detected)) < 1e-12
    with torch.no_grad():  # and the replay of the exact search's story moves none of its times
        replayed = replay(scene, exact, entry.horizon)
        assert max(abs(float(e.time) - d.time) for e, d in zip(replayed.events, exact)) < 1e-12


def test_chain_only_part_states_are_body_part_states_in_values_gradients_and_under_vmap():
    """``part_states`` (the replay's and the trajectory's kinematics: only the points' chains)
    against the full-skeleton ``body_part_states``, its definition: values, ``jacrev`` in the
    motion's parameters and in time, ``vmap`` over times, and a blend weight at exactly zero
    (``dofs_and_rates`` skips that clip without gradients; with them its derivative is there)."""
    from torchhoi.motion import body_part_states
    from torchhoi.motion.chains import part_states
    from torchhoi.scenes import three_ball_juggling
    scene = three_ball_juggling()
    motion = scene.characters["juggler"]
    points = [BodyPart.on(motion, "LeftHand", [0.0, -0.04, 0.01]), BodyPart.on(motion, "RightHand"),
              BodyPart.on(motion, "Head", [0.0, 0.1, 0.0])]
    t = torch.tensor([0.05, 0.4, 0.77, 1.3], dtype=D)
    for ours, ref in zip(part_states(points, t), body_part_states(points, t)):
        for x, y in zip(ours, ref):
            torch.testing.assert_close(x, y, atol=1e-12, rtol=0)
    u = scene.flatten()

    def call(u, kernel, t):
        from torchhoi._functional import call_with
        states = call_with(scene, scene.unflatten(u), kernel, points, t)
        return torch.cat([torch.cat([s.position, s.velocity, s.angular_velocity], -1) for s in states], -1)

    J, J_ref = (jacrev(call)(u, k, t).detach() for k in (part_states, body_part_states))
    assert J_ref.abs().max() > 0.1
    torch.testing.assert_close(J, J_ref, atol=1e-10 * float(J_ref.abs().max()), rtol=0)
    dt, dt_ref = (jacrev(lambda s: call(u, k, s))(t).detach() for k in (part_states, body_part_states))
    torch.testing.assert_close(dt, dt_ref, atol=1e-9 * float(dt_ref.abs().max()), rtol=0)
    mapped = torch.func.vmap(lambda s: call(u, part_states, s))(t).detach()
    torch.testing.assert_close(mapped, call(u, part_states, t).detach(), atol=1e-14, rtol=0)
    # float32: as accurate as the full skeleton's kinematics against float64
    f32 = [BodyPart.on(three_ball_juggling().float().characters["juggler"], p.joint, p.offset) for p in points]
    for kernel in (part_states, body_part_states):
        with torch.no_grad():
            miss = max(float((a - b).abs().max()) for s32, s64 in zip(kernel(f32, t.float()), body_part_states(points, t))
                       for a, b in zip((s32.position, s32.velocity), (s64.position, s64.velocity)))
        assert miss < 2e-6


def test_a_blend_weight_at_exactly_zero_keeps_its_derivative_in_the_chain_kinematics():
    import torchhoi
    from torchhoi.motion import BlendMotion, body_part_states
    from torchhoi.motion.chains import part_states
    skel, a = torchhoi.read_bvh(torchhoi.data.path("cmu_105_05_mummy_walk_trim.bvh"), scale=torchhoi.CMU_UNIT,
                                drop_first_frame=True)
    _, b = torchhoi.read_bvh(torchhoi.data.path("cmu_105_24_hurt_leg_walk_trim.bvh"), scale=torchhoi.CMU_UNIT,
                             drop_first_frame=True)
    m = BlendMotion.fit(skel, [a, b], [[0.2, 2.0, 3.8], [0.3, 2.4, 3.7]], window=(1.0, 3.0), transition=0.3,
                        alpha=0.0)
    hand = [BodyPart.on(m, "RightHand")]
    t = torch.tensor([1.5, 2.2], dtype=D)
    grads = []
    for kernel in (part_states, body_part_states):
        m.zero_grad()
        kernel(hand, t)[0].position.sum().backward()
        grads.append(m.alpha_param.grad.clone())
    assert grads[1].abs().max() > 1e-3  # the other clip moves the hand where the weight grows
    torch.testing.assert_close(grads[0], grads[1], atol=1e-10, rtol=0)


def test_a_reading_hands_out_each_read_state_as_asking_alone_from_one_kinematics_pass(monkeypatch):
    """``Trajectory.reading``: the constraints' reads (balls and body parts at their times)
    evaluated together; inside it, asking for a read gives the same values and the same
    Jacobian as asking alone (outside it), and costs no kinematics pass of its own."""
    from torchhoi.scenes import three_ball_juggling
    from torchhoi.sim import Read
    scene = three_ball_juggling()
    motion = scene.characters["juggler"]
    hand = BodyPart.on(motion, "LeftHand", [0.0, -0.03, 0.0])
    times = {"a": torch.tensor(0.35, dtype=D), "b": torch.tensor([0.6, 1.1, 1.3], dtype=D)}
    reads = [Read.at(times["a"], ball="b0"), Read.at(times["b"], ball="b1"), Read.at(times["b"], part=hand),
             Read.at(times["a"], part=BodyPart.on(motion, "RightHand"))]
    u = scene.flatten()

    def values(u, inside: bool):
        traj = torch.func.functional_call(scene, scene.unflatten(u), (1.4,))

        def ask():
            return torch.cat([traj.state("b0", times["a"]).position, traj.state("b1", times["b"]).velocity.reshape(-1),
                              traj.part_state(hand, times["b"]).position.reshape(-1),
                              traj.part_state(BodyPart.on(motion, "RightHand"), times["a"]).velocity])
        if not inside:
            return ask()
        with traj.reading(reads):
            return ask()

    torch.testing.assert_close(values(u, True), values(u, False), atol=1e-13, rtol=0)  # (batched: last bits)
    J_in, J_out = (jacrev(values)(u, inside).detach() for inside in (True, False))
    assert J_out.abs().max() > 0.1
    torch.testing.assert_close(J_in, J_out, atol=1e-12 * float(J_out.abs().max()), rtol=0)
    traj = simulate(scene, 1.4)
    calls = []
    original = type(motion).dofs_and_rates
    monkeypatch.setattr(type(motion), "dofs_and_rates", lambda self, *a, **k: calls.append(1) or original(self, *a, **k))
    with traj.reading(reads):
        assert len(calls) == 1  # the holding hands and the read parts: one pass
        traj.state("b0", times["a"].clone())
        traj.part_state(hand, times["b"])
        assert len(calls) == 1
        traj.state("b0", torch.tensor(0.36, dtype=D))  # not a read: evaluated as outside
        assert len(calls) == 2
        with torch.no_grad():  # read with a graph, asked without one: evaluated again
            traj.state("b0", times["a"])
        assert len(calls) == 3
    traj.state("b0", times["a"])  # after the block: as before it
    assert len(calls) == 4
    with pytest.raises(KeyError, match="no ball"):
        with traj.reading([Read.at(times["a"], ball="nope")]):
            pass
    with pytest.raises(ValueError, match="either a ball or a body part"):
        Read.at(times["a"])


def test_a_released_ball_turned_with_its_hand_and_its_orientation_gradient_matches_differences():
    """Held, a ball turns with its hand, ``q = q_hand(t) q_hand(t_c)^-1 q_c``; the replay reads
    the hand's quaternions of every event slot from one evaluation and extends them to the
    Newton-stepped times by ``q_dot = (0, w) q / 2``: the released ball's orientation against
    the hand's own rotations (oracle) and its Jacobian against central differences."""
    from torchhoi.rotations import matrix_to_quat, quat_conjugate, quat_integrate, quat_mul
    s = catching_scene(hold=0.45)
    traj = simulate(s, 1.6)
    kinds = [k for k, _, _ in traj.signature]
    assert kinds[:2] == ["catch", "release"]
    catch, release = traj.events[0], traj.events[1]
    hand = BodyPart.on(s.characters["hand"], "arm")
    R = hand.state(torch.stack([catch.time, release.time]).detach()).rotation
    q_hand = matrix_to_quat(R).detach()
    q_c = traj.segments["ball"][0].q0  # free fall from the start: no spin, the start orientation
    expected = quat_mul(q_hand[1], quat_mul(quat_conjugate(q_hand[0]), q_c))
    after = traj.segments["ball"][2]
    torch.testing.assert_close(after.q0.detach(), expected.detach(), atol=1e-12, rtol=0)
    assert float(1 - (q_hand[0] * q_hand[1]).sum().abs()) > 1e-4  # the hand really turned while holding
    t = torch.tensor([1.2], dtype=D)
    u = s.flatten()

    def q_at(u):
        tr = torch.func.functional_call(s, s.unflatten(u), (1.6,))
        return tr.state("ball", t).orientation

    J = jacrev(q_at)(u).detach()
    eps = 1e-6
    fd = torch.stack([(q_at(u + eps * e) - q_at(u - eps * e)).detach() / (2 * eps) for e in torch.eye(u.numel(), dtype=D)], -1)
    assert fd.abs().max() > 1e-3
    torch.testing.assert_close(J, fd, atol=1e-6 * float(fd.abs().max()), rtol=0)
    # the spin after the release is the hand's angular velocity there: the orientation integrates it
    w = after.w.detach()
    torch.testing.assert_close(q_at(u).detach()[0], quat_integrate(expected.detach(), w, t[0] - release.time.detach()),
                               atol=1e-12, rtol=0)


def test_a_replay_without_orientations_has_the_same_motion_and_no_orientations():
    """``orientations=False`` (what the editor replays when no constraint reads orientations):
    every position, velocity, spin and event state as with them, through a catch, a held stretch
    and a release, and every orientation None (states at any time, read in advance, detached)."""
    from torchhoi.sim import Read
    s = catching_scene(hold=0.45)
    full = simulate(s, 1.6)
    bare = replay(s, full.detected, 1.6, orientations=False)
    assert full.orientations and not bare.orientations
    assert simulate(s, 1.6, orientations=False).state("ball", torch.tensor(1.0, dtype=D)).orientation is None
    assert [k for k, _, _ in bare.signature][:2] == ["catch", "release"]
    for a, b in zip(full.events, bare.events):
        torch.testing.assert_close(b.time, a.time, atol=0, rtol=0)
        for x, y in zip((*a.before, *a.after), (*b.before, *b.after)):
            torch.testing.assert_close(y, x, atol=0, rtol=0)
    t = torch.tensor([0.2, 0.9, 1.1, 1.5], dtype=D)  # free, held, held, thrown again
    with bare.reading([Read.at(t, ball="ball")]):
        read = bare.state("ball", t)
    for got in (bare.state("ball", t), bare.states(t, detached=True)["ball"], read):
        want = full.state("ball", t)
        assert got.orientation is None and want.orientation.shape == (4, 4)
        for x, y in ((got.position, want.position), (got.velocity, want.velocity), (got.spin, want.spin)):
            torch.testing.assert_close(x.detach(), y.detach(), atol=0, rtol=0)


def test_the_editor_integrates_orientations_where_a_constraint_reads_them():
    """The editor's replays skip the orientations for the built-in constraints (none reads
    them); a constraint of one's own reads them by default (``reads_orientations``), and its rows
    on the jacrev path are jacrev's through :func:`simulate` with them."""
    from dataclasses import dataclass

    from torchhoi.edit import BallTarget, Constraint, Editor

    @dataclass
    class Facing(Constraint):  # the ball's orientation at a time (a user's own constraint)
        time: float = 1.2

        def residual(self, traj, scene):
            return traj.state("ball", torch.tensor(self.time, dtype=D)).orientation

    s = catching_scene(hold=0.45)
    editor = Editor(s, 1.6)
    editor.add(BallTarget("aim", ball="ball", time=1.2, target=[0.0, 1.0, 0.0]))
    editor.fast = False
    assert not editor.rows().story.orientations
    editor.add(Facing("facing"))
    rows = editor.rows()
    assert not rows.closed_form and rows.story.orientations
    u = s.flatten()

    def facing(v):
        return torch.func.functional_call(s, s.unflatten(v), (1.6,)).state("ball", torch.tensor(1.2, dtype=D)).orientation

    J = jacrev(facing)(u).detach()
    assert J.abs().max() > 1e-3
    torch.testing.assert_close(rows.J[3:], J, atol=1e-9 * float(J.abs().max()), rtol=0)
    torch.testing.assert_close(rows.C[3:], facing(u).detach(), atol=1e-12, rtol=0)


def test_a_ball_that_starts_inside_a_collider_is_refused_by_name():
    """Every free ball is checked against every collider at the start (the part's frame taken once
    per collider): the one inside is named with its depth, the clear one is not."""
    s = paddle_scene()
    s.add_ball("deep", Ball([0.0, 1.1, 0.0], [0.0, 0.0, 0.0], radius=0.05))
    centre = s.colliders["paddle"].points[0].state(torch.tensor(0.0, dtype=D)).position.detach()
    depth = 0.3 + 0.05 - float((torch.tensor([0.0, 1.1, 0.0], dtype=D) - centre).norm())
    assert depth > 0.05
    with pytest.raises(ValueError, match=rf"ball 'deep' starts {depth:.4g} m inside collider 'paddle'"):
        simulate(s, 1.0)
    s.balls["deep"].position.data[1] = 1.8  # above the paddle: both balls clear
    assert simulate(s, 1.0).detected
