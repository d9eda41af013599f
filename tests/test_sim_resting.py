"""Resting contact is a state like flight: a resting ball leaves or keeps its planes after
whatever hits it, never falls through them; touching pairs collide; bad input is refused.

Reproducers of issue 18 items 1, 2 and 4 (each failed before ``contact.rest``)."""
import math

import pytest
import torch
from torch.func import jacrev

from torchhoi.motion import BodyPart
from torchhoi.sim import Ball, Plane, Scene, SimulationError, SphereCollider, simulate
from torchhoi.sim.contact import rest_projection, resting_planes

from sim_scenes import rig

D = torch.float64


def _depths(scene, traj, times):
    """Per sampled time, how deep each ball is inside each plane (> 0: inside), max over both."""
    pos = traj.positions(times).detach()
    worst = torch.zeros((), dtype=D)
    for k, ball in enumerate(scene.balls.values()):
        for plane in scene.planes.values():
            gap = pos[:, k] @ plane.unit_normal().detach() - plane.offset.detach() - ball.radius
            worst = torch.maximum(worst, (-gap).max())
    return float(worst)


def test_a_resting_ball_hit_by_a_wall_stays_on_the_floor():
    s = Scene()
    s.add_ball("b", Ball([0, .1, 0], [1., 0, 0], radius=.1))
    s.add_plane("floor", Plane())
    s.add_plane("wall", Plane([-1., 0, 0], -1.0))
    traj = simulate(s, 3.0)
    assert [(e.kind, e.other, e.rest_on) for e in traj.detected] == [("rest", "floor", ("floor",)),
                                                                       ("plane", "wall", ("floor",))]
    state = traj.state("b", torch.linspace(0, 3, 61, dtype=D))
    torch.testing.assert_close(state.position[:, 1], torch.full((61,), 0.1, dtype=D), atol=1e-12, rtol=0)
    assert state.position[-1, 0].item() == pytest.approx(0.9 - 0.8 * 2.1, abs=1e-12)  # bounced back at e = 0.8


@pytest.mark.parametrize("x0", [0.0, 0.05, 0.3])
def test_a_ball_dropped_into_a_v_of_planes_settles_in_the_crease(x0):
    s = Scene()
    s.add_ball("b", Ball([x0, 1., 0], [0., 0, 0], radius=.1))
    s.add_plane("p1", Plane([1., 1, 0], 0.0))
    s.add_plane("p2", Plane([-1., 1, 0], 0.0))
    traj = simulate(s, 6.0)
    assert _depths(s, traj, torch.linspace(0, 6, 1201, dtype=D)) <= 1e-9
    if x0 != 0.0:  # (dropped on the apex it bounces straight up forever, both planes at once)
        assert set(traj.detected[-1].rest_on) == {"p1", "p2"}
        torch.testing.assert_close(traj.state("b", torch.tensor(6.0, dtype=D)).position.detach(),
                                   torch.tensor([0.0, 0.1 * math.sqrt(2), 0.0], dtype=D), atol=1e-9, rtol=0)


def test_sixteen_balls_in_a_box_never_leave_it():
    gen = torch.Generator().manual_seed(3)
    s = Scene()
    for name, normal, offset in [("floor", [0, 1, 0], 0.0), ("x0", [1, 0, 0], -1.0), ("x1", [-1, 0, 0], -1.0),
                                 ("z0", [0, 0, 1], -1.0), ("z1", [0, 0, -1], -1.0)]:
        s.add_plane(name, Plane(normal, offset, restitution=0.9))
    for i in range(16):
        x = (torch.rand(3, generator=gen, dtype=D) - 0.5) * 1.6
        x[1] = 0.3 + 0.25 * i
        v = (torch.rand(3, generator=gen, dtype=D) - 0.5) * 4
        s.add_ball(f"b{i}", Ball(x.tolist(), v.tolist(), radius=0.08, restitution=0.7))
    traj = simulate(s, 2.0)
    assert any(e.rests for e in traj.detected) and any(e.kind == "ball" for e in traj.detected)
    assert _depths(s, traj, torch.linspace(0, 2, 801, dtype=D)) <= 1e-9


def test_billiard_balls_resting_on_a_table_collide_and_stay_on_it():
    s = Scene()
    s.add_plane("table", Plane())
    s.add_ball("cue", Ball([0, .1, 0], [2., 0, 0], radius=.1, mass=1.0, restitution=1.0))
    s.add_ball("red", Ball([1., .1, 0.05], [0., 0, 0], radius=.1, mass=1.0, restitution=1.0))
    traj = simulate(s, 1.5)
    hit = next(e for e in traj.detected if e.kind == "ball")
    assert hit.rest_on == ("table",) and hit.other_rest_on == ("table",)
    after = traj.states(torch.tensor(1.5, dtype=D), detached=True)
    for state in after.values():
        assert float(state.position[1]) == pytest.approx(0.1, abs=1e-12)
    momentum = sum(st.velocity for st in after.values())
    torch.testing.assert_close(momentum, torch.tensor([2.0, 0.0, 0.0], dtype=D), atol=1e-12, rtol=0)


