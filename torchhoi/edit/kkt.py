"""The edit step's linear algebra: the smallest change in the metric ``D`` that meets the rows.

Symbols: rows ``J`` ``(m, n)`` (constraint Jacobians stacked), targets ``b`` ``(m,)``, diagonal
metric ``D`` ``(n,)`` (positive weights), or a :class:`Metric` with dense SPD blocks (a learned
prior's pull-back metric on its latent code). Jain & Liu eq. 7::

    min du^T D du   s.t.  J du = b     =>   du = D^-1 J^T (J D^-1 J^T)^-1 b     (Schur complement)

Both are solved in whitened coordinates ``du = S z`` with ``S S^T = D^-1`` (``S = D^-1/2`` for a
diagonal, ``L^-T`` for a block ``M = L L^T``): ``min |z|^2  s.t.  (J S) z = b``.

``J D^-1 J^T`` is only ``m x m``: when it is well conditioned, a Cholesky factorisation of it
solves the step (~10x cheaper than an SVD of the ``m x n`` rows); when it is not (rows that
are nearly dependent, cond ~1e6 and up), a QR factorisation ``A^T = QR`` of the scaled rows does,
without squaring their condition number. Redundant rows (rank-deficient ``J``) are handled by
the SVD-based solve; rows that cannot all hold (``b``
outside the range of ``J``) are reported by name instead of being silently least-squared.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch
from torch import Tensor

__all__ = ["KKTSolution", "Metric", "solve_kkt"]


@dataclass(frozen=True)
class KKTSolution:
    """``du`` ``(n,)``; ``rank`` of the scaled rows; ``residual`` ``(m,)`` = ``J du - b`` (zero
    when the rows are consistent); ``conflicting`` row indices that could not be met."""

    du: Tensor
    rank: int
    residual: Tensor
    conflicting: list[int]


@dataclass(frozen=True)
class Metric:
    """A metric over ``u``: ``diag(diagonal)`` except on the ranges ``u[a:b]`` of dense symmetric
    positive definite ``blocks`` ``(a, b, block, S)``, each with its whitening factor ``S = L^-T``
    (``block = L L^T``). :meth:`of` builds it; :func:`solve_kkt` takes it where it takes a diagonal ``D``.

    >>> m = Metric.of(torch.ones(3, dtype=torch.float64), [(1, 3, torch.tensor([[2.0, 1.0], [1.0, 2.0]],
    ...                                                                           dtype=torch.float64))])
    >>> m.dense().tolist()
    [[1.0, 0.0, 0.0], [0.0, 2.0, 1.0], [0.0, 1.0, 2.0]]
    """

    diagonal: Tensor
    blocks: tuple[tuple[int, int, Tensor, Tensor], ...]

    @classmethod
    def of(cls, diagonal: Tensor, blocks: Sequence[tuple[int, int, Tensor]]) -> "Metric":
        """``diag(diagonal)`` with the dense ``blocks`` ``(start, stop, (k, k) SPD matrix)`` on
        ``u[start:stop]`` over it."""
        factors = []
        for a, b, block in blocks:
            block = torch.as_tensor(block, dtype=diagonal.dtype)
            if block.shape != (b - a, b - a):
                raise ValueError(f"a metric block on u[{a}:{b}] must be ({b - a}, {b - a}), got {tuple(block.shape)}")
            L, info = torch.linalg.cholesky_ex(block)
            if int(info) != 0 or not bool(torch.isfinite(L).all()):
                raise ValueError(f"the metric block on u[{a}:{b}] is not symmetric positive definite")
            eye = torch.eye(b - a, dtype=block.dtype, device=block.device)
            factors.append((a, b, block, torch.linalg.solve_triangular(L, eye, upper=False).T))  # L^-T
        return cls(diagonal, tuple(sorted(factors, key=lambda f: f[0])))

    def whiten(self, J: Tensor) -> Tensor:
        """``J S`` (``(m, n)``)."""
        A = J * self.diagonal.rsqrt()
        if not self.blocks:
            return A
        pieces, at = [], 0
        for a, b, _, S in self.blocks:
            pieces += [A[:, at:a], J[:, a:b] @ S]
            at = b
        return torch.cat(pieces + [A[:, at:]], 1)

    def apply(self, z: Tensor) -> Tensor:
        """``S z`` (``(n,)``): from whitened coordinates back to ``du``."""
        du = z * self.diagonal.rsqrt()
        if not self.blocks:
            return du
        pieces, at = [], 0
        for a, b, _, S in self.blocks:
            pieces += [du[at:a], S @ z[a:b]]
            at = b
        return torch.cat(pieces + [du[at:]])

    def dense(self) -> Tensor:
        """The metric as an ``(n, n)`` matrix (for checks and small problems)."""
        M = torch.diag(self.diagonal)
        for a, b, block, _ in self.blocks:
            M[a:b, a:b] = block
        return M


def solve_kkt(J: Tensor, b: Tensor, D: Tensor | Metric, *, rtol: float = 1e-10,
              conflict_tol: float = 1e-9) -> KKTSolution:
    """Minimum-``D``-norm solution of ``J du = b`` (see the module docstring); ``D`` a positive
    diagonal ``(n,)`` or a :class:`Metric`."""
    diagonal = D.diagonal if isinstance(D, Metric) else D
    if J.dim() != 2 or b.shape != (J.shape[0],) or diagonal.shape != (J.shape[1],):
        raise ValueError(f"shapes must be J (m, n), b (m,), D (n,); got {tuple(J.shape)}, {tuple(b.shape)}, "
                         f"{tuple(diagonal.shape)}")
    if not (diagonal > 0).all():
        raise ValueError("the metric D must be positive")
    if J.shape[0] == 0:
        return KKTSolution(torch.zeros(J.shape[1], dtype=J.dtype), 0, b, [])
    if isinstance(D, Metric):
        A, scale = D.whiten(J), D.apply
    else:
        factor = D.rsqrt()
        A, scale = J * factor, (lambda z: factor * z)  # J D^-1/2: then du = D^-1/2 pinv(A) b
    limit = conflict_tol * (1.0 + b.detach().abs().max())

    def solved(du: Tensor) -> KKTSolution | None:
        """The full-rank solution ``du``, or None where a row is not met (conflicting rows)."""
        residual = J @ du - b
        return None if bool((residual.detach().abs() > limit).any()) else KKTSolution(du, J.shape[0], residual, [])

    gram = A @ A.T
    L, info = torch.linalg.cholesky_ex(gram)
    diagonal = torch.diagonal(L).detach()
    if int(info) == 0 and float(diagonal.min()) ** 2 > 1e-12 * float(torch.diagonal(gram).detach().max()):
        sol = solved(scale(A.T @ torch.cholesky_solve(b[:, None], L)[:, 0]))  # full row rank, cond(A) < 1e6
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
            sol = solved(scale(Q @ torch.linalg.solve_triangular(R.T, b[:, None], upper=False)[:, 0]))
            if sol is not None:
                return sol
    U, S, Vh = torch.linalg.svd(A, full_matrices=False)
    keep = S > rtol * S.max() if S.numel() else S.bool()
    rank = int(keep.sum())
    coeff = torch.where(keep, (U.T @ b) / torch.where(keep, S, torch.ones_like(S)), torch.zeros_like(S))
    du = scale(Vh.T @ coeff)
    residual = J @ du - b
    return KKTSolution(du, rank, residual, torch.nonzero(residual.detach().abs() > limit).flatten().tolist())
