"""The detected story's records: :class:`DetectedEvent` and the rules that order events."""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ["DetectedEvent"]

# Differences for refine()'s Taylor expansions on a small step: releases sit on spline knots, where
# the jerk jumps; a 1e-5 s central difference there is 1e-2 m/s^2 off, a 1e-7 s one 1e-4 (roundoff 1e-8).
_REFINE_STEP = 1e-7
_KIND_RANK = {"release": 0, "plane": 1, "collider": 2, "catch": 2, "ball": 3}
_TIME_TIE = 1e-12
_INSIDE = 1e-4  # m: a flight this deep inside a collider is a contact that was missed


@dataclass(frozen=True)
class DetectedEvent:
    """One event of pass 1: ``kind`` is ``plane``, ``collider``, ``ball``, ``catch``, ``release``
    or ``rest`` (a ball that starts at rest on a plane); ``other`` names the plane, collider,
    other ball, or (catch/release) the grasp."""

    time: float
    kind: str
    ball: str
    other: str
    rests: bool = False
    simultaneous: bool = False

    def at(self, time: float) -> "DetectedEvent":
        """The same event at another ``time`` (``dataclasses.replace`` costs ~2x: a story's
        events are moved every edit step)."""
        return DetectedEvent(time, self.kind, self.ball, self.other, self.rests, self.simultaneous)
