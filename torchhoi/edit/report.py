"""What an edit step reports, and the error an edit that cannot be taken raises."""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ["EditError", "StepReport"]


class EditError(ValueError):
    """An edit that cannot be taken (bad target, conflicting constraints); nothing was changed."""


@dataclass(frozen=True)
class StepReport:
    """What one step did: ``accepted``; the step length ``eps``; the signature ``changed`` on some
    try (and was then avoided or refused); ``residuals`` (max ``|C|`` per constraint after the step);
    ``milliseconds`` the whole step took; ``reason`` when refused."""

    accepted: bool
    eps: float
    tries: int
    residuals: dict[str, float]
    milliseconds: float
    n_rows: int
    reason: str = ""
    signature_changed: bool = False
