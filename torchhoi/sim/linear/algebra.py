"""The event algebra of the closed-form path: flights, event times by the implicit-function step,
impulses and held states, each as a value with its Jacobian ``(..., n_u)`` (first-order algebra,
differentiated by hand; the rows are tested against ``jacrev`` through the replay)."""
from __future__ import annotations

import torch
from torch import Tensor

from .records import _Seg, _skew


def _local_jacobians(fn, args: tuple) -> tuple[Tensor, tuple[Tensor, ...]]:
    """``fn(*args)`` and its Jacobians in each argument by ``torch.func.jacrev`` (an interaction's
    definition at one event: a few inputs, a few outputs), detached. The closed-form pass runs in
    inference mode, where torch.func cannot record: the arguments are taken out of it first."""
    with torch.inference_mode(False):
        args = tuple(a.clone() for a in args)
        value = fn(*args)
        jac = torch.func.jacrev(fn, argnums=tuple(range(len(args))))(*args)
    return value.detach(), tuple(j.detach() for j in jac)


class _EventAlgebra:
    """Values and Jacobians of one event's pieces (a mixin of :class:`~torchhoi.sim.linear.LinearTrajectory`)."""

    def _flight(self, s: _Seg, t: Tensor, dt: Tensor | None) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Closed-form state at times ``t`` (``()`` or ``(T,)``) whose Jacobian is ``dt`` (None: fixed)."""
        if t.dim() == 0:  # one time: fused updates with the elapsed time as a float (one op each)
            d = float(t - s.t0)
            v = torch.add(s.v0, s.a, alpha=d)
            x = torch.add(torch.add(s.x0, s.v0, alpha=d), s.a, alpha=0.5 * d * d)
            if dt is None:
                return (x, torch.addr(torch.add(s.dx0, s.dv0, alpha=d), v, s.dt0, alpha=-1.0), v,
                        torch.addr(s.dv0, s.a, s.dt0, alpha=-1.0))
            shift = dt - s.dt0
            return x, torch.addr(torch.add(s.dx0, s.dv0, alpha=d), v, shift), v, torch.addr(s.dv0, s.a, shift)
        tau = (t - s.t0)[..., None]
        v = s.v0 + s.a * tau
        x = s.x0 + (s.v0 + 0.5 * s.a * tau) * tau
        shift = (-s.dt0 if dt is None else dt - s.dt0)[..., None, :]
        return x, s.dx0 + tau[..., None] * s.dv0 + v[..., :, None] * shift, v, s.dv0 + s.a[:, None] * shift

    @staticmethod
    def _later(s: _Seg, x, dx, v, dv, delta: Tensor | float, d_time: Tensor):
        """A flight state moved from ``t*`` (Jacobians at fixed time) to ``t* + delta`` whose
        Jacobian is ``d_time`` (exact: the flight is quadratic)."""
        d = float(delta)
        v_new = torch.add(v, s.a, alpha=d)
        return torch.add(torch.add(x, v, alpha=d), s.a, alpha=0.5 * d * d), \
            torch.addr(torch.add(dx, dv, alpha=d), v_new, d_time), v_new, torch.addr(dv, s.a, d_time)

    def _contact(self, s: _Seg, t_star, xs, dxs, vs, dvs, q, dq, vq, reach):
        """The implicit-function event time on the gap ``|x - q| - reach`` (``q``'s velocity
        ``vq``; ``g_dot`` detached): ``delta = t_c - t*`` (a float), ``t_c``, ``dt_c`` and the
        ball's state at ``t_c``."""
        y = xs - q
        dist = float(torch.linalg.vector_norm(y))
        n = y / dist
        g_dot = float(n @ (vs - vq))
        dt_c = (n / g_dot) @ (dq - dxs)
        delta = (reach - dist) / g_dot
        return delta, t_star + delta, dt_c, self._later(s, xs, dxs, vs, dvs, delta, dt_c)

    @staticmethod
    def _bounce(v, dv, vq, dvq, y, dy, eps, d_eps, eye):
        """``v+ = v - (1 + eps) ((v - vq) . n) n`` with ``n = y / |y|``, and its Jacobian."""
        dist = torch.linalg.vector_norm(y)
        n = y / dist
        return _EventAlgebra._reflect(v, dv, v - vq, dv - dvq, n, (eye - torch.outer(n, n)) @ dy / dist, eps, d_eps)

    @staticmethod
    def _reflect(v, dv, rel, d_rel, n, dn, eps, d_eps):
        """``v+ = v - (1 + eps) (rel . n) n`` for the velocity ``rel`` relative to the surface
        along the unit normal ``n``, and its Jacobian (``d_rel``, ``dn``, ``d_eps`` given)."""
        sn = rel @ n
        d_sn = n @ d_rel + rel @ dn
        k, f = float(1 + eps), float(sn)
        return v - (1 + eps) * sn * n, torch.addr(torch.add(dv, dn, alpha=-k * f), n, k * d_sn + f * d_eps, alpha=-1.0)

    @staticmethod
    def _part_at(jet: tuple, delta: float, d_time: Tensor):
        """A point's state at ``t* + delta`` (first order; ``d_time`` the time's Jacobian)."""
        p, R, v, w, acc, ang, dp, dth, dv, dw = jet
        return (torch.add(p, v, alpha=delta), torch.add(R, _skew(w) @ R, alpha=delta), torch.add(v, acc, alpha=delta),
                torch.add(w, ang, alpha=delta),
                torch.addr(dp, v, d_time), torch.addr(dth, w, d_time), torch.addr(dv, acc, d_time),
                torch.addr(dw, ang, d_time))

    @staticmethod
    def _at_request(jet: tuple) -> tuple:
        """A point's state exactly at its requested time(s) (no extension)."""
        p, R, v, w, _, _, dp, dth, dv, dw = jet
        return p, R, v, w, dp, dth, dv, dw

    @staticmethod
    def _held(s: _Seg, part) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """The held ball's state: the material point ``o`` of the part (``x = p + R o``)."""
        p, R, v, w, dp, dth, dv, dw = part
        arm = R @ s.offset
        K = _skew(arm)
        d_arm = R @ s.d_offset - K @ dth
        W = _skew(w)
        spin = W @ arm if arm.dim() == 1 else (W @ arm[..., None]).squeeze(-1)  # w x (R o)
        return p + arm, dp + d_arm, v + spin, dv - K @ dw + W @ d_arm
