"""The sequential search for the next event: plane roots in closed form (or on an ODE flight's
samples), collider and ball roots by scans on the part paths' grid, refined and polished."""
from __future__ import annotations

import heapq
from dataclasses import replace

import numpy as np
import torch
from torch import Tensor

from ..contact import ball_gap, ball_normal, collider_contact, plane_roots
from ..contact.arrays import norm
from ..contact.rest import TOUCH
from ..paths import as_numpy
from .events import EventKind, _KIND_RANK, _TIME_TIE, DetectedEvent, SegmentKind, SimulationError
from .scans import _gap_and_speed_np, _illinois
from .segments import _Segment, _flight_boxes


class _Search:
    """The detector's search (a mixin of :class:`~torchhoi.sim.detect.detector._Detector`)."""

    def _sampled_plane_root(self, seg: _Segment, n: Tensor, d: float, t_now: float) -> float | None:
        """Plane root of an ODE flight: the gap scan on its samples (no closed form)."""
        nn_ = np.array(n.tolist())

        def gap_and_speed(T: np.ndarray):
            x, v = seg.state_np(T)
            return x @ nn_ - d - seg.radius, np.abs(v @ nn_)

        def gap_scalar(t: float) -> float:
            x, _ = seg.scalar_state(t)
            return sum(x[c] * float(nn_[c]) for c in range(3)) - d - seg.radius

        return self._scan_chunked(gap_and_speed, gap_scalar, t_now, self.t_end)

    # ---------------------------------------------------------------- gaps along a segment

    def _scan(self, gap_and_speed, gap_scalar, t0: float, t1: float, arm_gap: float = 0.0,
              armed_at_start: bool = False, depth: int = 0) -> tuple[float | None, bool]:
        """First approaching root of a gap on ``[t0, t1]``: sampled at the grid times (or, inside a
        suspect interval, at 17 points), refined by the Illinois method on ``gap_scalar``.

        With ``arm_gap > 0`` (a pair that was just released) only roots after the gap first
        exceeded ``arm_gap`` count: the pair must separate before it can touch again. Returns the
        root (or None) and whether the pair is armed at ``t1``."""
        if depth == 0:
            grid = self.paths.np_times
            lo, hi = np.searchsorted(grid, t0, side="right"), np.searchsorted(grid, t1, side="left")
            T = np.concatenate([[t0], grid[lo:hi], [t1]])
        else:
            T = np.linspace(t0, t1, 17)
        g, speed = gap_and_speed(T)
        bound = 1.5 * np.maximum(speed[1:], speed[:-1]) * np.diff(T)
        armed_all = np.maximum.accumulate(g > arm_gap) | armed_at_start
        armed = armed_all[:-1]
        positive = armed & (g[:-1] > 0)
        crossing = positive & (g[1:] <= 0)
        unsafe = positive & (g[1:] > 0) & (0.5 * (g[:-1] + g[1:] - bound) <= 0)
        for k in np.flatnonzero(crossing | unsafe):
            a, b = float(T[k]), float(T[k + 1])
            if crossing[k]:
                return _illinois(gap_scalar, a, b, float(g[k]), float(g[k + 1])), True
            if depth < 8:
                root, _ = self._scan(gap_and_speed, gap_scalar, a, b, arm_gap, True, depth + 1)
                if root is not None:
                    return root, True
        return None, bool(armed_all[-1])

    def _scan_chunked(self, gap_and_speed, gap_scalar, t0: float, t1: float, arm_gap: float = 0.0) -> float | None:
        """:meth:`_scan` over ``[t0, t1]`` in chunks that double from 32 grid steps: most roots are near."""
        chunk = 32 * self.paths.dt
        armed = False
        start = t0
        while start < t1:
            stop = min(t1, start + chunk)
            root, armed = self._scan(gap_and_speed, gap_scalar, start, stop, arm_gap, armed)
            if root is not None:
                return root
            start, chunk = stop, 2 * chunk
        return None

    def _collider_root(self, seg: _Segment, name: str, t_now: float, limit: float,
                       arm_gap: float = 0.0) -> float | None:
        if limit <= t_now:
            return None
        idx = self.point_index[name]
        collider = self.colliders[name]
        radius = collider.radius + seg.radius
        reach = radius + collider.core_pad
        # Broad phase: no contact is possible if the ball's and the collider's bounds over the
        # window are farther apart than the radii (the collider's from its sampled path, padded
        # by what cubic interpolation can add between samples).
        lo_b, hi_b = seg.box(t_now, limit)
        lo_c, hi_c = self.paths.box(t_now, limit, idx)
        if np.any(lo_b - hi_c > reach) or np.any(lo_c - hi_b > reach):
            return None

        if arm_gap == 0.0:  # (a ball just let go by this collider must move off it first)
            x, v = (np.array(f) for f in seg.scalar_state(t_now))
            pos, vel = (np.array(f) for f in self.paths.at_scalar(t_now, idx))
            with np.errstate(invalid="ignore", divide="ignore"):  # (a centre on the core: NaN, no contact)
                gap, n, vq = collider_contact(collider, x, list(pos), list(vel))
                if _approaching_contact(gap - seg.radius, n @ (v - vq)):
                    return t_now  # touching and pressing in: an impact now (not only crossings from outside)

        def gap_and_speed(T: np.ndarray):
            return _gap_and_speed_np(collider, *seg.state_np(T), *self.paths.at_np(T, idx), radius)

        def gap_scalar(t: float) -> float:
            pos, _ = self.paths.at_scalar(t, idx)
            x = np.array(seg.scalar_state(t)[0])
            points = [np.array(p) for p in pos]
            q, _ = collider.core_point(x, points, points)  # (velocities unused)
            return float(norm(x - q)) - radius

        root = self._scan_chunked(gap_and_speed, gap_scalar, t_now, limit, arm_gap)
        if root is None:
            return None
        return self._polish(seg, name, root, t_now, limit)

    def _polish(self, seg: _Segment, name: str, t: float, lo: float, hi: float) -> float:
        """Exact Newton steps on the gap (forward kinematics at the root of the interpolated
        paths, whose error is O(dt^4): one step leaves ~1e-15 s). The collider's
        points at the polished time (their exact states there: a kicking foot accelerates at
        ~170 m/s^2, so the velocity from before the step would move later bounces by ~1e-8 s)
        are kept for the impulse."""
        if not self.exact:
            return t  # the differentiable pass takes the exact Newton step
        idx = self.point_index[name]
        pos, vel = self.paths.exact(t, idx)
        x, v = seg.state(torch.tensor([t], dtype=torch.float64))
        g, n, vq = self._collider_gap(name, x, pos[None], vel[None])
        g = float(g[0]) - seg.radius
        g_dot = float((n[0] * (v[0] - vq[0])).sum())
        t_new = t - g / g_dot if g_dot < 0 else t
        if lo <= t_new <= hi and t_new != t:
            t = t_new
            pos, vel = self.paths.exact(t, idx)
        self._points_at[(name, t)] = (pos, vel)
        return t

    def _ball_root(self, si: _Segment, sj: _Segment, t_now: float, limit: float,
                   names: tuple[str, str] = ("a ball", "another")) -> float | None:
        if limit <= t_now:
            return None
        reach = si.radius + sj.radius
        lo_i, hi_i = si.box(t_now, limit)
        lo_j, hi_j = sj.box(t_now, limit)
        if np.any(lo_i - hi_j > reach) or np.any(lo_j - hi_i > reach):
            return None

        (xi, vi), (xj, vj) = ((np.array(f) for f in s.scalar_state(t_now)) for s in (si, sj))
        gap = ball_gap(xi, xj, si.radius, sj.radius)
        with np.errstate(invalid="ignore", divide="ignore"):  # (one centre on the other: no normal)
            n = ball_normal(xi, xj)
        rate = n @ (vi - vj)
        if _approaching_contact(gap, rate):
            return t_now  # touching and approaching: an impact now

        def gap_scalar(t: float) -> float:
            return float(ball_gap(np.array(si.scalar_state(t)[0]), np.array(sj.scalar_state(t)[0]), si.radius,
                                  sj.radius))

        closed = si.ode is None and sj.ode is None
        a_n = float(n @ (si._plain()[5] - sj._plain()[5])) if closed else 0.0
        pressed = abs(gap) <= TOUCH and a_n < -1e-9  # touching, their accelerations pulling them together
        if pressed and rate > 0:
            # just bounced apart, back within ~2 rate / |a_n|: maybe sooner than the next grid time
            # (a ball bouncing on a resting one ever lower), where the scan has no positive sample
            tau = 2 * rate / -a_n
            lo, hi = t_now + 0.5 * tau, min(limit, t_now + 2 * tau)
            if tau < 4 * self.paths.dt and lo < hi:
                g_lo, g_hi = gap_scalar(lo), gap_scalar(hi)
                if g_lo > 0 >= g_hi:
                    return _illinois(gap_scalar, lo, hi, g_lo, g_hi)
        if pressed and abs(rate) <= 1e-6:
            raise SimulationError(f"ball {names[0]!r} comes to rest on ball {names[1]!r} near t = {t_now:.6f} s "
                               "(their impacts ran out of speed while their accelerations press them "
                               "together): resting on a ball is not modelled; raise their restitution, or "
                               "exclude the pair (Scene.exclude_pair)")

        def gap_and_speed(T: np.ndarray):
            xi, vi = si.state_np(T)
            xj, vj = sj.state_np(T)
            return ball_gap(xi, xj, si.radius, sj.radius), norm(vi - vj)

        return self._scan_chunked(gap_and_speed, gap_scalar, t_now, limit)

    # ---------------------------------------------------------------- the event loop

    def run(self, max_events: int) -> list[DetectedEvent]:
        """The story from the start: repeatedly the earliest candidate event, applied.

        Candidates live in a heap (stale entries skipped by version): a ball's plane, collider
        and release candidates over the whole remaining horizon, searched again when its segment
        changes; ball pairs over a window of :attr:`pair_window` seconds (their swept bounds over
        a short window are small, so a vectorised overlap test leaves few pairs to scan), searched
        for every pair when the window moves on and for a changed ball's pairs at its events."""
        segs = self._start()
        events: list[DetectedEvent] = self._initial_contacts(segs)
        names = self.ball_names
        t_now = self.scene.start_time
        heap: list[tuple] = []
        version: dict[tuple, int] = {}
        keys_of: dict[str, set] = {n: set() for n in names}
        window_end = min(self.t_end, t_now + self.pair_window)

        def put(key: tuple, cand: tuple | None, *balls: str) -> None:
            version[key] = version.get(key, 0) + 1
            for b in balls:
                keys_of[b].add(key)
            if cand is not None:
                heapq.heappush(heap, (*cand, key, version[key]))

        def forget(ball: str) -> None:
            for key in keys_of[ball]:
                version[key] = version.get(key, 0) + 1
            keys_of[ball] = set()

        for name in names:
            self._search_ball(name, segs, t_now, put)
        self._bounds = (np.full((len(names), 3), np.inf), np.full((len(names), 3), -np.inf))
        self._window_bounds(set(names), segs, t_now, window_end)
        self._search_pairs(set(names), segs, t_now, window_end, put)
        while True:
            while heap and heap[0][-1] != version[heap[0][-2]]:
                heapq.heappop(heap)  # stale: its ball's segment changed since
            if (not heap or heap[0][0] > window_end) and window_end < self.t_end:
                # (no pair candidate is left: their roots lie inside the window that ended)
                start, window_end = window_end, min(self.t_end, window_end + self.pair_window)
                self._window_bounds(set(names), segs, start, window_end)
                self._search_pairs(set(names), segs, start, window_end, put)
                continue
            if not heap or heap[0][0] > self.t_end:
                return events
            if len(events) >= max_events:
                raise SimulationError(f"more than {max_events} events before t = {self.t_end:g} s (last at "
                                   f"{events[-1].time:.6g} s, {events[-1].kind} {events[-1].ball}/{events[-1].other})")
            t, _rank, i, other, kind, _key, _version = heapq.heappop(heap)
            ball = names[i]
            simultaneous = bool(events) and abs(events[-1].time - t) <= _TIME_TIE
            if simultaneous:
                events[-1] = replace(events[-1], simultaneous=True)
            self._check_chatter(events, kind, ball, other, t)
            rest_on, other_rest_on = self._apply(segs, kind, ball, other, t)
            events.append(DetectedEvent(t, kind, ball, other, rest_on, simultaneous, other_rest_on))
            t_now = t
            changed = {ball, other} if kind == EventKind.BALL else {ball}
            for b in changed:
                forget(b)
                self._search_ball(b, segs, t_now, put)
            self._window_bounds(changed, segs, t_now, window_end)
            self._search_pairs(changed, segs, t_now, window_end, put)

    def _search_ball(self, name: str, segs: dict[str, _Segment], t_now: float, put) -> None:
        """A ball's next release, plane and collider candidates from ``t_now`` (to the horizon)."""
        scene = self.scene
        i = self._index[name]
        seg = segs[name]
        if seg.kind == SegmentKind.HELD:
            put((name, "release", seg.grasp), (seg.release, _KIND_RANK[EventKind.RELEASE], i, seg.grasp,
                                               EventKind.RELEASE), name)
            return
        planes = [(pname, n, d) for pname, (n, d, _e) in self.planes.items()
                  if scene.collides(name, pname) and pname not in seg.rest_planes]
        if planes and seg.plane_event is None and seg.ode is None:  # closed form: every plane's root at once
            _, _, _, x0, v0, a = seg._plain()
            roots = plane_roots(x0, v0, a, seg.t0, np.stack([as_numpy(n) for _, n, _ in planes]),
                                np.array([d for _, _, d in planes]), seg.radius, t_now, _TIME_TIE).tolist()
        else:
            roots = [None] * len(planes)
        for (pname, n, d), t in zip(planes, roots):
            if seg.plane_event is not None:  # an ODE flight integrated to its contact
                t = seg.plane_event[0] if seg.plane_event[1] == pname and seg.plane_event[0] >= t_now else None
            elif seg.ode is not None:
                t = self._sampled_plane_root(seg, n, d, t_now)
            elif t != t:  # NaN: no root
                t = None
            put((name, "plane", pname), None if t is None else (t, _KIND_RANK[EventKind.PLANE], i, pname,
                                                                EventKind.PLANE), name)
        for cname in self.colliders:
            if not scene.collides(name, cname):
                continue
            arm = self.release_separation if seg.released_from == cname else 0.0
            t = self._collider_root(seg, cname, t_now, self.t_end, arm)
            cand = None
            if t is not None:
                grasp = next((g for g in self.catches.get((name, cname), [])
                              if g not in self.used_catches and t >= scene.grasps[g].catch_after), None)
                kind = EventKind.CATCH if grasp is not None else EventKind.COLLIDER
                cand = (t, _KIND_RANK[kind], i, grasp if grasp is not None else cname, kind)
            put((name, "collider", cname), cand, name)

    def _window_bounds(self, balls: set[str], segs: dict[str, _Segment], t0: float, t1: float) -> None:
        """Keep the bounds of ``balls``' centres over ``[t0, t1]`` (rows of ``self._bounds``; a
        held ball's are empty): taken for all at each window's start, for a ball again at its
        events. A ball's bounds from the window's start contain those of the rest of it, so the
        others' need not be taken again."""
        names = self.ball_names
        rows = [self._index[n] for n in balls if segs[n].kind != SegmentKind.HELD]
        lo, hi = self._bounds
        everyone = [self._index[n] for n in balls]
        lo[everyone], hi[everyone] = np.inf, -np.inf
        if rows and t1 > t0:
            lo[rows], hi[rows] = self._window_boxes([segs[names[k]] for k in rows], t0, t1)

    def _search_pairs(self, balls: set[str], segs: dict[str, _Segment], t0: float, t1: float, put) -> None:
        """Ball-pair candidates in ``[t0, t1]`` for every pair with a ball in ``balls``: one
        vectorised test of the kept bounds (:meth:`_window_bounds`), then the scan for the pairs
        whose bounds come within their radii."""
        names = self.ball_names
        if not t1 > t0:
            return
        lo, hi = self._bounds
        radii = self._radii
        for a_name in balls:
            a = self._index[a_name]
            if segs[a_name].kind == SegmentKind.HELD:
                continue
            reach = (radii + radii[a])[:, None]
            near = ~((lo - hi[a] > reach) | (lo[a] - hi > reach)).any(1) & self._pairs_collide[a]
            near[a] = False
            for b in np.flatnonzero(near).tolist():
                if names[b] in balls and b < a:
                    continue  # (a pair of two changed balls: searched once)
                i, j = min(a, b), max(a, b)
                t = self._ball_root(segs[names[i]], segs[names[j]], t0, t1, (names[i], names[j]))
                put((names[i], "ball", names[j]), None if t is None else (t, _KIND_RANK[EventKind.BALL], i,
                                                                          names[j], EventKind.BALL),
                    names[i], names[j])

    @staticmethod
    def _window_boxes(segs: list[_Segment], t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
        """Bounds ``(N, 3)`` of the segments' centres over ``[t0, t1]``: closed forms vectorised,
        ODE flights one by one."""
        lo, hi = np.empty((len(segs), 3)), np.empty((len(segs), 3))
        closed = [k for k, seg in enumerate(segs) if seg.ode is None]
        if closed:
            lo[closed], hi[closed] = _flight_boxes([segs[k] for k in closed], np.full(len(closed), t0),
                                                   np.full(len(closed), t1))
        for k, seg in enumerate(segs):
            if seg.ode is not None:
                lo[k], hi[k] = seg.box(t0, t1)
        return lo, hi


def _approaching_contact(gap: float, rate: float) -> bool:
    """A pair touching (``|gap| <= TOUCH``) whose gap shrinks: a contact at this instant, which
    the scans (crossings from a positive gap) cannot see. A pair that just bounced separates."""
    return abs(gap) <= TOUCH and rate < -1e-9
