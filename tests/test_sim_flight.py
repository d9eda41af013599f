"""Closed-form ballistic flight against the torchdiffeq ODE flight with drag and Magnus lift."""
import math

import pytest
import torch
from torch.func import jacrev

from torchhoi.sim import Ball, Plane, Scene, simulate

D = torch.float64


def bouncing(drag=0.0, lift=0.0, spin=(0.0, 0.0, 0.0)):
    s = Scene()
    s.add_ball("b", Ball([0.0, 1.0, 0.0], [1.5, 2.0, 0.3], radius=0.1, restitution=0.8, drag=drag, lift=lift,
                         spin=spin))
    s.add_plane("ground", Plane([0.02, 1.0, 0.0]))
    s.add_plane("wall", Plane([-1.0, 0.0, 0.0], -1.2, restitution=0.9))
    return s


def test_without_air_forces_ode_and_closed_form_agree():
    s = bouncing()
    closed, ode = simulate(s, 1.6), simulate(s, 1.6, flight="ode")
    assert closed.signature == ode.signature and len(closed.events) >= 3
    T = torch.linspace(0, 1.6, 33, dtype=D)
    torch.testing.assert_close(ode.positions(T), closed.positions(T), atol=1e-8, rtol=0)
    torch.testing.assert_close(ode.contact_times(), closed.contact_times(), atol=1e-8, rtol=0)
    # and their Jacobians: jacrev through the closed form, autograd through torchdiffeq
    u = s.flatten()
    t = torch.tensor([1.5], dtype=D)

    def final(u, flight):
        return torch.func.functional_call(s, s.unflatten(u), (1.6,), {"flight": flight}).state("b", t).position[0]

    J_closed = jacrev(lambda u: final(u, "auto"))(u)
    J_ode = torch.autograd.functional.jacobian(lambda u: final(u, "ode"), u)
    torch.testing.assert_close(J_ode, J_closed, atol=1e-7, rtol=0)


def test_drag_reaches_terminal_velocity():
    k = 0.5
    s = Scene()
    s.add_ball("b", Ball([0.0, 100.0, 0.0], [0.0, 0.0, 0.0], drag=k))
    traj = simulate(s, 6.0)
    v = traj.state("b", torch.tensor(6.0, dtype=D)).velocity
    # closed form of dv/dt = -g + k v^2 from rest: v(t) = -sqrt(g/k) tanh(sqrt(g k) t)
    g = 9.81
    assert v[1].item() == pytest.approx(-math.sqrt(g / k) * math.tanh(math.sqrt(g * k) * 6.0), rel=1e-8)


def test_magnus_lift_curves_a_spinning_ball():
    s = Scene()
    s.add_ball("b", Ball([0.0, 1.0, 0.0], [10.0, 3.0, 0.0], spin=(0.0, 30.0, 0.0), lift=0.01))
    traj = simulate(s, 0.5)
    x = traj.state("b", torch.tensor(0.5, dtype=D)).position
    assert x[2] < -0.05  # spin +y, velocity +x: lift along y x x = -z
    assert abs(x[0] - 5.0) < 0.1


def test_jacobian_through_an_ode_flight_with_drag_matches_central_differences():
    s = bouncing(drag=0.05, lift=0.002, spin=(0.0, 20.0, 0.0))
    u = s.flatten()
    t = torch.tensor([1.5], dtype=D)
    signature = simulate(s, 1.6).signature
    assert len(signature) >= 3

    def final(u):
        traj = torch.func.functional_call(s, s.unflatten(u), (1.6,))
        assert traj.signature == signature
        return traj.state("b", t).position[0]

    J = torch.autograd.functional.jacobian(final, u)
    eps = 1e-6
    with torch.no_grad():
        fd = torch.stack([(final(u + eps * e) - final(u - eps * e)) / (2 * eps) for e in torch.eye(u.numel(), dtype=D)], -1)
    torch.testing.assert_close(J, fd, atol=1e-6 * fd.abs().max(), rtol=0)


