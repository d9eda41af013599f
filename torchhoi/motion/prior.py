"""``DecoderMotion``: a learned motion prior (a VAE or diffusion decoder) as a motion model.

Symbols: latent code ``z`` ``(L,)`` (the model's parameter, what an edit moves), a user decoder
``f(z, t) -> h`` (an ``nn.Module`` taking ``z`` ``(..., L)`` and times ``(...)`` and returning DOFs
``(..., n_dofs)``; frozen by default), and the skeleton's locked DOFs, which come from the buffer
``locked_pose`` instead of the decoder. Velocity is ``torch.func.jvp`` of the decoder in ``t``.

The prior can also set the edit's metric. :func:`pullback_metric` returns
``G = sum_t J(t)^T W J(t)`` with ``J(t) = dh(t)/dz``: ``scene.set_metric(group, G)`` (the latent's
group, e.g. ``"characters.walker.motion"``) makes the step of ``min du^T D du  s.t.  J du = b``
the smallest change *of the motion* (in DOF space, weighted by ``W``) that the decoder can
express, instead of the smallest change of the code, so codes the decoder is insensitive to are
not pushed around (``tests/test_metric.py`` checks the step against ``G^-1 J^T (J G^-1 J^T)^-1 b``).
"""
from __future__ import annotations

import warnings

import torch
from torch import Tensor, nn

from ..skeleton import Skeleton
from .base import MotionModel
from .rotation_outputs import RotationLayout

__all__ = ["DecoderMotion", "TimeRangeWarning", "pullback_metric"]


class TimeRangeWarning(UserWarning):
    """A learned motion model was evaluated at times outside the range it was trained on."""


class DecoderMotion(MotionModel):
    """DOFs ``h(t) = f(z, t)`` from a decoder ``f`` (see the module docstring).

    Args:
        skeleton: the DOF layout the decoder outputs.
        decoder: ``nn.Module`` with ``decoder(z, t) -> (..., n_dofs)``; it must be a pure tensor
            function (no ``.item()``) for ``jacrev``/``vmap`` to pass through it.
        latent: ``(L,)`` initial code, becomes the parameter ``latent``.
        time_range: ``(start, end)`` seconds the decoder was trained on.
        locked_pose: ``(n_dofs,)`` values of the locked DOFs (default zeros).
        train_decoder: keep the decoder's own weights trainable (default: frozen).
        rotations: what the decoder emits for each rotating joint: ``"euler"`` (the skeleton's DOFs
            as they are, ``(..., n_dofs)``), ``"quaternion"`` or ``"6d"`` (per joint its position
            channels then 4 or 6 numbers, ``(..., RotationLayout(skeleton, kind).size)``; see
            :mod:`~torchhoi.motion.rotation_outputs`), turned into the skeleton's Euler DOFs.
    """

    def __init__(self, skeleton: Skeleton, decoder: nn.Module, latent: Tensor, *, time_range: tuple[float, float],
                 locked_pose: Tensor | None = None, train_decoder: bool = False, rotations: str = "euler") -> None:
        super().__init__(skeleton)
        self.rotations = rotations
        self._layout = None if rotations == "euler" else RotationLayout(skeleton, rotations)
        self.decoder = decoder
        if not train_decoder:
            decoder.requires_grad_(False)
        latent = torch.as_tensor(latent)
        if latent.dim() != 1:
            raise ValueError(f"latent must be a vector (L,), got shape {tuple(latent.shape)}")
        self.latent = nn.Parameter(latent.clone())
        self._time_range = (float(time_range[0]), float(time_range[1]))
        pose = torch.zeros(skeleton.n_dofs, dtype=latent.dtype) if locked_pose is None else \
            torch.as_tensor(locked_pose, dtype=latent.dtype)
        if pose.shape != (skeleton.n_dofs,):
            raise ValueError(f"locked_pose must have shape ({skeleton.n_dofs},), got {tuple(pose.shape)}")
        self.register_buffer("locked_pose", pose.clone())

    @property
    def time_range(self) -> tuple[float, float]:
        return self._time_range

    def forward(self, t: Tensor) -> Tensor:
        self._check_times(t)
        z = self.latent.expand(*t.shape, self.latent.shape[0])
        h = self.decoder(z, t)
        size = self.n_dofs if self._layout is None else self._layout.size
        if h.shape != (*t.shape, size):
            raise ValueError(f"decoder returned shape {tuple(h.shape)}, expected {(*t.shape, size)} "
                             f"({self.rotations} rotations)")
        if self._layout is not None:
            h = self._layout(h)
        return torch.where(self.skeleton.editable, h, self.locked_pose.to(h.dtype))

    def _check_times(self, t: Tensor) -> None:
        """Warn (:class:`TimeRangeWarning`) when ``t`` leaves :attr:`time_range`, where the
        decoder was not trained and its motion means nothing."""
        if t.numel() == 0:
            return
        extent = _outside(t, *self._time_range)
        if extent is not None:
            warnings.warn(f"DecoderMotion evaluated at t in [{extent[0]:.4g}, {extent[1]:.4g}] s, outside its "
                          f"time_range {self._time_range}: the decoder was not trained there (shorten the "
                          "horizon or give the model a wider time_range)", TimeRangeWarning, stacklevel=3)


def _outside(t: Tensor, lo: float, hi: float) -> tuple[float, float] | None:
    """The extent of ``t`` when some of it lies outside ``[lo, hi]`` (1e-9 s slack), else None;
    None too under ``vmap`` over the times (no values to read there)."""
    try:
        t = t.detach()
        first, last = float(t.min()), float(t.max())
    except RuntimeError:
        return None
    return (first, last) if first < lo - 1e-9 or last > hi + 1e-9 else None


def pullback_metric(model: MotionModel, times: Tensor, *, parameter: str = "latent",
                    dof_weights: Tensor | None = None) -> Tensor:
    """``G = sum_t J(t)^T W J(t)`` ``(P, P)`` for the flattened parameter ``parameter`` of ``model``,
    with ``J(t) = dh(t)/d(parameter)`` at ``times`` ``(T,)`` and ``W = diag(dof_weights)``
    (default: 1 on editable DOFs, 0 on locked ones). Computed with one ``torch.func.jacrev``."""
    params = dict(model.named_parameters())
    if parameter not in params:
        raise KeyError(f"model has no parameter {parameter!r}; it has {', '.join(params) or 'none'}")
    value = params[parameter].detach()
    w = model.skeleton.editable.to(value.dtype) if dof_weights is None else torch.as_tensor(dof_weights, dtype=value.dtype)

    def dofs(p: Tensor) -> Tensor:
        return torch.func.functional_call(model, {parameter: p}, (times,))

    J = torch.func.jacrev(dofs)(value).reshape(times.numel(), model.n_dofs, value.numel())
    return torch.einsum("tdp,d,tdq->pq", J, w, J)
