"""The closed-form story's passes, level by level: pass one the events' maps (:mod:`.event_maps`)
on NumPy values, which gives the Newton-corrected event times; pass two every kind's local
Jacobians in one batched call (:func:`~.event_maps.batched_jacobians`); pass three the chain
``d(out) = J_local @ d(in)``.

An event's inputs are the states its balls' earlier events left, nothing else (a part's frames
are the kinematics jets, fixed beforehand). So the story falls into **levels**: an event's level is
one more than the last level of its balls' earlier events. The events of one level touch
different balls, and each kind's events of a level are evaluated and chained together: one map
call on stacked inputs in pass one, one ``bmm`` in pass three, instead of one per event (a
64-ball box's 850 events are 39 levels, 68 batches; the juggling scene's 12 events 4).
Story order is kept inside each level and in every record the passes leave.
"""
from __future__ import annotations


import numpy as np
import torch

from ..detect import SegmentKind
from ..detect.events import story_levels
from .event_maps import ball_event, batched_jacobians, catch_event, collider_event, plane_event, release_event
from .records import D, _Seg


class _Passes:
    """Passes one to three (a mixin of :class:`~torchhoi.sim.linear.LinearTrajectory`)."""

    def _levels(self) -> list[list[int]]:
        """The story's event indices by level (:func:`~torchhoi.sim.detect.events.story_levels`)."""
        return story_levels(self.detected)

    def _values(self) -> None:
        """Pass one: each event's map on NumPy values, a level's events of a kind in one call
        (each event's inputs are the states the ones before it left), which gives the
        Newton-corrected event times (:meth:`time_error`, :meth:`refined`); the Jacobians wait
        for :meth:`_chain`, which only the pass whose rows are used runs."""
        scene = self.scene
        g_np = scene.gravity.detach().to(D).numpy()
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

        # a ball's states: [kind, x0, v0, t0, a, offset] per segment
        state = {b: [[SegmentKind.FREE, value(f"balls.{b}.position"), value(f"balls.{b}.velocity"),
                      np.float64(scene.start_time), g_np, None]] for b in scene.balls}
        # batch key -> (map, static, [stacked inputs per batch], [stacked constants per batch], count)
        groups: dict[tuple, list] = {}
        n = len(self.detected)
        steps: list = [None] * n  # pass three's steps, in story order
        times: list = [None] * n  # each event's corrected time
        caught_at: dict[str, float] = {}  # grasp -> its catch's time

        def run(batch: list[tuple]) -> None:
            """Evaluate a level's maps, one call per kind: ``batch`` of ``(key, map, static,
            inputs, constants, finish)``; ``finish(out, slot)`` takes each event's output row."""
            by_key: dict = {}
            for item in batch:
                by_key.setdefault(item[0], []).append(item)
            for key, items in by_key.items():
                fn, static = items[0][1], items[0][2]
                diff = [np.stack(a) for a in zip(*(item[3] for item in items))]
                consts = {name: np.stack([item[4][name] for item in items]) for name in items[0][4]}
                out = fn(*diff, **static, **consts)
                group = groups.setdefault(key, [fn, static, [], [], 0])
                group[2].append(diff)
                group[3].append(consts)
                base = group[4]
                group[4] += len(items)
                for k, item in enumerate(items):
                    item[5](out[k], (key, base + k))

        def flight(b):
            s = state[b][-1]
            return s[1], s[2], s[3]

        def begin(b, kind, rest_on, t_c, x, v, offset=None):
            a = g_np
            if rest_on:
                P = self._rest_projection(rest_on).numpy()
                v, a = P @ v, P @ g_np
            state[b].append([kind, x, v, t_c, a, offset])

        held: list = []  # balls held from the start (before every event)
        start: list = []
        for gname, grasp in scene.grasps.items():
            if grasp.held_from_start:
                jet = tuple(f[0] for f in self._take(1))
                p, R, vp, w, acc, ang = (f.numpy() for f in jet[:6])
                o = value(f"grasps.{gname}.offset")
                t0 = np.float64(scene.start_time)

                def finish(out, slot, ball=grasp.ball, gname=gname, o=o, t0=t0, jet=jet):
                    state[ball][0] = [SegmentKind.HELD, out[:3], out[3:], t0, g_np, o]
                    caught_at[gname] = t0
                    start.append(("held", ball, gname, slot, jet))

                held.append((("release",), release_event, {}, (p, 0.0 * p, vp, w, o, t0),
                             dict(R=R, acc=acc, ang=ang, t_star=t0), finish))
        run(held)

        self._story_levels = self._levels()
        for level in self._story_levels:
            batch = []
            for i in level:
                e = self.detected[i]
                item = self._event_item(i, e, state, value, event_jets, caught_at, flight, begin, steps, times, g_np)
                if item is not None:
                    batch.append(item)
            run(batch)
        self._steps, self._groups = start + steps, groups
        self._times = np.array(times, dtype=np.float64).tolist()
        self._segments = None

    def _event_item(self, i, e, state, value, event_jets, caught_at, flight, begin, steps, times, g_np):
        """Event ``i``'s map call for :meth:`_values` (``(key, map, static, inputs, constants,
        finish)``; a rest, which maps nothing, is taken here and gives None)."""
        scene = self.scene
        t_star = np.float64(e.time)
        ball = scene.balls[e.ball]
        radius = np.float64(ball.radius)
        if e.kind == "rest":
            P = self._rest_projection(e.rest_on).numpy()
            s = state[e.ball][-1]
            s[0], s[2], s[4] = SegmentKind.REST, P @ s[2], P @ g_np
            steps[i] = ("rest", e)
            times[i] = s[3]
            return None
        if e.kind == "release":
            grasp = scene.grasps[e.other]
            t_r = value(f"grasps.{e.other}.release_time") if grasp.held_from_start else \
                caught_at[e.other] + value(f"grasps.{e.other}.hold")
            (jet,), (arr,) = event_jets[id(e)]
            p, R, vp, w, acc, ang = arr

            def finish(out, slot):
                begin(e.ball, SegmentKind.FREE, (), t_r, out[:3], out[3:])
                steps[i] = ("release", e, slot, jet)
                times[i] = t_r

            return (("release",), release_event, {}, (p, 0.0 * p, vp, w, state[e.ball][-1][5], t_r),
                    dict(R=R, acc=acc, ang=ang, t_star=t_star), finish)
        e_b = value(f"balls.{e.ball}.restitution")
        if e.kind == "catch":
            cname = scene.grasps[e.other].collider
            (jet,), (arr,) = event_jets[id(e)]
            p, R, vp, w, acc, ang = arr

            def finish(out, slot):
                state[e.ball].append([SegmentKind.HELD, out[1:4], out[4:7], out[0], g_np, out[7:]])
                caught_at[e.other] = out[0]
                steps[i] = ("catch", e, slot, jet)
                times[i] = out[0]

            return (("catch", self._batch_key(cname)), catch_event, dict(collider=scene.colliders[cname]),
                    (*flight(e.ball), p, 0.0 * p, vp), dict(R=R, w=w, a=state[e.ball][-1][4], t_star=t_star,
                                                            radius=radius), finish)
        if e.kind == "ball":
            other = scene.balls[e.other]

            def finish(out, slot):
                begin(e.ball, SegmentKind.FREE, e.rest_on, out[0], out[1:4], out[4:7])
                begin(e.other, SegmentKind.FREE, e.other_rest_on, out[0], out[7:10], out[10:13])
                steps[i] = ("ball", e, slot, None)
                times[i] = out[0]

            consts = dict(aa=state[e.ball][-1][4], ab=state[e.other][-1][4], t_star=t_star, ra=radius,
                          rb=np.float64(other.radius), ma=np.float64(ball.mass), mb=np.float64(other.mass))
            return (("ball",), ball_event, {},
                    (*flight(e.ball), *flight(e.other), e_b, value(f"balls.{e.other}.restitution")), consts, finish)
        jets_e = None

        def finish(out, slot):
            begin(e.ball, SegmentKind.FREE, e.rest_on, out[0], out[1:4], out[4:7])
            steps[i] = ("impact", e, slot, jets_e)
            times[i] = out[0]

        if e.kind == "plane":
            return (("plane",), plane_event, {},
                    (*flight(e.ball), value(f"planes.{e.other}.normal"), value(f"planes.{e.other}.offset"),
                     e_b, value(f"planes.{e.other}.restitution")),
                    dict(a=state[e.ball][-1][4], t_star=t_star, radius=radius), finish)
        if e.kind == "collider":
            jets_e, arr = event_jets[id(e)]
            P, V, acc = (np.stack([a[f] for a in arr]) for f in (0, 2, 4))
            return (("collider", self._batch_key(e.other)), collider_event, dict(collider=scene.colliders[e.other]),
                    (*flight(e.ball), P, V, e_b, value(f"colliders.{e.other}.restitution")),
                    dict(a=state[e.ball][-1][4], acc=acc, t_star=t_star, radius=radius), finish)
        raise AssertionError(e.kind)

    def _chain(self) -> None:
        """Passes two and three: every kind's values and local Jacobians in one batched call
        each, then the chain ``d(out) = J_local @ d(in)`` level by level, a level's events of a
        kind in one ``bmm``."""
        scene, groups = self.scene, self._groups
        g = scene.gravity.detach().to(D)
        zero_u = self._zero_u
        zero_ptr = zero_u.data_ptr()  # (the rows of parameters that are no controls are views of it)
        start = torch.tensor(scene.start_time, dtype=D)

        # pass two: every kind's values and local Jacobians, one batched call each
        local_out = {}
        for key, (fn, static, diff, consts, _) in groups.items():
            inputs = [torch.from_numpy(np.concatenate(a)) for a in zip(*diff)]
            batched = {name: torch.from_numpy(np.concatenate([c[name] for c in consts])) for name in consts[0]}
            out, J = batched_jacobians(fn, inputs, static, batched)
            local_out[key] = (out.unbind(0), J)

        # pass three: the chain, level by level
        segs: dict[str, list[_Seg]] = {}
        for name in scene.balls:
            x0, dx0 = self.param(f"balls.{name}.position")
            v0, dv0 = self.param(f"balls.{name}.velocity")
            segs[name] = [_Seg(SegmentKind.FREE, start, zero_u, x0, dx0, v0, dv0, g)]
        catch_time: dict = {}
        events: list = [None] * len(self.detected)
        places: dict = {}  # each event's ball centre and its Jacobian

        def blocks(s):
            return [s.dx0, s.dv0, s.dt0[None]]

        def after(b, rest_on, t, dt, x, dx, v, dv):
            if not rest_on:
                segs[b].append(_Seg(SegmentKind.FREE, t, dt, x, dx, v, dv, g))
                return
            P = self._rest_projection(rest_on)
            segs[b].append(_Seg(SegmentKind.REST, t, dt, x, dx, P @ v, P @ dv, P @ g))

        d_scalar = lambda name: self.param(name)[1][None]  # noqa: E731  (a scalar parameter's row)

        def inputs(step) -> list:
            """The rows ``d(in)`` of a step's map: the states before it, the parts and parameters it meets."""
            kind, e = step[0], step[1]
            if kind == "held":
                jet = step[4]
                return [jet[6], jet[7], jet[8], jet[9], self.param(f"grasps.{step[2]}.offset")[1], zero_u[None]]
            s, jet = segs[e.ball][-1], step[3]
            if kind == "release":
                grasp = scene.grasps[e.other]
                if grasp.held_from_start:
                    dt_r = self.param(f"grasps.{e.other}.release_time")[1]
                else:
                    dt_r = catch_time[e.other][1] + self.param(f"grasps.{e.other}.hold")[1]
                return [jet[6], jet[7], jet[8], jet[9], s.d_offset, dt_r[None]]
            if kind == "catch":
                return [*blocks(s), jet[6], jet[7], jet[8]]
            if kind == "ball":
                return [*blocks(s), *blocks(segs[e.other][-1]), d_scalar(f"balls.{e.ball}.restitution"),
                        d_scalar(f"balls.{e.other}.restitution")]
            if e.kind == "plane":
                return [*blocks(s), self.param(f"planes.{e.other}.normal")[1], d_scalar(f"planes.{e.other}.offset"),
                        d_scalar(f"balls.{e.ball}.restitution"), d_scalar(f"planes.{e.other}.restitution")]
            return [*blocks(s), *(j[6] for j in jet), *(j[8] for j in jet), d_scalar(f"balls.{e.ball}.restitution"),
                    d_scalar(f"colliders.{e.other}.restitution")]

        def finish(step, out, d) -> None:
            """The segments after a step, from its map's output ``out`` and rows ``d``."""
            kind, e = step[0], step[1]
            if kind == "held":
                _, b, gname, _, _ = step
                o, do = self.param(f"grasps.{gname}.offset")
                point = scene.colliders[scene.grasps[gname].collider].points[0]
                segs[b][0] = _Seg(SegmentKind.HELD, start, zero_u, out[:3], d[:3], out[3:], d[3:], g, point, o, do)
                catch_time[gname] = (start, zero_u)
                return
            index = self._index[id(e)]
            if kind == "release":
                grasp = scene.grasps[e.other]
                if grasp.held_from_start:
                    t_r, dt_r = self.param(f"grasps.{e.other}.release_time")
                else:
                    t_c, dt_c = catch_time[e.other]
                    hold, d_hold = self.param(f"grasps.{e.other}.hold")
                    t_r, dt_r = t_c + hold, dt_c + d_hold
                segs[e.ball].append(_Seg(SegmentKind.FREE, t_r, dt_r, out[:3], d[:3], out[3:], d[3:], g))
                events[index] = (e, t_r, dt_r)
                places[id(e)] = (out[:3], d[:3])
                return
            if kind == "catch":
                cname = scene.grasps[e.other].collider
                segs[e.ball].append(_Seg(SegmentKind.HELD, out[0], d[0], out[1:4], d[1:4], out[4:7], d[4:7], g,
                                         scene.colliders[cname].points[0], out[7:], d[7:]))
                catch_time[e.other] = (out[0], d[0])
            elif kind == "ball":
                after(e.ball, e.rest_on, out[0], d[0], out[1:4], d[1:4], out[4:7], d[4:7])
                after(e.other, e.other_rest_on, out[0], d[0], out[7:10], d[7:10], out[10:13], d[10:13])
            else:  # a plane's or a collider's impact
                after(e.ball, e.rest_on, out[0], d[0], out[1:4], d[1:4], out[4:7], d[4:7])
            events[index] = (e, out[0], d[0])
            places[id(e)] = (out[1:4], d[1:4])  # [t_c, x, ...] for every other kind

        def chain(level_steps) -> None:
            """One level's steps: a kind's rows ``J_local @ d(in)`` in one ``bmm``."""
            by_key: dict = {}
            for step in level_steps:
                if step[0] == "rest":
                    e = step[1]
                    s = segs[e.ball][-1]
                    P = self._rest_projection(e.rest_on)
                    segs[e.ball][-1] = s._replace(kind=SegmentKind.REST, v0=P @ s.v0, dv0=P @ s.dv0, a=P @ g)
                    events[self._index[id(e)]] = (e, s.t0, s.dt0)
                    places[id(e)] = (s.x0, s.dx0)
                else:
                    by_key.setdefault(step[3 if step[0] == "held" else 2][0], []).append(step)
            for key, key_steps in by_key.items():
                outs, J = local_out[key]
                slots = [step[3 if step[0] == "held" else 2][1] for step in key_steps]
                first = slots[0]
                if slots == list(range(first, first + len(slots))):
                    J_level = J[first: first + len(slots)]
                else:
                    J_level = J[torch.tensor(slots, dtype=torch.long)]
                blocks = [inputs(step) for step in key_steps]
                # an input that is the zero row of a parameter that is no control (a frozen plane's
                # normal and offset) in every event of the batch takes no part in the product
                zero = [all(b[k].data_ptr() == zero_ptr for b in blocks) for k in range(len(blocks[0]))]
                if self.n_u == 0 or all(zero):  # (no controls, or none that reaches these events)
                    d_all = J_level.new_zeros(len(slots), J_level.shape[1], self.n_u)
                else:
                    if any(zero):
                        columns, at = [], 0
                        for block, skip in zip(blocks[0], zero):
                            if not skip:
                                columns += range(at, at + block.shape[0])
                            at += block.shape[0]
                        J_level = J_level[:, :, torch.tensor(columns, dtype=torch.long)]
                        blocks = [[r for r, skip in zip(b, zero) if not skip] for b in blocks]
                    rows = torch.cat([r for b in blocks for r in b])
                    d_all = torch.bmm(J_level, rows.reshape(len(slots), -1, self.n_u))
                for step, slot, d in zip(key_steps, slots, d_all.unbind(0)):
                    finish(step, outs[slot], d)

        self._index = {id(e): i for i, e in enumerate(self.detected)}
        n_held = len(self._steps) - len(self.detected)
        chain(self._steps[:n_held])
        for level in self._story_levels:
            chain([self._steps[n_held + i] for i in level])
        self._segments, self._events, self._places = segs, events, places
        self._stacked: dict[str, tuple] = {}
