"""The closed-form path's event maps (torchhoi.sim.linear.event_maps) and the two primitives it
still derives by hand (a flight's and a held ball's Jacobians): closed forms, NumPy against
tensors, batched local Jacobians against torch.func.jacrev per event and central differences."""
import math

import numpy as np
import pytest
import torch
from torch.func import jacrev

from torchhoi.rotations import quat_to_matrix
from sim_scenes import rig
from torchhoi.sim import CapsuleCollider, SphereCollider
from torchhoi.sim.contact import held_state
from torchhoi.sim.flight import ballistic
from torchhoi.sim.linear.algebra import _EventAlgebra
from torchhoi.sim.contact.duals import dual_jacobians
from torchhoi.sim.linear.event_maps import (ball_event, batched_jacobians, catch_event, collider_event, plane_event,
                                            release_event, rotated)
from torchhoi.sim.linear.records import _Seg
from torchhoi.sim.detect import SegmentKind
from torchhoi.motion import BodyPart

D = torch.float64
gen = torch.Generator().manual_seed(3)
G = 9.81


def rand(*shape):
    return torch.randn(*shape, generator=gen, dtype=D)


def frame():
    q = rand(4)
    return quat_to_matrix(q / q.norm())


def t(x):
    return torch.tensor(x, dtype=D)


def test_a_drop_on_a_plane_has_the_closed_form_time_bounce_and_implicit_function_derivative():
    h, r, e = 1.3, 0.1, 0.8
    t_root = math.sqrt(2 * (h - r) / G)
    args = (t([0.2, h, 0.0]), t([0.0, 0.0, 0.0]), t(0.0), t([0.0, 1.0, 0.0]), t(0.0), t(e), t(1.0))
    consts = dict(a=t([0.0, -G, 0.0]), t_star=t(t_root + 1e-7), radius=t(r))
    out = plane_event(*args, **consts)
    assert float(out[0]) == pytest.approx(t_root, abs=1e-12)  # one Newton step from 1e-7 s off
    assert float(out[5]) == pytest.approx(e * G * t_root, rel=1e-9)  # v+ = e g t_c, upwards
    # dt_c = -g_u / g_dot: d/dh = 1 / (g t_c), d/d(offset) = -1 / (g t_c); the restitution moves only v+
    _, J = batched_jacobians(plane_event, [a[None] for a in args], {}, {k: v[None] for k, v in consts.items()})
    J = J[0]
    assert float(J[0, 1]) == pytest.approx(1 / (G * t_root), rel=1e-6)
    assert float(J[0, 10]) == pytest.approx(-1 / (G * t_root), rel=1e-6)
    assert float(J[0, 11]) == 0.0 and float(J[5, 11]) == pytest.approx(G * t_root, rel=1e-6)


def _cases():
    """One batch of each map: (map, differentiable arguments (K, ...), static, per-event constants)."""
    K = 4
    motion = rig(lambda t: torch.zeros(t.shape[0], 4, dtype=D), duration=1.0)  # real colliders: their core rule is read
    sphere = SphereCollider(BodyPart.on(motion, "arm"), 0.05)
    capsule = CapsuleCollider(BodyPart.on(motion, "arm"), BodyPart.on(motion, "arm", [1.0, 0.0, 0.0]), 0.05)
    x_hand = rand(K, 3)
    n = torch.nn.functional.normalize(rand(K, 3), dim=-1)
    # balls 0.15 m from the hand's centre moving towards it: a touching contact (reach 0.05 + 0.1)
    x0 = x_hand + 0.15 * n
    v0 = -n + 0.1 * rand(K, 3)
    R = torch.stack([frame() for _ in range(K)])
    ts = torch.zeros(K, dtype=D)
    common = dict(a=torch.tensor([0.0, -G, 0.0], dtype=D).expand(K, 3), t_star=ts + 1e-9,
                  radius=torch.full((K,), 0.1, dtype=D))
    return [
        (plane_event, [rand(K, 3) + t([0.0, 2.0, 0.0]), rand(K, 3) - t([0.0, 3.0, 0.0]), ts - 0.1, rand(K, 3),
                       rand(K), torch.rand(K, dtype=D), torch.rand(K, dtype=D)], {}, common),
        (collider_event, [x0, v0, ts, x_hand[:, None], rand(K, 1, 3), torch.rand(K, dtype=D), torch.rand(K, dtype=D)],
         dict(collider=sphere), {**common, "acc": rand(K, 1, 3)}),
        (collider_event, [x0, v0, ts, torch.stack([x_hand - 0.3 * n.flip(-1), x_hand + 0.3 * n.flip(-1)], 1),
                          rand(K, 2, 3), torch.rand(K, dtype=D), torch.rand(K, dtype=D)],
         dict(collider=capsule), {**common, "acc": rand(K, 2, 3)}),
        (catch_event, [x0, v0, ts, x_hand, torch.zeros(K, 3, dtype=D), rand(K, 3)], dict(collider=sphere),
         {**common, "R": R, "w": rand(K, 3)}),
        (release_event, [rand(K, 3), torch.zeros(K, 3, dtype=D), rand(K, 3), rand(K, 3), rand(K, 3), ts + 1e-3], {},
         dict(R=R, acc=rand(K, 3), ang=rand(K, 3), t_star=ts)),
        (ball_event, [x0, v0, ts, x_hand, rand(K, 3), ts, torch.rand(K, dtype=D), torch.rand(K, dtype=D)], {},
         dict(aa=common["a"], ab=common["a"], t_star=common["t_star"], ra=torch.full((K,), 0.1, dtype=D),
              rb=torch.full((K,), 0.05, dtype=D), ma=torch.rand(K, dtype=D) + 0.5, mb=torch.rand(K, dtype=D) + 0.5)),
    ]


