"""Passes two and three of the closed-form story: every kind's local Jacobians in one batched call
(:func:`~torchhoi.sim.contact.duals.dual_jacobians`: the maps on NumPy dual numbers, forward mode;
1.9 -> 0.8 ms for a juggling story's catches and releases against one reverse pass of
:func:`~.event_maps.batched_jacobians` each, which tests hold them to), then the chain
``d(out) = J_local @ d(in)`` level by level, a level's events of a kind in one ``bmm``, in one of
two column spaces:

* **the controls** (``n_u`` columns: the rows), only for the events whose rows the constraints
  read: a constraint reads a ball's state at a time, or an event, and what it reads depends on
  that ball's earlier events and, through ball pairs, on the other balls' events before the pair
  met. That **cone** (the recording pass collects what is read; :meth:`_Chain._cone` closes it
  backwards along the story) is all of a juggling story, but three of a 64-ball box's 850 events
  for a pin on one ball at 1 s;
* **one direction** ``du`` (one column: ``dS/du @ du``), for the first-order time shifts
  ``dT @ du`` of the events outside the cone (:meth:`_Chain.time_shifts`: the story tracker's
  prediction at the next point), started from the cone's rows times ``du``. Inputs that are zero
  (parameters that are no controls, or controls ``du`` does not move) are views of one zero row
  and take no part in the products, so the events ``du`` does not reach cost no ``bmm``.

A query outside the cone (a caller's own constraint that reads what the recording pass did not
see) runs the chain for every event first, so the rows are whatever was asked.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np
import torch
from torch import Tensor

from ..detect import SegmentKind
from ..contact.duals import dual_jacobians
from .records import D, _Seg


#: each map's output fields (sizes along its output axis), by batch kind: a release's (and a ball
#: held from the start's) ``x, v``; a catch's ``t_c, x, v, offset``; a ball pair's ``t_c, x_a, v_a,
#: x_b, v_b``; an impact's ``t_c, x, v`` (a field of size 1 is a scalar)
_LAYOUT = {"release": (3, 3), "catch": (1, 3, 3, 3), "ball": (1, 3, 3, 3, 3), "plane": (1, 3, 3), "collider": (1, 3, 3)}


def _fields(batch: Tensor, sizes: tuple[int, ...]) -> list[tuple[Tensor, ...]]:
    """``batch`` ``(K, m, ...)`` split along its output axis into fields of ``sizes``, each as ``K``
    views (a size-1 field without its axis): one split and an unbind per field for a batch of
    events, instead of slicing each event's output (~3 us a slice)."""
    return [(part.squeeze(1) if n == 1 else part).unbind(0) for n, part in zip(sizes, torch.split(batch, sizes, 1))]


class _Space(NamedTuple):
    """The columns a chain's rows are taken in: ``width`` of them; a parameter's rows
    ``(*shape, width)`` by name; a kinematics jet's rows ``(..., n_u)`` mapped into the space; the
    zero row ``(width,)`` that rows of no dependence are views of."""

    width: int
    param: Callable[[str], Tensor]
    jet: Callable[[Tensor], Tensor]
    zero: Tensor


