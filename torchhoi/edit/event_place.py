"""Where an event happens: :class:`EventPlace` puts the ball's centre at the ``occurrence``-th
event of a kind (a landing on a plane, a hit on a bat, a catch) at a target, on any subset of
axes: "the ball lands at (x, z)". The event must stay in the story (as
:class:`~torchhoi.edit.Collision`); its time is free and moves with the edit.

The place is the ball's state at the event time ``t_c``, which depends on the parameters both
directly and through ``t_c`` (its implicit-function derivative ``dt_c = -g_u / g_dot``)::

    x(t_c(u), u),     dx/du = x_u + v(t_c) dt_c/du

On the replay it is the event's ``after.position`` (differentiated through the event's Newton
step); on the closed-form path the state that the event map gives at ``t_c`` with its chained
Jacobian (:meth:`~torchhoi.sim.linear.LinearTrajectory.event_position`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar

import torch
from torch import Tensor

from ..sim.detect import EventKind
from .constraints import _TYPES, D, Constraint, _axes, _check_target, _event

if TYPE_CHECKING:
    from ..sim import Scene, Trajectory
    from ..sim.linear import LinearTrajectory

__all__ = ["EventPlace"]


@dataclass
class EventPlace(Constraint):
    """The ball's centre at the ``occurrence``-th ``kind`` event of ``ball`` with ``other`` is at
    ``target`` on ``axes`` (m; one value per axis). The event must persist; its time is free.

    >>> EventPlace("land", ball="b1", other="floor", kind="plane", target=[1.5, 0.2], axes="xz").required_event()
    ('plane', 'b1', 'floor', 0)
    """

    reads_orientations: ClassVar[bool] = False

    residual_is_value_minus_target: ClassVar[bool] = True

    ball: str = ""
    other: str = ""
    kind: str = "plane"
    occurrence: int = 0
    target: list[float] = field(default_factory=list)
    axes: str = "xyz"

    def __post_init__(self) -> None:
        kinds = [str(k) for k in EventKind]
        if str(self.kind) not in kinds:
            raise ValueError(f"kind must be one of {', '.join(kinds)}, got {self.kind!r}")
        self.kind = str(self.kind)
        if int(self.occurrence) != self.occurrence or self.occurrence < 0:
            raise ValueError(f"occurrence must be an integer >= 0, got {self.occurrence!r}")
        _check_target(self)

    def required_event(self) -> tuple[str, str, str, int]:
        """``(kind, ball, other, occurrence)``: the event that must stay in the story."""
        return (self.kind, self.ball, self.other, self.occurrence)

    def current(self, traj: Trajectory, scene: Scene) -> Tensor:
        """Where the event happens now ``(len(axes),)``."""
        return _event(traj, self.kind, self.ball, self.other, self.occurrence).after.position[_axes(self.axes)]

    def residual(self, traj: Trajectory, scene: Scene) -> Tensor:
        """``current - target``."""
        return self.current(traj, scene) - torch.tensor(self.target, dtype=D)

    def linearize(self, lin: LinearTrajectory) -> tuple[Tensor, Tensor]:
        """``(C, dC/du)`` on the fast path: the event's place and its chained Jacobian."""
        x, dx = lin.event_position(self.kind, self.ball, self.other, self.occurrence)
        idx = _axes(self.axes)
        return x[idx] - torch.tensor(self.target, dtype=D), dx[idx]


_TYPES["EventPlace"] = EventPlace  # sessions store it by name (constraints.from_spec)