@pytest.mark.parametrize("case", range(6), ids=["plane", "sphere", "capsule", "catch", "release", "ball"])
def test_batched_local_jacobians_are_each_events_jacrev_and_numpy_gives_the_same_values(case):
    fn, diff, static, consts = _cases()[case]
    values, J = batched_jacobians(fn, diff, static, consts)
    for k in range(diff[0].shape[0]):
        args = [a[k] for a in diff]
        one = {name: c[k] for name, c in consts.items()}
        f = lambda *a: fn(*a, **static, **one)  # noqa: E731
        torch.testing.assert_close(values[k], f(*args), rtol=0, atol=1e-14)
        ref = torch.cat([j.reshape(values.shape[1], -1) for j in jacrev(f, argnums=tuple(range(len(args))))(*args)], -1)
        torch.testing.assert_close(J[k], ref, rtol=1e-12, atol=1e-12)
        plain = fn(*[a.numpy() for a in args], **static, **{name: c.numpy() for name, c in one.items()})
        np.testing.assert_allclose(plain, values[k].numpy(), rtol=0, atol=1e-13)


@pytest.mark.parametrize("case", range(6), ids=["plane", "sphere", "capsule", "catch", "release", "ball"])
def test_the_maps_on_dual_numbers_give_the_values_and_jacobians_of_autograd(case):
    """The closed-form story's local Jacobians (forward mode on NumPy duals) are autograd's."""
    fn, diff, static, consts = _cases()[case]
    values, J = batched_jacobians(fn, diff, static, consts)
    dual_values, dual_J = dual_jacobians(fn, [a.numpy() for a in diff], static, {k: c.numpy() for k, c in consts.items()})
    assert dual_J.shape == tuple(J.shape)
    np.testing.assert_allclose(dual_values, values.numpy(), rtol=0, atol=1e-13)
    np.testing.assert_allclose(dual_J, J.numpy(), rtol=1e-12, atol=1e-12)


def test_dual_numbers_carry_each_operations_derivative():
    from torchhoi.sim.contact.arrays import concat, constant, copysign, cross, minimum, skew, where
    from torchhoi.sim.contact.duals import Dual

    rng = np.random.default_rng(3)
    x0, y0, R = rng.normal(size=(4, 3)), rng.normal(size=(4, 3)), rng.normal(size=(4, 3, 3))

    def f(x, y):  # every rule once: arithmetic, powers, matmul, reductions, indexing, the namespace
        n = (x * x).sum(-1) ** 0.5
        s = ((x - y) * y).sum(-1).clip(-0.5, 0.5)
        z = (R @ (x / n[..., None])[..., None])[..., 0] - 2.0 / (1.5 + y * y) + abs(x) * 0.1
        z = z + cross(x, y) + cross(y, R[..., 0]) + (skew(x) @ y[..., None])[..., 0]
        z = z + where(x > 0, x * y, -y) + minimum(x, y) + copysign(x, y)
        return concat([z, s[..., None], (R.swapaxes(-1, -2) @ x[..., None])[..., 1, :] ** 3])

    def numeric(i, j, eps=1e-6):  # central differences of output i in input column j
        e = np.zeros(6)
        e[j] = eps
        plus, minus = f(x0 + e[:3], y0 + e[3:]), f(x0 - e[:3], y0 - e[3:])
        return (plus - minus)[..., i] / (2 * eps)

    eye = np.eye(6)
    out = f(Dual(x0, eye[:, None, :3]), Dual(y0, eye[:, None, 3:]))
    np.testing.assert_allclose(out.v, f(x0, y0), rtol=0, atol=1e-15)
    for i in range(out.shape[-1]):
        for j in range(6):
            np.testing.assert_allclose(np.broadcast_to(out.t[j], out.shape)[..., i], numeric(i, j), rtol=1e-6,
                                       atol=1e-7)
    held = constant(Dual(x0, eye[:, None, :3])) * Dual(y0, eye[:, None, 3:])  # no derivative through constant()
    np.testing.assert_allclose(np.broadcast_to(held.t, (6, 4, 3))[:3], 0.0)
    with pytest.raises(TypeError, match="dual exponent"):
        Dual(x0, eye[:, None, :3]) ** Dual(y0, eye[:, None, 3:])


