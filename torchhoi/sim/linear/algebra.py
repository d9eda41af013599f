"""The two primitives the closed-form path's queries derive by hand: a flight's state
(:func:`~torchhoi.sim.flight.ballistic`) and a held ball's (:func:`~torchhoi.sim.contact.held_state`)
with their Jacobians ``(..., n_u)``. Constraints ask for them many times a step, where a batched
``torch.func`` call per query would cost ~1 ms; each is tested against ``torch.func`` on its
definition (``tests/test_event_maps.py``). Events go through :mod:`.event_maps`."""
from __future__ import annotations

import torch
from torch import Tensor

from .records import _Seg, _skew


class _EventAlgebra:
    """A flight's and a held ball's states with their Jacobians (a mixin of :class:`~torchhoi.sim.linear.LinearTrajectory`)."""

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
