"""Each interaction's one definition (torchhoi.sim.contact): closed-form values, the same numbers
on NumPy arrays as on tensors (detection scans NumPy, the replay differentiates tensors), and
derivatives by torch.func against central differences in float64."""
import math

import numpy as np
import pytest
import torch
from torch.func import jacrev, vmap

from sim_scenes import rig
from torchhoi.motion import BodyPart
from torchhoi.rotations import quat_to_matrix
from torchhoi.sim import CapsuleCollider, SphereCollider
from torchhoi.sim.contact import (ball_gap, ball_impulse, ball_normal, capsule_closest, catch_offset, collider_contact,
                                  held_state, plane_gap, plane_root, plane_roots, surface_impulse)

D = torch.float64
gen = torch.Generator().manual_seed(7)


def rand(*shape):
    return torch.randn(*shape, generator=gen, dtype=D)


def central(f, x, eps=1e-6):
    """Central differences of ``f`` (tensor -> tensor) at ``x``: ``(*f(x).shape, *x.shape)``."""
    cols = []
    for i in range(x.numel()):
        e = torch.zeros_like(x).reshape(-1)
        e[i] = eps
        e = e.reshape(x.shape)
        cols.append((f(x + e) - f(x - e)) / (2 * eps))
    return torch.stack(cols, -1).reshape(*f(x).shape, *x.shape)


def same_on_numpy(f, *args):
    """``f`` on tensors and on their NumPy copies agrees to roundoff."""
    out_t = f(*args)
    out_n = f(*[a.numpy() if isinstance(a, torch.Tensor) else a for a in args])
    for a, b in zip(out_t if isinstance(out_t, tuple) else (out_t,), out_n if isinstance(out_n, tuple) else (out_n,)):
        np.testing.assert_allclose(np.asarray(b), a.numpy(), rtol=0, atol=1e-14)


def _frame():
    q = rand(4)
    return quat_to_matrix(q / q.norm())


def test_plane_gap_and_the_closed_form_root_of_a_drop():
    n = torch.tensor([0.0, 1.0, 0.0], dtype=D)
    x = torch.tensor([[0.3, 1.25, -0.2]], dtype=D)
    assert float(plane_gap(x, 0.05, n, 0.2)[0]) == pytest.approx(1.0)
    same_on_numpy(lambda x: plane_gap(x, 0.05, n if isinstance(x, torch.Tensor) else n.numpy(), 0.2), x)
    # dropped from rest at 1.25 m (centre; radius 0.05): contact when the centre reaches 0.05
    g = torch.tensor([0.0, -9.81, 0.0], dtype=D)
    t = plane_root(x[0], torch.zeros(3, dtype=D), g, 0.5, n, 0.0, 0.05, 0.5)
    assert t == pytest.approx(0.5 + math.sqrt(2 * 1.2 / 9.81), abs=1e-14)
    # thrown up: the root is the approaching one on the way down, not the departure
    up = plane_root(np.array([0.0, 0.05, 0.0]), np.array([0.0, 3.0, 0.0]), g.numpy(), 0.0, n.numpy(), 0.0, 0.05, 0.0)
    assert up == pytest.approx(2 * 3.0 / 9.81, abs=1e-14)
    assert plane_root(x[0], torch.tensor([0.0, 1.0, 0.0], dtype=D), torch.zeros(3, dtype=D), 0.0, n, 0.0, 0.05,
                      0.0) is None  # flying away, no gravity


