"""Impulses at impacts: restitution in the moving surface's frame and optional Coulomb friction.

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

import torch
from torch import Tensor

__all__ = ["surface_impulse"]

SOLID_SPHERE = 2.5  # m r^2 / I


def surface_impulse(v: Tensor, w: Tensor, n: Tensor, v_surface: Tensor, radius: float, restitution: Tensor | float,
                    friction: float = 0.0, k: float = SOLID_SPHERE) -> tuple[Tensor, Tensor]:
    """Post-impact ``(v, w)``; see the module docstring. Differentiable (the min switches
    between sliding and sticking; a contact point at rest gets no tangential impulse)."""
    rel = v - v_surface
    j_n = -(1 + restitution) * (rel * n).sum(-1, keepdim=True)
    v_new = v + j_n * n
    if friction == 0.0:
        return v_new, w
    u = rel + torch.linalg.cross(w, -radius * n, dim=-1)
    u_t = u - (u * n).sum(-1, keepdim=True) * n
    speed_sq = (u_t * u_t).sum(-1, keepdim=True)
    moving = speed_sq > 1e-24
    speed = torch.sqrt(torch.where(moving, speed_sq, torch.ones_like(speed_sq)))
    t_hat = torch.where(moving, -u_t / speed, torch.zeros_like(u_t))
    j_t = torch.where(moving, torch.minimum(friction * j_n, speed / (1 + k)), torch.zeros_like(speed))
    return v_new + j_t * t_hat, w - (k / radius) * j_t * torch.linalg.cross(n, t_hat, dim=-1)
