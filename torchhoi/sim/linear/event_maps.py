"""Each event kind of a story as one map from the state before it to the state after it, built
from the interactions' definitions (:mod:`torchhoi.sim.contact`, :func:`~torchhoi.sim.flight.ballistic`)
and nothing else, and the local Jacobians of every event of a kind in one batched call.

A map takes the segment the ball flies on (start ``x0, v0`` at ``t0``, acceleration ``a``), the
detected time ``t*`` and what it meets (a plane's ``normal, offset``; a collider's points ``P``
and velocities ``V``; a hand's frame ``p, theta, v_p, w``), and returns the event time ``t_c`` and
the state after. The event time is the implicit-function step on the interaction's own gap::

    x*, v* = ballistic(x0, v0, a, t* - t0),     t_c = t* - g(x*, ...) / g_dot      (g_dot detached)

so its derivative is ``dt_c = -(dg/du) / g_dot`` at the root, which is what the replay's Newton
step gives too. Rotations enter as a small rotation ``theta`` (zero in value) about the hand's
frame ``R``, ``R(theta) = (I + [theta]_x) R``: its Jacobian column is the rotation Jacobian
``dtheta`` the kinematic jets carry. Body-part states are carried from ``t*`` to ``t_c`` to first
order (``t_c - t*`` is ~1e-12 s after refinement): ``p + v_p delta``, ``v_p + a_p delta``.

Every map broadcasts over leading axes, so one call evaluates all of a kind's events. The story
(:mod:`.story`) takes their local Jacobians from one evaluation on NumPy dual numbers
(:func:`~torchhoi.sim.contact.duals.dual_jacobians`: a juggling story's six catches and nine
releases 0.45 + 0.37 ms) and chains them: ``d(out) = J_local @ d(in)``. :func:`batched_jacobians`
is the same contract by autograd on tensors, which the tests hold the duals to: one forward pass
over the batch, one reverse pass batched over the outputs (``autograd.grad(...,
is_grads_batched=True)``; for those events 1.16 + 0.83 ms; on ten catches ~1.2 ms, against 1.8 ms
with the forward under ``torch.vmap`` and 2.4 ms for ``vmap(jacrev)``, measured side by side).
"""
from __future__ import annotations

from typing import Callable, Sequence

import torch
from torch import Tensor

from ..contact import ball_gap, ball_impulse, ball_normal, catch_offset, collider_contact, held_state, plane_gap
from ..contact.arrays import concat, constant, cross, rows_of
from ..contact.plane import unit_normal
from ..contact.surface import surface_impulse
from ..flight import ballistic

__all__ = ["ball_event", "batched_jacobians", "catch_event", "collider_event", "plane_event", "release_event",
           "rotated"]


def rotated(R: Tensor, theta: Tensor) -> Tensor:
    """``(I + [theta]_x) R``: the frame ``R`` turned by the small rotation ``theta`` (first order),
    as ``theta x`` each column of ``R`` (one cross product: the skew matrix's dozen ops and their
    backward cost 0.25 ms of a juggling step's local Jacobians, measured side by side)."""
    return R + cross(theta[..., None, :], R.swapaxes(-1, -2)).swapaxes(-1, -2)


def _at_event(x0, v0, t0, a, t_star):
    return ballistic(x0, v0, a, (t_star - t0)[..., None])


def plane_event(x0, v0, t0, normal, offset, e_ball, e_plane, *, a, t_star, radius):
    """A bounce on the plane ``(normal, offset)``: ``[t_c, x, v+]`` ``(7,)``."""
    xs, vs = _at_event(x0, v0, t0, a, t_star)
    n = unit_normal(normal)
    delta = -plane_gap(xs, radius, n, offset) / constant((n * vs).sum(-1))
    x, v = ballistic(xs, vs, a, delta[..., None])
    v_new, _ = surface_impulse(v, None, n, 0.0 * v, radius, (e_ball * e_plane)[..., None])
    return concat([(t_star + delta)[..., None], x, v_new])


def _collider_time(collider, x0, v0, t0, P, V, *, a, t_star, radius):
    xs, vs = _at_event(x0, v0, t0, a, t_star)
    gap, n, vq = collider_contact(collider, xs, rows_of(P), rows_of(V))
    delta = -(gap - radius) / constant((n * (vs - vq)).sum(-1))
    return xs, vs, delta


