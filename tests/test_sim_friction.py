"""Coulomb friction at impacts changes spin: closed-form rolling, sliding Jacobians, orientation."""
import pytest
import torch
from torch.func import jacrev

from torchhoi.rotations import quat_integrate
from torchhoi.sim import Ball, Plane, Scene, simulate
from torchhoi.sim.contact import surface_impulse

D = torch.float64


def test_sticking_bounce_leaves_the_ball_rolling_at_five_sevenths():
    r, vx = 0.1, 2.0
    s = Scene()
    s.add_ball("b", Ball([0.0, 1.0, 0.0], [vx, 0.0, 0.0], radius=r, restitution=0.6, friction=5.0))
    s.add_plane("ground", Plane())
    traj = simulate(s, 0.6)
    e = traj.events[0]
    after = traj.state("b", e.time.detach() + 1e-3)
    assert after.velocity[0].item() == pytest.approx(5 / 7 * vx, rel=1e-12)
    assert after.spin[2].item() == pytest.approx(-5 / 7 * vx / r, rel=1e-12)  # rolling: v + w x (-r n) = 0


def test_sliding_bounce_is_capped_by_the_friction_cone():
    v = torch.tensor([3.0, -2.0, 0.0], dtype=D)
    w = torch.zeros(3, dtype=D)
    n = torch.tensor([0.0, 1.0, 0.0], dtype=D)
    mu, e = 0.1, 0.5
    v_new, w_new = surface_impulse(v, w, n, torch.zeros(3, dtype=D), 0.1, e, mu)
    j_n = (1 + e) * 2.0
    torch.testing.assert_close(v_new, torch.tensor([3.0 - mu * j_n, 1.0, 0.0], dtype=D))
    assert w_new[2].item() == pytest.approx(-2.5 / 0.1 * mu * j_n)


def test_jacobian_with_friction_matches_central_differences_and_orientation_follows_spin():
    s = Scene()
    s.add_ball("b", Ball([0.0, 1.0, 0.0], [1.5, 1.0, 0.4], radius=0.1, restitution=0.8, friction=0.15,
                         spin=(2.0, 0.0, -5.0)))
    s.add_plane("ground", Plane([0.03, 1.0, 0.0]))
    s.add_plane("wall", Plane([-1.0, 0.0, 0.0], -1.0))
    traj = simulate(s, 1.5)
    assert len(traj.events) >= 3
    spins = [traj.state("b", ev.time.detach() + 1e-4).spin for ev in traj.events]
    assert (spins[0] - torch.tensor([2.0, 0.0, -5.0], dtype=D)).norm() > 0.1  # friction changed the spin
    u = s.flatten()
    T = torch.tensor([1.4], dtype=D)

    def f(u):
        tr = torch.func.functional_call(s, s.unflatten(u), (1.5,))
        st = tr.state("b", T)
        return torch.cat([st.position[0], st.spin[0]])

    J = jacrev(f)(u)
    eps = 1e-6
    with torch.no_grad():
        fd = torch.stack([(f(u + eps * e) - f(u - eps * e)) / (2 * eps) for e in torch.eye(u.numel(), dtype=D)], -1)
    torch.testing.assert_close(J, fd, atol=1e-6 * fd.abs().max(), rtol=0)
    # the orientation integrates the spin from the last bounce
    last = traj.events[-1].time.detach()
    t = last + torch.tensor([0.01, 0.05], dtype=D)
    st = traj.state("b", t)
    q_last = traj.state("b", last + 1e-12).orientation
    torch.testing.assert_close(st.orientation, quat_integrate(q_last.expand(2, 4), st.spin, t - last - 1e-12),
                               atol=1e-9, rtol=0)
