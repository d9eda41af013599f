"""The simulated scene as data: :class:`Story` (an event sequence per ball, what edits compare),
:class:`Trajectory` (the events with their differentiable states, and every ball's state at any
time), :class:`Event` and :class:`BallState`.

A ball's trajectory is a list of segments: ``free`` (ballistic, or an ODE flight with air forces),
``rest`` (sliding on a plane) or ``held`` (riding on a hand: ``x = p + R o``, turning with it);
a state query gathers each time's segment and evaluates every held segment's part in one
forward-kinematics pass per motion (:meth:`Trajectory.states`).

Constraints read states one by one (a catch's ball and hand at its time, a clearance's samples);
each read is a kinematics pass of its own. :meth:`Trajectory.reading` takes the :class:`Read`
records they declare and evaluates them all at once (the union of their times, one pass per
motion for every holding and every read part); inside it, :meth:`Trajectory.states` and
:meth:`Trajectory.part_state` hand those values out, and evaluate anything else as before.
"""
from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import TYPE_CHECKING, Iterable, Iterator, NamedTuple, Sequence

import torch
from torch import Tensor

from .._functional import call_with, current_tensors
from ..motion import BodyPart, BodyPartState
from ..motion.body_part import _point_key
from ..motion.chains import part_states, part_values
from ..rotations import matrix_to_quat, quat_conjugate, quat_integrate, quat_mul
from .contact import held_state
from .detect import DetectedEvent, SegmentKind
from .flight import AirForces, ballistic, ode_flight

if TYPE_CHECKING:
    from .scene import Scene

__all__ = ["BallState", "Event", "EventState", "Read", "Story", "Trajectory"]


class BallState(NamedTuple):
    """``position``, ``velocity`` ``(..., 3)``, ``orientation`` ``(..., 4)`` (w, x, y, z; None on
    a trajectory replayed without orientations), ``spin`` ``(..., 3)``."""

    position: Tensor
    velocity: Tensor
    orientation: Tensor | None
    spin: Tensor


def _detached(x: Tensor | None) -> Tensor | None:
    return None if x is None else x.detach()


class Read(NamedTuple):
    """A state that a constraint reads from a trajectory: ``ball``'s (a name) or ``part``'s (a
    :class:`~torchhoi.motion.BodyPart`) at the times of a tensor, given by its values ``times``
    and its ``shape`` (:meth:`at`): the query :meth:`Trajectory.reading` evaluates in advance.

    >>> Read.at(torch.tensor([0.5, 0.75]), ball="b1")
    Read(times=(0.5, 0.75), shape=(2,), ball='b1', part=None)
    """

    times: tuple[float, ...]
    shape: tuple[int, ...]
    ball: str | None = None
    part: BodyPart | None = None

    @classmethod
    def at(cls, t: Tensor, *, ball: str | None = None, part: BodyPart | None = None) -> "Read":
        """The read of ``ball``'s or ``part``'s state at the times ``t`` (constants, any shape)."""
        if (ball is None) == (part is None):
            raise ValueError("a read names either a ball or a body part")
        return cls(tuple(t.detach().reshape(-1).tolist()), tuple(t.shape), ball, part)


class _Reads(NamedTuple):
    values: dict[tuple, tuple]  # (("ball", name) | ("part", part key)) + (times, shape) -> the state
    grad: bool  # whether they were evaluated with gradients on


class _Segment(NamedTuple):
    kind: SegmentKind
    t0: Tensor
    x0: Tensor
    v0: Tensor
    a: Tensor
    w: Tensor  # spin (world frame), constant over the segment
    q0: Tensor | None  # orientation (w, x, y, z) at the segment's start (None: not integrated)
    point: BodyPart | None = None
    offset: Tensor | None = None
    point_q0: Tensor | None = None  # the holding part's orientation at the segment's start
    forces: AirForces | None = None  # an ODE flight (air forces) instead of the closed form


class EventState(NamedTuple):
    """A ball's ``position`` and ``velocity`` ``(3,)`` (m, m/s) just before or after an event."""

    position: Tensor
    velocity: Tensor


