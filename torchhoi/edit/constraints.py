"""Edit constraints: each a small object with a name and a residual ``C(u)`` (zero when it holds).

Residuals are evaluated on a trajectory inside the editor's functional call, so one
``torch.func.jacrev`` over the flat control vector ``u`` gives every constraint's rows at once.

* :class:`BallState` / :class:`PartState`: a ball's or a body part's position or velocity
  (any subset of axes) at a time: pins it, or, with a moving target, drags it (eq. 6 and 11).
* :class:`BallOnPart`: a ball at a body part at a time (a throw that must land in a hand).
* :class:`Collision`: keep a detected contact (the ``occurrence``-th event of a ball with a
  plane, collider or ball). Floating (eq. 12): the contact must persist, time and place free;
  with ``time`` fixed it also keeps its time (one row ``t_c - time``).
* :class:`Clearance` (inequality): keep a ball at least ``distance`` from another ball or a body
  part over ``[start, end]`` (the paper's juggler hit the other balls and was fixed by hand).
* :class:`FootPlant`: a foot point keeps its horizontal position over a list of times.

Each constraint serialises to a plain ``spec()`` dict (sessions) and back with :func:`from_spec`.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import ClassVar

import torch
from torch import Tensor

from ..motion import BodyPart

__all__ = ["Constraint", "BallState", "PartState", "BallOnPart", "Collision", "Clearance", "FootPlant", "from_spec"]

D = torch.float64
_AXES = {"x": 0, "y": 1, "z": 2}


def _axes(axes: str) -> list[int]:
    if not axes or any(a not in _AXES for a in axes):
        raise ValueError(f"axes must be letters of 'xyz', got {axes!r}")
    return [_AXES[a] for a in axes]


def _finite(values, what: str) -> list[float]:
    out = [float(v) for v in torch.as_tensor(values, dtype=D).reshape(-1).tolist()]
    if not all(torch.isfinite(torch.tensor(out, dtype=D)).tolist()):
        raise ValueError(f"{what} must be finite, got {out}")
    return out


def _check_state_target(c) -> None:
    """Validate and normalise the ``quantity``, ``time``, ``target`` and ``axes`` of a state constraint."""
    if c.quantity not in ("position", "velocity"):
        raise ValueError(f"quantity must be 'position' or 'velocity', got {c.quantity!r}")
    c.time = _finite([c.time], "time")[0]
    c.target = _finite(c.target, "target")
    if len(c.target) != len(_axes(c.axes)):
        raise ValueError(f"target needs {len(c.axes)} values for axes {c.axes!r}, got {len(c.target)}")


@dataclass
class Constraint:
    """Base: ``name``; ``residual(traj, scene)`` returns ``C (k,)``; ``inequality`` means ``C <= 0``."""

    name: str
    kind: ClassVar[str] = "constraint"
    inequality: ClassVar[bool] = False
    #: ``C = value - target`` row by row (a drag then shifts ``C`` and leaves the rows alone)
    residual_is_value_minus_target: ClassVar[bool] = False

    def residual(self, traj, scene) -> Tensor:
        raise NotImplementedError

    def required_event(self) -> tuple[str, str, str, int] | None:
        """``(kind, ball, other, occurrence)`` that must stay in the story, if any."""
        return None

    def times_read(self) -> list[float]:
        """The times (s) the constraint evaluates the scene at (the editor checks them against
        its horizon): its ``time`` (where set), ``times``, or ``start`` and ``end``."""
        out = []
        for name in ("time", "start", "end"):
            value = getattr(self, name, None)
            if value is not None:
                out.append(float(value))
        return out + [float(t) for t in getattr(self, "times", None) or []]

    def spec(self) -> dict:
        return {"type": type(self).__name__, **asdict(self)}


@dataclass
class BallState(Constraint):
    """``state(ball, time).<quantity>[axes] = target``; ``quantity`` is position or velocity."""

    residual_is_value_minus_target: ClassVar[bool] = True

    ball: str = ""
    time: float = 0.0
    target: list[float] = field(default_factory=list)
    quantity: str = "position"
    axes: str = "xyz"

    def __post_init__(self) -> None:
        _check_state_target(self)

    def current(self, traj, scene) -> Tensor:
        state = traj.state(self.ball, torch.tensor(self.time, dtype=D))
        return getattr(state, self.quantity)[_axes(self.axes)]

    def residual(self, traj, scene) -> Tensor:
        return self.current(traj, scene) - torch.tensor(self.target, dtype=D)

    def linearize(self, lin) -> tuple[Tensor, Tensor]:
        """``(C, dC/du)`` on a :class:`~torchhoi.sim.linear.LinearTrajectory` (the fast path)."""
        return _pick(lin.ball_state(self.ball, [self.time]), self.quantity, self.axes, self.target)


def _pick(state, quantity: str, axes: str, target) -> tuple[Tensor, Tensor]:
    value, d = (state.position, state.d_position) if quantity == "position" else (state.velocity, state.d_velocity)
    idx = _axes(axes)
    return value[0, idx] - torch.tensor(target, dtype=D), d[0, idx]


@dataclass
class PartState(Constraint):
    """A body-part point (``character``'s ``joint`` at local ``offset``) at ``time``."""

    residual_is_value_minus_target: ClassVar[bool] = True

    character: str = ""
    joint: str = ""
    offset: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    time: float = 0.0
    target: list[float] = field(default_factory=list)
    quantity: str = "position"
    axes: str = "xyz"

    def __post_init__(self) -> None:
        self.offset = _finite(self.offset, "offset")
        _check_state_target(self)

    def part(self, scene) -> BodyPart:
        if self.character not in scene.characters:
            raise KeyError(f"no character {self.character!r}; characters: {', '.join(scene.characters)}")
        return BodyPart.on(scene.characters[self.character], self.joint, self.offset)

    def current(self, traj, scene) -> Tensor:
        state = self.part(scene).state(torch.tensor(self.time, dtype=D))
        value = state.position if self.quantity == "position" else state.linear_velocity
        return value[_axes(self.axes)]

    def residual(self, traj, scene) -> Tensor:
        return self.current(traj, scene) - torch.tensor(self.target, dtype=D)

    def linearize(self, lin) -> tuple[Tensor, Tensor]:
        return _pick(lin.part_state(self.character, self.joint, self.offset, [self.time]), self.quantity, self.axes,
                     self.target)


def _event(traj, kind: str, ball: str, other: str, occurrence: int):
    seen = 0
    for e in traj.events:
        if (e.kind, e.ball, e.other) == (kind, ball, other):
            if seen == occurrence:
                return e
            seen += 1
    raise LookupError(f"the story has no {kind} event #{occurrence} of {ball!r} with {other!r}")


@dataclass
class BallOnPart(Constraint):
    """The ball sits on a body part at ``time``: its centre is at the part point plus a world-frame
    ``offset`` (e.g. ``(0, r_ball + r_hand, 0)``: resting on a palm). Both may move: it couples
    the ball's flight and the character's motion (a throw that must land in the other hand)."""

    ball: str = ""
    character: str = ""
    joint: str = ""
    part_offset: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    time: float = 0.0
    offset: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])

    def __post_init__(self) -> None:
        self.time = _finite([self.time], "time")[0]
        self.part_offset = _finite(self.part_offset, "part_offset")
        self.offset = _finite(self.offset, "offset")

    def residual(self, traj, scene) -> Tensor:
        t = torch.tensor(self.time, dtype=D)
        part = BodyPart.on(scene.characters[self.character], self.joint, self.part_offset)
        return traj.state(self.ball, t).position - part.state(t).position - torch.tensor(self.offset, dtype=D)

    def linearize(self, lin) -> tuple[Tensor, Tensor]:
        b = lin.ball_state(self.ball, [self.time])
        p = lin.part_state(self.character, self.joint, self.part_offset, [self.time])
        return b.position[0] - p.position[0] - torch.tensor(self.offset, dtype=D), b.d_position[0] - p.d_position[0]


