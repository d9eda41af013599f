"""The detected story's records: :class:`EventKind`, :class:`DetectedEvent` and the rules that
order events."""
from __future__ import annotations

import enum
from dataclasses import dataclass

__all__ = ["DetectedEvent", "EventKind", "SegmentKind", "SimulationError", "story_levels"]


class SimulationError(RuntimeError):
    """The scene's motion is one the simulator does not model, said with where and why: a ball
    coming to rest on a moving part or on another ball (impacts ever faster: Zeno), or more
    events than ``max_events``. (Input that cannot be simulated at all, such as a ball starting
    inside a plane, is a ``ValueError``.) The editor takes a trial step that ends here as refused."""


class EventKind(str, enum.Enum):
    """What an event is. A ``str`` enum: ``EventKind.PLANE == "plane"``, and it prints, formats
    and serialises as its value, so stories written as strings (sessions, CSV) read back alike."""

    RELEASE = "release"    #: a grasp lets its ball go (``other``: the grasp)
    PLANE = "plane"        #: a bounce off a plane (``other``: the plane)
    COLLIDER = "collider"  #: an impact on a collider riding on a body part or prop
    CATCH = "catch"        #: a grasp catches its ball at a contact with its collider (``other``: the grasp)
    BALL = "ball"          #: two balls meet (``other``: the second ball)
    REST = "rest"          #: a ball starts at rest on planes (``other``: the first, ``rest_on``: all)

    def __str__(self) -> str:
        return self.value


class SegmentKind(str, enum.Enum):
    """What a ball does between two of its events (a ``str`` enum, as :class:`EventKind`)."""

    FREE = "free"  #: in flight: ballistic, or an ODE flight with air forces
    REST = "rest"  #: resting on planes, sliding along them (:mod:`~torchhoi.sim.contact.rest`)
    HELD = "held"  #: riding on a grasping body part

    def __str__(self) -> str:
        return self.value


# Differences for refine()'s Taylor expansions on a small step: releases sit on spline knots, where
# the jerk jumps; a 1e-5 s central difference there is 1e-2 m/s^2 off, a 1e-7 s one 1e-4 (roundoff 1e-8).
_REFINE_STEP = 1e-7
#: the order of events at the same time (then ball, then other)
_KIND_RANK = {EventKind.RELEASE: 0, EventKind.PLANE: 1, EventKind.COLLIDER: 2, EventKind.CATCH: 2, EventKind.BALL: 3}
_TIME_TIE = 1e-12
_INSIDE = 1e-4  # m: a flight this deep inside a collider is a contact that was missed


@dataclass(frozen=True)
class DetectedEvent:
    """One event of pass 1: its ``time`` (s), ``kind`` (:class:`EventKind`; a string naming one is
    taken), ``ball``, and ``other``: the plane, collider, other ball, or (catch, release) the
    grasp; ``rest_on``: the planes the ball rests on after the event (:mod:`~torchhoi.sim.contact.rest`;
    ``True`` is taken for ``(other,)``: a bounce that comes to rest on its plane),
    ``other_rest_on`` the same for the second ball of a ball-ball impact; ``simultaneous``: tied
    in time with a neighbour."""

    time: float
    kind: EventKind
    ball: str
    other: str
    rest_on: tuple[str, ...] = ()
    simultaneous: bool = False
    other_rest_on: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.kind.__class__ is not EventKind:
            try:
                object.__setattr__(self, "kind", EventKind(self.kind))
            except ValueError:
                raise ValueError(f"unknown event kind {self.kind!r}; kinds: "
                                 f"{', '.join(k.value for k in EventKind)}") from None
        if self.rest_on.__class__ is not tuple:
            object.__setattr__(self, "rest_on", (self.other,) if self.rest_on is True else tuple(self.rest_on or ()))
        if self.other_rest_on.__class__ is not tuple:
            object.__setattr__(self, "other_rest_on", tuple(self.other_rest_on or ()))

    @property
    def rests(self) -> bool:
        """Whether the ball rests on a plane after the event."""
        return bool(self.rest_on)

    @property
    def balls(self) -> tuple[str, ...]:
        """The balls the event changes: both of a ball pair, else its ball."""
        return (self.ball, self.other) if self.kind == EventKind.BALL else (self.ball,)

    def at(self, time: float) -> "DetectedEvent":
        """The same event at another ``time`` (``dataclasses.replace`` costs ~2x: a story's
        events are moved every edit step)."""
        return DetectedEvent(time, self.kind, self.ball, self.other, self.rest_on, self.simultaneous,
                             self.other_rest_on)


def story_levels(events) -> list[list[int]]:
    """The indices of ``events`` (a story) by **level**, each level in story order: an event's
    level is one more than the last level of its balls' earlier events (a ball pair's two balls).
    What an event does depends only on the states its balls' earlier events left (a part's frames
    are fixed beforehand), so a level's events touch different balls and may be taken together:
    the refinement and the closed-form passes do (a 64-ball box's 850 events are 39 levels)."""
    last: dict[str, int] = {}
    levels: list[list[int]] = []
    for i, e in enumerate(events):
        level = 1 + max(last.get(b, -1) for b in e.balls)
        for b in e.balls:
            last[b] = level
        if level == len(levels):
            levels.append([])
        levels[level].append(i)
    return levels
