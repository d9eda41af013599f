"""Property-based checks over random scenes (hypothesis): balls, planes at random angles and a moving
part. Invariants (issue 18):

* no ball is ever inside a plane or the collider by more than 1e-9 m at any sampled time;
* detection and replay agree on every event to 1e-12 m in its gap (``|dt| |g_dot|``: a grazing
  contact's time is ill-conditioned, its place is not; roundoff over chains of more than 50 events
  may add up beyond it);
* an editor step keeps its preserved pin to 1e-10, and a session round trip restores the editor.

The default suite tries a bounded number of examples; ``-m slow`` runs many more. Both are
derandomised (the same examples every run: CI is reproducible); change ``max_examples`` or run
with ``--hypothesis-seed`` to explore further.
"""
import copy
import math

import pytest
import torch
from hypothesis import HealthCheck, assume, given, note, settings
from hypothesis import strategies as st

from sim_scenes import rig
from torchhoi.edit import BallTarget, Editor, load_session, save_session
from torchhoi.motion import BodyPart
from torchhoi.sim import Ball, Plane, Scene, SimulationError, SphereCollider, replay, simulate

D = torch.float64
HORIZON = 1.5
unit = st.floats(-1.0, 1.0, allow_nan=False)


@st.composite
def scenes(draw, max_balls: int = 4):
    """A floor, up to two tilted planes (ramps and walls: gravity may push into them or not), up
    to ``max_balls`` balls that start clear of everything, and maybe a sphere sweeping through."""
    s = Scene()
    s.add_plane("floor", Plane(restitution=draw(st.floats(0.3, 1.0))))
    for k in range(draw(st.integers(0, 2))):
        normal = [draw(unit), draw(st.floats(-0.3, 1.0)), draw(unit)]
        assume(math.hypot(*normal) > 0.3)
        s.add_plane(f"p{k}", Plane(normal, draw(st.floats(-1.5, -0.5)), restitution=draw(st.floats(0.3, 1.0))))
    if draw(st.booleans()):
        speed, height = draw(st.floats(0.5, 3.0)), draw(st.floats(0.1, 0.8))
        motion = rig(lambda t: torch.stack([-1.5 + speed * t, height + 0 * t, 0 * t, 0 * t], -1), duration=2.0)
        s.sweep = (speed, height)  # (for describe: the motion's own parameters are its spline's)
        s.add_character("sweeper", motion)
        s.add_collider("sweep", SphereCollider(BodyPart.on(motion, "arm"), draw(st.floats(0.05, 0.2)),
                                               restitution=draw(st.floats(0.3, 1.0))))
    for i in range(draw(st.integers(1, max_balls))):
        radius = draw(st.floats(0.04, 0.12))
        on_floor = draw(st.booleans())  # half start resting on the floor (or touching it)
        height = radius + (0.0 if on_floor else draw(st.floats(0.0, 1.2)))
        position = [draw(st.floats(-0.6, 0.6)), height, draw(st.floats(-0.6, 0.6))]
        velocity = [2 * draw(unit), 0.0 if on_floor else 2 * draw(unit), 2 * draw(unit)]
        s.add_ball(f"b{i}", Ball(position, velocity, radius=radius, restitution=draw(st.floats(0.3, 1.0))))
    return s


def _simulated(scene):
    """The trajectory, or None (the example is discarded) where the simulator refuses the scene
    with its reason: a start inside something, a ball settling on the moving part or on another
    ball (not modelled)."""
    try:
        return simulate(scene, HORIZON, max_events=2000)
    except ValueError as exc:
        assert "inside" in str(exc) or "overlapping" in str(exc), exc
    except RuntimeError as exc:
        assert any(why in str(exc) for why in ("coming to rest on collider", "comes to rest on ball",
                                                 "pushed along by collider", "more than 2000 events")), exc
    return None


def _deepest(scene, traj, times) -> float:
    """How far (m) any ball gets inside any plane or the collider at ``times`` (<= 0: never)."""
    positions = traj.positions(times).detach()
    worst = -math.inf
    for k, (name, ball) in enumerate(scene.balls.items()):
        for plane in scene.planes.values():
            gap = positions[:, k] @ plane.unit_normal().detach() - plane.offset.detach() - ball.radius
            worst = max(worst, float(-gap.min()))
        for collider in scene.colliders.values():
            with torch.no_grad():
                centre = collider.points[0].state(times).position
            gap = (positions[:, k] - centre).norm(dim=-1) - collider.radius - ball.radius
            worst = max(worst, float(-gap.min()))
    return worst


def describe(scene) -> str:
    """The scene's bodies and values (what a failing example needs to be rebuilt)."""
    out = []
    for kind, bodies in (("plane", scene.planes), ("ball", scene.balls), ("collider", scene.colliders)):
        for name, body in bodies.items():
            values = {k: [round(x, 17) for x in v.detach().reshape(-1).tolist()] for k, v in body.named_parameters()}
            out.append(f"{kind} {name}: {values} {getattr(body, 'radius', '')}")
    if hasattr(scene, "sweep"):
        out.append(f"sweep speed, height: {scene.sweep}")
    return "\n".join(out)


def _check_scene(scene):
    note(describe(scene))
    traj = _simulated(scene)
    assume(traj is not None)
    times = torch.linspace(0.0, HORIZON, 1501, dtype=D)
    assert _deepest(scene, traj, times) <= 1e-9
    with torch.no_grad():
        again = replay(scene, traj.detected, HORIZON)
        misses = [abs(float(e.time) - d.time) * abs(_closing_speed(scene, e)) for e, d in zip(again.events, traj.detected)]
    # Detection and replay find each event's root of the same gap: they agree to 1e-12 m in the gap,
    # |dt| |g_dot|. (In time alone a grazing contact, g_dot ~ 0, is ill-conditioned: two balls
    # meeting at 1e-4 m/s put 9e-13 s between the two roots for a gap 6e-17 m apart, and a chain
    # of ever smaller bounces after it carries that on; along chains of more than 50 events the
    # roundoff of the two evaluations adds up, hence the allowance.)
    assert max(misses, default=0.0) <= 1e-12 * max(1.0, len(misses) / 50)


