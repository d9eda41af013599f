"""The edit step's linear algebra: the smallest change in the metric ``D`` that meets the rows.

Symbols: rows ``J`` ``(m, n)`` (constraint Jacobians stacked), targets ``b`` ``(m,)``, diagonal
metric ``D`` ``(n,)`` (positive weights). Jain & Liu eq. 7::

    min du^T D du   s.t.  J du = b     =>   du = D^-1 J^T (J D^-1 J^T)^-1 b     (Schur complement)

``J D^-1 J^T`` is only ``m x m``: when it is well conditioned, a Cholesky factorisation of it
solves the step (~10x cheaper than an SVD of the ``m x n`` rows); when it is not (rows that
are nearly dependent, cond ~1e6 and up), a QR factorisation ``A^T = QR`` of the scaled rows does,
without squaring their condition number. Redundant rows (rank-deficient ``J``) are handled by
the SVD-based solve; rows that cannot all hold (``b``
outside the range of ``J``) are reported by name instead of being silently least-squared.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = ["KKTSolution", "solve_kkt"]


@dataclass(frozen=True)
class KKTSolution:
    """``du`` ``(n,)``; ``rank`` of the scaled rows; ``residual`` ``(m,)`` = ``J du - b`` (zero
    when the rows are consistent); ``conflicting`` row indices that could not be met."""

    du: Tensor
    rank: int
    residual: Tensor
    conflicting: list[int]


def solve_kkt(J: Tensor, b: Tensor, D: Tensor, *, rtol: float = 1e-10, conflict_tol: float = 1e-9) -> KKTSolution:
    """Minimum-``D``-norm solution of ``J du = b`` (see the module docstring)."""
    if J.dim() != 2 or b.shape != (J.shape[0],) or D.shape != (J.shape[1],):
        raise ValueError(f"shapes must be J (m, n), b (m,), D (n,); got {tuple(J.shape)}, {tuple(b.shape)}, "
                         f"{tuple(D.shape)}")
    if not (D > 0).all():
        raise ValueError("the metric D must be positive")
    if J.shape[0] == 0:
        return KKTSolution(torch.zeros(J.shape[1], dtype=J.dtype), 0, b, [])
    scale = D.rsqrt()
    A = J * scale  # J D^-1/2: then du = D^-1/2 pinv(A) b
    limit = conflict_tol * (1.0 + b.detach().abs().max())

    def solved(du: Tensor) -> KKTSolution | None:
        """The full-rank solution ``du``, or None where a row is not met (conflicting rows)."""
        residual = J @ du - b
        return None if bool((residual.detach().abs() > limit).any()) else KKTSolution(du, J.shape[0], residual, [])

    gram = A @ A.T
    L, info = torch.linalg.cholesky_ex(gram)
    diagonal = torch.diagonal(L).detach()
    if int(info) == 0 and float(diagonal.min()) ** 2 > 1e-12 * float(torch.diagonal(gram).detach().max()):
        sol = solved(scale * (A.T @ torch.cholesky_solve(b[:, None], L)[:, 0]))  # full row rank, cond(A) < 1e6
        if sol is not None:
            return sol
    if J.shape[0] <= J.shape[1]:
        # cond(A) >~ 1e6 (the normal equations would lose its square) or conflicting rows: A^T = QR
        # keeps cond(A) unsquared at ~1/3 the cost of the SVD (0.45 vs 1.1 ms for 43 x 990 rows;
        # rows that pin a catch's time and its place together are that ill-conditioned); R has A's
        # singular values, so the rank decision is the SVD path's
        Q, R = torch.linalg.qr(A.T)
        S = torch.linalg.svdvals(R)
        if bool(S.min() > rtol * S.max()):
            sol = solved(scale * (Q @ torch.linalg.solve_triangular(R.T, b[:, None], upper=False)[:, 0]))
            if sol is not None:
                return sol
    U, S, Vh = torch.linalg.svd(A, full_matrices=False)
    keep = S > rtol * S.max() if S.numel() else S.bool()
    rank = int(keep.sum())
    coeff = torch.where(keep, (U.T @ b) / torch.where(keep, S, torch.ones_like(S)), torch.zeros_like(S))
    du = scale * (Vh.T @ coeff)
    residual = J @ du - b
    return KKTSolution(du, rank, residual, torch.nonzero(residual.detach().abs() > limit).flatten().tolist())
