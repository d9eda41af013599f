"""The sequential search for the next event: plane roots in closed form (or on an ODE flight's
samples), collider and ball roots by scans on the part paths' grid, refined and polished."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch
from torch import Tensor

from ..contact import ball_gap, ball_normal, collider_contact
from ..contact.arrays import norm
from ..contact.rest import TOUCH
from .events import EventKind, _KIND_RANK, _TIME_TIE, DetectedEvent
from .scans import _gap_and_speed_np, _illinois
from .segments import _Segment, _plane_root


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
            raise RuntimeError(f"ball {names[0]!r} comes to rest on ball {names[1]!r} near t = {t_now:.6f} s "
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
        scene = self.scene
        segs = self._start()
        events: list[DetectedEvent] = self._initial_contacts(segs)
        t_now = scene.start_time
        # First roots per pair over the whole remaining horizon, kept while neither ball's segment
        # changes: an event touches one or two balls, so only their pairs are searched again.
        roots: dict[tuple[str, str, str], float | None] = {}
        changed = set(self.ball_names)
        while True:
            for key in [k for k in roots if k[0] in changed or (k[1] == "ball" and k[2] in changed)]:
                del roots[key]
            best = None
            for i, name in enumerate(self.ball_names):
                seg = segs[name]
                if seg.kind == "held":
                    cand = (seg.release, _KIND_RANK[EventKind.RELEASE], i, seg.grasp, EventKind.RELEASE)
                    best = cand if best is None or cand < best else best
                    continue
                for pname, (n, d, _e) in self.planes.items():
                    if not scene.collides(name, pname) or pname in seg.rest_planes:
                        continue
                    key = (name, "plane", pname)
                    if key not in roots:
                        roots[key] = self._sampled_plane_root(seg, n, d, t_now) if seg.ode is not None else \
                            _plane_root(seg, n, d, seg.radius, t_now)
                    t = roots[key]
                    if t is not None:
                        cand = (t, _KIND_RANK[EventKind.PLANE], i, pname, EventKind.PLANE)
                        best = cand if best is None or cand < best else best
                for cname in self.colliders:
                    if not scene.collides(name, cname):
                        continue
                    key = (name, "collider", cname)
                    if key not in roots:
                        arm = self.release_separation if seg.released_from == cname else 0.0
                        roots[key] = self._collider_root(seg, cname, t_now, self.t_end, arm)
                    t = roots[key]
                    if t is not None:
                        grasp = next((g for g in self.catches.get((name, cname), [])
                                      if g not in self.used_catches and t >= scene.grasps[g].catch_after), None)
                        catching = grasp is not None
                        cand = (t, _KIND_RANK[EventKind.CATCH if catching else EventKind.COLLIDER], i, grasp if catching else cname,
                                EventKind.CATCH if catching else EventKind.COLLIDER)
                        best = cand if best is None or cand < best else best
                for j in range(i + 1, len(self.ball_names)):
                    other = self.ball_names[j]
                    if segs[other].kind == "held" or not scene.collides(name, other):
                        continue
                    key = (name, "ball", other)
                    if key not in roots:
                        roots[key] = self._ball_root(seg, segs[other], t_now, self.t_end, (name, other))
                    t = roots[key]
                    if t is not None:
                        cand = (t, _KIND_RANK[EventKind.BALL], i, other, EventKind.BALL)
                        best = cand if best is None or cand < best else best
            if best is None or best[0] > self.t_end:
                return events
            if len(events) >= max_events:
                raise RuntimeError(f"more than {max_events} events before t = {self.t_end:g} s (last at "
                                   f"{events[-1].time:.6g} s, {events[-1].kind} {events[-1].ball}/{events[-1].other})")
            t, _rank, i, other, kind = best
            ball = self.ball_names[i]
            simultaneous = bool(events) and abs(events[-1].time - t) <= _TIME_TIE
            if simultaneous:
                events[-1] = replace(events[-1], simultaneous=True)
            self._check_chatter(events, kind, ball, other, t)
            rest_on, other_rest_on = self._apply(segs, kind, ball, other, t)
            events.append(DetectedEvent(t, kind, ball, other, rest_on, simultaneous, other_rest_on))
            t_now = t
            changed = {ball, other} if kind == EventKind.BALL else {ball}


def _approaching_contact(gap: float, rate: float) -> bool:
    """A pair touching (``|gap| <= TOUCH``) whose gap shrinks: a contact at this instant, which
    the scans (crossings from a positive gap) cannot see. A pair that just bounced separates."""
    return abs(gap) <= TOUCH and rate < -1e-9