def test_plane_roots_of_many_flights_are_each_flights_root():
    rng = np.random.default_rng(5)
    n = np.array([0.0, 0.6, 0.8])
    K = 400
    x0 = rng.normal(size=(K, 3)) + 2.0 * n
    v0 = rng.normal(size=(K, 3)) * 3.0
    a = np.where(rng.random((K, 1)) < 0.25, 0.0, 1.0) * np.array([0.0, -9.81, 0.0])  # a quarter in zero gravity
    t0, radius, t_now = rng.random(K), rng.random(K) * 0.1, rng.random(K) + 0.5
    roots = plane_roots(x0, v0, a, t0, n, 0.3, radius, t_now)
    assert roots.shape == (K,) and 0 < np.isnan(roots).sum() < K  # some flights meet it, some never do
    for k in range(K):  # the vectorised roots are the roots flight by flight, found or not
        one = plane_root(x0[k], v0[k], a[k], t0[k], n, 0.3, radius[k], t_now[k])
        assert (one is None and np.isnan(roots[k])) or one == roots[k]
    hit = ~np.isnan(roots)
    tau = (roots - t0)[hit][:, None]
    gap = plane_gap(x0[hit] + v0[hit] * tau + 0.5 * a[hit] * tau ** 2, radius[hit], n, 0.3)
    np.testing.assert_allclose(gap, 0.0, atol=1e-9)  # on the plane then
    rate = ((v0[hit] + a[hit] * tau) * n).sum(-1)
    assert (rate < 0).all() and (roots[hit] >= t_now[hit] - 1e-12).all()  # approaching, not before t_now
    # plane_root is the same closed form in plain floats: also where the roots are a tie at t_now,
    # a graze (one double root: not approaching), a flight at rest along n, a miss (no real root)
    g = np.array([0.0, -9.81, 0.0])
    up = np.array([0.0, 1.0, 0.0])
    cases = [(np.array([0.0, 1.05, 0.0]), np.zeros(3), g, 0.2, 0.2 + math.sqrt(2 / 9.81)),  # the root is t_now
             (np.array([0.0, 1.05, 0.0]), np.zeros(3), g, 0.2, 0.2 + math.sqrt(2 / 9.81) + 1e-6),  # just after it
             (np.array([0.0, 0.05, 0.0]), np.array([1.0, 0.0, 0.0]), np.zeros(3), 0.0, 0.0),  # rolling along it
             (np.array([0.0, 1.05, 0.0]), np.array([0.0, 2.0, 0.0]), -g, 0.0, 0.0),  # pushed away: no root
             (np.array([0.0, 0.05, 0.0]), np.zeros(3), -g, 0.0, 0.0)]  # touching, leaving: the double root is no contact
    for x, v, acc, t0_, now in cases:
        many = plane_roots(x[None], v[None], acc[None], np.array([t0_]), up, 0.0, np.array([0.05]), np.array([now]))[0]
        one = plane_root(x.tolist(), v.tolist(), acc.tolist(), t0_, up.tolist(), 0.0, 0.05, now)
        assert (one is None and np.isnan(many)) or one == many, (x, v, acc, now, one, many)


def test_capsule_closest_point_inside_past_the_ends_and_its_derivative():
    a, b = torch.tensor([0.0, 0.0, 0.0], dtype=D), torch.tensor([2.0, 0.0, 0.0], dtype=D)
    x = torch.tensor([[0.5, 1.0, 0.0], [-1.0, 0.3, 0.0], [3.0, 0.0, 0.2]], dtype=D)
    torch.testing.assert_close(capsule_closest(x, a, b), torch.tensor([0.25, 0.0, 1.0], dtype=D))
    same_on_numpy(capsule_closest, x, a, b)
    # interior: ds/dx = (b - a) / |b - a|^2, by jacrev and by differences, batched by vmap
    xi = x[0] + 0.1 * rand(3)
    J = jacrev(lambda x: capsule_closest(x, a, b))(xi)
    torch.testing.assert_close(J, (b - a) / 4.0)
    torch.testing.assert_close(J, central(lambda x: capsule_closest(x, a, b), xi), atol=1e-9, rtol=0)
    torch.testing.assert_close(vmap(lambda x: capsule_closest(x, a, b))(x), capsule_closest(x, a, b))


