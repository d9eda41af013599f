"""The closed-form story: the detected events replayed with explicit first-order algebra, every
body part's kinematics and Jacobians from one analytic jets call per motion."""
from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor

from ...motion import BodyPart
from ...motion.body_part import _point_key
from ...motion.jets import PointJets, point_jets
from ..bodies import BoxCollider, CapsuleCollider, SphereCollider
from ..contact import rest_projection
from ..detect import DetectedEvent, SegmentKind
from .algebra import _EventAlgebra
from .chain import _Chain
from .passes import _Passes
from .queries import _Queries
from .records import D, Unsupported, _ParameterLookup, _Seg, control_columns


def check_balls(scene) -> None:
    """Raise :class:`Unsupported` for a ball the closed form does not model (air forces: an ODE
    flight; friction: spin-coupled impulses): what can be told before any story is detected."""
    for name, ball in scene.balls.items():
        if ball.has_air_forces:
            raise Unsupported(f"ball {name!r} has air forces (ODE flight)")
        if ball.friction != 0.0:
            raise Unsupported(f"ball {name!r} has friction (spin-coupled impulses)")


class LinearTrajectory(_Passes, _Chain, _EventAlgebra, _Queries):
    """The trajectory of ``scene`` along the ``detected`` story with explicit Jacobians.

    Build it, run each constraint's ``linearize(self)`` once with :attr:`recording` on (it only
    collects what to evaluate), call :meth:`evaluate`, and run them again for values and rows.
    """
    def __init__(self, scene, detected: Sequence[DetectedEvent], t_end: float) -> None:
        self.scene = scene
        self.detected = list(detected)
        self.t_end = t_end
        self.columns, self.n_u = control_columns(scene)
        check_balls(scene)
        moving = {name for name in scene.planes
                  if any(c.startswith(f"planes.{name}.") and not c.endswith("restitution") for c in self.columns)}
        for e in detected:
            for plane in set(e.rest_on + e.other_rest_on) & moving:
                raise Unsupported(f"a ball rests on plane {plane!r}, whose geometry is a control")
            if e.kind == "catch" and not scene.colliders[scene.grasps[e.other].collider].point_core:
                raise Unsupported(f"grasp {e.other!r} catches with a collider whose core is not one point")
        self._params = _ParameterLookup(scene)
        self._param_cache: dict[str, tuple[Tensor, Tensor]] = {}
        self._projections: dict[tuple[str, ...], Tensor] = {}
        self._zero_u = torch.zeros(self.n_u, dtype=D)
        self._prefix = {id(m): f"characters.{n}." for n, m in scene.characters.items()}
        self.recording = True
        self._reads: dict[str, float] = {}  # ball -> the latest time a constraint reads it at (its cone)
        self._requests: list[tuple[BodyPart, float]] = []
        self._jets: dict[int, tuple] = {}
        self._parts: dict[tuple, BodyPart] = {}  # part_state's points, one per (character, joint, offset)
        # per ball: the segments' detected start times, kinds and holding points (for lookups)
        self._plan = self._segment_plan()
        self._plan_starts: dict[str, list[float]] = {}  # per ball, the plan's start times (made on first use)
        for e in self.detected:
            if e.kind == "collider":  # a sphere's centre or a capsule's two ends
                for point in scene.colliders[e.other].points:
                    self._request(point, e.time)
            elif e.kind in ("catch", "release"):
                self._request(self._event_point(e), e.time)
        for grasp in scene.grasps.values():
            if grasp.held_from_start:
                self._request(scene.colliders[grasp.collider].points[0], scene.start_time)

    def param_value(self, name: str) -> Tensor:
        """A scene parameter's value (float64, detached), without its Jacobian."""
        return self._params[name].detach().to(D)

    def param(self, name: str) -> tuple[Tensor, Tensor]:
        """A scene parameter's value and its Jacobian ``(*shape, n_u)`` (identity if it is a control)."""
        hit = self._param_cache.get(name)
        if hit is not None:
            return hit
        value = self.param_value(name)
        sl = self.columns.get(name)
        if sl is None:
            d = self._zero_u if value.dim() == 0 else self._zero_u.expand(*value.shape, self.n_u)
        else:
            d = torch.zeros(*value.shape, self.n_u, dtype=D)
            d.reshape(-1, self.n_u)[:, sl] = torch.eye(value.numel(), dtype=D)
        self._param_cache[name] = value, d
        return value, d

    def _event_point(self, e: DetectedEvent) -> BodyPart:
        """The holding point of a catch or release (its grasp's collider)."""
        return self.scene.colliders[self.scene.grasps[e.other].collider].points[0]

    def _request(self, point: BodyPart, t: float) -> None:
        self._requests.append((point, float(t)))

    def _segment_plan(self) -> dict[str, list[tuple[float, str, BodyPart | None]]]:
        scene = self.scene
        plan = {b: [(scene.start_time, SegmentKind.FREE, None)] for b in scene.balls}
        for g in scene.grasps.values():
            if g.held_from_start:
                plan[g.ball] = [(scene.start_time, SegmentKind.HELD, scene.colliders[g.collider].points[0])]
        for e in self.detected:
            if e.kind == "release":
                plan[e.ball].append((e.time, SegmentKind.FREE, None))
            elif e.kind == "catch":
                plan[e.ball].append((e.time, SegmentKind.HELD, self._event_point(e)))
            elif e.kind == "ball":
                plan[e.ball].append((e.time, SegmentKind.REST if e.rests else SegmentKind.FREE, None))
                plan[e.other].append((e.time, SegmentKind.REST if e.other_rest_on else SegmentKind.FREE, None))
            elif e.kind == "rest":
                plan[e.ball][-1] = (plan[e.ball][-1][0], SegmentKind.REST, None)
            else:
                plan[e.ball].append((e.time, SegmentKind.REST if e.rests else SegmentKind.FREE, None))
        return plan

    def evaluate(self) -> None:
        """Evaluate all requested kinematics (one analytic jets call per motion), then the story."""
        groups: dict[int, list[int]] = {}
        for k, (point, _) in enumerate(self._requests):
            groups.setdefault(id(point.motion), []).append(k)
        self._where: list[tuple[int, int]] = [(0, 0)] * len(self._requests)
        for key, indices in groups.items():
            motion = self._requests[indices[0]][0].motion
            if id(motion) not in self._prefix:
                raise Unsupported("a body part rides on a motion that is not a character of the scene")
            points, slot, which, seen = [], {}, [], {}
            for i, k in enumerate(indices):
                p = self._requests[k][0]
                pkey = seen.get(id(p))  # the same part object asked again (an event's hand): its key
                if pkey is None:
                    pkey = seen[id(p)] = _point_key(p)
                if pkey not in slot:
                    slot[pkey] = len(points)
                    points.append(p)
                which.append(slot[pkey])
                self._where[k] = (key, i)
            times = torch.tensor([self._requests[k][1] for k in indices], dtype=D)
            self._jets[key] = point_jets(points, torch.tensor(which, dtype=torch.long), times, self.columns, self.n_u,
                                         prefix=self._prefix[id(motion)])
        self.recording = False
        self._cursor = 0
        self._values()
        self.constraints_start = self._cursor  # where the constraints' requests begin

    def rewind_constraints(self) -> None:
        """Hand the constraints' requested kinematics out again from the first (to evaluate the
        constraints a second time on this trajectory, e.g. after a drag moved their targets)."""
        self._cursor = self.constraints_start

    def _chained(self) -> None:
        """Run the chain (passes two and three) for the constraints' cone if this evaluation has not yet."""
        if self._segments is None:
            self._chain()

    def _segments_of(self, ball: str, last: int) -> list[_Seg]:
        """``ball``'s segments with their Jacobians, at least up to segment ``last`` (the chain
        for every event where the cone stopped before it)."""
        self._chained()
        if last >= len(self._segments[ball]):
            self._chain_everything()
        return self._segments[ball]

    @property
    def segments(self) -> dict[str, list[_Seg]]:
        """Every ball's segments with their Jacobians (the chain runs on first use, for every event)."""
        self._chained()
        self._chain_everything()
        return self._segments

    @property
    def events(self) -> list[tuple[DetectedEvent, Tensor, Tensor]]:
        """Every event with its time and the time's Jacobian ``(n_u,)`` (the chain runs on first use, for every event)."""
        self._chained()
        self._chain_everything()
        return self._events

    def _event_rows(self, e: DetectedEvent) -> tuple[tuple, tuple]:
        """Event ``e``'s ``(e, t, dt)`` and its ball's centre there ``(x, dx)``."""
        self._chained()
        item = self._events[self._index[id(e)]]
        if item is None:
            self._chain_everything()
            item = self._events[self._index[id(e)]]
        return item, self._places[id(e)]

    def _take(self, n: int) -> tuple:
        """The next ``n`` requested jets, batched (fields ``(n, ...)``), in request order."""
        ids = self._where[self._cursor: self._cursor + n]
        self._cursor += n
        keys = {key for key, _ in ids}
        if len(keys) == 1:
            key = ids[0][0]
            first = ids[0][1] if ids else 0
            if all(i == first + k for k, (_, i) in enumerate(ids)):  # consecutive requests: views
                return tuple(f[first: first + len(ids)] for f in self._jets[key])
            index = torch.tensor([i for _, i in ids], dtype=torch.long)
            return tuple(f[index] for f in self._jets[key])
        return tuple(torch.stack([self._jets[key][f][i] for key, i in ids]) for f in range(len(PointJets._fields)))

    def _batch_key(self, name: str):
        """Which events of a collider share one batched map: the built-in shapes are their points
        and radius, so one batch per class and radius; any other collider on its own."""
        collider = self.scene.colliders[name]
        if type(collider) in (SphereCollider, CapsuleCollider, BoxCollider):
            return type(collider), collider.radius, len(collider.points)
        return name

    def _rest_projection(self, planes: tuple[str, ...]) -> Tensor:
        """:func:`~torchhoi.sim.contact.rest_projection` of fixed ``planes`` (detached: their
        geometry is no control, checked in ``__init__``), made once per set of planes."""
        hit = self._projections.get(planes)
        if hit is None:
            hit = self._projections[planes] = rest_projection([self.scene.planes[p].unit_normal().detach().to(D)
                                                               for p in planes])
        return hit
