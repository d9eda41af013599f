"""A ball against a static plane ``n . p = d`` (unit normal ``n``, balls on the ``+n`` side).

Gap ``g = n . x - d - r`` (centre ``x``, ball radius ``r``), normal ``n``, gap rate ``n . v``.
Along a ballistic flight ``x(tau) = x0 + v0 tau + a tau^2 / 2`` the gap is the quadratic
``A tau^2 + B tau + C`` (``A = n . a / 2``, ``B = n . v0``, ``C = g(x0)``): its first approaching
root (``g_dot = 2 A tau + B < 0``) is the contact, found in closed form (the stable root pair
``q = -(B + sign(B) sqrt(B^2 - 4 A C)) / 2``, roots ``q / A`` and ``C / q``).
"""
from __future__ import annotations

import math

from .arrays import norm

__all__ = ["plane_gap", "plane_root", "unit_normal"]


def unit_normal(normal):
    """``normal / |normal|`` ``(..., 3)``: a plane given by any normal, as the unit normal the gap takes."""
    return normal / norm(normal)[..., None]


def plane_gap(x, radius, normal, offset):
    """``n . x - offset - r`` for centres ``x`` ``(..., 3)`` and a unit normal ``(3,)``."""
    return (x * normal).sum(-1) - offset - radius


def plane_root(x0, v0, a, t0: float, normal, offset: float, radius: float, t_now: float,
               tie: float = 1e-12) -> float | None:
    """The first time ``>= t_now - tie`` at which the flight from ``(x0, v0)`` at ``t0`` under
    acceleration ``a`` meets the plane approaching it, or None (3-vectors: tensors or arrays)."""
    A = 0.5 * float((normal * a).sum())
    B = float((normal * v0).sum())
    C = float(plane_gap(x0, radius, normal, offset))
    tau_now = t_now - t0
    if abs(A) < 1e-300:
        roots = [-C / B] if B != 0 else []
    else:
        disc = B * B - 4 * A * C
        if disc < 0:
            return None
        q = -0.5 * (B + math.copysign(math.sqrt(disc), B))
        roots = [q / A] + ([C / q] if q != 0 else [])
    good = [tau for tau in roots if tau >= tau_now - tie and 2 * A * tau + B < 0]
    return t0 + min(good) if good else None