def test_a_resting_ball_kicked_by_a_moving_part_never_sinks_into_the_floor():
    # a sphere sweeping along x at 2 m/s just above the ball's centre: the impulse presses the ball
    # into the floor, which it then bounces off (a plane event at the hit's instant)
    motion = rig(lambda t: torch.stack([-1.0 + 2.0 * t, 0.13 + 0 * t, 0 * t, 0 * t], -1), duration=2.0)
    s = Scene()
    s.add_character("kicker", motion)
    s.add_collider("foot", SphereCollider(BodyPart.on(motion, "arm"), 0.05, restitution=0.9))
    s.add_plane("floor", Plane(restitution=0.5))
    s.add_ball("b", Ball([0.2, 0.1, 0], [0., 0, 0], radius=0.1, restitution=0.8))
    traj = simulate(s, 1.5)
    kinds = [e.kind for e in traj.detected]
    assert kinds[:2] == ["rest", "collider"] and "plane" in kinds
    assert _depths(s, traj, torch.linspace(0, 1.5, 601, dtype=D)) <= 1e-9
    assert traj.state("b", torch.tensor(1.5, dtype=D)).position[0].item() > 0.5  # kicked forward


def test_the_jacobian_through_a_rest_after_a_hit_matches_central_differences():
    s = Scene()
    s.add_ball("b", Ball([0, .1, 0], [1., 0, 0.2], radius=.1))
    s.add_plane("floor", Plane())
    s.add_plane("wall", Plane([-1., 0, 0.3], -1.0, restitution=0.9))  # upright, at an angle to the path
    traj = simulate(s, 2.0)
    assert traj.detected[1].kind == "plane" and traj.detected[1].rest_on == ("floor",)
    u = s.flatten()
    T = torch.tensor([1.2, 1.8], dtype=D)

    def f(u):
        return torch.func.functional_call(s, s.unflatten(u), (2.0,)).state("b", T).position

    J = jacrev(f)(u)
    h = 1e-6
    start = {n: sum(s.get_parameter(m).numel() for m in s.control_names()[:k]) for k, n in enumerate(s.control_names())}
    # every control but the ball's height and the floor's offset (moved, it starts inside the floor)
    # and the floor's restitution (1: above it a bounce would gain energy, refused)
    columns = [i for i in range(u.numel()) if i not in (start["balls.b.position"] + 1, start["planes.floor.offset"],
                                                         start["planes.floor.restitution"])]
    assert len(columns) >= 12
    for i in columns:
        du = torch.zeros_like(u)
        du[i] = h
        fd = (f(u + du) - f(u - du)) / (2 * h)
        torch.testing.assert_close(J[..., i], fd.detach(), atol=1e-7, rtol=0)
    assert J[:, 0, start["balls.b.velocity"] + 2].abs().min() > 0.05  # the wall's angle couples x and z


def test_rest_projection_is_the_tangent_space_of_its_planes():
    n1 = torch.tensor([0.0, 1.0, 0.0], dtype=D)
    n2 = torch.tensor([1.0, 1.0, 0.0], dtype=D) / math.sqrt(2)
    P1 = rest_projection([n1])
    torch.testing.assert_close(P1 @ n1, torch.zeros(3, dtype=D))
    torch.testing.assert_close(P1 @ P1, P1)
    P2 = rest_projection([n1, n2])
    torch.testing.assert_close(P2, torch.diag(torch.tensor([0.0, 0.0, 1.0], dtype=D)))
    assert torch.count_nonzero(rest_projection([n1, n2, torch.tensor([0, 0, 1.0], dtype=D)])) == 0
    # NumPy gives the same
    torch.testing.assert_close(torch.from_numpy(rest_projection([n1.numpy(), n2.numpy()])), P2)
    g = torch.tensor([0.0, -9.81, 0.0], dtype=D)
    touching = [("floor", n1), ("ramp", n2)]
    assert resting_planes(torch.tensor([0.3, 0.0, 0.0], dtype=D), g, touching, 0.02) == ("floor",)  # leaves the ramp
    assert resting_planes(torch.tensor([0.0, 0.5, 0.0], dtype=D), g, touching, 0.02) == ()  # leaves both
    ceiling = [("ceiling", -n1)]
    assert resting_planes(torch.zeros(3, dtype=D), g, ceiling, 0.02) == ()  # gravity pulls it off


