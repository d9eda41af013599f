"""Edit constraints: each a small object with a name and a residual ``C(u)`` (zero when it holds).

Residuals are evaluated on a trajectory inside the editor's functional call, so one
``torch.func.jacrev`` over the flat control vector ``u`` gives every constraint's rows at once.

* :class:`BallTarget` / :class:`PartTarget`: a ball's or a body part's position or velocity
  (any subset of axes) at a time: pins it, or, with a moving target, drags it (eq. 6 and 11).
* :class:`BallOnPart`: a ball at a body part at a time (a throw that must land in a hand).
* :class:`Collision`: keep a detected contact (the ``occurrence``-th event of a ball with a
  plane, collider or ball). Floating (eq. 12): the contact must persist, time and place free;
  with ``time`` fixed it also keeps its time (one row ``t_c - time``).
* :class:`~torchhoi.edit.Clearance` (:mod:`.clearance`, inequality): keep a ball at least
  ``distance`` from another ball or a body part (``character``, ``joint``) over ``[start, end]``
  (the paper's juggler hit the other balls and was fixed by hand).
* :class:`FootPlant`: a foot point keeps its horizontal position over a list of times.
* :class:`~torchhoi.edit.EventPlace` (:mod:`.event_place`): where an event happens (the ball
  lands at (x, z), hits a paddle at a point); the event persists, its time floats.

Each constraint serialises to a plain ``spec()`` dict (sessions) and back with
:func:`~torchhoi.edit.specs.from_spec` (:mod:`.specs`: the registry of types by name).

Vocabulary: a point fixed to a joint is given by ``character``, ``joint`` and ``part_offset`` (in
the joint's frame) everywhere; ``BallOnPart.separation`` is the ball's world-frame offset from
that point. The names before this vocabulary (``BallState``, ``PartState``, ``offset`` for the
part point, ``BallOnPart.offset`` for the separation, ``Collision(event_kind=)``,
``Clearance(other="character:joint")``) still work for one release, with a ``DeprecationWarning``;
:func:`from_spec` reads session specs written with them without one.
"""
from __future__ import annotations

import warnings
from dataclasses import InitVar, asdict, dataclass, field
from typing import TYPE_CHECKING, ClassVar

import torch
from torch import Tensor

from ..motion import BodyPart
from .specs import _LEGACY_TYPES, _TYPES, from_spec  # noqa: F401  (from_spec: its old home)

if TYPE_CHECKING:
    from ..sim import Read, Scene, Trajectory
    from ..sim.linear import LinearTrajectory

__all__ = ["Constraint", "BallTarget", "PartTarget", "BallOnPart", "Collision", "FootPlant"]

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


def _deprecated(old: str, new: str) -> None:
    warnings.warn(f"{old} is deprecated; use {new} (the old name goes in the next release)", DeprecationWarning,
                  stacklevel=4)


def _check_state_target(c) -> None:
    """Validate and normalise the ``quantity``, ``time``, ``target`` and ``axes`` of a state constraint."""
    if c.quantity not in ("position", "velocity"):
        raise ValueError(f"quantity must be 'position' or 'velocity', got {c.quantity!r}")
    c.time = _finite([c.time], "time")[0]
    _check_target(c)


def _check_target(c) -> None:
    """Validate and normalise a constraint's ``target``: finite, one value per letter of ``axes``."""
    c.target = _finite(c.target, "target")
    if len(c.target) != len(_axes(c.axes)):
        raise ValueError(f"target needs {len(c.axes)} values for axes {c.axes!r}, got {len(c.target)}")