def collider_event(x0, v0, t0, P, V, e_ball, e_collider, *, collider, a, acc, t_star, radius):
    """An impact on ``collider`` whose points are at ``P`` ``(k, 3)`` moving at ``V`` (accelerating
    at ``acc``): ``[t_c, x, v+]`` ``(7,)``; the impulse in the touched point's frame."""
    xs, vs, delta = _collider_time(collider, x0, v0, t0, P, V, a=a, t_star=t_star, radius=radius)
    x, v = ballistic(xs, vs, a, delta[..., None])
    d = delta[..., None, None]
    _, n, vq = collider_contact(collider, x, rows_of(P + V * d), rows_of(V + acc * d))
    v_new, _ = surface_impulse(v, None, n, vq, radius, (e_ball * e_collider)[..., None])
    return concat([(t_star + delta)[..., None], x, v_new])


def catch_event(x0, v0, t0, p, theta, vp, *, collider, R, w, a, t_star, radius):
    """A catch by the hand ``(p, R(theta))`` moving at ``(v_p, w)`` (its grasp's collider touched):
    ``[t_c, x, v, o]`` ``(10,)``, ``o`` the ball's offset in the hand's frame at ``t_c``."""
    xs, vs, delta = _collider_time(collider, x0, v0, t0, p[..., None, :], vp[..., None, :], a=a, t_star=t_star,
                                   radius=radius)
    x, v = ballistic(xs, vs, a, delta[..., None])
    d = delta[..., None]
    offset = catch_offset(p + vp * d, rotated(R, theta + w * d), x)
    return concat([(t_star + delta)[..., None], x, v, offset])


def release_event(p, theta, vp, w, offset, t_r, *, R, acc, ang, t_star):
    """A ball held at ``offset`` leaving the hand at ``t_r`` (the hand's state given at ``t*``,
    carried to ``t_r``): ``[x, v]`` ``(6,)``."""
    d = (t_r - t_star)[..., None]
    return concat(held_state(p + vp * d, rotated(R, theta + w * d), vp + acc * d, w + ang * d, offset))


def ball_event(xa0, va0, ta0, xb0, vb0, tb0, e_a, e_b, *, aa, ab, t_star, ra, rb, ma, mb):
    """Balls a and b meeting: ``[t_c, x_a, v_a+, x_b, v_b+]`` ``(13,)``."""
    xa, va = _at_event(xa0, va0, ta0, aa, t_star)
    xb, vb = _at_event(xb0, vb0, tb0, ab, t_star)
    rate = constant((ball_normal(xa, xb) * (va - vb)).sum(-1))
    delta = (-ball_gap(xa, xb, ra, rb) / rate)[..., None]
    xa, va = ballistic(xa, va, aa, delta)
    xb, vb = ballistic(xb, vb, ab, delta)
    va_new, vb_new = ball_impulse(va, vb, ball_normal(xa, xb), (e_a * e_b)[..., None], ma[..., None], mb[..., None])
    return concat([t_star[..., None] + delta, xa, va_new, xb, vb_new])


def batched_jacobians(fn: Callable, diff: Sequence[Tensor], static: dict, batched: dict) -> tuple[Tensor, Tensor]:
    """Values ``(K, m)`` and Jacobians ``(K, m, d)`` of ``fn(*diff, **static, **batched)`` in the arguments ``diff``
    (each ``(K, ...)``, flattened and concatenated into ``d`` columns) for ``K`` events at once
    (the maps broadcast over leading axes, events independent of each other); ``batched`` are
    per-event constants ``(K, ...)``, ``static`` shared by all. One forward pass over the batch,
    one reverse pass batched over the ``m`` outputs. Runs outside inference mode (the
    closed-form pass runs in it) and returns detached tensors."""
    with torch.inference_mode(False), torch.enable_grad():
        inputs = [x.clone().requires_grad_(True) for x in diff]
        out = fn(*inputs, **static, **{k: v.clone() for k, v in batched.items()})
        K, m = out.shape
        seeds = torch.eye(m, dtype=out.dtype, device=out.device)[:, None, :].expand(m, K, m)
        grads = torch.autograd.grad(out, inputs, seeds, is_grads_batched=True, allow_unused=True,
                                    materialize_grads=True)
        return out.detach(), torch.cat([g.reshape(m, K, -1) for g in grads], -1).transpose(0, 1).detach()
