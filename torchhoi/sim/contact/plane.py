"""A ball against a static plane ``n . p = d`` (unit normal ``n``, balls on the ``+n`` side).

Gap ``g = n . x - d - r`` (centre ``x``, ball radius ``r``), normal ``n``, gap rate ``n . v``.
Along a ballistic flight ``x(tau) = x0 + v0 tau + a tau^2 / 2`` the gap is the quadratic
``A tau^2 + B tau + C`` (``A = n . a / 2``, ``B = n . v0``, ``C = g(x0)``): its first approaching
root (``g_dot = 2 A tau + B < 0``) is the contact, found in closed form (the stable root pair
``q = -(B + sign(B) sqrt(B^2 - 4 A C)) / 2``, roots ``q / A`` and ``C / q``).
"""
from __future__ import annotations

import math

import numpy as np
import torch

from .arrays import copysign, isfinite, minimum, norm, where

__all__ = ["plane_gap", "plane_root", "plane_roots", "unit_normal"]


def unit_normal(normal):
    """``normal / |normal|`` ``(..., 3)``: a plane given by any normal, as the unit normal the gap takes."""
    return normal / norm(normal)[..., None]


def plane_gap(x, radius, normal, offset):
    """``n . x - offset - r`` for centres ``x`` ``(..., 3)`` and a unit normal ``(3,)``."""
    return (x * normal).sum(-1) - offset - radius


def plane_roots(x0, v0, a, t0, normal, offset: float, radius, t_now, tie: float = 1e-12):
    """For flights ``(x0, v0)`` ``(..., 3)`` starting at ``t0`` ``(...)`` under accelerations
    ``a``, of balls of radii ``radius``: the first time ``>= t_now - tie`` at which each meets the
    plane approaching it, NaN where it does not (vectorised over the leading axes; NumPy arrays,
    or tensors, e.g. inside ``vmap``; see the module docstring for the closed form)."""
    if not isinstance(x0, torch.Tensor):
        x0, v0, a = np.asarray(x0, dtype=float), np.asarray(v0, dtype=float), np.asarray(a, dtype=float)
        normal, radius, t_now = np.asarray(normal, dtype=float), np.asarray(radius, dtype=float), np.asarray(t_now, dtype=float)
    A = 0.5 * (a * normal).sum(-1)
    B = (v0 * normal).sum(-1)
    C = plane_gap(x0, radius, normal, offset)
    tau_now = t_now - t0
    linear = abs(A) < 1e-300
    disc = B * B - 4 * A * C
    with np.errstate(all="ignore"):  # (roots of vanishing coefficients: inf or nan, dropped below)
        q = -0.5 * (B + copysign(disc.clip(0.0) ** 0.5, B))
        first = where(linear, -C / B, q / A)
        second = where(linear, math.nan, C / q)

        def good(tau):
            return (linear | (disc >= 0)) & isfinite(tau) & (tau >= tau_now - tie) & (2 * A * tau + B < 0)

        tau = minimum(where(good(first), first, math.inf), where(good(second), second, math.inf))
    return where(isfinite(tau), t0 + tau, math.nan)


def plane_root(x0, v0, a, t0: float, normal, offset: float, radius: float, t_now: float,
               tie: float = 1e-12) -> float | None:
    """:func:`plane_roots` of one flight (3-vectors: sequences of floats or NumPy arrays): the
    time, or None. The same closed form and choice of root in plain floats (the sequential story
    refinement asks for one root at a time, and a NumPy op on a 3-vector costs ~1 us: 39 against
    ~4 us a root); tested against :func:`plane_roots`."""
    n0, n1, n2 = (float(c) for c in normal)
    A = 0.5 * (float(a[0]) * n0 + float(a[1]) * n1 + float(a[2]) * n2)
    B = float(v0[0]) * n0 + float(v0[1]) * n1 + float(v0[2]) * n2
    C = float(x0[0]) * n0 + float(x0[1]) * n1 + float(x0[2]) * n2 - float(offset) - float(radius)
    tau_now = float(t_now) - float(t0)
    if abs(A) < 1e-300:  # (a flight with no acceleration along the normal: one root, if it moves)
        roots = [-C / B] if B != 0.0 else []
    else:
        disc = B * B - 4.0 * A * C
        if disc < 0.0:
            return None
        q = -0.5 * (B + math.copysign(math.sqrt(disc), B))
        roots = [q / A] + ([C / q] if q != 0.0 else [])
    good = [tau for tau in roots if math.isfinite(tau) and tau >= tau_now - tie and 2.0 * A * tau + B < 0.0]
    return float(t0) + min(good) if good else None
