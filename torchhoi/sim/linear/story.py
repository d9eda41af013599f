"""The closed-form story: the detected events replayed with explicit first-order algebra, every
body part's kinematics and Jacobians from one analytic jets call per motion."""
from __future__ import annotations

from typing import Callable, Sequence

import numpy as np
import torch
from torch import Tensor

from ...motion import BodyPart
from ...motion.jets import PointJets, point_jets
from ..bodies import BoxCollider, CapsuleCollider, SphereCollider
from ..contact import rest_projection
from ..detect import DetectedEvent, SegmentKind
from .algebra import _EventAlgebra
from .event_maps import ball_event, batched_jacobians, catch_event, collider_event, plane_event, release_event
from .queries import _Queries
from .records import D, Unsupported, _ParameterLookup, _Seg, control_columns


class LinearTrajectory(_EventAlgebra, _Queries):
    """The trajectory of ``scene`` along the ``detected`` story with explicit Jacobians.

    Build it, run each constraint's ``linearize(self)`` once with :attr:`recording` on (it only
    collects what to evaluate), call :meth:`evaluate`, and run them again for values and rows.
    """
    def __init__(self, scene, detected: Sequence[DetectedEvent], t_end: float) -> None:
        self.scene = scene
        self.detected = list(detected)
        self.t_end = t_end
        self.columns, self.n_u = control_columns(scene)
        for name, ball in scene.balls.items():
            if ball.has_air_forces:
                raise Unsupported(f"ball {name!r} has air forces (ODE flight)")
            if ball.friction != 0.0:
                raise Unsupported(f"ball {name!r} has friction (spin-coupled impulses)")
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
        self._requests: list[tuple[BodyPart, float]] = []
        self._jets: dict[int, tuple] = {}
        self._parts: dict[tuple, BodyPart] = {}  # part_state's points, one per (character, joint, offset)
        # per ball: the segments' detected start times, kinds and holding points (for lookups)
        self._plan = self._segment_plan()
        for e in self.detected:
            if e.kind == "collider":  # a sphere's centre or a capsule's two ends
                for point in scene.colliders[e.other].points:
                    self._request(point, e.time)
            elif e.kind in ("catch", "release"):
                self._request(self._event_point(e), e.time)
        for grasp in scene.grasps.values():
            if grasp.held_from_start:
                self._request(scene.colliders[grasp.collider].points[0], scene.start_time)

    def param(self, name: str) -> tuple[Tensor, Tensor]:
        """A scene parameter's value and its Jacobian ``(*shape, n_u)`` (identity if it is a control)."""
        hit = self._param_cache.get(name)
        if hit is not None:
            return hit
        value = self._params[name].detach().to(D)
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
                    pkey = seen[id(p)] = (p.joint, tuple(p.offset.tolist()), tuple(p.rotation.reshape(-1).tolist()))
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
        """Run the chain (passes two and three) if this evaluation has not yet."""
        if self._segments is None:
            self._chain()

    @property
    def segments(self) -> dict[str, list[_Seg]]:
        """Every ball's segments with their Jacobians (the chain runs on first use)."""
        self._chained()
        return self._segments

    @property
    def events(self) -> list[tuple[DetectedEvent, Tensor, Tensor]]:
        """Every event with its time and the time's Jacobian ``(n_u,)`` (the chain runs on first use)."""
        self._chained()
        return self._events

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

    def _values(self) -> None:
        """Pass one of the story (:mod:`.event_maps`): each event's map on NumPy values in story
        order (each event's inputs are the states the ones before it left), which gives the
        Newton-corrected event times (:meth:`time_error`, :meth:`refined`); the Jacobians wait
        for :meth:`_chain`, which only the pass whose rows are used runs."""
        scene = self.scene
        g = scene.gravity.detach().to(D)
        g_np = g.numpy()
        event_jets = {}
        part_events = [e for e in self.detected if e.kind in ("collider", "catch", "release")]
        counts = [len(scene.colliders[e.other].points) if e.kind == "collider" else 1 for e in part_events]
        if part_events:  # the same request order as __init__
            taken = self._take(sum(counts))
            jets = list(zip(*[f.unbind(0) for f in taken]))
            arrays = list(zip(*[f.numpy() for f in taken[:6]]))  # p, R, v, w, acc, ang as NumPy
            k = 0
            for e, c in zip(part_events, counts):
                event_jets[id(e)] = (jets[k: k + c], arrays[k: k + c])
                k += c
        values: dict[str, np.ndarray] = {}

        def value(name):  # a parameter's value as NumPy
            hit = values.get(name)
            if hit is None:
                hit = values[name] = self.param(name)[0].numpy()
            return hit

        # pass one: values. A ball's states: [kind, x0, v0, t0, a, offset] per segment
        state = {b: [[SegmentKind.FREE, value(f"balls.{b}.position"), value(f"balls.{b}.velocity"),
                      np.float64(scene.start_time), g_np, None]] for b in scene.balls}
        groups: dict[tuple, tuple[Callable, dict, list, list]] = {}  # batch -> (map, static, inputs, constants)
        plan: list[tuple] = []  # pass three's steps, in story order
        caught_at: dict[str, float] = {}  # grasp -> its catch's time
        times: list = []  # each event's corrected time

        def local(key, fn, static, diff, consts):
            group = groups.setdefault(key, (fn, static, [], []))
            group[2].append(diff)
            group[3].append(consts)
            return fn(*diff, **static, **consts), (key, len(group[2]) - 1)

        def flight(b):
            s = state[b][-1]
            return s[1], s[2], s[3]

        def begin(b, kind, rest_on, t_c, x, v, offset=None):
            a = g_np
            if rest_on:
                P = self._rest_projection(rest_on).numpy()
                v, a = P @ v, P @ g_np
            state[b].append([kind, x, v, t_c, a, offset])

        for gname, grasp in scene.grasps.items():
            if grasp.held_from_start:
                jet = tuple(f[0] for f in self._take(1))
                p, R, vp, w, acc, ang = (f.numpy() for f in jet[:6])
                o = value(f"grasps.{gname}.offset")
                t0 = np.float64(scene.start_time)
                out, slot = local(("release",), release_event, {}, (p, 0.0 * p, vp, w, o, t0),
                                  dict(R=R, acc=acc, ang=ang, t_star=t0))
                state[grasp.ball][0] = [SegmentKind.HELD, out[:3], out[3:], t0, g_np, o]
                caught_at[gname] = t0
                plan.append(("held", grasp.ball, gname, slot, jet))

        for e in self.detected:
            t_star = np.float64(e.time)
            ball = scene.balls[e.ball]
            radius = np.float64(ball.radius)
            if e.kind == "release":
                grasp = scene.grasps[e.other]
                t_r = value(f"grasps.{e.other}.release_time") if grasp.held_from_start else \
                    caught_at[e.other] + value(f"grasps.{e.other}.hold")
                (jet,), (arr,) = event_jets[id(e)]
                p, R, vp, w, acc, ang = arr
                out, slot = local(("release",), release_event, {}, (p, 0.0 * p, vp, w, state[e.ball][-1][5], t_r),
                                  dict(R=R, acc=acc, ang=ang, t_star=t_star))
                begin(e.ball, SegmentKind.FREE, (), t_r, out[:3], out[3:])
                plan.append(("release", e, slot, jet))
                times.append(t_r)
                continue
            if e.kind == "rest":
                P = self._rest_projection(e.rest_on).numpy()
                s = state[e.ball][-1]
                s[0], s[2], s[4] = SegmentKind.REST, P @ s[2], P @ g_np
                plan.append(("rest", e))
                times.append(s[3])
                continue
            e_b = value(f"balls.{e.ball}.restitution")
            if e.kind == "plane":
                out, slot = local(("plane",), plane_event, {},
                                  (*flight(e.ball), value(f"planes.{e.other}.normal"), value(f"planes.{e.other}.offset"),
                                   e_b, value(f"planes.{e.other}.restitution")),
                                  dict(a=state[e.ball][-1][4], t_star=t_star, radius=radius))
                begin(e.ball, SegmentKind.FREE, e.rest_on, out[0], out[1:4], out[4:7])
                plan.append(("impact", e, slot, None))
            elif e.kind == "collider":
                jets_e, arr = event_jets[id(e)]
                P, V, acc = (np.stack([a[f] for a in arr]) for f in (0, 2, 4))
                out, slot = local(("collider", self._batch_key(e.other)), collider_event,
                                  dict(collider=scene.colliders[e.other]),
                                  (*flight(e.ball), P, V, e_b, value(f"colliders.{e.other}.restitution")),
                                  dict(a=state[e.ball][-1][4], acc=acc, t_star=t_star, radius=radius))
                begin(e.ball, SegmentKind.FREE, e.rest_on, out[0], out[1:4], out[4:7])
                plan.append(("impact", e, slot, jets_e))
            elif e.kind == "catch":
                cname = scene.grasps[e.other].collider
                (jet,), (arr,) = event_jets[id(e)]
                p, R, vp, w, acc, ang = arr
                out, slot = local(("catch", self._batch_key(cname)), catch_event, dict(collider=scene.colliders[cname]),
                                  (*flight(e.ball), p, 0.0 * p, vp),
                                  dict(R=R, w=w, a=state[e.ball][-1][4], t_star=t_star, radius=radius))
                state[e.ball].append([SegmentKind.HELD, out[1:4], out[4:7], out[0], g_np, out[7:]])
                caught_at[e.other] = out[0]
                plan.append(("catch", e, slot, jet))
            elif e.kind == "ball":
                other = scene.balls[e.other]
                consts = dict(aa=state[e.ball][-1][4], ab=state[e.other][-1][4], t_star=t_star, ra=radius,
                              rb=np.float64(other.radius), ma=np.float64(ball.mass), mb=np.float64(other.mass))
                out, slot = local(("ball",), ball_event, {},
                                  (*flight(e.ball), *flight(e.other), e_b, value(f"balls.{e.other}.restitution")), consts)
                begin(e.ball, SegmentKind.FREE, e.rest_on, out[0], out[1:4], out[4:7])
                begin(e.other, SegmentKind.FREE, e.other_rest_on, out[0], out[7:10], out[10:13])
                plan.append(("ball", e, slot, None))
            else:
                raise AssertionError(e.kind)
            times.append(out[0])
        self._steps, self._groups = plan, groups
        self._times = np.array(times, dtype=np.float64).tolist()
        self._segments = None

    def _chain(self) -> None:
        """Passes two and three: every kind's values and local Jacobians in one batched call
        each, then the chain ``d(out) = J_local @ d(in)`` in story order."""
        scene, groups, plan = self.scene, self._groups, self._steps
        g = scene.gravity.detach().to(D)
        zero_u = self._zero_u
        start = torch.tensor(scene.start_time, dtype=D)

        # pass two: every kind's values and local Jacobians, one batched call each
        local_out = {}
        for key, (fn, static, diff, consts) in groups.items():
            out, J = batched_jacobians(fn, [torch.from_numpy(np.stack(a)) for a in zip(*diff)], static,
                                       {name: torch.from_numpy(np.stack([c[name] for c in consts])) for name in consts[0]})
            local_out[key] = (out.unbind(0), J.unbind(0))

        # pass three: the chain, segment by segment
        segs: dict[str, list[_Seg]] = {}
        for name in scene.balls:
            x0, dx0 = self.param(f"balls.{name}.position")
            v0, dv0 = self.param(f"balls.{name}.velocity")
            segs[name] = [_Seg(SegmentKind.FREE, start, zero_u, x0, dx0, v0, dv0, g)]
        catch_time: dict[str, tuple[Tensor, Tensor]] = {}
        events = []
        places: dict[int, tuple[Tensor, Tensor]] = {}  # each event's ball centre and its Jacobian

        def take(slot):
            out, J = local_out[slot[0]]
            return out[slot[1]], J[slot[1]]

        def blocks(s):
            return [s.dx0, s.dv0, s.dt0[None]]

        def after(b, rest_on, t, dt, x, dx, v, dv):
            if not rest_on:
                segs[b].append(_Seg(SegmentKind.FREE, t, dt, x, dx, v, dv, g))
                return
            P = self._rest_projection(rest_on)
            segs[b].append(_Seg(SegmentKind.REST, t, dt, x, dx, P @ v, P @ dv, P @ g))

        d_scalar = lambda name: self.param(name)[1][None]  # noqa: E731  (a scalar parameter's row)
        for step in plan:
            kind, e = step[0], step[1]
            if kind == "held":
                _, b, gname, slot, jet = step
                out, J = take(slot)
                o, do = self.param(f"grasps.{gname}.offset")
                d = J @ torch.cat([jet[6], jet[7], jet[8], jet[9], do, zero_u[None]])
                point = scene.colliders[scene.grasps[gname].collider].points[0]
                segs[b][0] = _Seg(SegmentKind.HELD, start, zero_u, out[:3], d[:3], out[3:], d[3:], g, point, o, do)
                catch_time[gname] = (start, zero_u)
                continue
            if kind == "rest":
                s = segs[e.ball][-1]
                P = self._rest_projection(e.rest_on)
                segs[e.ball][-1] = s._replace(kind=SegmentKind.REST, v0=P @ s.v0, dv0=P @ s.dv0, a=P @ g)
                events.append((e, s.t0, s.dt0))
                places[id(e)] = (s.x0, s.dx0)
                continue
            slot, jet = step[2], step[3]
            out, J = take(slot)
            s = segs[e.ball][-1]
            if kind == "release":
                grasp = scene.grasps[e.other]
                if grasp.held_from_start:
                    t_r, dt_r = self.param(f"grasps.{e.other}.release_time")
                else:
                    t_c, dt_c = catch_time[e.other]
                    hold, d_hold = self.param(f"grasps.{e.other}.hold")
                    t_r, dt_r = t_c + hold, dt_c + d_hold
                d = J @ torch.cat([jet[6], jet[7], jet[8], jet[9], s.d_offset, dt_r[None]])
                segs[e.ball].append(_Seg(SegmentKind.FREE, t_r, dt_r, out[:3], d[:3], out[3:], d[3:], g))
                events.append((e, t_r, dt_r))
                places[id(e)] = (out[:3], d[:3])
                continue
            if kind == "catch":
                d = J @ torch.cat([*blocks(s), jet[6], jet[7], jet[8]])
                cname = scene.grasps[e.other].collider
                segs[e.ball].append(_Seg(SegmentKind.HELD, out[0], d[0], out[1:4], d[1:4], out[4:7], d[4:7], g,
                                         scene.colliders[cname].points[0], out[7:], d[7:]))
                catch_time[e.other] = (out[0], d[0])
            elif kind == "ball":
                so = segs[e.other][-1]
                d = J @ torch.cat([*blocks(s), *blocks(so), d_scalar(f"balls.{e.ball}.restitution"),
                                   d_scalar(f"balls.{e.other}.restitution")])
                after(e.ball, e.rest_on, out[0], d[0], out[1:4], d[1:4], out[4:7], d[4:7])
                after(e.other, e.other_rest_on, out[0], d[0], out[7:10], d[7:10], out[10:13], d[10:13])
            elif e.kind == "plane":
                d = J @ torch.cat([*blocks(s), self.param(f"planes.{e.other}.normal")[1],
                                   d_scalar(f"planes.{e.other}.offset"), d_scalar(f"balls.{e.ball}.restitution"),
                                   d_scalar(f"planes.{e.other}.restitution")])
                after(e.ball, e.rest_on, out[0], d[0], out[1:4], d[1:4], out[4:7], d[4:7])
            else:  # a collider: its points' position and velocity rows
                d = J @ torch.cat([*blocks(s), *(j[6] for j in jet), *(j[8] for j in jet),
                                   d_scalar(f"balls.{e.ball}.restitution"),
                                   d_scalar(f"colliders.{e.other}.restitution")])
                after(e.ball, e.rest_on, out[0], d[0], out[1:4], d[1:4], out[4:7], d[4:7])
            events.append((e, out[0], d[0]))
            places[id(e)] = (out[1:4], d[1:4])  # [t_c, x, ...] for every other kind
        self._segments, self._events, self._places = segs, events, places
        self._stacked: dict[str, tuple] = {}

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
            hit = self._projections[planes] = rest_projection([self.scene.planes[p].unit_normal().detach()
                                                               for p in planes])
        return hit
