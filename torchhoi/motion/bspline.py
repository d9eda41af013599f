"""Uniform cubic B-splines as batched, torch.func-friendly tensor programs.

A curve with control points ``c_0 .. c_{K-1}`` (rows of ``(K, D)``) and parameter ``u`` in
``[0, K - 3]``: on segment ``i = floor(u)`` with local coordinate ``s = u - i``,

    x(u)   = sum_j B_j(s) c_{i+j},                       j = 0..3
    B(s)   = [(1-s)^3, 3s^3 - 6s^2 + 4, -3s^3 + 3s^2 + 3s + 1, s^3] / 6
    B'(s)  = [-(1-s)^2, 3s^2 - 4s, -3s^2 + 2s + 1, s^2] / 2
    B''(s) = [1 - s, 3s - 2, 1 - 3s, s]

so every point depends on exactly 4 control points (local support), and the curve is C2. The
segment index comes from ``torch.floor`` and a gather, never ``.item()``, so evaluation works
under ``jacrev``, ``jacfwd`` and ``vmap`` and is differentiable in ``u`` and in ``c``.
"""
from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["basis", "basis_derivative", "basis_and_derivative", "basis_second_derivative", "segment", "evaluate",
           "design_matrix"]


def basis(s: Tensor) -> Tensor:
    """The 4 cubic B-spline weights ``(..., 4)`` at local coordinates ``s`` ``(...)`` in [0, 1]."""
    s2, s3 = s * s, s * s * s
    one_minus = 1 - s
    return torch.stack([one_minus * one_minus * one_minus, 3 * s3 - 6 * s2 + 4,
                        -3 * s3 + 3 * s2 + 3 * s + 1, s3], dim=-1) / 6


def basis_derivative(s: Tensor) -> Tensor:
    """``dB/ds`` ``(..., 4)``."""
    s2 = s * s
    one_minus = 1 - s
    return torch.stack([-one_minus * one_minus, 3 * s2 - 4 * s, -3 * s2 + 2 * s + 1, s2], dim=-1) / 2


#: ``B`` and ``dB/ds`` as coefficients of ``[1, s, s^2, s^3]`` (columns B_0..B_3, then B'_0..B'_3)
_POWER_BASIS = torch.tensor([[1.0, 4.0, 1.0, 0.0, -3.0, 0.0, 3.0, 0.0],
                             [-3.0, 0.0, 3.0, 0.0, 6.0, -12.0, 6.0, 0.0],
                             [3.0, -6.0, 3.0, 0.0, -3.0, 9.0, -9.0, 3.0],
                             [-1.0, 3.0, -3.0, 1.0, 0.0, 0.0, 0.0, 0.0]], dtype=torch.float64) / 6


def basis_and_derivative(s: Tensor) -> tuple[Tensor, Tensor]:
    """:func:`basis` and :func:`basis_derivative` of local coordinates ``s`` ``(N,)`` in one
    product ``[1, s, s^2, s^3] @ C`` (a few ops instead of two dozen; the same weights to
    ~1e-16)."""
    s2 = s * s
    W = torch.stack([torch.ones_like(s), s, s2, s2 * s], -1) @ _POWER_BASIS.to(s.dtype)
    return W[..., :4], W[..., 4:]


def basis_second_derivative(s: Tensor) -> Tensor:
    """``d2B/ds2`` ``(..., 4)``."""
    return torch.stack([1 - s, 3 * s - 2, 1 - 3 * s, s], dim=-1)


def segment(u: Tensor, n_segments: int) -> tuple[Tensor, Tensor]:
    """Segment index ``(...)`` (long) and local coordinate ``s`` of parameters ``u`` already
    clamped to ``[0, n_segments]``; ``u = n_segments`` falls in the last segment with ``s = 1``."""
    i = torch.floor(u).clamp(0, n_segments - 1)
    return i.long(), u - i


def evaluate(control: Tensor, u: Tensor, derivative: int = 0) -> Tensor:
    """Curve value (or ``derivative``-th derivative in ``u``) at ``u`` ``(...)``, clamped to the domain.

    Args:
        control: ``(K, D)`` control points, ``K >= 4``.
        u: ``(...)`` parameters; values outside ``[0, K - 3]`` are clamped.
        derivative: 0, 1 or 2.
    Returns:
        ``(..., D)``.
    """
    n_segments = control.shape[0] - 3
    i, s = segment(u.clamp(0, n_segments), n_segments)
    weights = (basis, basis_derivative, basis_second_derivative)[derivative](s)  # (..., 4)
    rows = i[..., None] + torch.arange(4, device=u.device)  # (..., 4)
    return (weights[..., None] * control[rows]).sum(-2)


def design_matrix(u: Tensor, n_control: int) -> Tensor:
    """The ``(N, K)`` matrix ``A`` with ``x(u_n) = (A @ c)_n`` for parameters ``u`` ``(N,)``."""
    n_segments = n_control - 3
    i, s = segment(u.clamp(0, n_segments), n_segments)
    A = torch.zeros(u.shape[0], n_control, dtype=u.dtype, device=u.device)
    rows = i[:, None] + torch.arange(4, device=u.device)
    return A.scatter_add(1, rows, basis(s))
