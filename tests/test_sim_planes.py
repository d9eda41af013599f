"""Balls against planes and each other: closed forms, the implicit-function gradient, rest, ties."""
import math

import pytest
import torch
from torch.func import jacrev, vmap

from torchhoi.sim import Ball, Plane, Scene, replay, simulate

D = torch.float64
G = 9.81


def drop_scene(height=1.0, vy=0.0, e=0.5, radius=0.1):
    s = Scene()
    s.add_ball("b", Ball([0.0, height, 0.0], [0.3, vy, 0.0], radius=radius, restitution=e))
    s.add_plane("ground", Plane())
    return s


def test_bounce_times_follow_the_geometric_series_and_the_ball_comes_to_rest():
    s = drop_scene(height=1.0, e=0.5)
    traj = simulate(s, 3.0)
    t1 = math.sqrt(2 * 0.9 / G)
    v1 = G * t1
    times = [e.time.item() for e in traj.events]
    expected = [t1]
    for k in range(1, len(times)):
        expected.append(expected[-1] + 2 * v1 * 0.5 ** k / G)
    assert times == pytest.approx(expected, abs=1e-12)
    assert traj.events[-1].rests and all(not e.rests for e in traj.events[:-1])
    assert len(times) < 20  # no Zeno loop
    # at rest: on the floor, sliding with its horizontal speed
    state = traj.state("b", torch.tensor([2.0, 2.9], dtype=D))
    torch.testing.assert_close(state.position[:, 1], torch.full((2,), 0.1, dtype=D), atol=1e-12, rtol=0)
    torch.testing.assert_close(state.velocity[:, 1], torch.zeros(2, dtype=D), atol=1e-12, rtol=0)
    torch.testing.assert_close(state.velocity[:, 0], torch.full((2,), 0.3, dtype=D))


def test_event_time_gradient_is_the_implicit_function_formula():
    h, vy, r = 1.3, 0.7, 0.1
    s = drop_scene(height=h, vy=vy, radius=r)

    def first_time(u):
        return torch.func.functional_call(s, s.unflatten(u), (1.0,)).events[0].time

    u = s.flatten()
    J = jacrev(first_time)(u)
    names = s.control_names()
    # closed form t = (vy + sqrt(vy^2 + 2 g (h - r))) / g
    root = math.sqrt(vy ** 2 + 2 * G * (h - r))
    t = (vy + root) / G
    assert first_time(u).item() == pytest.approx(t, abs=1e-13)
    offset = {n: sum(s.get_parameter(m).numel() for m in names[:names.index(n)]) for n in names}
    dt_dh = 1 / root
    dt_dvy = (1 + vy / root) / G
    assert J[offset["balls.b.position"] + 1].item() == pytest.approx(dt_dh, rel=1e-12)
    assert J[offset["balls.b.velocity"] + 1].item() == pytest.approx(dt_dvy, rel=1e-12)
    # and against the implicit function theorem dt/du = -g_u / g_t: g = y(t) - offset - r
    g_t = vy - G * t
    assert J[offset["planes.ground.offset"]].item() == pytest.approx(-(-1.0) / g_t, rel=1e-12)


def test_jacobian_through_many_bounces_matches_central_differences():
    s = Scene()
    s.add_ball("b", Ball([0.0, 1.0, 0.0], [1.0, 2.0, 0.5], radius=0.1, restitution=0.8))
    s.add_plane("ground", Plane([0.05, 1.0, 0.0]))
    s.add_plane("wall", Plane([-1.0, 0.0, 0.0], -1.2, restitution=0.9))
    u = s.flatten()
    T = torch.tensor([1.9, 2.5], dtype=D)

    def f(u):
        return torch.func.functional_call(s, s.unflatten(u), (2.6,)).state("b", T).position

    traj = simulate(s, 2.6)
    assert sum(e.kind == "plane" for e in traj.events) >= 5 and {"ground", "wall"} <= {e.other for e in traj.events}
    J = jacrev(f)(u)
    eps = 1e-6
    fd = torch.stack([(f(u + eps * e) - f(u - eps * e)) / (2 * eps) for e in torch.eye(u.numel(), dtype=D)], -1)
    torch.testing.assert_close(J, fd, atol=1e-6 * fd.abs().max(), rtol=0)


