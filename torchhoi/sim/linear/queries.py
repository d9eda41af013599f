"""What constraints ask of an evaluated closed-form story: ball and body-part states with their
Jacobians, positions along given directions (a gap's rows), event times, display samples."""
from __future__ import annotations

from bisect import bisect_right
from typing import Sequence

import numpy as np
import torch
from torch import Tensor

from ...motion import BodyPart
from ...motion.chains import part_values
from ..contact import held_position
from ..detect import DetectedEvent, SegmentKind
from ..flight import ballistic
from .records import D, StateJet, _PLACEHOLDERS, _Seg


class _Queries:
    """The queries (a mixin of :class:`~torchhoi.sim.linear.LinearTrajectory`)."""

    def _segment_index(self, ball: str, t: float) -> int:
        """The last of ``ball``'s segments that starts at or before ``t`` (the first before any):
        the plan's start times are in the story's order, so a bisection."""
        starts = self._plan_starts.get(ball)
        if starts is None:
            starts = self._plan_starts[ball] = [t0 for t0, _, _ in self._plan[ball]]
        return max(bisect_right(starts, t) - 1, 0)

    def ball_state(self, ball: str, times: Sequence[float]) -> StateJet:
        """The ball's position and velocity at ``times`` (fixed floats) with their Jacobians."""
        if ball not in self._plan:
            raise KeyError(f"no ball {ball!r}; balls: {', '.join(self._plan)}")
        times = [float(t) for t in times]
        if self.recording:
            if times:
                self._read(ball, max(times))
            for t in times:
                k = self._segment_index(ball, t)
                if self._plan[ball][k][1] == SegmentKind.HELD:
                    self._request(self._plan[ball][k][2], t)
            return self._placeholder(len(times))
        index = [self._segment_index(ball, t) for t in times]
        segs = self._segments_of(ball, max(index, default=0))
        if all(segs[k].kind != SegmentKind.HELD for k in index):  # all in flight: one gather, one evaluation
            return self._flights(ball, index, times)
        T = len(times)
        x = torch.zeros(T, 3, dtype=D)
        v = torch.zeros(T, 3, dtype=D)
        dx = torch.zeros(T, 3, self.n_u, dtype=D)
        dv = torch.zeros(T, 3, self.n_u, dtype=D)
        for rows, s, part in self._by_segment(ball, index):
            if part is not None:
                values = self._held(s, part)
            else:
                values = self._flight(s, torch.tensor([times[i] for i in rows], dtype=D), None)
            r = torch.tensor(rows, dtype=torch.long)
            x[r], dx[r], v[r], dv[r] = values
        return StateJet(x, dx, v, dv)

    def _by_segment(self, ball: str, index: list[int]) -> list[tuple[list[int], _Seg, tuple | None]]:
        """The samples in segments ``index`` (one per sample) grouped by segment: ``(rows,
        segment, the part's states at its held rows or None)``, the held rows' jets taken in
        request order (as the recording pass asked for them)."""
        segs = self._segments_of(ball, max(index, default=0))
        held = [i for i, k in enumerate(index) if segs[k].kind == SegmentKind.HELD]
        jets = self._take(len(held)) if held else None
        at = {i: n for n, i in enumerate(held)}  # a held row's place among the held rows
        by_segment: dict[int, list[int]] = {}
        for i, k in enumerate(index):
            by_segment.setdefault(k, []).append(i)
        groups = []
        for k in sorted(by_segment):
            rows = by_segment[k]
            part = None
            if segs[k].kind == SegmentKind.HELD:
                first = at[rows[0]]
                if all(at[i] == first + n for n, i in enumerate(rows)):  # (sorted times: views, no copies)
                    part = self._at_request(tuple(f[first: first + len(rows)] for f in jets))
                else:
                    pick = torch.tensor([at[i] for i in rows], dtype=torch.long)
                    part = self._at_request(tuple(f[pick] for f in jets))
            groups.append((rows, segs[k], part))
        return groups

    def ball_positions(self, ball: str, times: Sequence[float]) -> tuple[Tensor, object]:
        """The ball's positions ``(T, 3)`` at ``times`` and ``rows(N)``: the rows
        ``N_t . dx(t)/du`` ``(T, n_u)`` along directions ``N`` ``(T, 3)`` (a gap's rows), without
        the ``(T, 3, n_u)`` Jacobians of :meth:`ball_state` (its requests are the same)."""
        if self.recording:
            jet = self.ball_state(ball, times)
            return jet.position, lambda N: jet.d_position[:, 0, :]
        times = [float(t) for t in times]
        groups = self._by_segment(ball, [self._segment_index(ball, t) for t in times])
        positions, pieces = [], []
        for rows, seg, part in groups:
            if part is None:
                tau = torch.tensor([times[i] for i in rows], dtype=D) - seg.t0
                v = seg.v0 + seg.a * tau[:, None]
                positions.append(seg.x0 + (seg.v0 + 0.5 * seg.a * tau[:, None]) * tau[:, None])
                pieces.append((seg, tau, v, None))
            else:
                arm = part[1] @ seg.offset  # R o
                positions.append(part[0] + arm)
                pieces.append((seg, None, arm, part))
        order = [i for rows, _, _ in groups for i in rows]  # the samples in segment order
        gather = permute = None
        if order != sorted(order):
            gather = torch.tensor(order, dtype=torch.long)
            permute = torch.argsort(gather)
        x = torch.cat(positions) if len(positions) > 1 else positions[0]
        if permute is not None:
            x = x[permute]

        def rows(N: Tensor) -> Tensor:
            N = N if gather is None else N[gather]
            out, start = [], 0
            for (seg, tau, v_or_arm, part), (r, _, _) in zip(pieces, groups):
                n = N[start: start + len(r)]
                start += len(r)
                if part is None:  # x = x0 + v0 tau + a tau^2 / 2: dx = dx0 + tau dv0 - v dt0
                    out.append(torch.addr(n @ seg.dx0 + tau[:, None] * (n @ seg.dv0), (n * v_or_arm).sum(-1), seg.dt0,
                                          alpha=-1.0))
                else:  # x = p + R o: dx = dp + R do - [R o]x dtheta, so n.dx = n.dp + (R^T n).do - (n x Ro).dtheta
                    _, R, _, _, dp, dth, _, _ = part
                    out.append(torch.einsum("tc,tcu->tu", n, dp)
                               + (R.transpose(1, 2) @ n[:, :, None]).squeeze(-1) @ seg.d_offset
                               - torch.einsum("tc,tcu->tu", torch.linalg.cross(n, v_or_arm, dim=-1), dth))
            J = torch.cat(out) if len(out) > 1 else out[0]
            return J if permute is None else J[permute]

        return x, rows

    def _flights(self, ball: str, index: list[int], times: list[float]) -> StateJet:
        """Closed-form states at ``times`` in the free or resting segments ``index``, vectorised."""
        if len(times) == 1:  # one time (most constraints): the segment's fused update, no gathers
            x, dx, v, dv = self._flight(self._segments_of(ball, index[0])[index[0]], torch.tensor(times[0], dtype=D), None)
            return StateJet(x[None], dx[None], v[None], dv[None])
        stacked = self._stacked.get(ball)
        if stacked is None:
            segs = self._segments_of(ball, max(index))
            stacked = tuple(torch.stack([getattr(s, f) for s in segs])
                            for f in ("t0", "dt0", "x0", "dx0", "v0", "dv0", "a"))
            self._stacked[ball] = stacked
        k = torch.tensor(index, dtype=torch.long)
        t0, dt0, x0, dx0, v0, dv0, a = (f[k] for f in stacked)
        tau = (torch.tensor(times, dtype=D) - t0)[:, None]
        v = v0 + a * tau
        x = x0 + (v0 + 0.5 * a * tau) * tau
        shift = dt0[:, None, :]
        return StateJet(x, dx0 + tau[..., None] * dv0 - v[:, :, None] * shift, v, dv0 - a[:, :, None] * shift)

    def positions(self, times: Tensor) -> dict[str, Tensor]:
        """Every ball's positions ``(T, 3)`` at ``times`` ``(T,)``, values only (a display's samples
        of the evaluated story, no Jacobians): flights in closed form, held balls on their parts
        (``x = p + R o``) from one chain-only kinematics pass per motion."""
        times = torch.as_tensor(times, dtype=D).reshape(-1)
        # pass one's segment values (every ball's, whatever the rows' cone), held ones on the plan's points
        held = list({id(point): point for plan in self._plan.values() for _, kind, point in plan
                     if kind == SegmentKind.HELD}.values())
        frames = {id(p): state for p, state in zip(held, part_values(held, times))}
        out = {}
        for ball, segs in self._value_segments.items():
            starts = torch.tensor([float(s[3]) for s in segs], dtype=D)
            index = ((times[:, None] >= starts).sum(-1) - 1).clamp(0, len(segs) - 1)
            x0, v0, a = (torch.from_numpy(np.stack([s[f] for s in segs]))[index] for f in (1, 2, 4))
            x, _ = ballistic(x0, v0, a, (times - starts[index])[:, None])
            for k, s in enumerate(segs):
                if s[0] == SegmentKind.HELD:
                    part = frames[id(self._plan[ball][k][2])]
                    offset = torch.from_numpy(np.asarray(s[5], dtype=np.float64))
                    x = torch.where((index == k)[:, None], held_position(part.position, part.rotation, offset), x)
            out[ball] = x
        return out

    def part_state(self, character: str, joint: str, offset, times: Sequence[float]) -> StateJet:
        """A body-part point's position and velocity at ``times`` with their Jacobians."""
        if character not in self.scene.characters:
            raise KeyError(f"no character {character!r}; characters: {', '.join(self.scene.characters)}")
        times = [float(t) for t in times]
        if self.recording:
            key = (character, joint, tuple(float(c) for c in offset))
            point = self._parts.get(key)
            if point is None:
                point = self._parts[key] = BodyPart.on(self.scene.characters[character], joint, offset)
            for t in times:
                self._request(point, t)
            return self._placeholder(len(times))
        jet = self._take(len(times))
        return StateJet(jet[0], jet[6], jet[2], jet[8])

    def _find_event(self, kind: str, ball: str, other: str, occurrence: int) -> DetectedEvent:
        seen = 0
        for e in self.detected:
            if (e.kind, e.ball, e.other) == (kind, ball, other):
                if seen == occurrence:
                    return e
                seen += 1
        raise LookupError(f"the story has no {kind} event #{occurrence} of {ball!r} with {other!r}")

    def event_time(self, kind: str, ball: str, other: str, occurrence: int) -> tuple[Tensor, Tensor]:
        """The ``occurrence``-th ``kind`` event of ``ball`` with ``other``: its time and Jacobian ``(n_u,)``."""
        e = self._find_event(kind, ball, other, occurrence)
        if self.recording:
            self._read_event(e)
            return torch.tensor(e.time, dtype=D), torch.zeros(1, dtype=D)
        (_, t, dt), _ = self._event_rows(e)
        return t, dt

    def event_position(self, kind: str, ball: str, other: str, occurrence: int) -> tuple[Tensor, Tensor]:
        """Where ``ball``'s centre is at that event (at its time ``t_c``) ``(3,)`` and its
        Jacobian ``(3, n_u)``, the event time's own row included (``x_u + v dt_c/du``)."""
        e = self._find_event(kind, ball, other, occurrence)
        if self.recording:
            self._read_event(e)
            jet = self._placeholder(1)
            return jet.position[0], jet.d_position[0]
        return self._event_rows(e)[1]

    def _read_event(self, e: DetectedEvent) -> None:
        """Note (recording pass) that a constraint reads event ``e`` (its balls there)."""
        for b in e.balls:
            self._read(b, e.time)

    @staticmethod
    def _placeholder(n: int) -> StateJet:
        """What the recording pass hands constraints: the right shapes but one column (its
        arithmetic is discarded; n_u-wide rows would cost as much as the real pass), made once
        per size (read-only: a constraint's arithmetic makes new tensors)."""
        hit = _PLACEHOLDERS.get(n)
        if hit is None:
            with torch.inference_mode(False):  # ordinary tensors, whichever mode made them first
                z = torch.zeros(n, 3, dtype=D)
                dz = torch.zeros(n, 3, 1, dtype=D)
                hit = _PLACEHOLDERS[n] = StateJet(z + 1.0, dz, z, dz)
        return hit

    def refined(self) -> list[DetectedEvent]:
        """The story with each event at its Newton-corrected time (what :meth:`evaluate` found)."""
        return [e.at(t) for e, t in zip(self.detected, self._times)]

    def time_error(self) -> float:
        """Largest ``|t_c - t*|`` of the story's events (s): how far from its roots it was evaluated."""
        return max((abs(t - e.time) for e, t in zip(self.detected, self._times)), default=0.0)
