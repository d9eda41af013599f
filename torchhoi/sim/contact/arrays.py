"""The operations whose spelling differs between torch tensors, NumPy arrays and
:class:`~torchhoi.sim.contact.duals.Dual` numbers (NumPy values with their derivatives).

Everything else the contact definitions use is arithmetic, ``.sum(-1)``, ``[..., None]``,
``.clip`` and ``** 0.5``, which all three spell alike. Dispatch is on the arguments' types.
"""
from __future__ import annotations

import numpy as np
import torch

from .duals import Dual, dual_concat, dual_where

__all__ = ["concat", "constant", "copysign", "cross", "isfinite", "where", "minimum", "norm", "rows_of", "skew"]


def cross(a, b):
    """``a x b`` over the last axis (NumPy: by components, ``np.cross`` costs ~10x on one pair)."""
    if isinstance(a, torch.Tensor):
        return torch.linalg.cross(a, b, dim=-1)
    if isinstance(a, Dual) or isinstance(b, Dual):
        return Dual.cross(a, b, cross)
    a0, a1, a2, b0, b1, b2 = a[..., 0], a[..., 1], a[..., 2], b[..., 0], b[..., 1], b[..., 2]
    first = a1 * b2 - a2 * b1
    if np.ndim(first) == 0:
        return np.array([first, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])
    out = np.empty((*np.shape(first), 3), dtype=np.result_type(first))  # (filled in place: np.stack's checks cost ~3 us a call)
    out[..., 0], out[..., 1], out[..., 2] = first, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    return out


def where(condition, a, b):
    """``a`` where ``condition``, else ``b``."""
    if isinstance(condition, torch.Tensor):
        return torch.where(condition, a, b)
    if isinstance(a, Dual) or isinstance(b, Dual):
        return dual_where(condition, a, b)
    return np.where(condition, a, b)


def isfinite(a):
    """Elementwise: neither infinite nor NaN."""
    if isinstance(a, torch.Tensor):
        return torch.isfinite(a)
    return np.isfinite(a.v if isinstance(a, Dual) else a)


def copysign(a, b):
    """``|a|`` with the sign of ``b``, elementwise."""
    if isinstance(a, torch.Tensor):
        return torch.copysign(a, b)
    if isinstance(a, Dual):  # (|a| sign(b): the derivative a' sign(a) sign(b))
        flip = np.sign(a.v) * np.sign(b.v if isinstance(b, Dual) else b)
        return Dual(np.copysign(a.v, b.v if isinstance(b, Dual) else b), a.t * flip)
    return np.copysign(a, b)


def minimum(a, b):
    """Elementwise minimum."""
    if isinstance(a, torch.Tensor):
        return torch.minimum(a, b)
    if isinstance(a, Dual) or isinstance(b, Dual):
        return dual_where((a.v if isinstance(a, Dual) else a) <= (b.v if isinstance(b, Dual) else b), a, b)
    return np.minimum(a, b)


def norm(d):
    """``|d|`` over the last axis (differentiable away from 0, as ``torch.linalg.vector_norm``)."""
    return (d * d).sum(-1) ** 0.5


def concat(parts):
    """The arrays ``parts`` joined along the last axis."""
    if isinstance(parts[0], torch.Tensor):
        return torch.cat(parts, -1)
    if any(isinstance(p, Dual) for p in parts):
        return dual_concat(parts)
    return np.concatenate(parts, -1)


def constant(x):
    """``x`` with no derivative (``detach``; a dual's value; NumPy arrays have none)."""
    if isinstance(x, torch.Tensor):
        return x.detach()
    return x.v if isinstance(x, Dual) else x


def rows_of(x):
    """The rows ``x[..., i, :]`` of ``(..., k, 3)`` as a tuple (a collider's points)."""
    return tuple(x[..., i, :] for i in range(x.shape[-2]))


def skew(b):
    """``[b]_x`` ``(..., 3, 3)``, the matrix with ``[b]_x c = b x c``."""
    if isinstance(b, Dual):  # (linear in b: the tangents' skew matrices)
        t = np.broadcast_to(b.t, (b.t.shape[0], *b.shape))
        return Dual(skew(b.v), skew(t))
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    z = 0.0 * b0
    rows = [[z, -b2, b1], [b2, z, -b0], [-b1, b0, z]]
    if isinstance(b, torch.Tensor):
        return torch.stack([torch.stack(r, -1) for r in rows], -2)
    if np.ndim(b0) == 0:  # one vector: one array build (np.stack costs ~10x on one)
        return np.array(rows)
    return np.stack([np.stack(r, -1) for r in rows], -2)