@pytest.mark.parametrize("shape", ["sphere", "capsule"])
def test_collider_contact_gap_normal_and_point_velocity(shape):
    # real colliders on a still rig: only their core rule is read here, the points given directly
    motion = rig(lambda t: torch.zeros(t.shape[0], 4, dtype=D), duration=1.0)
    if shape == "sphere":
        collider = SphereCollider(BodyPart.on(motion, "arm"), 0.1)
        positions, velocities = [torch.tensor([0.0, 1.0, 0.0], dtype=D)], [torch.tensor([0.0, 2.0, 0.0], dtype=D)]
        x = torch.tensor([0.0, 1.5, 0.0], dtype=D)
        gap, normal, vq = 0.4, [0.0, 1.0, 0.0], [0.0, 2.0, 0.0]
    else:
        collider = CapsuleCollider(BodyPart.on(motion, "arm"), BodyPart.on(motion, "arm", [2.0, 0.0, 0.0]), 0.1)
        positions = [torch.tensor([0.0, 1.0, 0.0], dtype=D), torch.tensor([2.0, 1.0, 0.0], dtype=D)]
        velocities = [torch.tensor([0.0, 0.0, 0.0], dtype=D), torch.tensor([0.0, 4.0, 0.0], dtype=D)]
        x = torch.tensor([0.5, 1.0, 0.3], dtype=D)  # above a quarter of the way along
        gap, normal, vq = 0.2, [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]
    g, n, v = collider_contact(collider, x, positions, velocities)
    assert float(g) == pytest.approx(gap, abs=1e-15)
    torch.testing.assert_close(n, torch.tensor(normal, dtype=D))
    torch.testing.assert_close(v, torch.tensor(vq, dtype=D))
    g_np, n_np, v_np = collider_contact(collider, x.numpy(), [p.numpy() for p in positions],
                                        [p.numpy() for p in velocities])
    np.testing.assert_allclose(n_np, n.numpy(), atol=1e-15)
    assert float(g_np) == pytest.approx(float(g), abs=1e-15)
    # the gap's gradient in the ball's position is the normal (a distance's gradient)
    xp = x + 0.01 * rand(3)
    grad = jacrev(lambda x: collider_contact(collider, x, positions, velocities)[0])(xp)
    torch.testing.assert_close(grad, collider_contact(collider, xp, positions, velocities)[1])
    assert collider.rate_spread([v.numpy() for v in velocities]) == pytest.approx(0.0 if shape == "sphere" else 4.0)


def test_surface_impulse_reflects_in_the_moving_frame_and_friction_spins():
    n = torch.tensor([0.0, 1.0, 0.0], dtype=D)
    v, w, vs = torch.tensor([1.0, -3.0, 0.5], dtype=D), torch.zeros(3, dtype=D), torch.tensor([0.0, 1.0, 0.0], dtype=D)
    v_new, w_new = surface_impulse(v, w, n, vs, 0.1, 0.5)
    # normal relative speed -4 -> +2 (scaled by -e), tangential kept, spin kept
    torch.testing.assert_close(v_new, torch.tensor([1.0, 3.0, 0.5], dtype=D))
    torch.testing.assert_close(w_new, w)
    same_on_numpy(lambda *a: surface_impulse(*a, 0.1, 0.5), v, w, n, vs)
    # friction: the contact point slides at (1, 0, 0.5); j_n = 6, and mu j_n = 0.3 is below what
    # stops the slide (|u_t| / (1 + k) = 0.32): a sliding impulse on Coulomb's cone
    vf, wf = surface_impulse(v, w, n, vs, 0.1, 0.5, friction=0.05)
    j_n, slide = 6.0, torch.tensor([1.0, 0.0, 0.5], dtype=D)
    torch.testing.assert_close(vf, v_new - 0.05 * j_n * slide / slide.norm())
    assert float(wf.norm()) > 0  # spin picked up
    same_on_numpy(lambda *a: surface_impulse(*a, 0.1, 0.5, friction=0.1), v, w, n, vs)
    # with enough friction the contact point stops sliding (rolling): its tangential velocity 0
    vr, wr = surface_impulse(v, w, n, vs, 0.1, 0.5, friction=10.0)
    contact = vr - vs + torch.linalg.cross(wr, -0.1 * n, dim=-1)
    torch.testing.assert_close(contact - (contact @ n) * n, torch.zeros(3, dtype=D), atol=1e-14, rtol=0)
    # derivatives by jacrev against differences (sliding branch), float32 keeps its dtype
    f = lambda v: torch.cat(surface_impulse(v, w + 0.3, n, vs, 0.1, 0.5, friction=0.1))  # noqa: E731
    torch.testing.assert_close(jacrev(f)(v), central(f, v), atol=1e-8, rtol=0)
    assert surface_impulse(v.float(), w.float(), n.float(), vs.float(), 0.1, 0.5, friction=0.1)[0].dtype == torch.float32


