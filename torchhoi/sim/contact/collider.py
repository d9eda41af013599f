"""A ball against a collider riding on body parts or props: a sphere (centre ``c``) or a capsule
(segment ``a b``), both of radius ``r_c``.

The collider's core point nearest the ball centre ``x`` is ``q`` (sphere: ``c``; capsule:
``q = a + s (b - a)`` with ``s = clip((x - a) . (b - a) / |b - a|^2, 0, 1)``) and that material
point moves at ``v_q`` (capsule: its ends' velocities interpolated, exact for a rigid segment
whose ends are tracked). Gap ``g = |x - q| - r_c - r``, normal ``n = (x - q) / |x - q|`` (from
the collider to the ball), gap rate ``n . (v - v_q)``; the impulse is :mod:`.surface`'s with
``v_s = v_q``. A bound on the gap rate over an interval (for scans that must not tunnel) is
``|v - v_q|`` plus, for a capsule, how fast its ends move apart, ``|v_b - v_a|``.

Which core a collider has is the collider's own. A collider (:class:`~torchhoi.sim.SphereCollider`,
:class:`~torchhoi.sim.CapsuleCollider`) is an ``nn.Module`` with ``points`` (body-part frames on
one motion), ``radius`` and a ``restitution`` parameter, and says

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

__all__ = ["capsule_closest", "segment_point", "collider_contact", "core_point"]


def capsule_closest(x, a, b):
    """Parameter ``s`` in [0, 1] of the point ``a + s (b - a)`` closest to ``x`` (all ``(..., 3)``)."""
    ab = b - a
    return (((x - a) * ab).sum(-1) / (ab * ab).sum(-1)).clip(0.0, 1.0)


def segment_point(x, a, b, va, vb):
    """The segment's point nearest ``x`` and its velocity (the ends' velocities interpolated)."""
    s = capsule_closest(x, a, b)[..., None]
    return a + s * (b - a), va + s * (vb - va)


def core_point(collider, x, positions, velocities):
    """``collider``'s core point nearest ``x`` and its velocity, from its points' ``positions`` and
    ``velocities`` (sequences, one ``(..., 3)`` per point of ``collider.points``)."""
    return collider.core_point(x, positions, velocities)


def collider_contact(collider, x, positions, velocities):
    """Gap from the collider's surface to ball centres ``x`` (the ball's radius not subtracted),
    the unit normal from the core point to ``x``, and the core point's velocity."""
    q, vq = collider.core_point(x, positions, velocities)
    d = x - q
    dist = norm(d)
    return dist - collider.radius, d / dist[..., None], vq
