"""The closed-form path's records: its segments, the state jets it hands constraints, the
control layout, and what it does not model (:class:`Unsupported`)."""
from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from ..._functional import submodule_at
from ...motion import BodyPart
from ..detect import SegmentKind

__all__ = ["StateJet", "Unsupported", "control_columns"]

D = torch.float64


class Unsupported(Exception):
    """The scene needs something the closed-form path does not model (the reason is the message)."""


class StateJet(NamedTuple):
    """Positions and velocities ``(T, 3)`` and their Jacobians ``(T, 3, n_u)``."""

    position: Tensor
    d_position: Tensor
    velocity: Tensor
    d_velocity: Tensor


def control_columns(scene) -> tuple[dict[str, slice], int]:
    """``{parameter name: slice of u}`` for the scene's control parameters, and ``len(u)``."""
    columns = scene.control_slices()
    return columns, max((sl.stop for sl in columns.values()), default=0)


class _Seg(NamedTuple):
    kind: SegmentKind
    t0: Tensor
    dt0: Tensor
    x0: Tensor
    dx0: Tensor
    v0: Tensor
    dv0: Tensor
    a: Tensor
    point: BodyPart | None = None
    offset: Tensor | None = None
    d_offset: Tensor | None = None


_LEVI = torch.zeros(3, 3, 3, dtype=D)
for _i, _j, _k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
    _LEVI[_i, _j, _k], _LEVI[_i, _k, _j] = -1.0, 1.0  # _skew(b)[i, j] = -eps_ijk b_k


_PLACEHOLDERS: dict[int, StateJet] = {}


def _skew(b: Tensor) -> Tensor:
    """``[b]_x`` ``(..., 3, 3)`` in one op (``_skew(b) @ c == b x c``)."""
    if b.dim() == 1:
        return _LEVI @ b  # (3 us; the batched form below costs 9 on a single vector)
    return (_LEVI @ b[..., None, :, None]).squeeze(-1)


class _ParameterLookup:
    """``scene``'s parameters by name, looked up by path on first use (a walk over all modules,
    ``named_parameters()``, costs more than the few look-ups a story makes)."""

    def __init__(self, scene) -> None:
        self.scene = scene
        self.found: dict[str, Tensor] = {}

    def __getitem__(self, name: str) -> Tensor:
        hit = self.found.get(name)
        if hit is None:
            module, _, attribute = name.rpartition(".")
            try:  # an attribute (not get_parameter: inside a functional call it is a plain tensor)
                owner = submodule_at(self.scene, module.split(".") if module else ())
                hit = self.found[name] = getattr(owner, attribute)
            except (KeyError, AttributeError):
                raise KeyError(name) from None
        return hit
