"""The closed-form story's first pass, level by level: the events' maps (:mod:`.event_maps`) on
NumPy values, which gives the Newton-corrected event times and every segment's values; passes
two and three (every kind's local Jacobians, the chain ``d(out) = J_local @ d(in)``) are
:mod:`.chain`'s.

An event's inputs are the states its balls' earlier events left, nothing else (a part's frames
are the kinematics jets, fixed beforehand). So the story falls into **levels**: an event's level is
one more than the last level of its balls' earlier events. The events of one level touch
different balls, and each kind's events of a level are evaluated and chained together: one map
call on stacked inputs in pass one, one ``bmm`` in pass three, instead of one per event (a
64-ball box's 850 events are 39 levels, 68 batches; the juggling scene's 12 events 4;
:func:`~torchhoi.sim.detect.events.story_levels`).
Story order is kept inside each level and in every record the passes leave.
"""
from __future__ import annotations


import numpy as np

from ..detect import SegmentKind
from ..detect.events import story_levels
from .event_maps import ball_event, catch_event, collider_event, plane_event, release_event
from .records import D


class _Passes:
    """Pass one (a mixin of :class:`~torchhoi.sim.linear.LinearTrajectory`)."""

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

        def value(name):  # a parameter's value as NumPy (its Jacobian waits for the chain: ~0.3 ms a step)
            hit = values.get(name)
            if hit is None:
                hit = values[name] = self.param_value(name).numpy()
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
                # (np.array of a few same-shaped arrays: np.stack's checks cost 3-4x the copy)
                diff = [np.array(a) for a in zip(*(item[3] for item in items))]
                consts = {name: np.array([item[4][name] for item in items]) for name in items[0][4]}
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
        self._value_segments = state  # per ball: [kind, x0, v0, t0, a, offset] per segment (NumPy values)
        self._segments = self._local_out = None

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