class _Chain:
    """Passes two and three (a mixin of :class:`~torchhoi.sim.linear.LinearTrajectory`)."""

    def _read(self, ball: str, t: float) -> None:
        """Note (recording pass) that a constraint reads ``ball``'s state at time ``t``."""
        if t > self._reads.get(ball, -np.inf):
            self._reads[ball] = t

    def _cone(self) -> list[bool]:
        """Which of the story's events the constraints' reads depend on: walking the story
        backwards, an event of a ball read at or after it is in, and a ball pair's two balls are
        then read up to the pair's time."""
        bound = dict(self._reads)
        inside = [False] * len(self.detected)
        for i in range(len(self.detected) - 1, -1, -1):
            e = self.detected[i]
            if any(e.time <= bound.get(b, -np.inf) for b in e.balls):
                inside[i] = True
                for b in e.balls:
                    if e.time > bound.get(b, -np.inf):
                        bound[b] = e.time
        return inside

    def _local(self) -> None:
        """Pass two: every kind's values and local Jacobians, one batched call each (once)."""
        if getattr(self, "_local_out", None) is not None:
            return
        self._local_out = {}
        for key, (fn, static, diff, consts, _) in self._groups.items():
            inputs = [np.concatenate(a) for a in zip(*diff)]
            batched = {name: np.concatenate([c[name] for c in consts]) for name in consts[0]}
            out, J = dual_jacobians(fn, inputs, static, batched)
            self._local_out[key] = (_fields(torch.from_numpy(out), _LAYOUT[key[0]]), torch.from_numpy(J))

    def _controls_space(self) -> _Space:
        return _Space(self.n_u, lambda name: self.param(name)[1], lambda rows: rows, self._zero_u)

    def _chain(self, everything: bool = False) -> None:
        """The rows of the cone's events (of every event with ``everything``): passes two and three."""
        self._local()
        scene = self.scene
        n_held = len(self._steps) - len(self.detected)
        inside = [True] * len(self.detected) if everything else self._cone()
        segs: dict[str, list[_Seg]] = {}
        start = torch.tensor(scene.start_time, dtype=D)
        g = scene.gravity.detach().to(D)
        for name in scene.balls:
            x0, dx0 = self.param(f"balls.{name}.position")
            v0, dv0 = self.param(f"balls.{name}.velocity")
            segs[name] = [_Seg(SegmentKind.FREE, start, self._zero_u, x0, dx0, v0, dv0, g)]
        self._index = {id(e): i for i, e in enumerate(self.detected)}
        self._catch_time: dict = {}
        self._events: list = [None] * len(self.detected)
        self._places: dict = {}
        levels = [[self._steps[n_held + i] for i in level if inside[i]] for level in self._story_levels]
        self._run(self._controls_space(), [self._steps[:n_held]] + levels, segs, self._catch_time, self._events,
                  self._places)
        self._segments, self._inside, self._stacked = segs, inside, {}

    def _chain_everything(self) -> None:
        """The chain for every event (a query outside the cone)."""
        if not all(self._inside):
            self._chain(everything=True)

    def time_shifts(self, du: Tensor) -> list[float]:
        """Every event's first-order time shift ``dT/du @ du`` (s) for a step ``du`` ``(n_u,)``:
        the cone's from their rows, the others by the chain along ``du`` (module docstring)."""
        self._chained()
        du = du.to(D)
        n = len(self.detected)
        rows = [i for i in range(n) if self._inside[i]]
        shifts = [0.0] * n
        if rows:
            for i, s in zip(rows, (torch.stack([self._events[i][2] for i in rows]) @ du).tolist()):
                shifts[i] = s
        if len(rows) == n:
            return shifts
        space = self._direction_space(du)

        def project(rows: Tensor) -> Tensor:  # a cone row into the direction's one column (zero: a view)
            p = (rows @ du)[..., None]
            return p if bool(p.any()) else space.zero.expand_as(p)

        segs = {b: [line[-1]._replace(dt0=project(line[-1].dt0), dx0=project(line[-1].dx0), dv0=project(line[-1].dv0),
                                      d_offset=None if line[-1].d_offset is None else project(line[-1].d_offset))]
                for b, line in self._segments.items()}
        catch_time = {k: (t, project(dt)) for k, (t, dt) in self._catch_time.items()}
        # the balls du reaches: those its ball parameters belong to, and those whose state at the
        # cone's end it moves (a plane's, a collider's, a grasp's or a motion's control: all)
        zero_ptr = space.zero.data_ptr()
        reached = {b for b, line in segs.items() if any(f is not None and f.data_ptr() != zero_ptr
                                                        for f in (line[0].dt0, line[0].dx0, line[0].dv0, line[0].d_offset))}
        moved = (du != 0).tolist()
        for name, sl in self.columns.items():
            if any(moved[sl]):
                kind, _, rest = name.partition(".")
                reached |= {rest.partition(".")[0]} if kind == "balls" else set(self.scene.balls)
        events: list = [None] * n
        levels = [[self._steps[len(self._steps) - n + i] for i in level if not self._inside[i]]
                  for level in self._story_levels]
        self._run(space, levels, segs, catch_time, events, {}, reached=reached)
        for i, item in enumerate(events):
            if item is not None:
                shifts[i] = float(item[2][0])
        return shifts

    def _direction_space(self, du: Tensor) -> _Space:
        """The one-column space along ``du``: a parameter's rows ``dp/du @ du``, the zero row's
        views where ``du`` does not move it (no control, or none of its columns)."""
        zero = torch.zeros(1, dtype=D)
        moved = (du != 0).tolist()
        cache: dict[str, Tensor] = {}

        def param(name: str) -> Tensor:
            hit = cache.get(name)
            if hit is None:
                value, rows = self.param(name)
                sl = self.columns.get(name)
                if sl is None or not any(moved[sl]):
                    hit = zero.expand(*value.shape, 1)
                else:
                    hit = (rows @ du)[..., None]
                cache[name] = hit
            return hit

        return _Space(1, param, lambda rows: (rows @ du)[..., None], zero)

    def _run(self, space: _Space, levels: list[list[tuple]], segs: dict[str, list[_Seg]], catch_time: dict,
             events: list, places: dict, reached: set[str] | None = None) -> None:
        """Pass three over ``levels`` (lists of steps; the first the balls held from the start) in
        ``space``: each ball's segments appended to ``segs`` (its last the state before its next
        step), ``events[i] = (event, t, dt)`` and ``places[id(event)] = (x, dx)``. With
        ``reached`` (the balls whose rows are not zero; it grows as a ball pair meets one), the
        steps of the other balls are left out: their rows stay zero (no entry in ``events``)."""
        scene = self.scene
        g = scene.gravity.detach().to(D)
        zero = space.zero
        zero_ptr = zero.data_ptr()  # (rows of no dependence are views of it)
        start = torch.tensor(scene.start_time, dtype=D)
        local_out = self._local_out
        rows_of = space.param

        def blocks(s):
            return [s.dx0, s.dv0, s.dt0[None]]

        def after(b, rest_on, t, dt, x, dx, v, dv):
            if not rest_on:
                segs[b].append(_Seg(SegmentKind.FREE, t, dt, x, dx, v, dv, g))
                return
            P = self._rest_projection(rest_on)
            segs[b].append(_Seg(SegmentKind.REST, t, dt, x, dx, P @ v, P @ dv, P @ g))

        d_scalar = lambda name: rows_of(name)[None]  # noqa: E731  (a scalar parameter's row)

        def release_rows(e) -> Tensor:
            grasp = scene.grasps[e.other]
            if grasp.held_from_start:
                return rows_of(f"grasps.{e.other}.release_time")
            caught = catch_time.get(e.other)  # (none along a direction that did not reach the catch: zero)
            return (zero if caught is None else caught[1]) + rows_of(f"grasps.{e.other}.hold")

        def inputs(step) -> list:
            """The rows ``d(in)`` of a step's map: the states before it, the parts and parameters it meets."""
            kind, e = step[0], step[1]
            if kind == "held":
                jet = step[4]
                return [space.jet(jet[6]), space.jet(jet[7]), space.jet(jet[8]), space.jet(jet[9]),
                        rows_of(f"grasps.{step[2]}.offset"), zero[None]]
            s, jet = segs[e.ball][-1], step[3]
            if kind == "release":
                return [space.jet(jet[6]), space.jet(jet[7]), space.jet(jet[8]), space.jet(jet[9]), s.d_offset,
                        release_rows(e)[None]]
            if kind == "catch":
                return [*blocks(s), space.jet(jet[6]), space.jet(jet[7]), space.jet(jet[8])]
            if kind == "ball":
                return [*blocks(s), *blocks(segs[e.other][-1]), d_scalar(f"balls.{e.ball}.restitution"),
                        d_scalar(f"balls.{e.other}.restitution")]
            if e.kind == "plane":
                return [*blocks(s), rows_of(f"planes.{e.other}.normal"), d_scalar(f"planes.{e.other}.offset"),
                        d_scalar(f"balls.{e.ball}.restitution"), d_scalar(f"planes.{e.other}.restitution")]
            return [*blocks(s), *(space.jet(j[6]) for j in jet), *(space.jet(j[8]) for j in jet),
                    d_scalar(f"balls.{e.ball}.restitution"), d_scalar(f"colliders.{e.other}.restitution")]

        def finish(step, out, d) -> None:
            """The segments after a step, from its map's output ``out`` and rows ``d`` (their fields)."""
            kind, e = step[0], step[1]
            if kind == "held":
                _, b, gname, _, _ = step
                o = self.param(f"grasps.{gname}.offset")[0]
                point = scene.colliders[scene.grasps[gname].collider].points[0]
                segs[b][0] = _Seg(SegmentKind.HELD, start, zero, out[0], d[0], out[1], d[1], g, point, o,
                                  rows_of(f"grasps.{gname}.offset"))
                catch_time[gname] = (start, zero)
                return
            index = self._index[id(e)]
            if kind == "release":
                grasp = scene.grasps[e.other]
                if grasp.held_from_start:
                    t_r = self.param(f"grasps.{e.other}.release_time")[0]
                elif e.other in catch_time:
                    t_r = catch_time[e.other][0] + self.param(f"grasps.{e.other}.hold")[0]
                else:  # (a catch along a direction that did not reach it: pass one's time)
                    t_r = torch.tensor(self._times[index], dtype=D)
                dt_r = release_rows(e)
                segs[e.ball].append(_Seg(SegmentKind.FREE, t_r, dt_r, out[0], d[0], out[1], d[1], g))
                events[index] = (e, t_r, dt_r)
                places[id(e)] = (out[0], d[0])
                return
            if kind == "catch":
                cname = scene.grasps[e.other].collider
                segs[e.ball].append(_Seg(SegmentKind.HELD, out[0], d[0], out[1], d[1], out[2], d[2], g,
                                         scene.colliders[cname].points[0], out[3], d[3]))
                catch_time[e.other] = (out[0], d[0])
            elif kind == "ball":
                after(e.ball, e.rest_on, out[0], d[0], out[1], d[1], out[2], d[2])
                after(e.other, e.other_rest_on, out[0], d[0], out[3], d[3], out[4], d[4])
            else:  # a plane's or a collider's impact
                after(e.ball, e.rest_on, out[0], d[0], out[1], d[1], out[2], d[2])
            events[index] = (e, out[0], d[0])
            places[id(e)] = (out[1], d[1])  # [t_c, x, ...] for every other kind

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
                blocks_ = [inputs(step) for step in key_steps]
                # an input that is the zero row in every event of the batch (a frozen plane's normal
                # and offset; along a direction, what it does not move) takes no part in the product
                skip = [all(b[k].data_ptr() == zero_ptr for b in blocks_) for k in range(len(blocks_[0]))]
                if space.width == 0 or all(skip):  # (no controls, or none that reaches these events)
                    d_all = zero.expand(len(slots), J.shape[1], space.width)
                else:
                    first = slots[0]
                    if slots == list(range(first, first + len(slots))):
                        J_level = J[first: first + len(slots)]
                    else:
                        J_level = J[torch.tensor(slots, dtype=torch.long)]
                    if any(skip):
                        columns, at = [], 0
                        for block, drop in zip(blocks_[0], skip):
                            if not drop:
                                columns += range(at, at + block.shape[0])
                            at += block.shape[0]
                        J_level = J_level[:, :, torch.tensor(columns, dtype=torch.long)]
                        blocks_ = [[r for r, drop in zip(b, skip) if not drop] for b in blocks_]
                    rows = torch.cat([r for b in blocks_ for r in b])
                    d_all = torch.bmm(J_level, rows.reshape(len(slots), -1, space.width))
                d_fields = _fields(d_all, _LAYOUT[key[0]])
                for k, (step, slot) in enumerate(zip(key_steps, slots)):
                    finish(step, tuple(f[slot] for f in outs), tuple(f[k] for f in d_fields))

        for level in levels:
            if reached is not None:
                level = [step for step in level if not reached.isdisjoint(step[1].balls)]
                for step in level:
                    reached.update(step[1].balls)
            chain(level)