@dataclass(frozen=True, eq=False)
class Event:
    """An event of the differentiable trajectory: ``time`` is a tensor (value = the detected time,
    gradient = the implicit-function derivative); ``before`` / ``after`` are the ball's
    :class:`EventState`; ``other_before`` / ``other_after`` the other ball's for ball-ball impacts
    (``None`` otherwise). ``kind`` is ``"plane"``, ``"collider"``, ``"ball"``, ``"catch"``,
    ``"release"`` or ``"rest"``; ``other`` names the plane, collider, ball or grasp."""

    time: Tensor
    kind: str
    ball: str
    other: str
    before: EventState
    after: EventState
    rests: bool = False
    simultaneous: bool = False
    other_after: EventState | None = None
    other_before: EventState | None = None

    def __post_init__(self) -> None:  # (states given as plain pairs become records)
        for name in ("before", "after", "other_before", "other_after"):
            value = getattr(self, name)
            if value is not None and not isinstance(value, EventState):
                object.__setattr__(self, name, EventState(*value))


class Story:
    """An event sequence up to a horizon, per ball: what edits compare before and after a step
    (:class:`Trajectory` is one; the fast edit path builds these from detection alone)."""

    def __init__(self, balls: Iterable[str], detected: list[DetectedEvent], t_end: float) -> None:
        self.balls = list(balls)
        self.detected = detected
        self.t_end = t_end

    @property
    def signature(self) -> tuple[tuple[str, str, str], ...]:
        """The contact sequence ``((kind, ball, other), ...)``: edits compare it before and after."""
        return tuple((e.kind, e.ball, e.other) for e in self.detected)

    @property
    def story(self) -> tuple[tuple[str, tuple[tuple[str, str], ...]], ...]:
        """Each ball's own event sequence ``((ball, ((kind, other), ...)), ...)``: the signature up
        to the interleaving of independent balls' events (a ball-ball impact is in both). Two
        trajectories with the same story differ by a smooth change of ``u``; the editor compares it."""
        return self.story_until(float("inf"))

    def story_until(self, t: float) -> tuple[tuple[str, tuple[tuple[str, str], ...]], ...]:
        """:attr:`story` of the events before time ``t``."""
        return tuple((b, tuple((k, o) for k, o, _ in seq)) for b, seq in self.timed_story(t).items())

    def timed_story(self, t: float = float("inf")) -> dict[str, list[tuple[str, str, float]]]:
        """Per ball, its events ``(kind, other, time)`` before ``t``."""
        per_ball: dict[str, list[tuple[str, str, float]]] = {b: [] for b in self.balls}
        for e in (e for e in self.detected if e.time < t):
            per_ball[e.ball].append((e.kind, e.other, e.time))
            if e.kind == "ball":
                per_ball[e.other].append(("ball", e.ball, e.time))
        return per_ball

    def same_story(self, other: "Story", *, tail: float = 0.0) -> bool:
        """Whether ``other`` tells the same story: per ball the same events in the same order,
        except events within ``tail`` seconds of the horizon, which may come and go."""
        return self.difference(other, tail=tail) is None

    def difference(self, other: "Story", *, tail: float = 0.0) -> str | None:
        """How ``other``'s story first differs from this one (``None``: the same story, as
        :meth:`same_story` reads it), in words a user can act on, e.g. ``"b1: a collider event
        with lhand at 0.7512 s that the story does not have"``."""
        cut = self.t_end - tail
        mine, theirs = self.timed_story(), other.timed_story()
        if set(mine) != set(theirs):
            return f"the balls differ: {sorted(mine)} against {sorted(theirs)}"
        for ball in mine:
            a, b = mine[ball], theirs[ball]
            n = min(len(a), len(b))
            for x, y in zip(a[:n], b[:n]):
                if x[:2] != y[:2]:
                    return (f"{ball}: a {y[0]} event with {y[1]} at {y[2]:.4f} s where the story has a {x[0]} "
                            f"event with {x[1]} at {x[2]:.4f} s")
            for kind, who, t in b[n:]:
                if t < cut:
                    return f"{ball}: a {kind} event with {who} at {t:.4f} s that the story does not have"
            for kind, who, t in a[n:]:
                if t < cut:
                    return f"{ball}: its {kind} event with {who} at {t:.4f} s is lost"
        return None