@dataclass
class Collision(Constraint):
    """Keep the ``occurrence``-th ``kind`` event of ``ball`` with ``other``; ``time`` fixes its time."""

    ball: str = ""
    other: str = ""
    occurrence: int = 0
    event_kind: str = "collider"
    time: float | None = None

    def required_event(self):
        return (self.event_kind, self.ball, self.other, self.occurrence)

    def residual(self, traj, scene) -> Tensor:
        e = _event(traj, self.event_kind, self.ball, self.other, self.occurrence)
        if self.time is None:
            return torch.zeros(0, dtype=D)  # floating: no rows; the event itself must persist
        return (e.time - self.time).reshape(1)

    def linearize(self, lin) -> tuple[Tensor, Tensor]:
        t, dt = lin.event_time(self.event_kind, self.ball, self.other, self.occurrence)
        if self.time is None:
            return torch.zeros(0, dtype=D), dt.new_zeros(0, dt.shape[-1])
        return (t - self.time).reshape(1), dt[None]


@dataclass
class Clearance(Constraint):
    """``distance - |x_ball(t) - x_other(t)| <= 0`` at ``samples`` times in ``[start, end]``;
    ``other`` is a ball name or ``"character:joint"`` (a body part's joint origin)."""

    ball: str = ""
    other: str = ""
    start: float = 0.0
    end: float = 0.0
    distance: float = 0.0
    samples: int = 16
    inequality: ClassVar[bool] = True

    def __post_init__(self) -> None:
        if not self.end > self.start or not self.distance > 0 or self.samples < 2:
            raise ValueError("clearance needs end > start, distance > 0 and samples >= 2")

    def residual(self, traj, scene) -> Tensor:
        t = torch.linspace(self.start, self.end, self.samples, dtype=D)
        x = traj.state(self.ball, t).position
        if ":" in self.other:
            character, joint = self.other.split(":", 1)
            y = BodyPart.on(scene.characters[character], joint).state(t).position
        else:
            y = traj.state(self.other, t).position
        return self.distance - torch.linalg.vector_norm(x - y, dim=-1)

    def linearize(self, lin) -> tuple[Tensor, Tensor]:
        t = torch.linspace(self.start, self.end, self.samples, dtype=D).tolist()
        # the gap's rows n . (dx_a - dx_b) straight from each segment (the balls' full
        # (T, 3, n_u) Jacobians were most of this constraint's cost)
        a, a_rows = lin.ball_positions(self.ball, t)
        if ":" in self.other:
            character, joint = self.other.split(":", 1)
            part = lin.part_state(character, joint, [0.0, 0.0, 0.0], t)
            b = part.position

            def b_rows(N: Tensor) -> Tensor:
                return torch.einsum("tc,tcu->tu", N, part.d_position)
        else:
            b, b_rows = lin.ball_positions(self.other, t)
        y = a - b
        dist = torch.linalg.vector_norm(y, dim=-1)
        n = y / dist[:, None]
        return self.distance - dist, b_rows(n) - a_rows(n)