def test_a_flight_that_only_planes_meet_is_integrated_once_to_its_contact(monkeypatch):
    """Detection integrates each such flight once, by torchdiffeq.odeint_event with the planes' gap
    functions (it sampled every flight to the horizon, and integrated again for each event's state);
    its times are the replay's, and the first bounce is a high-accuracy reference's."""
    import torchdiffeq

    s = Scene()
    s.add_ball("b", Ball([0.0, 1.0, 0.0], [3.0, 2.0, 0.5], radius=0.11, drag=0.02, lift=0.01, spin=(0.0, 0.0, 10.0)))
    s.add_plane("floor", Plane())
    s.add_plane("wall", Plane([-1.0, 0.0, 0.0], -2.5))
    calls = {"event": 0, "odeint": 0}
    event, odeint = torchdiffeq.odeint_event, torchdiffeq.odeint

    def counted(name, f):
        def call(*args, **kwargs):
            calls[name] += 1
            return f(*args, **kwargs)
        return call

    monkeypatch.setattr(torchdiffeq, "odeint_event", counted("event", event))
    monkeypatch.setattr(torchdiffeq, "odeint", counted("odeint", odeint))
    traj = simulate(s, 2.0)
    kinds = [(e.kind, e.other) for e in traj.detected]
    assert kinds == [("plane", "floor"), ("plane", "wall"), ("plane", "floor"), ("plane", "floor")]
    assert calls["event"] == len(kinds) + 1  # one per flight (the last ends at the horizon)
    assert calls["odeint"] == len(kinds)  # the replay: each event's differentiable state
    with torch.no_grad():
        assert max(abs(float(e.time) - d.time) for e, d in zip(traj.events, traj.detected)) < 1e-12
    monkeypatch.undo()
    # a high-accuracy reference for the first bounce: dopri8 at rtol 1e-13 on the same equations
    from torchhoi.sim.flight import AirForces
    ball = s.balls["b"]
    forces = AirForces(s.gravity, ball.drag, ball.lift, ball.spin.detach())
    t, y = torchdiffeq.odeint_event(forces, torch.cat([ball.position, ball.velocity]).detach(),
                                    torch.tensor(0.0, dtype=D), event_fn=lambda t, y: y[1] - ball.radius,
                                    rtol=1e-13, atol=1e-15, method="dopri8")
    assert traj.detected[0].time == pytest.approx(float(t), abs=1e-9)
    torch.testing.assert_close(traj.events[0].before[0].detach(), y[-1, :3], atol=1e-9, rtol=0)


def test_a_ball_with_drag_edits_with_rows_by_autograd():
    """The editor's rows for a ball that flies by the ODE (drag and lift) come from autograd, a
    backward per row (torchdiffeq's solvers are old-style autograd Functions, which torch.func
    cannot transform): they match central differences of the constraints through the exact
    simulation across two bounces, two steps bring the ball to its target, and the closed-form
    path refuses the scene by the ball's name."""
    from torchhoi.edit import BallTarget, Editor
    from torchhoi.sim.linear import Unsupported
    scene = bouncing(drag=0.05, lift=0.02, spin=(0.0, 0.0, 3.0))
    editor = Editor(scene, 1.2, max_drag=math.inf)
    t = torch.tensor(1.0, dtype=D)
    x = editor.trajectory().state("b", t).position.detach()
    assert [e.kind for e in editor.story().detected][:2] == ["plane", "plane"]  # the wall, then the ground
    editor.add(BallTarget("aim", ball="b", time=1.0, target=(x + torch.tensor([0.03, 0.02, 0.0], dtype=D)).tolist()))
    rows = editor.rows()
    assert not rows.closed_form
    u, eps = scene.flatten(), 1e-6
    fd = torch.stack([(editor.values(u + eps * e) - editor.values(u - eps * e)) / (2 * eps)
                      for e in torch.eye(u.numel(), dtype=D)], -1)
    assert fd.abs().max() > 0.1
    torch.testing.assert_close(rows.J, fd, atol=1e-6 * float(fd.abs().max()), rtol=0)
    assert float(rows.C.norm()) > 0.03
    assert all(editor.step().accepted for _ in range(2))
    assert float(editor.values().norm()) < 1e-9
    editor.fast = True
    with pytest.raises(Unsupported, match="ball 'b' has air forces"):
        editor.rows()
