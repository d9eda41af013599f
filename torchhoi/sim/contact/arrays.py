"""The operations whose spelling differs between torch tensors and NumPy arrays.

Everything else the contact definitions use is arithmetic, ``.sum(-1)``, ``[..., None]``,
``.clip`` and ``** 0.5``, which both spell alike. Dispatch is on the first argument's type.
"""
from __future__ import annotations

import numpy as np
import torch

__all__ = ["concat", "constant", "copysign", "cross", "isfinite", "where", "minimum", "norm", "rows_of", "skew"]


def cross(a, b):
    """``a x b`` over the last axis (NumPy: by components, ``np.cross`` costs ~10x on one pair)."""
    if isinstance(a, torch.Tensor):
        return torch.linalg.cross(a, b, dim=-1)
    a0, a1, a2, b0, b1, b2 = a[..., 0], a[..., 1], a[..., 2], b[..., 0], b[..., 1], b[..., 2]
    parts = [a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0]
    return np.array(parts) if np.ndim(a0) == 0 else np.stack(parts, -1)


def where(condition, a, b):
    """``a`` where ``condition``, else ``b``."""
    if isinstance(condition, torch.Tensor):
        return torch.where(condition, a, b)
    return np.where(condition, a, b)


def isfinite(a):
    """Elementwise: neither infinite nor NaN."""
    if isinstance(a, torch.Tensor):
        return torch.isfinite(a)
    return np.isfinite(a)


def copysign(a, b):
    """``|a|`` with the sign of ``b``, elementwise."""
    if isinstance(a, torch.Tensor):
        return torch.copysign(a, b)
    return np.copysign(a, b)


def minimum(a, b):
    """Elementwise minimum."""
    if isinstance(a, torch.Tensor):
        return torch.minimum(a, b)
    return np.minimum(a, b)


def norm(d):
    """``|d|`` over the last axis (differentiable away from 0, as ``torch.linalg.vector_norm``)."""
    return (d * d).sum(-1) ** 0.5


def concat(parts):
    """The arrays ``parts`` joined along the last axis."""
    if isinstance(parts[0], torch.Tensor):
        return torch.cat(parts, -1)
    return np.concatenate(parts, -1)


def constant(x):
    """``x`` with no derivative (``detach``; NumPy arrays have none)."""
    return x.detach() if isinstance(x, torch.Tensor) else x


def rows_of(x):
    """The rows ``x[..., i, :]`` of ``(..., k, 3)`` as a tuple (a collider's points)."""
    return tuple(x[..., i, :] for i in range(x.shape[-2]))


def skew(b):
    """``[b]_x`` ``(..., 3, 3)``, the matrix with ``[b]_x c = b x c``."""
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    z = 0.0 * b0
    rows = [[z, -b2, b1], [b2, z, -b0], [-b1, b0, z]]
    if isinstance(b, torch.Tensor):
        return torch.stack([torch.stack(r, -1) for r in rows], -2)
    if np.ndim(b0) == 0:  # one vector: one array build (np.stack costs ~10x on one)
        return np.array(rows)
    return np.stack([np.stack(r, -1) for r in rows], -2)
