"""The impulse against a plane or a moving collider: restitution in the moving surface's frame, Coulomb friction.

Symbols (per unit ball mass): ball velocity ``v``, spin ``w``, radius ``r``; unit normal ``n``
from the surface to the ball; velocity of the touched surface point ``v_s``; restitution ``e``;
friction coefficient ``mu``; ``k = m r^2 / I`` (5/2 for a solid sphere). Normal impulse
(Jain & Liu eq. 4 and 9, in the part's moving frame)::

    j_n = -(1 + e) ((v - v_s) . n),        v+ = v + j_n n

With friction the ball's contact point slides at ``u_t``, the tangential part of
``(v - v_s) + w x (-r n)``; the tangential impulse stops the sliding or is capped by Coulomb's
cone::

    j_t = min(mu j_n, |u_t| / (1 + k)),    t = -u_t / |u_t|
    v+ += j_t t,                           w+ = w - (k / r) j_t (n x t)

so a bouncing ball picks up (or loses) spin and, bounce by bounce, approaches rolling.
"""
from __future__ import annotations

from .arrays import cross, minimum, where

__all__ = ["SOLID_SPHERE", "surface_impulse"]

SOLID_SPHERE = 2.5  # m r^2 / I


def surface_impulse(v, w, n, v_surface, radius: float, restitution, friction: float = 0.0, k: float = SOLID_SPHERE):
    """Post-impact ``(v, w)`` for velocities and spins ``(..., 3)``, unit normals ``n`` (surface to
    ball) and surface-point velocities ``v_surface``; see the module docstring. Tensors
    (differentiable: the min switches between sliding and sticking; a contact point at rest gets
    no tangential impulse) or NumPy arrays."""
    rel = v - v_surface
    j_n = -(1 + restitution) * (rel * n).sum(-1)[..., None]
    v_new = v + j_n * n
    if friction == 0.0:
        return v_new, w
    u = rel + cross(w, -radius * n)
    u_t = u - (u * n).sum(-1)[..., None] * n
    speed_sq = (u_t * u_t).sum(-1)[..., None]
    moving = speed_sq > 1e-24
    speed = where(moving, speed_sq, 1.0 + 0.0 * speed_sq) ** 0.5
    t_hat = where(moving, -u_t / speed, 0.0 * u_t)
    j_t = where(moving, minimum(friction * j_n, speed / (1 + k)), 0.0 * speed)
    return v_new + j_t * t_hat, w - (k / radius) * j_t * cross(n, t_hat)