@dataclass
class Constraint:
    """Base: ``name``; ``residual(traj, scene)`` returns ``C (k,)``; ``inequality`` means ``C <= 0``."""

    name: str
    inequality: ClassVar[bool] = False
    #: ``C = value - target`` row by row (a drag then shifts ``C`` and leaves the rows alone)
    residual_is_value_minus_target: ClassVar[bool] = False
    #: whether :meth:`residual` reads a ball's ``orientation``: the editor's replays integrate
    #: orientations only where some constraint does (True unless a constraint says otherwise, so
    #: that a constraint of one's own reads them as :func:`~torchhoi.sim.simulate` gives them)
    reads_orientations: ClassVar[bool] = True

    def residual(self, traj: Trajectory, scene: Scene) -> Tensor:
        """``C (k,)`` on the trajectory ``traj`` of ``scene`` (zero, or ``<= 0`` for an inequality,
        where the constraint holds), differentiable in the scene's parameters."""
        raise NotImplementedError

    def linearize(self, lin: LinearTrajectory) -> tuple[Tensor, Tensor]:
        """``(C (k,), dC/du (k, n_u))`` on the closed-form path's trajectory (the editor's fast
        rows); a constraint without it is served by ``jacrev`` through the replay."""
        raise NotImplementedError

    def required_event(self) -> tuple[str, str, str, int] | None:
        """``(kind, ball, other, occurrence)`` that must stay in the story, if any."""
        return None

    def reads(self, scene: Scene) -> list[Read]:
        """The states :meth:`residual` reads (:class:`~torchhoi.sim.Read`), which the editor
        evaluates for all its constraints at once (:meth:`~torchhoi.sim.Trajectory.reading`);
        a read left out is evaluated by the residual itself (the same value, one pass more)."""
        return []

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
        """The constraint as a plain dict (``type`` and its fields): what sessions store;
        :func:`from_spec` builds it again."""
        return {"type": type(self).__name__, **asdict(self)}


@dataclass
class BallTarget(Constraint):
    """``state(ball, time).<quantity>[axes] = target``; ``quantity`` is position or velocity
    (m, m/s; ``axes`` any letters of ``"xyz"``, ``target`` one value per axis).

    >>> BallTarget("land", ball="b1", time=1.2, target=[0.3, 0.9], axes="xz").spec()["type"]
    'BallTarget'
    """

    reads_orientations: ClassVar[bool] = False

    residual_is_value_minus_target: ClassVar[bool] = True

    ball: str = ""
    time: float = 0.0
    target: list[float] = field(default_factory=list)
    quantity: str = "position"
    axes: str = "xyz"

    def __post_init__(self) -> None:
        _check_state_target(self)

    def current(self, traj: Trajectory, scene: Scene) -> Tensor:
        """The constrained value now ``(len(axes),)``."""
        state = traj.state(self.ball, torch.tensor(self.time, dtype=D))
        return getattr(state, self.quantity)[_axes(self.axes)]

    def reads(self, scene: Scene) -> list[Read]:
        """The ball's state at ``time``."""
        return [_read(self.time, ball=self.ball)]

    def residual(self, traj: Trajectory, scene: Scene) -> Tensor:
        """``current - target``."""
        return self.current(traj, scene) - torch.tensor(self.target, dtype=D)

    def linearize(self, lin: LinearTrajectory) -> tuple[Tensor, Tensor]:
        """``(C, dC/du)`` on a :class:`~torchhoi.sim.linear.LinearTrajectory` (the fast path)."""
        return _pick(lin.ball_state(self.ball, [self.time]), self.quantity, self.axes, self.target)


def _point(c: Constraint, scene: Scene) -> BodyPart:
    """A constraint's point on a body: its ``character``'s ``joint`` at ``part_offset``."""
    if c.character not in scene.characters:
        raise KeyError(f"no character {c.character!r}; characters: {', '.join(scene.characters)}")
    return BodyPart.on(scene.characters[c.character], c.joint, c.part_offset)


def _read(times, *, ball: str | None = None, part: BodyPart | None = None) -> Read:
    """The read of a state at ``times`` (a float: a scalar time, a list, or the tensor of times),
    as the residuals pass them."""
    from ..sim import Read
    return Read.at(torch.as_tensor(times, dtype=D), ball=ball, part=part)


def _pick(state, quantity: str, axes: str, target) -> tuple[Tensor, Tensor]:
    value, d = (state.position, state.d_position) if quantity == "position" else (state.velocity, state.d_velocity)
    idx = _axes(axes)
    return value[0, idx] - torch.tensor(target, dtype=D), d[0, idx]


