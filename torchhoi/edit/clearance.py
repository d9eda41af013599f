"""The clearance constraint (inequality): a ball at least ``distance`` from another ball or from a
body part over a time window, at evenly spaced sample times::

    C_k = distance - |x_ball(t_k) - x_other(t_k)| <= 0,    t_k in [start, end]

(the paper's juggler hit the other balls, which its authors fixed by hand). On the closed-form
path its rows are the gap's direction ``n_k`` times each side's position rows."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar

import torch
from torch import Tensor

from .constraints import _TYPES, D, Constraint, _deprecated, _finite, _point, _read

if TYPE_CHECKING:
    from ..sim import Read, Scene, Trajectory
    from ..sim.linear import LinearTrajectory

__all__ = ["Clearance"]


@dataclass
class Clearance(Constraint):
    """``distance - |x_ball(t) - x_other(t)| <= 0`` at ``samples`` times in ``[start, end]`` (s, m):
    the other is the ball ``other``, or the body part ``character``'s ``joint`` (at
    ``part_offset``, joint frame) with ``other`` left empty.

    >>> Clearance("apart", ball="b1", other="b2", start=0.5, end=1.5, distance=0.1).samples
    16
    >>> Clearance("duck", ball="b1", character="juggler", joint="Head", start=0.5, end=1.5, distance=0.2).other
    ''
    """

    reads_orientations: ClassVar[bool] = False

    ball: str = ""
    other: str = ""
    start: float = 0.0
    end: float = 0.0
    distance: float = 0.0
    samples: int = 16
    character: str = ""
    joint: str = ""
    part_offset: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    inequality: ClassVar[bool] = True

    def __post_init__(self) -> None:
        if ":" in self.other and not self.character:
            _deprecated(f"Clearance(other={self.other!r})", "Clearance(character=..., joint=...)")
            self.character, self.joint = self.other.split(":", 1)
            self.other = ""
        if bool(self.other) == bool(self.character or self.joint):
            raise ValueError("clearance needs either another ball (other=) or a body part (character=, joint=)")
        if self.character and not self.joint:
            raise ValueError("a clearance from a body part needs its joint")
        self.part_offset = _finite(self.part_offset, "part_offset")
        if not self.end > self.start or not self.distance > 0 or self.samples < 2:
            raise ValueError("clearance needs end > start, distance > 0 and samples >= 2")

    def residual(self, traj: Trajectory, scene: Scene) -> Tensor:
        """``distance - gap`` at each sample time ``(samples,)`` (``<= 0`` where it holds)."""
        t = self._times()
        x = traj.state(self.ball, t).position
        if self.character:
            y = traj.part_state(_point(self, scene), t).position
        else:
            y = traj.state(self.other, t).position
        return self.distance - torch.linalg.vector_norm(x - y, dim=-1)

    def _times(self) -> Tensor:
        return torch.linspace(self.start, self.end, self.samples, dtype=D)

    def reads(self, scene: Scene) -> list[Read]:
        """The ball's state and the other ball's or the part's at the sample times."""
        t = self._times()
        return [_read(t, ball=self.ball), _read(t, part=_point(self, scene)) if self.character else _read(t, ball=self.other)]

    def linearize(self, lin: LinearTrajectory) -> tuple[Tensor, Tensor]:
        """``(C, dC/du)`` on the fast path."""
        t = self._times().tolist()
        # the gap's rows n . (dx_a - dx_b) straight from each segment (the balls' full
        # (T, 3, n_u) Jacobians were most of this constraint's cost)
        a, a_rows = lin.ball_positions(self.ball, t)
        if self.character:
            part = lin.part_state(self.character, self.joint, self.part_offset, t)
            b = part.position

            def b_rows(N: Tensor) -> Tensor:
                return torch.einsum("tc,tcu->tu", N, part.d_position)
        else:
            b, b_rows = lin.ball_positions(self.other, t)
        y = a - b
        dist = torch.linalg.vector_norm(y, dim=-1)
        n = y / dist[:, None]
        return self.distance - dist, b_rows(n) - a_rows(n)


_TYPES["Clearance"] = Clearance  # sessions store it by name (specs.from_spec)