def test_ball_ball_impact_conserves_momentum_and_energy_when_elastic():
    s = Scene(gravity=(0.0, 0.0, 0.0))
    s.add_ball("a", Ball([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], radius=0.1, mass=1.0, restitution=1.0))
    s.add_ball("b", Ball([1.0, 0.05, 0.0], [-0.5, 0.0, 0.0], radius=0.1, mass=2.0, restitution=1.0))
    traj = simulate(s, 2.0)
    assert [e.kind for e in traj.events] == ["ball"]
    e = traj.events[0]
    va, vb = e.after[1], e.other_after[1]
    torch.testing.assert_close(1.0 * va + 2.0 * vb, torch.tensor([0.0, 0.0, 0.0], dtype=D), atol=1e-12, rtol=0)
    energy = 0.5 * (va.norm() ** 2) + 0.5 * 2.0 * (vb.norm() ** 2)
    assert energy.item() == pytest.approx(0.5 * 1.0 + 0.5 * 2.0 * 0.25, rel=1e-12)
    assert (traj.state("a", torch.tensor(1.5, dtype=D)).position - traj.state("b", torch.tensor(1.5, dtype=D)).position).norm() > 0.2


def test_simultaneous_corner_impact_is_ordered_and_reported():
    r, y0 = 0.1, 1.0
    T = math.sqrt(2 * (y0 - r) / G)
    s = Scene()
    s.add_ball("b", Ball([r + 2.0 * T, y0, 0.0], [-2.0, 0.0, 0.0], radius=r, restitution=1.0))
    s.add_plane("wall", Plane([1.0, 0.0, 0.0]))
    s.add_plane("floor", Plane())
    traj = simulate(s, T + 0.01)
    assert [(e.kind, e.other) for e in traj.events] == [("plane", "floor"), ("plane", "wall")]
    assert all(e.simultaneous for e in traj.events)
    v = traj.events[-1].after[1]
    torch.testing.assert_close(v, torch.tensor([2.0, G * T, 0.0], dtype=D), atol=1e-9, rtol=0)


def test_no_retrigger_after_an_impact():
    s = drop_scene(height=0.5, e=0.9)
    traj = simulate(s, 2.0)
    times = [e.time.item() for e in traj.events]
    assert all(b - a > 1e-3 for a, b in zip(times, times[1:]))


def test_replay_is_vmappable_over_parameters_and_states_over_times():
    s = drop_scene(height=1.0, e=0.7)
    traj = simulate(s, 1.5)
    u = s.flatten()
    t = torch.linspace(0.0, 1.5, 7, dtype=D)

    def f(u):
        params = s.unflatten(u)
        return torch.func.functional_call(_Replay(s, traj.detected), {f"scene.{k}": v for k, v in params.items()}, (t,))

    batch = u + 1e-7 * torch.randn(4, u.numel(), dtype=D)
    out = vmap(f)(batch)
    assert out.shape == (4, 7, 3)
    torch.testing.assert_close(out[0], f(batch[0]))
    torch.testing.assert_close(vmap(lambda x: traj.state("b", x).position)(t), traj.state("b", t).position)


class _Replay(torch.nn.Module):
    def __init__(self, scene, detected):
        super().__init__()
        self.scene = scene
        self.detected = detected

    def forward(self, t):
        return replay(self.scene, self.detected, 1.5).state("b", t).position