class Trajectory(Story):
    """The simulated scene: events in time order and the state of every ball at any time.

    >>> import torchhoi
    >>> scene = torchhoi.Scene()
    >>> _ = scene.add_ball("ball", torchhoi.Ball([0.0, 1.0, 0.0], [0.3, 0.0, 0.0]))
    >>> state = torchhoi.simulate(scene, 1.0).state("ball", 0.2)     # a BallState at t = 0.2 s
    >>> [round(v, 4) for v in state.position.tolist()], state.spin.shape
    ([0.06, 0.8038, 0.0], torch.Size([3]))
    """

    def __init__(self, scene: Scene, events: list[Event], segments: dict[str, list[_Segment]], detected: list[DetectedEvent],
                 t_end: float, *, orientations: bool = True) -> None:
        super().__init__(segments, detected, t_end)
        self.scene = scene
        #: whether the balls' orientations were integrated (else every state's ``orientation`` is None)
        self.orientations = orientations
        # The parameters the trajectory was computed with (inside torch.func.functional_call: the
        # swapped ones), for what is evaluated lazily: held balls ride on the motion at query time.
        self._tensors = current_tensors(scene)
        self.events = events
        self.segments = segments

    def contact_times(self) -> Tensor:
        """``(E,)`` differentiable event times."""
        if not self.events:
            return self._tensors["gravity"].new_zeros(0)
        return torch.stack([e.time for e in self.events])

    def state(self, ball: str, t: Tensor) -> BallState:
        """The ball's state at times ``t`` (any shape), differentiable in ``t`` and the parameters."""
        return self.states(t, [ball])[ball]

    def states(self, t: Tensor, balls: Sequence[str] | None = None, *, detached: bool = False
               ) -> dict[str, BallState]:
        """``{ball: state at times t}`` for ``balls`` (default all): the held segments' parts
        evaluated together, one forward-kinematics pass per motion for every ball and segment
        (a viewer's trails and a loss over all balls cost one kinematics call, not one per
        segment). ``detached=True``: values only (no graph; a display), the parts by the
        chain-only kinematics of event detection
        (:func:`~torchhoi.motion.chains.part_values`)."""
        balls = list(self.segments) if balls is None else list(balls)
        for ball in balls:
            if ball not in self.segments:
                raise KeyError(f"no ball {ball!r}; balls: {', '.join(self.segments)}")
        if not detached:
            hit = self._read_values([("ball", b) for b in balls], t)
            if hit is not None:
                return dict(zip(balls, hit))
        like = self._tensors["gravity"]  # times in the scene's dtype and on its device
        t = torch.as_tensor(t, dtype=like.dtype, device=like.device)
        with torch.no_grad() if detached else contextlib.nullcontext():
            parts = self._held_parts(t, detached)
            out = {b: self._ball_state(self.segments[b], t, parts, self._stacked(b, detached)) for b in balls}
        return {b: BallState(*(_detached(x) for x in s)) for b, s in out.items()} if detached else out

    def part_state(self, part: BodyPart, t: Tensor) -> BodyPartState:
        """``part``'s state at times ``t`` (any shape) with the parameters this trajectory was
        computed with (inside :meth:`reading`, a read it names comes from that evaluation)."""
        hit = self._read_values([("part", _point_key(part))], t)
        if hit is not None:
            return hit[0]
        like = self._tensors["gravity"]
        return call_with(self.scene, self._tensors, part.state, torch.as_tensor(t, dtype=like.dtype, device=like.device))

    @contextlib.contextmanager
    def reading(self, reads: Iterable[Read]) -> Iterator["Trajectory"]:
        """Within the ``with`` block, the states ``reads`` name are evaluated once, together: the
        union of their times, one forward-kinematics pass per motion for every part that holds a
        ball and every part read; :meth:`states` and :meth:`part_state` asked for exactly a read's
        times (the same values and shape) return those values, the same ones and as
        differentiable as asking alone. Other queries are evaluated as outside the block."""
        reads = list(reads)
        previous = self.__dict__.get("_reads")
        self._reads = self._evaluate_reads(reads) if reads else None
        try:
            yield self
        finally:
            self._reads = previous

    def _read_values(self, keys: list[tuple], t) -> list | None:
        """The states under ``keys`` at times ``t`` from the current :meth:`reading`, or None
        (no reading, a time that is not a constant, gradients switched since, a key not read)."""
        reads = self.__dict__.get("_reads")
        if reads is None or not isinstance(t, Tensor) or t.requires_grad or reads.grad != torch.is_grad_enabled():
            return None
        try:
            at = (tuple(t.reshape(-1).tolist()), tuple(t.shape))
        except RuntimeError:  # (times batched under vmap: no single values)
            return None
        found = [reads.values.get(key + at) for key in keys]
        return None if any(f is None for f in found) else found

    def _evaluate_reads(self, reads: list[Read]) -> _Reads:
        like = self._tensors["gravity"]
        times = sorted({x for r in reads for x in r.times})
        where = {x: i for i, x in enumerate(times)}
        T = torch.tensor(times, dtype=like.dtype, device=like.device)
        balls = list(dict.fromkeys(r.ball for r in reads if r.ball is not None))
        for ball in balls:
            if ball not in self.segments:
                raise KeyError(f"no ball {ball!r}; balls: {', '.join(self.segments)}")
        parts = {}
        for r in reads:
            if r.part is not None:
                parts.setdefault(_point_key(r.part), r.part)
        held = self._holding_parts() if balls else []
        found = call_with(self.scene, self._tensors, part_states, held + list(parts.values()), T)
        holding = {id(p): s for p, s in zip(held, found)}
        states = {("ball", b): self._ball_state(self.segments[b], T, holding, self._stacked(b, False)) for b in balls}
        states.update({("part", key): s for key, s in zip(parts, found[len(held):])})
        values = {}
        for r in reads:
            key = ("ball", r.ball) if r.ball is not None else ("part", _point_key(r.part))
            # a scalar time by a plain index (a select; a 0-d index tensor is read back as a number)
            index = where[r.times[0]] if r.shape == () else \
                torch.tensor([where[x] for x in r.times], device=like.device).reshape(r.shape)
            values[key + (r.times, r.shape)] = type(states[key])(*(None if f is None else f[index] for f in states[key]))
        return _Reads(values, torch.is_grad_enabled())

    def _holding_parts(self) -> list[BodyPart]:
        """Every part that holds a ball in some segment, each once."""
        return list({id(s.point): s.point for segs in self.segments.values() for s in segs
                     if s.kind == SegmentKind.HELD}.values())

    def _held_parts(self, t: Tensor, detached: bool) -> dict[int, BodyPartState]:
        """The states at ``t`` of every part that holds any ball in some segment, by one
        forward-kinematics pass per motion; the last pass is kept for the same ``t`` (a loss
        that reads the balls one by one at the same times pays for one pass, not one per ball;
        the parts holding any ball are usually the same two hands)."""
        held = self._holding_parts()
        if not held:
            return {}
        try:  # what the kept pass was made under (a graph or not), and t's own version
            key = (t._version, detached, torch.is_grad_enabled())
        except RuntimeError:  # (an inference tensor has no version: not kept)
            key = None
        last = self.__dict__.get("_parts_at")
        if key is not None and last is not None and last[0] is t and last[1] == key:
            return last[2]
        evaluate = part_values if detached else part_states
        found = call_with(self.scene, self._tensors, evaluate, held, t)
        parts = {id(p): s for p, s in zip(held, found)}
        if key is not None and not torch._C._functorch.is_functorch_wrapped_tensor(t):  # (nor a transform's wrapper)
            self._parts_at = (t, key, parts)
        return parts

    def _stacked(self, ball: str, detached: bool) -> dict[str, Tensor]:
        """The ball's segments' start times, states and accelerations stacked ``(S, ...)``; kept
        for detached evaluations (a display asks at one time a frame), made again otherwise (a
        graph kept across calls would be freed by the first ``backward``)."""
        kept = self.__dict__.setdefault("_detached_stacks", {}) if detached else {}
        if ball not in kept:
            segs = self.segments[ball]
            fields = ("t0", "x0", "v0", "a", "w", "q0") if self.orientations else ("t0", "x0", "v0", "a", "w")
            stacked = {f: torch.stack([getattr(s, f) for s in segs]) for f in fields}
            if any(s.kind == SegmentKind.HELD for s in segs):  # the grip: offset in the hand, hand's turn at the catch
                stacked["offset"] = torch.stack([s.offset if s.kind == SegmentKind.HELD else s.x0 * 0 for s in segs])
                if self.orientations:
                    stacked["point_q0"] = torch.stack([s.point_q0 if s.kind == SegmentKind.HELD else s.q0 for s in segs])
            if not detached:
                return stacked
            kept[ball] = {f: x.detach() for f, x in stacked.items()}
        return kept[ball]

    @staticmethod
    def _ball_state(segs: list[_Segment], t: Tensor, parts: dict[int, BodyPartState],
                    stacked: dict[str, Tensor]) -> BallState:
        """One ball's state at ``t`` from its segments (``stacked``: their fields, :meth:`_stacked`);
        ``parts``: its holding parts' states at ``t``; the orientation None where ``stacked`` has
        none (a trajectory without orientations)."""
        starts = stacked["t0"].detach()
        # segment index by comparisons (vmap-safe): the last segment starting at or before t
        index = ((t.detach()[..., None] >= starts).sum(-1) - 1).clamp(0, len(segs) - 1)
        t0 = stacked["t0"][index]
        x0 = stacked["x0"][index]
        v0 = stacked["v0"][index]
        a = stacked["a"][index]
        position, velocity = ballistic(x0, v0, a, (t - t0)[..., None])
        spin = stacked["w"][index]
        orientation = quat_integrate(stacked["q0"][index], spin, t - t0) if "q0" in stacked else None
        if "offset" in stacked:  # every held segment at once: each time reads its own segment's hand and grip
            position, velocity, orientation, spin = Trajectory._held(segs, t, index, parts, stacked,
                                                                     (position, velocity, orientation, spin))
        for k, s in enumerate(segs):
            if s.forces is not None:  # ODE flight: integrate to the query times in this segment
                inside = (index == k).reshape(-1)
                if not bool(inside.any()):
                    continue
                flat = t.reshape(-1)
                chosen = torch.nonzero(inside).flatten()
                order = torch.argsort(flat.detach()[chosen])
                xs, vs = ode_flight(s.forces, s.x0, s.v0, s.t0, flat[chosen][order])
                rank = torch.empty_like(order)
                rank[order] = torch.arange(order.numel(), device=order.device)
                full_x = xs.new_zeros(flat.shape[0], 3).index_put((chosen,), xs[rank])
                full_v = vs.new_zeros(flat.shape[0], 3).index_put((chosen,), vs[rank])
                mask = inside.reshape(*t.shape, 1)
                position = torch.where(mask, full_x.reshape(*t.shape, 3), position)
                velocity = torch.where(mask, full_v.reshape(*t.shape, 3), velocity)
        return BallState(position, velocity, orientation, spin)

    @staticmethod
    def _held(segs: list[_Segment], t: Tensor, index: Tensor, parts: dict[int, BodyPartState],
              stacked: dict[str, Tensor], free: tuple[Tensor, ...]) -> tuple[Tensor, ...]:
        """The state at the times ``t`` whose segment (``index``) is held, ``free`` at the others:
        the ball rides on the hand, ``x = p + R o``, and turns with it, ``q = q_hand
        q_hand(t0)^-1 q0``; each time's hand (``parts``: every holding part's states at ``t``)
        and grip gathered by its segment, one evaluation for all held segments."""
        holders = list(dict.fromkeys(id(s.point) for s in segs if s.kind == SegmentKind.HELD))  # (their ids)
        device = index.device
        flat = index.reshape(-1)
        N = flat.shape[0]
        if len(holders) == 1:
            state = [f.reshape(N, *f.shape[t.dim():]) for f in parts[holders[0]]]
        else:  # the hand of each time's segment
            slot = {h: i for i, h in enumerate(holders)}
            hand = torch.tensor([slot.get(id(s.point), 0) for s in segs], device=device)[flat]
            rows = torch.arange(N, device=device)
            state = [torch.stack([f.reshape(N, *f.shape[t.dim():]) for f in fields])[hand, rows]
                     for fields in zip(*(parts[h] for h in holders))]
        p, R, v, w = state
        x_held, v_held = held_state(p, R, v, w, stacked["offset"][flat])
        q_held = None
        if "q0" in stacked:
            q_rel = quat_mul(quat_conjugate(stacked["point_q0"][flat]), stacked["q0"][flat])
            q_held = quat_mul(matrix_to_quat(R), q_rel)
        held = torch.tensor([s.kind == SegmentKind.HELD for s in segs], device=device)[index][..., None]
        return tuple(None if x is None else torch.where(held, x.reshape(*t.shape, -1), y)
                     for x, y in zip((x_held, v_held, q_held, w), free))

    def positions(self, t: Tensor) -> Tensor:
        """``(..., B, 3)`` positions of all balls (scene order) at times ``t``."""
        return torch.stack([s.position for s in self.states(t).values()], dim=-2)

    def __repr__(self) -> str:
        kinds: dict[str, int] = {}
        for e in self.detected:
            kinds[e.kind] = kinds.get(e.kind, 0) + 1
        return f"Trajectory({len(self.events)} events {kinds}, t_end={self.t_end:g})"
