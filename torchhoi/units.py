"""Length units of motion files, and the check that a skeleton read with a ``scale`` is a person's size.

The library works in metres; a file's lengths are in its own unit, and ``scale`` (metres per file
unit) maps between them: :data:`CMU_UNIT` for the CMU/cgspeed MotionBuilder files,
:data:`CENTIMETRE` for the DAZ ones, :data:`INCH`. :data:`UNITS` names the units exports write
(``"m"``, ``"cm"``, ``"mm"``, ``"in"``; :func:`metres_per` checks a name). :func:`check_height`
warns (:class:`UnitsWarning`) when a skeleton's rest pose after ``scale`` is not 0.5-2.5 m across,
naming the known unit that makes it closest to 1.7 m.
"""
from __future__ import annotations

import math
import warnings
from typing import TYPE_CHECKING

import torch

if TYPE_CHECKING:
    from .skeleton import Skeleton

__all__ = ["CENTIMETRE", "CMU_UNIT", "INCH", "UNITS", "UnitsWarning", "check_height", "metres_per"]

#: Metres per CMU ASF length unit, the unit of the cgspeed MotionBuilder-friendly CMU BVH files:
#: (1 / 0.45) inch.
CMU_UNIT = 0.0254 / 0.45
#: Metres per centimetre (the cgspeed DAZ-friendly files).
CENTIMETRE = 0.01
#: Metres per inch.
INCH = 0.0254
#: metres per file length unit, by the names exports' ``units=`` take
UNITS = {"m": 1.0, "cm": CENTIMETRE, "mm": 0.001, "in": INCH}
#: skeleton sizes (m) that :func:`check_height` accepts without a warning
HEIGHTS = (0.5, 2.5)
# (name, how to pass it, metres per unit): the units a warning may suggest
_SUGGESTIONS = (("metres", "1.0", 1.0), ("centimetres", "CENTIMETRE", CENTIMETRE), ("millimetres", "0.001", 0.001),
                ("inches", "INCH", INCH), ("CMU units", "CMU_UNIT", CMU_UNIT))


class UnitsWarning(UserWarning):
    """A skeleton whose size after ``scale`` is not a person's (a wrong or missing ``scale``)."""


def metres_per(units: str) -> float:
    """Metres per file unit of the unit named ``units`` (a ``ValueError`` naming the known ones)."""
    if units not in UNITS:
        raise ValueError(f"units must be one of {', '.join(UNITS)}, got {units!r}")
    return UNITS[units]


def check_height(skeleton: Skeleton, scale: float, source: str) -> None:
    """Warn (:class:`UnitsWarning`) when the rest pose's extent after ``scale`` (its largest side:
    a standing figure's height, or its arm span in a T-pose) lies outside 0.5-2.5 m, with the
    known unit that would make it closest to 1.7 m."""
    frames = skeleton.forward_kinematics(torch.zeros(skeleton.n_dofs, dtype=torch.float64))
    points = torch.cat([frames.positions, frames.end_site_positions]).detach()
    extent = float((points.max(0).values - points.min(0).values).max())
    if extent == 0.0 or HEIGHTS[0] <= extent <= HEIGHTS[1]:
        return
    file_extent = extent / scale
    name, spelled, best = min(_SUGGESTIONS, key=lambda u: abs(math.log(file_extent * u[2] / 1.7)))
    hint = (f"if the file is in {name}, pass scale={spelled}" + (f" (= {best:g})" if spelled[0].isalpha() else "")
            + f": {file_extent * best:.3g} m") if abs(best - scale) > 1e-12 * best else "check the file's units"
    warnings.warn(f"{source}: the skeleton is {extent:.3g} m tall after scale={scale:g} (expected "
                  f"{HEIGHTS[0]:g}-{HEIGHTS[1]:g} m for a person); {hint}", UnitsWarning, stacklevel=3)