def test_touching_balls_that_approach_collide_at_the_start():
    s = Scene(gravity=(0, 0, 0))
    s.add_ball("a", Ball([0, 0, 0], [1., 0, 0], radius=.1))
    s.add_ball("b", Ball([0.2, 0, 0], [-1., 0, 0], radius=.1))
    traj = simulate(s, 1.0)
    assert [(e.kind, e.time) for e in traj.detected] == [("ball", 0.0)]
    x = traj.positions(torch.tensor(1.0, dtype=D)).detach()
    torch.testing.assert_close(x[:, 0], torch.tensor([-0.64, 0.84], dtype=D))  # e = 0.8 * 0.8
    # touching but separating: nothing happens
    s.balls["a"].velocity.data.neg_()
    s.balls["b"].velocity.data.neg_()
    assert simulate(s, 1.0).detected == []


def test_overlapping_balls_are_refused_with_the_overlap():
    s = Scene(gravity=(0, 0, 0))
    s.add_ball("a", Ball([0, 0, 0], [1., 0, 0], radius=.1))
    s.add_ball("b", Ball([0.15, 0, 0], [-1., 0, 0], radius=.1))
    with pytest.raises(ValueError, match=r"'a' and 'b' start overlapping by 0\.05 m"):
        simulate(s, 1.0)


def _drop():
    s = Scene()
    s.add_ball("b", Ball([0, 1.1, 0], [0., 0, 0], radius=.1))
    s.add_plane("floor", Plane())
    return s


def test_bad_restitution_and_non_finite_states_are_refused():
    with pytest.raises(ValueError, match=r"ball restitution must be in \[0, 1\], got 1.5"):
        Ball([0, 1, 0], [0, 0, 0], restitution=1.5)
    with pytest.raises(ValueError, match=r"plane restitution must be in \[0, 1\]"):
        Plane(restitution=-0.5)
    s = _drop()
    with torch.no_grad():
        s.balls["b"].restitution.fill_(1.5)  # as an optimiser step may leave it
    with pytest.raises(ValueError, match=r"ball 'b': restitution must be in \[0, 1\], got 1.5"):
        simulate(s, 2.0)
    s = _drop()
    with torch.no_grad():
        s.balls["b"].position[0] = float("nan")
    with pytest.raises(ValueError, match=r"ball 'b': position is not finite"):
        simulate(s, 2.0)


@pytest.mark.parametrize("t_end, message", [(-1.0, "before the scene's start time"), (math.inf, "finite time"),
                                            (math.nan, "finite time")])
def test_bad_horizons_are_refused(t_end, message):
    with pytest.raises(ValueError, match=message):
        simulate(_drop(), t_end)


def test_a_ball_settling_on_another_is_refused_not_sunk_through_it():
    # dropped on a ball that rests on the floor: the impacts at one instant run out of speed and
    # the falling ball then sank through the other (8 cm) without an event
    s = Scene()
    s.add_plane("floor", Plane())
    s.add_ball("top", Ball([0.0, 1.0625, 0.0], [2.0, 0.0, 0.0], radius=0.0625, restitution=0.5))
    s.add_ball("bottom", Ball([0.0, 0.04, 0.0], [2.0, 0.0, 0.0], radius=0.04))
    with pytest.raises(SimulationError, match="ball 'top' comes to rest on ball 'bottom' near t = "):
        simulate(s, 1.5)


def test_a_part_pushing_a_resting_ball_into_the_floor_is_refused_not_replayed_to_noise():
    # a sphere sweeping along the floor just above a resting ball meets it again and again at one
    # instant (each impact presses it into the floor, which sends it back): the replay's times
    # drifted 4e-10 s from detection's after 18 such impacts (found by tests/test_properties.py)
    motion = rig(lambda t: torch.stack([-1.5 + 2.0 * t, 0.1015625 + 0 * t, 0 * t, 0 * t], -1), duration=2.0)
    s = Scene()
    s.add_plane("floor", Plane(restitution=0.5))
    s.add_character("sweeper", motion)
    s.add_collider("sweep", SphereCollider(BodyPart.on(motion, "arm"), 0.05078125, restitution=0.5))
    s.add_ball("b0", Ball([0.0, 0.04, 0.0], [0.0, 0.0, 0.0859375], radius=0.04, restitution=0.5))
    with pytest.raises(SimulationError, match="ball 'b0' is pushed along by collider 'sweep' at t = 0.7398"):
        simulate(s, 1.5)