def test_scene_groups_weights_and_flattening():
    s = drop_scene()
    groups = s.groups()
    assert set(groups) == {"balls.b.state", "balls.b.restitution", "planes.ground.geometry", "planes.ground.restitution"}
    s.set_weight("balls.b.state", 4.0)
    s.freeze("planes.ground.restitution")
    names = s.control_names()
    assert "planes.ground.restitution" not in names
    u = s.flatten()
    assert u.numel() == 3 + 3 + 3 + 1 + 3 + 1
    D_diag = s.metric()
    assert D_diag[:9].eq(4.0).all() and D_diag[9:].eq(1.0).all()
    D_diag[:] = 0.0  # the caller's copy: the scene's (cached) metric is not touched
    s.set_weight("planes.ground.geometry", 2.5)  # and a new weight is seen
    assert s.metric()[:9].eq(4.0).all() and s.metric()[9] == 1.0 and s.metric()[10:14].eq(2.5).all()
    back = s.unflatten(u)
    torch.testing.assert_close(back["balls.b.velocity"], s.balls["b"].velocity.detach())
    with pytest.raises(ValueError, match="parameters need 14"):
        s.unflatten(u[:-1])
    with pytest.raises(KeyError, match="no group"):
        s.freeze("balls.c.state")
    with pytest.raises(ValueError, match="already used"):
        s.add_plane("b", Plane())
    with pytest.raises(ValueError, match="finite"):
        Ball([0.0, float("nan"), 0.0], [0.0, 0.0, 0.0])


def test_a_ball_starting_on_the_ground_rests_and_one_starting_inside_is_refused():
    s = Scene()
    s.add_ball("b", Ball([0.0, 0.1, 0.0], [1.0, 0.0, 0.0], radius=0.1))
    s.add_plane("ground", Plane())
    traj = simulate(s, 1.0)
    assert traj.signature == (("rest", "b", "ground"),)
    state = traj.state("b", torch.tensor([0.5, 1.0], dtype=D))
    torch.testing.assert_close(state.position, torch.tensor([[0.5, 0.1, 0.0], [1.0, 0.1, 0.0]], dtype=D))
    # gradients still flow: the resting ball's x at t = 1 moves with its initial x and vx
    u = s.flatten()
    J = torch.func.jacrev(lambda u: torch.func.functional_call(s, s.unflatten(u), (1.0,))
                          .state("b", torch.tensor(1.0, dtype=D)).position)(u)
    names = s.control_names()
    col = sum(s.get_parameter(n).numel() for n in names[:names.index("balls.b.velocity")])
    assert J[0, col].item() == pytest.approx(1.0)
    inside = Scene()
    inside.add_ball("b", Ball([0.0, 0.05, 0.0], [0.0, 0.0, 0.0], radius=0.1))
    inside.add_plane("ground", Plane())
    with pytest.raises(ValueError, match="starts 0.05 m inside plane 'ground'"):
        simulate(inside, 1.0)


def test_event_kinds_are_an_enum_that_reads_and_writes_as_strings():
    import json
    from torchhoi.sim import DetectedEvent, EventKind
    s = Scene()
    s.add_ball("b", Ball([0.0, 1.0, 0.0], [0.0, 0.0, 0.0], radius=0.1))
    s.add_plane("floor", Plane())
    kinds = [e.kind for e in simulate(s, 1.0).detected]
    assert kinds and all(k is EventKind.PLANE for k in kinds)
    e = DetectedEvent(0.5, "plane", "b", "floor")  # a story written as strings (a session file)
    assert e.kind is EventKind.PLANE and e.kind == "plane" and e.at(0.6).kind is EventKind.PLANE
    assert f"{e.kind}" == str(e.kind) == "plane" and json.dumps(e.kind) == '"plane"'
    with pytest.raises(ValueError, match="unknown event kind 'bounce'; kinds: release, plane"):
        DetectedEvent(0.5, "bounce", "b", "floor")


def test_a_pickled_scene_leaves_its_cached_layout_behind():
    import pickle
    s = Scene()
    s.add_ball("b", Ball([0.0, 1.0, 0.0], [0.0, 0.0, 0.0], radius=0.1))
    s.add_plane("floor", Plane())
    u = s.flatten()  # makes the layout cache
    assert s.__dict__["_layout"] is not None
    copy = pickle.loads(pickle.dumps(s))
    assert copy.__dict__["_layout"] is None
    assert torch.equal(copy.flatten(), u) and copy.control_names() == s.control_names()
