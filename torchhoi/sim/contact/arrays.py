"""The operations whose spelling differs between torch tensors and NumPy arrays.

Everything else the contact definitions use is arithmetic, ``.sum(-1)``, ``[..., None]``,
``.clip`` and ``** 0.5``, which both spell alike. Dispatch is on the first argument's type.
"""
from __future__ import annotations

import numpy as np
import torch

__all__ = ["cross", "where", "minimum", "norm"]


def cross(a, b):
    """``a x b`` over the last axis."""
    if isinstance(a, torch.Tensor):
        return torch.linalg.cross(a, b, dim=-1)
    return np.cross(a, b)


def where(condition, a, b):
    """``a`` where ``condition``, else ``b``."""
    if isinstance(condition, torch.Tensor):
        return torch.where(condition, a, b)
    return np.where(condition, a, b)


def minimum(a, b):
    """Elementwise minimum."""
    if isinstance(a, torch.Tensor):
        return torch.minimum(a, b)
    return np.minimum(a, b)


def norm(d):
    """``|d|`` over the last axis (differentiable away from 0, as ``torch.linalg.vector_norm``)."""
    return (d * d).sum(-1) ** 0.5
