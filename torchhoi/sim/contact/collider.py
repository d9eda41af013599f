"""A ball against a collider riding on body parts or props: a sphere (centre ``c``), a capsule
(segment ``a b``) or an oriented box (centre ``c``, half-edge vectors ``u_i = p_i - c``), all
rounded by a radius ``r_c``.

The collider's core point nearest the ball centre ``x`` is ``q`` (sphere: ``c``; capsule:
``q = a + s (b - a)`` with ``s = clip((x - a) . (b - a) / |b - a|^2, 0, 1)``; box:
``q = c + sum_i s_i u_i`` with ``s_i = clip((x - c) . u_i / |u_i|^2, -1, 1)``) and that material
point moves at ``v_q`` (its points' velocities interpolated with the same weights: exact for a
rigid body, whose velocity field is affine in position). Gap ``g = |x - q| - r_c - r``, normal
``n = (x - q) / |x - q|`` (from the collider to the ball), gap rate ``n . (v - v_q)``; the impulse is :mod:`.surface`'s with
``v_s = v_q``. A bound on the gap rate over an interval (for scans that must not tunnel) is
``|v - v_q|`` plus, for a capsule, how fast its ends move apart, ``|v_b - v_a|``.

Which core a collider has is the collider's own. A collider
(:class:`~torchhoi.sim.SphereCollider`, :class:`~torchhoi.sim.CapsuleCollider`,
:class:`~torchhoi.sim.BoxCollider`) is an ``nn.Module`` with ``points`` (body-part frames on one
motion), ``radius`` and a ``restitution`` parameter, and says

* ``core_point(x, positions, velocities)``: the core point nearest ``x`` and its velocity (these
  functions; tensors or NumPy arrays, batched over leading axes);
* ``rate_spread(velocities)``: how much faster than that point any other core point moves;
* ``point_core``: whether the core is one point whatever ``x`` (fast paths use it);
* ``core_pad``: how far the core reaches beyond its points' bounding box (broad phases);
* ``wireframe(positions)``: vertices and edges for a viewer.

Everything else (detection, the replay, the closed-form rows, the viewer) goes through these.
"""
from __future__ import annotations

from .arrays import norm

__all__ = ["box_point", "capsule_closest", "segment_point", "collider_contact"]


def capsule_closest(x, a, b):
    """Parameter ``s`` in [0, 1] of the point ``a + s (b - a)`` closest to ``x`` (all ``(..., 3)``)."""
    ab = b - a
    return (((x - a) * ab).sum(-1) / (ab * ab).sum(-1)).clip(0.0, 1.0)


def segment_point(x, a, b, va, vb):
    """The segment's point nearest ``x`` and its velocity (the ends' velocities interpolated)."""
    s = capsule_closest(x, a, b)[..., None]
    return a + s * (b - a), va + s * (vb - va)


def box_point(x, c, axis_points, vc, axis_velocities):
    """The point of the box ``c + sum_i s_i (p_i - c)``, ``s_i`` in [-1, 1] (``p_i - c`` its
    orthogonal half-edge vectors), nearest ``x``, and the velocity of that material point,
    ``v_c + sum_i s_i (v_i - v_c)`` (a rigid body's velocity field is affine in position)."""
    q, vq = c, vc
    for p, vp in zip(axis_points, axis_velocities):
        u = p - c
        s = (((x - c) * u).sum(-1) / (u * u).sum(-1)).clip(-1.0, 1.0)[..., None]
        q, vq = q + s * u, vq + s * (vp - vc)
    return q, vq


def collider_contact(collider, x, positions, velocities):
    """Gap from the collider's surface to ball centres ``x`` (the ball's radius not subtracted),
    the unit normal from the core point to ``x``, and the core point's velocity."""
    q, vq = collider.core_point(x, positions, velocities)
    d = x - q
    dist = norm(d)
    return dist - collider.radius, d / dist[..., None], vq
