"""The motion-model interface: a differentiable map from time to the skeleton's DOFs.

Symbols: ``t`` times (a tensor of any shape), ``h(t)`` DOFs ``(*t.shape, n_dofs)`` (radians and
scaled lengths, in the skeleton's DOF layout), ``h_dot(t)`` their time derivative. A model's
parameters are what an edit may change (spline control points, blend weights, latent codes);
everything fixed (locked DOFs, fitted data, decoder weights) lives in buffers or frozen modules.
Every model is a pure tensor program of ``t`` and its parameters, so ``torch.func.jacrev``,
``jacfwd`` and ``vmap`` work over times and over ``torch.func.functional_call`` parameters.
"""
from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor, nn

from ..skeleton import JointFrames, Skeleton

__all__ = ["LocalJacobians", "MotionModel"]


class LocalJacobians(NamedTuple):
    """A parameter's DOF Jacobians on their local support, for the fast path (a model's
    ``local_jacobians(name, t)``, e.g. :class:`~torchhoi.motion.LatentMotion`'s codes): at ``N``
    times, the DOFs ``dofs (M,)`` depend only on the parameter's flat entries ``columns (N, C)``
    (repeats add up), with ``d_h = dh[:, dofs]/dp[columns]`` and ``d_hd`` its rate's ``(N, M, C)``."""

    dofs: Tensor
    columns: Tensor
    d_h: Tensor
    d_hd: Tensor


class MotionModel(nn.Module):
    """Base class: subclasses implement :meth:`forward` and, where they can, an analytic
    :meth:`velocity` (the default differentiates :meth:`forward` in ``t`` by forward mode).

    Attributes:
        skeleton: the :class:`~torchhoi.Skeleton` whose DOFs the model outputs.
    """

    def __init__(self, skeleton: Skeleton) -> None:
        super().__init__()
        self.skeleton = skeleton

    @property
    def n_dofs(self) -> int:
        """The skeleton's number of DOFs."""
        return self.skeleton.n_dofs

    @property
    def time_range(self) -> tuple[float, float]:
        """``(start, end)`` seconds over which the model is defined by data; outside it each
        model documents its extrapolation."""
        raise NotImplementedError

    def forward(self, t: Tensor) -> Tensor:
        """DOFs ``(*t.shape, n_dofs)`` at times ``t``."""
        raise NotImplementedError

    def velocity(self, t: Tensor) -> Tensor:
        """``dh/dt`` ``(*t.shape, n_dofs)``; by default ``torch.func.jvp`` of :meth:`forward` in ``t``."""
        return torch.func.jvp(self.forward, (t,), (torch.ones_like(t),))[1]

    def dofs_and_rates(self, t: Tensor, dofs: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """``(h(t), dh/dt)`` together (subclasses may share work between them); with ``dofs``
        ``(M,)`` only those columns ``(*t.shape, M)`` (the kinematics of a few chains reads a few
        DOFs: subclasses may skip the others)."""
        h, hd = self(t), self.velocity(t)
        return (h, hd) if dofs is None else (h[..., dofs], hd[..., dofs])

    def dof_blocks(self, t: Tensor) -> list[tuple[str, Tensor, Tensor, Tensor, Tensor]]:
        """Separable DOF Jacobians for the analytic fast path (:mod:`torchhoi.motion.jets`): a list
        of ``(parameter name, dofs (E,), rows (N, R), W_h (N, R), W_hd (N, R))`` meaning that the
        parameter is a ``(K, E)`` matrix ``c`` with ``dh[n, dofs[e]] / dc[rows[n, r], e] =
        W_h[n, r]`` and ``dhd[n, dofs[e]] / dc[rows[n, r], e] = W_hd[n, r]`` at times ``t`` ``(N,)``
        (no other row or DOF depends on it: a B-spline has ``R = 4``); a DOF index ``-1`` marks a
        column that moves no DOF. Parameters not listed get their Jacobians by forward mode.
        Default: none."""
        return []

    def kinematics(self, t: Tensor, with_velocity: bool = True) -> JointFrames:
        """Forward kinematics of the model's pose at times ``t`` (``(*t.shape, J, ...)``), with joint
        velocities from :meth:`velocity` unless ``with_velocity`` is false."""
        h = self(t)
        return self.skeleton.forward_kinematics(h, self.velocity(t) if with_velocity else None)

    def times(self, fps: float) -> Tensor:
        """Sample times covering :attr:`time_range` at ``fps`` (float64)."""
        start, end = self.time_range
        n = int(round((end - start) * fps)) + 1
        return start + torch.arange(n, dtype=torch.float64) / fps