def test_ball_impulse_keeps_momentum_and_scales_the_normal_speed():
    xa, xb = torch.tensor([0.0, 0.0, 0.0], dtype=D), torch.tensor([0.15, 0.0, 0.0], dtype=D)
    assert float(ball_gap(xa, xb, 0.1, 0.04)) == pytest.approx(0.01)
    n = ball_normal(xa, xb)
    torch.testing.assert_close(n, torch.tensor([-1.0, 0.0, 0.0], dtype=D))
    va, vb = torch.tensor([2.0, 1.0, 0.0], dtype=D), torch.tensor([-1.0, 0.0, 0.5], dtype=D)
    ma, mb, e = 0.2, 0.5, 0.7
    va2, vb2 = ball_impulse(va, vb, n, e, ma, mb)
    torch.testing.assert_close(ma * va2 + mb * vb2, ma * va + mb * vb)
    assert float((va2 - vb2) @ n) == pytest.approx(-e * float((va - vb) @ n))
    torch.testing.assert_close(torch.linalg.cross(va2 - va, n, dim=-1), torch.zeros(3, dtype=D))  # along n only
    # equal masses, e = 1: the normal components swap
    s1, s2 = ball_impulse(va, vb, n, 1.0, 1.0, 1.0)
    torch.testing.assert_close(s1, torch.tensor([-1.0, 1.0, 0.0], dtype=D))
    torch.testing.assert_close(s2, torch.tensor([2.0, 0.0, 0.5], dtype=D))
    same_on_numpy(lambda *a: ball_impulse(*a, ma, mb), va, vb, n, torch.tensor(e, dtype=D))
    # derivatives in both positions (through the normal) and velocities, batched by vmap
    def f(z):
        a, b = z[:3], z[3:6]
        return torch.cat(ball_impulse(z[6:9], z[9:12], ball_normal(a, b), e, ma, mb))
    z = torch.cat([xa, xb, va, vb]) + 0.01 * rand(12)
    torch.testing.assert_close(jacrev(f)(z), central(f, z), atol=1e-8, rtol=0)
    zs = z + 0.01 * rand(5, 12)
    torch.testing.assert_close(vmap(f)(zs), torch.stack([f(q) for q in zs]))


def test_catch_offset_and_held_state_are_a_rigid_ride():
    p, R, x = rand(3), _frame(), rand(3)
    o = catch_offset(p, R, x)
    x_back, _ = held_state(p, R, rand(3), rand(3), o)
    torch.testing.assert_close(x_back, x)
    same_on_numpy(catch_offset, p, R, x)
    # the held velocity is the time derivative of the held position of a frame turning at w
    v, w = rand(3), rand(3)
    W = torch.tensor([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]], dtype=D)

    def position(t):  # p(t) = p + v t, R(t) = exp([w] t) R
        return held_state(p + v * t, torch.linalg.matrix_exp(W * t) @ R, v, w, o)[0]

    h = 1e-6
    fd = (position(torch.tensor(h, dtype=D)) - position(torch.tensor(-h, dtype=D))) / (2 * h)
    torch.testing.assert_close(held_state(p, R, v, w, o)[1], fd, atol=1e-8, rtol=0)
    same_on_numpy(held_state, p, R, v, w, o)
    # batched over a leading axis (sampled paths: many frames at once)
    P, Rs = rand(4, 3), torch.stack([_frame() for _ in range(4)])
    xs, _ = held_state(P, Rs, rand(4, 3), rand(4, 3), o)
    torch.testing.assert_close(xs, torch.stack([held_state(P[i], Rs[i], v, w, o)[0] for i in range(4)]))