@dataclass
class PartTarget(Constraint):
    """A body-part point (``character``'s ``joint`` at ``part_offset`` in the joint's frame, m) at
    ``time``: its ``quantity`` (position or velocity) on ``axes`` equals ``target``.

    >>> PartTarget("grab", character="juggler", joint="RightHand", time=0.8, target=[0.2, 1.1, 0.3]).axes
    'xyz'
    """

    reads_orientations: ClassVar[bool] = False

    residual_is_value_minus_target: ClassVar[bool] = True

    character: str = ""
    joint: str = ""
    part_offset: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    time: float = 0.0
    target: list[float] = field(default_factory=list)
    quantity: str = "position"
    axes: str = "xyz"
    offset: InitVar[list[float] | None] = None  # deprecated: part_offset

    def __post_init__(self, offset: list[float] | None) -> None:
        if offset is not None:
            _deprecated(f"{type(self).__name__}(offset=...)", "part_offset=...")
            self.part_offset = offset
        self.part_offset = _finite(self.part_offset, "part_offset")
        _check_state_target(self)

    def part(self, scene: Scene) -> BodyPart:
        """The constrained point as a :class:`~torchhoi.motion.BodyPart` of ``scene``."""
        return _point(self, scene)

    def current(self, traj: Trajectory, scene: Scene) -> Tensor:
        """The constrained value now ``(len(axes),)``."""
        state = traj.part_state(self.part(scene), torch.tensor(self.time, dtype=D))
        value = state.position if self.quantity == "position" else state.velocity
        return value[_axes(self.axes)]

    def reads(self, scene: Scene) -> list[Read]:
        """The part's state at ``time``."""
        return [_read(self.time, part=self.part(scene))]

    def residual(self, traj: Trajectory, scene: Scene) -> Tensor:
        """``current - target``."""
        return self.current(traj, scene) - torch.tensor(self.target, dtype=D)

    def linearize(self, lin: LinearTrajectory) -> tuple[Tensor, Tensor]:
        """``(C, dC/du)`` on the fast path."""
        return _pick(lin.part_state(self.character, self.joint, self.part_offset, [self.time]), self.quantity,
                     self.axes, self.target)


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
    """The ball sits on a body part at ``time``: its centre is at the part point (``character``'s
    ``joint`` at ``part_offset``, joint frame) plus the world-frame ``separation`` (m; e.g.
    ``(0, r_ball + r_hand, 0)``: resting on a palm). Both may move: it couples the ball's flight
    and the character's motion (a throw that must land in the other hand).

    >>> BallOnPart("land", ball="b1", character="juggler", joint="LeftHand", time=1.0).separation
    [0.0, 0.0, 0.0]
    """

    reads_orientations: ClassVar[bool] = False

    ball: str = ""
    character: str = ""
    joint: str = ""
    part_offset: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    time: float = 0.0
    separation: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    offset: InitVar[list[float] | None] = None  # deprecated: separation

    def __post_init__(self, offset: list[float] | None) -> None:
        if offset is not None:
            _deprecated("BallOnPart(offset=...)", "separation=...")
            self.separation = offset
        self.time = _finite([self.time], "time")[0]
        self.part_offset = _finite(self.part_offset, "part_offset")
        self.separation = _finite(self.separation, "separation")

    def residual(self, traj: Trajectory, scene: Scene) -> Tensor:
        """``x_ball(time) - x_part(time) - separation`` ``(3,)``."""
        t = torch.tensor(self.time, dtype=D)
        return (traj.state(self.ball, t).position - traj.part_state(_point(self, scene), t).position
                - torch.tensor(self.separation, dtype=D))

    def reads(self, scene: Scene) -> list[Read]:
        """The ball's and the part's states at ``time``."""
        return [_read(self.time, ball=self.ball), _read(self.time, part=_point(self, scene))]

    def linearize(self, lin: LinearTrajectory) -> tuple[Tensor, Tensor]:
        """``(C, dC/du)`` on the fast path."""
        b = lin.ball_state(self.ball, [self.time])
        p = lin.part_state(self.character, self.joint, self.part_offset, [self.time])
        return b.position[0] - p.position[0] - torch.tensor(self.separation, dtype=D), b.d_position[0] - p.d_position[0]