def _closing_speed(scene, e) -> float:
    """How fast the event's gap closed (m/s): the ball's speed into the plane, the other ball or
    the part (0 for a rest, a catch or a release: their times are set, not found)."""
    x, v = e.before
    if e.kind == "plane":
        return float(scene.planes[e.other].unit_normal().detach() @ v)
    if e.kind == "ball":
        n = x - e.other_before.position
        return float(n @ (v - e.other_before.velocity) / n.norm())
    if e.kind == "collider":
        part = scene.colliders[e.other].points[0].state(e.time.detach())
        n = x - part.position
        return float(n @ (v - part.velocity) / n.norm())
    return 0.0


@settings(max_examples=25, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(scenes())
def test_random_scenes_never_leave_a_ball_inside_anything(scene):
    _check_scene(scene)


@pytest.mark.slow
@settings(max_examples=400, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(scenes(max_balls=8))
def test_many_random_scenes_never_leave_a_ball_inside_anything(scene):
    _check_scene(scene)


def _check_edit(scene, pin_time, lift, tmp_path):
    assume(_simulated(scene) is not None)
    editor = Editor(scene, HORIZON, max_drag=0.05)
    ball = next(iter(scene.balls))
    x = editor.trajectory().state(ball, torch.tensor(pin_time, dtype=D)).position.detach()
    editor.add(BallTarget("pin", ball=ball, time=pin_time, target=x.tolist()))
    other = list(scene.balls)[-1]
    y = editor.trajectory().state(other, torch.tensor(HORIZON, dtype=D)).position.detach()
    editor.add(BallTarget("drag", ball=other, time=HORIZON, target=y.tolist()))
    try:
        report = editor.step({"drag": (y + torch.tensor([0.0, lift, 0.0], dtype=D)).tolist()})
    except Exception as exc:  # only the editor's own refusal, with its reason, may come out
        from torchhoi.edit import EditError
        assert isinstance(exc, EditError), exc
        return
    if report.accepted and ball != other:
        assert report.residuals["pin"] <= 1e-10
    path = tmp_path / "s.pt"
    save_session(editor, path)
    again = load_session(path, copy.deepcopy(scene))  # (a scene of the same structure)
    assert torch.equal(again.scene.flatten(), editor.scene.flatten())
    assert again.history == editor.history and again.names() == editor.names()


@settings(max_examples=8, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                                                HealthCheck.function_scoped_fixture])
@given(scenes(max_balls=3), st.floats(0.2, 1.2), st.floats(-0.05, 0.05))
def test_random_edits_keep_their_pins_and_round_trip_through_sessions(tmp_path, scene, pin_time, lift):
    _check_edit(scene, pin_time, lift, tmp_path)


@pytest.mark.slow
@settings(max_examples=80, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                                                 HealthCheck.function_scoped_fixture])
@given(scenes(max_balls=4), st.floats(0.2, 1.2), st.floats(-0.05, 0.05))
def test_many_random_edits_keep_their_pins_and_round_trip_through_sessions(tmp_path, scene, pin_time, lift):
    _check_edit(scene, pin_time, lift, tmp_path)


def test_a_ball_settling_on_a_moving_part_is_refused_with_its_reason():
    """The reproducer the property test found (derandomised generation, 2026-12-17): ball b2
    falls on the sweeping sphere and bounces on it ever faster (0.684, 0.709, 0.7129, 0.71355 s,
    then three impacts at one instant), after which the search lost it and the sphere carried it
    0.135 m inside. A ball that leaves a part as it would stay on a plane (slower than the rest
    speed, the gap curving back) is refused at that bounce, with its reason."""
    s = Scene()
    s.add_plane("floor", Plane(restitution=0.9428503067428746))
    speed, height = 2.112577566393479, 0.39016708953970936
    motion = rig(lambda t: torch.stack([-1.5 + speed * t, height + 0 * t, 0 * t, 0 * t], -1), duration=2.0)
    s.add_character("sweeper", motion)
    s.add_collider("sweep", SphereCollider(BodyPart.on(motion, "arm"), 0.1998836845231699,
                                           restitution=0.3153203616817684))
    s.add_ball("b0", Ball([0.3265861123260806, 0.09317603895711293, -0.41949159649444534], [0.0, 0.0, -0.8799392908563426],
                          radius=0.09317603895711293, restitution=0.8226510387710604))
    s.add_ball("b1", Ball([0.17306491638581756, 0.07983082017304266, 0.0], [1.6165930141411504, 0.0, 1.2962970846022763],
                          radius=0.07983082017304266, restitution=0.7195237390460786))
    s.add_ball("b2", Ball([-0.300465171277705, 1.1694110126137456, 0.0], [0.0, 1.5745542825359475, 0.0],
                          radius=0.06622495349249963, restitution=0.5))
    with pytest.raises(SimulationError, match=r"ball 'b2' is coming to rest on collider 'sweep' near t = 0\.709"):
        simulate(s, HORIZON, max_events=2000)
    assert _simulated(s) is None  # (what the properties discard, with this reason)
    s.colliders["sweep"].restitution.data.fill_(1.0)  # livelier: it bounces on the sphere and off it, kept outside
    traj = _simulated(s)
    assert traj is not None and _deepest(s, traj, torch.linspace(0.0, HORIZON, 1501, dtype=D)) <= 1e-9