@dataclass
class FootPlant(Constraint):
    """A foot point keeps the horizontal position ``target`` (x, z) at every time in ``times``."""

    character: str = ""
    joint: str = ""
    offset: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    times: list[float] = field(default_factory=list)
    target: list[float] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.times = _finite(self.times, "times")
        self.target = _finite(self.target, "target")
        if not self.times or len(self.target) != 2:
            raise ValueError("a foot plant needs times and a horizontal target (x, z)")

    def residual(self, traj, scene) -> Tensor:
        part = BodyPart.on(scene.characters[self.character], self.joint, self.offset)
        p = part.state(torch.tensor(self.times, dtype=D)).position[:, [0, 2]]
        return (p - torch.tensor(self.target, dtype=D)).reshape(-1)

    def linearize(self, lin) -> tuple[Tensor, Tensor]:
        s = lin.part_state(self.character, self.joint, self.offset, self.times)
        return ((s.position[:, [0, 2]] - torch.tensor(self.target, dtype=D)).reshape(-1),
                s.d_position[:, [0, 2]].reshape(-1, s.d_position.shape[-1]))


_TYPES = {c.__name__: c for c in (BallState, PartState, BallOnPart, Collision, Clearance, FootPlant)}


def from_spec(spec: dict) -> Constraint:
    """The constraint a :meth:`Constraint.spec` dict describes."""
    spec = dict(spec)
    kind = spec.pop("type", None)
    if kind not in _TYPES:
        raise ValueError(f"unknown constraint type {kind!r}; known: {', '.join(_TYPES)}")
    return _TYPES[kind](**spec)