@dataclass
class Collision(Constraint):
    """Keep the ``occurrence``-th event of ``kind`` (``"collider"``, ``"plane"``, ``"ball"``,
    ``"catch"``, ``"release"``) of ``ball`` with ``other``; ``time`` (s) also fixes its time.

    >>> Collision("keep", ball="b1", other="rhand", kind="collider").required_event()
    ('collider', 'b1', 'rhand', 0)
    """

    reads_orientations: ClassVar[bool] = False

    ball: str = ""
    other: str = ""
    occurrence: int = 0
    kind: str = "collider"
    time: float | None = None
    event_kind: InitVar[str | None] = None  # deprecated: kind

    def __post_init__(self, event_kind: str | None) -> None:
        if event_kind is not None:
            _deprecated("Collision(event_kind=...)", "kind=...")
            self.kind = event_kind

    def required_event(self) -> tuple[str, str, str, int]:
        """``(kind, ball, other, occurrence)``: the event that must stay in the story."""
        return (self.kind, self.ball, self.other, self.occurrence)

    def residual(self, traj: Trajectory, scene: Scene) -> Tensor:
        """No rows (the event must persist), or ``(t_c - time,)`` with a fixed time."""
        e = _event(traj, self.kind, self.ball, self.other, self.occurrence)
        if self.time is None:
            return torch.zeros(0, dtype=D)  # floating: no rows; the event itself must persist
        return (e.time - self.time).reshape(1)

    def linearize(self, lin: LinearTrajectory) -> tuple[Tensor, Tensor]:
        """``(C, dC/du)`` on the fast path (the event time's implicit-function row)."""
        t, dt = lin.event_time(self.kind, self.ball, self.other, self.occurrence)
        if self.time is None:
            return torch.zeros(0, dtype=D), dt.new_zeros(0, dt.shape[-1])
        return (t - self.time).reshape(1), dt[None]


@dataclass
class FootPlant(Constraint):
    """A foot point (``character``'s ``joint`` at ``part_offset``, joint frame) keeps the horizontal
    position ``target`` (x, z; m) at every time in ``times`` (s).

    >>> FootPlant("plant", character="juggler", joint="LeftFoot", times=[0.2, 0.4], target=[0.1, 0.0]).target
    [0.1, 0.0]
    """

    reads_orientations: ClassVar[bool] = False

    character: str = ""
    joint: str = ""
    part_offset: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    times: list[float] = field(default_factory=list)
    target: list[float] = field(default_factory=list)
    offset: InitVar[list[float] | None] = None  # deprecated: part_offset

    def __post_init__(self, offset: list[float] | None) -> None:
        if offset is not None:
            _deprecated("FootPlant(offset=...)", "part_offset=...")
            self.part_offset = offset
        self.part_offset = _finite(self.part_offset, "part_offset")
        self.times = _finite(self.times, "times")
        self.target = _finite(self.target, "target")
        if not self.times or len(self.target) != 2:
            raise ValueError("a foot plant needs times and a horizontal target (x, z)")

    def residual(self, traj: Trajectory, scene: Scene) -> Tensor:
        """The foot's horizontal miss at each time, flattened ``(2 * len(times),)``."""
        p = traj.part_state(_point(self, scene), torch.tensor(self.times, dtype=D)).position[:, [0, 2]]
        return (p - torch.tensor(self.target, dtype=D)).reshape(-1)

    def reads(self, scene: Scene) -> list[Read]:
        """The foot point's state at ``times``."""
        return [_read(self.times, part=_point(self, scene))]

    def linearize(self, lin: LinearTrajectory) -> tuple[Tensor, Tensor]:
        """``(C, dC/du)`` on the fast path."""
        s = lin.part_state(self.character, self.joint, self.part_offset, self.times)
        return ((s.position[:, [0, 2]] - torch.tensor(self.target, dtype=D)).reshape(-1),
                s.d_position[:, [0, 2]].reshape(-1, s.d_position.shape[-1]))


_TYPES.update({c.__name__: c for c in (BallTarget, PartTarget, BallOnPart, Collision, FootPlant)})


def __getattr__(name: str):
    """The constraint names before the vocabulary, for one release (with a DeprecationWarning)."""
    if name in _LEGACY_TYPES:
        warnings.warn(f"torchhoi.edit.{name} is deprecated; use {_LEGACY_TYPES[name]} (the old name goes in the "
                      "next release)", DeprecationWarning, stacklevel=2)
        return _TYPES[_LEGACY_TYPES[name]]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
