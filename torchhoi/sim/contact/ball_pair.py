"""Two balls: gap, normal and the impulse they exchange.

Gap ``g = |x_a - x_b| - r_a - r_b``, normal ``n = (x_a - x_b) / |x_a - x_b|`` (from b to a), gap
rate ``n . (v_a - v_b)``. The impulse along the normal with restitution ``e`` (Jain & Liu eq. 4)::

    j = -(1 + e) ((v_a - v_b) . n) / (1/m_a + 1/m_b),    v_a+ = v_a + j n / m_a,    v_b+ = v_b - j n / m_b

which keeps the momentum ``m_a v_a + m_b v_b`` and scales the normal relative speed by ``-e``.
"""
from __future__ import annotations

from .arrays import norm

__all__ = ["ball_gap", "ball_impulse", "ball_normal"]


def ball_gap(xa, xb, ra: float, rb: float):
    """Gap ``(...,)`` between balls of radii ``ra``, ``rb`` centred at ``(..., 3)``."""
    return norm(xa - xb) - ra - rb


def ball_normal(xa, xb):
    """Unit contact normal ``(..., 3)``, from b to a."""
    d = xa - xb
    return d / norm(d)[..., None]


def ball_impulse(va, vb, n, restitution, ma: float, mb: float):
    """Post-impact velocities ``(v_a+, v_b+)`` for velocities ``(..., 3)`` and normal ``n`` (b to a)."""
    j = -(1 + restitution) * ((va - vb) * n).sum(-1)[..., None] / (1 / ma + 1 / mb)
    return va + j / ma * n, vb - j / mb * n