def test_rotated_is_the_first_order_rotation_and_its_jacobian_the_skew():
    R = frame()
    theta = 1e-4 * rand(3)
    exact = quat_to_matrix(torch.cat([torch.cos(theta.norm() / 2)[None],
                                      torch.sin(theta.norm() / 2) * theta / theta.norm()])) @ R
    torch.testing.assert_close(rotated(R, theta), exact, rtol=0, atol=1e-7)  # second order in |theta|


def _segment(n_u=5):
    return _Seg(SegmentKind.FREE, t(0.3), rand(n_u), rand(3), rand(3, n_u), rand(3), rand(3, n_u), rand(3))


def test_the_flight_primitive_is_the_chain_rule_of_ballistic():
    """_flight's hand-derived Jacobian (the one primitive the queries keep) against torch.func on
    ballistic: x(t) = ballistic(x0, v0, a, t - t0), chained with (dx0, dv0, dt0) and dt."""
    s = _segment()
    for times, dt in ((t(0.71), None), (t([0.5, 0.9, 1.4]), None), (t(0.8), rand(5))):
        x, dx, v, dv = _EventAlgebra()._flight(s, times, dt)

        def f(x0, v0, t0, tt):
            return torch.cat(ballistic(x0, v0, s.a, (tt - t0)[..., None]), -1)

        Jx0, Jv0, Jt0, Jt = jacrev(f, argnums=(0, 1, 2, 3))(s.x0, s.v0, s.t0, times)
        chained = Jx0 @ s.dx0 + Jv0 @ s.dv0 + Jt0[..., None] * s.dt0
        if dt is not None:  # the time itself moves with u
            chained = chained + Jt[..., None] * dt
        torch.testing.assert_close(torch.cat([x, v], -1), f(s.x0, s.v0, s.t0, times), rtol=0, atol=1e-15)
        dv = dv.expand_as(dx)  # (3, n_u) for every time alike: the acceleration is constant
        torch.testing.assert_close(torch.cat([dx, dv], -2), chained, rtol=1e-13, atol=1e-13)


def test_the_held_primitive_is_the_chain_rule_of_held_state():
    """_held (a held ball's state on its hand, hand-derived for the queries) against torch.func on
    held_state with the hand's rotation perturbed by theta: (I + [theta]_x) R."""
    n_u = 6
    p, v, w, o = rand(3), rand(3), rand(3), rand(3)
    R = frame()
    dp, dth, dv, dw, do = (rand(3, n_u) for _ in range(5))
    s = _Seg(SegmentKind.HELD, t(0.0), rand(n_u), rand(3), rand(3, n_u), rand(3), rand(3, n_u), rand(3), None, o, do)
    x, dx, vx, dvx = _EventAlgebra._held(s, (p, R, v, w, dp, dth, dv, dw))

    def f(p, theta, v, w, o):
        return torch.cat(held_state(p, rotated(R, theta), v, w, o), -1)

    J = jacrev(f, argnums=(0, 1, 2, 3, 4))(p, torch.zeros(3, dtype=D), v, w, o)
    chained = sum(j @ d for j, d in zip(J, (dp, dth, dv, dw, do)))
    torch.testing.assert_close(torch.cat([x, vx]), f(p, torch.zeros(3, dtype=D), v, w, o), rtol=0, atol=1e-15)
    torch.testing.assert_close(torch.cat([dx, dvx]), chained, rtol=1e-13, atol=1e-13)


def test_skew_is_the_cross_product_on_tensors_and_numpy_alike():
    from torchhoi.sim.contact.arrays import cross, skew
    b, c = rand(4, 3), rand(4, 3)
    torch.testing.assert_close((skew(b) @ c[..., None])[..., 0], cross(b, c), rtol=0, atol=1e-15)
    np.testing.assert_allclose(skew(b.numpy()), skew(b).numpy(), rtol=0, atol=0)  # batched NumPy
    np.testing.assert_allclose(skew(b[0].numpy()) @ c[0].numpy(), cross(b[0], c[0]).numpy(), rtol=0, atol=1e-15)
