"""Pass 1 of a simulation: find the event sequence on detached values (no gradients).

Each ball is in one segment at a time: ``free`` (ballistic, ``x = x0 + v0 tau + g tau^2 / 2``),
``rest`` (on a plane, sliding with gravity's tangential part, so it stops generating bounces: no
Zeno loop) or ``held`` (riding on a grasping body part until its release time). The next event of
a free or resting ball is the earliest approaching root of a gap:

* against a plane: the closed-form root of a quadratic;
* against a moving collider or another ball: a scan of the gap on the part paths' time grid
  (:class:`~torchhoi.sim.paths.PartPaths`), where an interval is also searched when the gap could
  dip below zero inside it (``(g_i + g_{i+1} - S dt) / 2 <= 0`` with ``S`` a bound on the relative
  speed), so fast balls do not tunnel through thin parts; brackets are solved by the Illinois
  method and polished by exact Newton steps.

Only crossings from positive to non-positive gap count (approaching only; a pair that just
touched separates first), positions are never nudged, and ties are broken by (time, kind, ball,
other) and reported as ``simultaneous``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import torch
from torch import Tensor

from .bodies import collider_points
from .contact import (ball_gap, ball_impulse, ball_normal, catch_offset, collider_contact, held_state, plane_root,
                      surface_impulse)
from .contact.arrays import norm
from .flight import AirForces, ode_flight
from .paths import PartPaths, as_numpy, cross_np, hermite_np

__all__ = ["DetectedEvent", "detect_events", "track_events"]

# Differences for refine()'s Taylor expansions on a small step: releases sit on spline knots, where
# the jerk jumps; a 1e-5 s central difference there is 1e-2 m/s^2 off, a 1e-7 s one 1e-4 (roundoff 1e-8).
_REFINE_STEP = 1e-7
_KIND_RANK = {"release": 0, "plane": 1, "collider": 2, "catch": 2, "ball": 3}
_TIME_TIE = 1e-12
_INSIDE = 1e-4  # m: a flight this deep inside a collider is a contact that was missed


@dataclass(frozen=True)
class DetectedEvent:
    """One event of pass 1: ``kind`` is ``plane``, ``collider``, ``ball``, ``catch``, ``release``
    or ``rest`` (a ball that starts at rest on a plane); ``other`` names the plane, collider,
    other ball, or (catch/release) the grasp."""

    time: float
    kind: str
    ball: str
    other: str
    rests: bool = False
    simultaneous: bool = False

    def at(self, time: float) -> "DetectedEvent":
        """The same event at another ``time`` (``dataclasses.replace`` costs ~2x: a story's
        events are moved every edit step)."""
        return DetectedEvent(time, self.kind, self.ball, self.other, self.rests, self.simultaneous)


@dataclass
class _Segment:
    kind: str
    radius: float
    t0: float
    x0: Tensor
    v0: Tensor
    a: Tensor
    rest_plane: str | None = None
    grasp: str | None = None
    release: float = math.inf
    offset: Tensor | None = field(default=None, repr=False)
    released_from: str | None = None  # the collider that just let go: masked until they separate
    w: Tensor | None = field(default=None, repr=False)  # spin (world frame), constant in flight
    ode: tuple | None = field(default=None, repr=False)  # (forces, sample times, X, V) of an ODE flight
    _floats: tuple | None = field(default=None, repr=False)

    def _plain(self) -> tuple:
        if self._floats is None:
            x0, v0, a = self.x0.tolist(), self.v0.tolist(), self.a.tolist()
            self._floats = (x0, v0, a, np.array(x0), np.array(v0), np.array(a))
        return self._floats

    def _hermite(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """ODE flights: cubic Hermite interpolation of the solver's samples."""
        _, T, X, V = self.ode
        return hermite_np(T, X, V, t)

    def state_np(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.ode is not None:
            return self._hermite(np.asarray(t, dtype=np.float64))
        _, _, _, x0, v0, a = self._plain()
        tau = (t - self.t0)[:, None]
        return x0 + v0 * tau + 0.5 * a * tau * tau, v0 + a * tau

    def box(self, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds of the centre over ``[t0, t1]`` (exact for the closed form)."""
        if self.ode is not None:
            _, T, X, _ = self.ode
            inside = X[(T >= t0) & (T <= t1)]
            ends = self.state_np(np.array([t0, t1]))[0]
            pts = np.concatenate([inside, ends]) if inside.size else ends
            return pts.min(0), pts.max(0)
        _, _, _, x0, v0, a = self._plain()
        taus = [t0 - self.t0, t1 - self.t0]
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for c in range(3):
            cand = list(taus)
            if a[c] != 0:
                vertex = -v0[c] / a[c]
                if taus[0] < vertex < taus[1]:
                    cand.append(vertex)
            vals = [x0[c] + v0[c] * u + 0.5 * a[c] * u * u for u in cand]
            lo[c], hi[c] = min(vals), max(vals)
        return lo, hi

    def scalar_state(self, t: float) -> tuple[list[float], list[float]]:
        if self.ode is not None:
            x, v = self._hermite(np.array([t]))
            return x[0].tolist(), v[0].tolist()
        x0, v0, a = self._plain()[:3]
        tau = t - self.t0
        return ([x0[c] + v0[c] * tau + 0.5 * a[c] * tau * tau for c in range(3)],
                [v0[c] + a[c] * tau for c in range(3)])

    def state(self, t: Tensor | float) -> tuple[Tensor, Tensor]:
        if self.ode is not None:
            x, v = ode_flight(self.ode[0], self.x0, self.v0, self.t0, torch.as_tensor(t, dtype=torch.float64).reshape(1))
            return x[0], v[0]
        tau = torch.as_tensor(t, dtype=torch.float64) - self.t0
        tau = tau[..., None]
        return self.x0 + self.v0 * tau + 0.5 * self.a * tau * tau, self.v0 + self.a * tau


def _flight_boxes(segs: list[_Segment], t0: np.ndarray, t1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`_Segment.box` of closed-form flights ``segs`` over ``[t0[k], t1[k]]``, vectorised:
    ``(K, 3)`` bounds from both ends and the parabola's vertex where it lies inside."""
    plain = [s._plain() for s in segs]
    x0, v0, a = (np.array([q[i] for q in plain]) for i in (3, 4, 5))
    start = np.array([s.t0 for s in segs])[:, None]
    tau0, tau1 = t0[:, None] - start, t1[:, None] - start

    def at(tau):
        return x0 + v0 * tau + 0.5 * a * tau * tau

    with np.errstate(divide="ignore", invalid="ignore"):
        vertex = np.where(a != 0, -v0 / a, np.nan)
    inside = (tau0 < vertex) & (vertex < tau1)
    ends = np.stack([at(tau0), at(tau1)])
    peak = np.where(inside, at(np.where(inside, vertex, 0.0)), ends[0])
    return np.minimum(ends.min(0), peak), np.maximum(ends.max(0), peak)


def _skew_rows(w: np.ndarray) -> np.ndarray:
    """``[w]_x`` of every 3-vector in ``w`` ``(..., 3)``: ``(..., 3, 3)``."""
    out = np.zeros((*w.shape, 3))
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    out[..., 1, 0], out[..., 2, 0], out[..., 2, 1] = w[..., 2], -w[..., 1], w[..., 0]
    return out


def _taylor_plain(frame: tuple, t: float) -> tuple[list[float], list[float]]:
    """A point's position and velocity at ``t`` from its exact frame ``(t0, p, v, a, jerk)`` (plain
    floats): the third-order expansion of :meth:`_Detector._taylor_point`."""
    t0, p, v, a, j = frame
    d = t - t0
    return ([p[i] + d * (v[i] + d * (0.5 * a[i] + d * (j[i] / 6))) for i in range(3)],
            [v[i] + d * (a[i] + (0.5 * d) * j[i]) for i in range(3)])


def _plane_root(seg: _Segment, n: Tensor, d: float, r: float, t_now: float) -> float | None:
    """:func:`~torchhoi.sim.contact.plane_root` of a closed-form segment (on its NumPy copies)."""
    _, _, _, x0, v0, a = seg._plain()
    return plane_root(x0, v0, a, seg.t0, as_numpy(n), d, r, t_now, _TIME_TIE)


def _illinois(f, a: float, b: float, fa: float, fb: float, tol: float = 1e-13, iterations: int = 60) -> float:
    """Root of ``f`` in ``[a, b]`` with ``fa > 0 >= fb`` (regula falsi, Illinois variant)."""
    side = 0
    for _ in range(iterations):
        c = (a * fb - b * fa) / (fb - fa) if fb != fa else 0.5 * (a + b)
        if not a < c < b:
            c = 0.5 * (a + b)
        fc = f(c)
        if fc > 0:
            a, fa = c, fc
            if side == 1:
                fb *= 0.5
            side = 1
        else:
            b, fb = c, fc
            if side == -1:
                fa *= 0.5
            side = -1
        if b - a < tol or fc == 0:
            break
    return b  # the side with non-positive gap: the contact has been reached


def _gap_and_speed_np(collider, x: np.ndarray, v: np.ndarray, pos: np.ndarray, vel: np.ndarray, reach) -> tuple:
    """Gaps ``|x - q| - reach`` of ball centres ``x`` ``(N, 3)`` to ``collider``'s core (its points
    ``pos`` ``(N, k, 3)``, ``q`` the core point nearest ``x``) and a bound on their rate: the
    relative speed at ``q`` plus the collider's :meth:`rate_spread` (a capsule's far points can be
    faster than ``q``)."""
    points = [pos[:, i] for i in range(pos.shape[1])]
    velocities = [vel[:, i] for i in range(vel.shape[1])]
    q, vq = collider.core_point(x, points, velocities)
    return norm(x - q) - reach, norm(v - vq) + collider.rate_spread(velocities)


def _crossings(T: np.ndarray, g: np.ndarray, speed: np.ndarray, arm, piece: np.ndarray, starts: np.ndarray):
    """The rules of a gap check on samples ``T`` of one or several pieces (``piece`` per sample,
    ``starts`` each piece's first sample): per interval, whether the gap crosses to contact
    (``hit``) or could dip to it between the samples (``suspect``: the mean of the ends below
    ``1.5 speed dt``), counted only once the piece is armed, its gap past ``arm`` (a pair that
    just touched, gap ~0 at the start, or a released ball within its separation, must move
    apart first)."""
    armed = _armed(g, arm, piece, starts)
    bound = 1.5 * np.maximum(speed[1:], speed[:-1]) * np.diff(T)
    positive = (piece[:-1] == piece[1:]) & armed[:-1] & (g[:-1] > 0)
    hit = positive & (g[1:] <= 0)
    return hit, positive & ~hit & (0.5 * (g[:-1] + g[1:] - bound) <= 0)


def _armed(g: np.ndarray, arm, piece: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Per sample, whether its piece's gap has exceeded ``arm`` (and 1e-9 m) since the piece began."""
    return np.maximum.accumulate(np.where(g > np.maximum(arm, 1e-9), np.arange(g.shape[0]), -1)) >= starts[piece]


def _clear_intervals(gaps, t0: np.ndarray, t1: np.ndarray, owner: np.ndarray, levels: int = 8) -> bool:
    """The gap checks' resampling (:meth:`_Detector._clear`'s rules, no arming gap, no final
    contact) on many suspect intervals ``[t0, t1]`` at once, level by level, breadth first where
    a recursion per interval went depth first: each sampled again at 9 points (``gaps(T, owner)``:
    the gaps and speed bounds at the times ``T`` ``(M, 9)`` of the intervals' owners ``(M,)``,
    flattened), an approaching crossing in any of them is a hit, and the intervals still
    suspect go to the next level (up to ``levels``, as deep as the one-by-one recursion)."""
    for _ in range(levels):
        if not t0.size:
            return True
        T = t0[:, None] + (t1 - t0)[:, None] * np.linspace(0.0, 1.0, 9)
        T[:, -1] = t1
        g, speed = gaps(T, owner)
        M = t0.shape[0]
        piece = np.repeat(np.arange(M), 9)
        hit, suspect = _crossings(T.reshape(-1), g, speed, 0.0, piece, np.arange(M) * 9)
        if hit.any():
            return False
        where = np.flatnonzero(suspect)
        T = T.reshape(-1)
        t0, t1, owner = T[where], T[where + 1], owner[piece[where]]
    return True


class _Detector:
    def __init__(self, scene, t_end: float, grid_dt: float, rest_speed: float, flight: str = "auto",
                 exact: bool = True, frame_times: list[float] | None = None) -> None:
        if flight not in ("auto", "ode"):
            raise ValueError(f"flight must be 'auto' or 'ode', got {flight!r}")
        self.scene = scene
        self.t_end = t_end
        self.rest_speed = rest_speed
        self.g = scene.gravity.detach()
        self._g_plain = np.array(self.g.tolist())
        self.ball_names = list(scene.balls)
        self.balls = {n: scene.balls[n] for n in self.ball_names}
        self.ode_balls = {n for n, b in self.balls.items() if flight == "ode" or b.has_air_forces}
        self.planes = {n: (p.unit_normal().detach(), float(p.offset.detach()), float(p.restitution.detach()))
                       for n, p in scene.planes.items()}
        self.colliders = dict(scene.colliders)
        # each grasp's collider, read per event by refine() and verify() (a module look-up each)
        self._grasp_collider = {name: g.collider for name, g in scene.grasps.items()}
        points = collider_points(list(self.colliders.values()))
        self.point_index: dict[str, list[int]] = {}
        k = 0
        for name, c in self.colliders.items():
            self.point_index[name] = list(range(k, k + len(c.points)))
            k += len(c.points)
        self.exact = exact
        self._refine_frames: dict | None = None  # point index -> exact frame, while refining
        extra = None
        if frame_times:  # exact frames for refine() at these times, in the paths' kinematics pass
            T = torch.tensor(frame_times, dtype=torch.float64)
            extra = torch.cat([T, T - _REFINE_STEP, T + _REFINE_STEP])
        self.paths = PartPaths(points, scene.start_time, max(t_end, scene.start_time + grid_dt), grid_dt,
                               frames=not exact, extra_times=extra)
        self._points_at: dict[tuple[str, float], tuple[Tensor, Tensor]] = {}  # polished contacts
        # m a released ball must move off its hand before they can touch (Scene.release_separation)
        self.release_separation = float(getattr(scene, "release_separation", 1e-3))
        # Catching grasps per (ball, collider), in order of their catch_after (a ball may be caught
        # by the same hand several times: one Grasp per catch).
        self.catches: dict[tuple[str, str], list[str]] = {}
        for gname, g in sorted(scene.grasps.items(), key=lambda item: item[1].catch_after):
            if not g.held_from_start:
                self.catches.setdefault((g.ball, g.collider), []).append(gname)
        self.used_catches: set[str] = set()

    def _free(self, ball: str, t: float, x: Tensor, v: Tensor, w: Tensor, **kw) -> _Segment:
        """A free flight from ``(t, x, v)`` with spin ``w``: ballistic, or sampled from the ODE over
        the rest of the horizon (at the grid times) for balls with air forces."""
        b = self.balls[ball]
        seg = _Segment("free", b.radius, t, x, v, self.g.clone(), w=w, **kw)
        if ball in self.ode_balls:
            forces = AirForces(self.g, b.drag, b.lift, w)
            grid = self.paths.times
            times = torch.cat([grid[grid > t], torch.tensor([max(self.t_end, t) + self.paths.dt], dtype=torch.float64)])
            X, V = ode_flight(forces, x, v, t, times)
            T = np.concatenate([[t], np.array(times.tolist())])
            seg.ode = (forces, T, np.array([x.tolist()] + X.tolist()), np.array([v.tolist()] + V.tolist()))
        return seg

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
    def _collider_gap(self, name: str, x: Tensor, pos: Tensor, vel: Tensor):
        """Gap, contact normal and contact-point velocity for ball centres ``x`` ``(N, 3)`` and the
        collider's points ``pos``, ``vel`` ``(N, k, 3)``."""
        k = pos.shape[1]
        return collider_contact(self.colliders[name], x, [pos[:, i] for i in range(k)], [vel[:, i] for i in range(k)])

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
        """One exact Newton step on the gap (forward kinematics at the root of the interpolated
        paths, whose error is O(dt^4): one step leaves ~1e-15). The collider's points at the
        polished time (first order from the evaluation) are kept for the impulse."""
        if not self.exact:
            return t  # the differentiable pass takes the exact Newton step
        idx = self.point_index[name]
        pos, vel = self.paths.exact(t, idx)
        x, v = seg.state(torch.tensor([t], dtype=torch.float64))
        g, n, vq = self._collider_gap(name, x, pos[None], vel[None])
        g = float(g[0]) - seg.radius
        g_dot = float((n[0] * (v[0] - vq[0])).sum())
        t_new = t - g / g_dot if g_dot < 0 else t
        if not lo <= t_new <= hi:
            t_new = t
        self._points_at[(name, t_new)] = (pos + vel * (t_new - t), vel)
        return t_new

    def _ball_root(self, si: _Segment, sj: _Segment, t_now: float, limit: float) -> float | None:
        if limit <= t_now:
            return None
        reach = si.radius + sj.radius
        lo_i, hi_i = si.box(t_now, limit)
        lo_j, hi_j = sj.box(t_now, limit)
        if np.any(lo_i - hi_j > reach) or np.any(lo_j - hi_i > reach):
            return None

        def gap_and_speed(T: np.ndarray):
            xi, vi = si.state_np(T)
            xj, vj = sj.state_np(T)
            return ball_gap(xi, xj, si.radius, sj.radius), norm(vi - vj)

        def gap_scalar(t: float) -> float:
            return float(ball_gap(np.array(si.scalar_state(t)[0]), np.array(sj.scalar_state(t)[0]), si.radius,
                                  sj.radius))

        return self._scan_chunked(gap_and_speed, gap_scalar, t_now, limit)

    # ---------------------------------------------------------------- the event loop
    def _start(self) -> dict[str, _Segment]:
        scene = self.scene
        segs: dict[str, _Segment] = {}
        for name in self.ball_names:
            b = self.balls[name]
            segs[name] = self._free(name, scene.start_time, b.position.detach().clone(), b.velocity.detach().clone(),
                                    b.spin.detach().clone())
        for gname, grasp in scene.grasps.items():
            if grasp.held_from_start:
                seg = segs[grasp.ball]
                segs[grasp.ball] = replace(seg, kind="held", grasp=gname, release=float(grasp.release_time.detach()),
                                           offset=grasp.offset.detach())
        return segs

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
                    cand = (seg.release, _KIND_RANK["release"], i, seg.grasp, "release")
                    best = cand if best is None or cand < best else best
                    continue
                for pname, (n, d, _e) in self.planes.items():
                    if not scene.collides(name, pname) or (seg.kind == "rest" and seg.rest_plane == pname):
                        continue
                    key = (name, "plane", pname)
                    if key not in roots:
                        roots[key] = self._sampled_plane_root(seg, n, d, t_now) if seg.ode is not None else \
                            _plane_root(seg, n, d, seg.radius, t_now)
                    t = roots[key]
                    if t is not None:
                        cand = (t, _KIND_RANK["plane"], i, pname, "plane")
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
                        cand = (t, _KIND_RANK["catch" if catching else "collider"], i, grasp if catching else cname,
                                "catch" if catching else "collider")
                        best = cand if best is None or cand < best else best
                for j in range(i + 1, len(self.ball_names)):
                    other = self.ball_names[j]
                    if segs[other].kind == "held" or not scene.collides(name, other):
                        continue
                    key = (name, "ball", other)
                    if key not in roots:
                        roots[key] = self._ball_root(seg, segs[other], t_now, self.t_end)
                    t = roots[key]
                    if t is not None:
                        cand = (t, _KIND_RANK["ball"], i, other, "ball")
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
            rests = self._apply(segs, kind, ball, other, t)
            events.append(DetectedEvent(t, kind, ball, other, rests, simultaneous))
            t_now = t
            changed = {ball, other} if kind == "ball" else {ball}

    def refine(self, events: list[DetectedEvent], newton_steps: int = 3, max_shift: float = 1e-4
               ) -> list[DetectedEvent] | None:
        """Exact times for a story found on sampled paths (``exact=False``): the parts' exact
        frames at all detected part-event times come from one batched kinematics call (and
        their accelerations from central differences); the story is then replayed on plain
        values with every event moved by Newton steps on its exact gap, the parts extended to
        the new times by Taylor expansion (their times moved by ~1e-7 s). Returns None if an
        event does not converge (the caller keeps the sampled times)."""
        from ..motion.jets import point_values
        h = _REFINE_STEP
        part = [(k, e) for k, e in enumerate(events) if e.kind in ("collider", "catch", "release")]
        points_of = {k: self.point_index[self._collider_of(e.kind, e.other)] for k, e in part}  # 1 or 2
        T = torch.tensor([e.time for _, e in part], dtype=torch.float64)
        n = len(part)
        extra = self.paths.extra
        if extra is not None and extra[0].shape[0] == 3 * n and torch.equal(extra[0][:n], T):
            fields = extra[1:]  # rows: the part events (then -h, +h), columns: every point
        else:
            fields = [np.zeros((3 * n, len(self.paths.points), *shape)) for shape in ((3,), (3, 3), (3,), (3,))]
            by_motion: dict[int, list[int]] = {}
            for i in sorted({i for ids in points_of.values() for i in ids}):
                by_motion.setdefault(id(self.paths.points[i].motion), []).append(i)
            for indices in by_motion.values():
                values = point_values([self.paths.points[i] for i in indices], torch.cat([T, T - h, T + h]))
                for f, value in zip(fields, values):
                    f[:, indices] = as_numpy(value)
        pos, rot, vel, ang = fields
        # every event's rates at once: central differences over +-h, W = [w]_x, A = [alpha]_x + W^2
        v0, vm, vp = vel[:n], vel[n:2 * n], vel[2 * n:]
        w0, wm, wp = ang[:n], ang[n:2 * n], ang[2 * n:]
        acc, jerk = (vp - vm) / (2 * h), (vp - 2 * v0 + vm) / (h * h)
        alpha, alpha_dot = (wp - wm) / (2 * h), (wp - 2 * w0 + wm) / (h * h)
        W, Al = _skew_rows(w0), _skew_rows(alpha)
        R0 = rot[:n]
        WR, AR = W @ R0, 0.5 * ((Al + W @ W) @ R0)  # dR/dt and half d2R/dt2 at the frames' times
        acc_half, jerk_sixth, alpha_half = 0.5 * acc, jerk / 6, 0.5 * alpha_dot
        # plain floats for the Newton steps on spheres (a NumPy op per 3-vector costs ~10x)
        plain = (pos[:n].tolist(), v0.tolist(), acc.tolist(), jerk.tolist())
        frames: dict[int, dict[int, tuple]] = {}  # event -> {point index: exact frame and rates}
        self._refine_plain: dict[int, dict[int, tuple]] = {}
        for j, (k, e) in enumerate(part):
            frames[k] = {c: (e.time, pos[j, c], R0[j, c], v0[j, c], w0[j, c], acc[j, c], alpha[j, c], jerk[j, c],
                             acc_half[j, c], jerk_sixth[j, c], alpha_half[j, c], WR[j, c], AR[j, c])
                         for c in points_of[k]}
            self._refine_plain[k] = {c: (e.time, *(f[j][c] for f in plain)) for c in points_of[k]}
        segs = self._start()
        # balls that start at rest must be the story's (rest events come first, at the start)
        initial = self._initial_contacts(segs)
        if [(e.ball, e.other) for e in initial] != [(e.ball, e.other) for e in events if e.kind == "rest"]:
            return None
        # per ball: (start time, segment, the event that began it) for verify()
        self.timeline = {b: [(self.scene.start_time, seg, None)] for b, seg in segs.items()}
        out = []
        try:
            for k, e in enumerate(events):
                if e.kind == "rest":
                    out.append(e)
                    continue
                if k in frames:
                    self._refine_frames = frames[k]
                seg = segs[e.ball]
                t = e.time
                if e.kind == "release":
                    t = seg.release
                elif e.kind == "plane":
                    n, d, _ = self.planes[e.other]
                    # the first approaching root of the flight (the prediction may be past it)
                    t = _plane_root(seg, n, d, seg.radius, max(seg.t0, e.time - max_shift))
                    if t is None:
                        return None
                else:
                    if e.kind == "ball":
                        reach = seg.radius + segs[e.other].radius
                    else:
                        collider = self.colliders[self._collider_of(e.kind, e.other)]
                        reach = seg.radius + collider.radius
                    # a core that is one point (a sphere's centre): plain floats, no nearest-point search
                    sphere = self._refine_plain[k][points_of[k][0]] if e.kind != "ball" and collider.point_core \
                        else None
                    for _ in range(newton_steps):  # on plain floats
                        x, v = seg.scalar_state(t)
                        if e.kind == "ball":
                            xo, vo = segs[e.other].scalar_state(t)
                        elif sphere is not None:
                            xo, vo = _taylor_plain(sphere, t)
                        else:
                            xo, vo = (f.tolist() for f in self._taylor_contact(collider, points_of[k], np.array(x), t))
                        y = [x[0] - xo[0], x[1] - xo[1], x[2] - xo[2]]
                        dist = math.sqrt(y[0] * y[0] + y[1] * y[1] + y[2] * y[2])
                        g_dot = (y[0] * (v[0] - vo[0]) + y[1] * (v[1] - vo[1]) + y[2] * (v[2] - vo[2])) / dist
                        if not g_dot < 0:
                            return None
                        t = t - (dist - reach) / g_dot
                if not abs(t - e.time) < max_shift:
                    return None
                if not self._apply_plain(segs, e.kind, e.ball, e.other, t) and \
                        self._apply(segs, e.kind, e.ball, e.other, t) != e.rests:
                    return None  # a bounce that now comes to rest, or a rest that now bounces
                out.append(e.at(t))
                for b in (e.ball, e.other) if e.kind == "ball" else (e.ball,):
                    self.timeline[b].append((t, segs[b], out[-1]))
        finally:
            self._refine_frames = None
        return out

    def verify(self, events: list[DetectedEvent]) -> bool:
        """Whether ``events`` (as :meth:`refine` just replayed them) is the whole story: no free
        ball meets a plane, a collider or another free ball anywhere but at the events that end
        its flights, and every contact has the kind (catch or impact) the grasps give it.
        Vectorised gap checks on the sampled paths (spheres and capsules) with :meth:`_scan`'s
        rules: approaching crossings only, pairs that just touched must separate, intervals where
        the gap could dip between samples are sampled again (8 levels; what is still suspect
        then is no crossing, as for the detection). False on a crossing, so the caller detects
        afresh. A ball at rest on a plane (sliding with gravity's tangential part) is checked
        like a flight, against everything but its plane."""
        pending = {key: list(names) for key, names in self.catches.items()}
        for e in events:  # catches in grasp order, impacts only where no catch was pending
            if e.kind in ("catch", "collider"):
                queue = pending.get((e.ball, self._collider_of(e.kind, e.other)), [])
                due = next((g for g in queue if e.time >= self.scene.grasps[g].catch_after), None)
                if e.kind == "catch":
                    if due != e.other:
                        return False
                    queue.remove(due)
                elif due is not None:
                    return False
        grid = self.paths.np_times
        pieces = []  # (ball, t0, t1, segment, ending event, released from)
        begins = []  # the event that began each piece (None at the start)
        for ball, line in self.timeline.items():
            for k, (t0, seg, begin) in enumerate(line):
                t1, end = (line[k + 1][0], line[k + 1][2]) if k + 1 < len(line) else (self.t_end, None)
                if seg.kind in ("free", "rest") and t1 > t0:
                    pieces.append((ball, t0, t1, seg, end, seg.released_from))
                    begins.append(begin)
        # each flight's bounds, for the broad phases
        starts, stops = np.array([q[1] for q in pieces]), np.array([q[2] for q in pieces])
        if any(q[3].ode is not None for q in pieces):
            boxes = [q[3].box(q[1], q[2]) for q in pieces]
        elif pieces:
            boxes = list(zip(*_flight_boxes([q[3] for q in pieces], starts, stops)))
        else:
            boxes = []
        for ball, t0, t1, seg, end, released in pieces:
            for pname, (n, d, _e) in self.planes.items():
                if not self.scene.collides(ball, pname) or seg.rest_plane == pname:
                    continue
                root = _plane_root(seg, n, d, seg.radius, t0 + 1e-9)
                ends_here = end is not None and end.kind == "plane" and end.other == pname
                if root is not None and root < t1 - 1e-9 and not (ends_here and abs(root - t1) < 1e-9):
                    return False
        # colliders: every piece's samples against each collider in one interpolation
        if pieces:  # the pieces' flights as arrays (an ODE flight's are never read: refused below)
            plain = [q[3]._plain() for q in pieces]
            X0, V0, A0 = (np.array([f[i] for f in plain]) for i in (3, 4, 5))
            seg_t0 = np.array([q[3].t0 for q in pieces])
            radii = np.array([q[3].radius for q in pieces])
            lo_b, hi_b = np.array([b[0] for b in boxes]), np.array([b[1] for b in boxes])

        def flights(T: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            """Centres and velocities of the pieces ``k`` at the times ``T`` (one per sample)."""
            tau = (T - seg_t0[k])[:, None]
            a = A0[k]
            return X0[k] + (V0[k] + 0.5 * a * tau) * tau, V0[k] + a * tau

        dt = self.paths.dt
        for cname, collider in self.colliders.items() if pieces else ():
            idx = self.point_index[cname]
            lows, highs = self.paths.boxes(starts, stops, idx)
            reach_of = (collider.radius + collider.core_pad + radii)[:, None]
            near = np.array([self.scene.collides(q[0], cname) for q in pieces]) & \
                ~((lo_b - highs > reach_of).any(1) | (lows - hi_b > reach_of).any(1))
            sel = np.flatnonzero(near)
            if not sel.size:
                continue
            if any(pieces[i][3].ode is not None for i in sel):
                return False

            def touches(e) -> bool:  # the event is a contact with this collider
                return e is not None and e.kind in ("collider", "catch", "release") and \
                    self._collider_of(e.kind, e.other) == cname

            ends = np.array([touches(pieces[i][4]) and pieces[i][4].kind != "release" for i in sel])
            begun = np.array([touches(begins[i]) for i in sel])
            # no samples within a quarter interval of a contact with this collider at either end
            # of a piece: the gap is ~0 there, and the interval next to such a sample looks like a
            # dip to zero that no subdivision resolves (events sit on spline knots, often on grid
            # times); the final interval, with the contact, is not checked for crossings, the
            # first one not until the ball has moved off (arming). Each piece's samples: its start,
            # the grid times strictly inside, its end.
            t0s, t1s = starts[sel], stops[sel]
            first = np.searchsorted(grid, np.where(begun, t0s + 0.25 * dt, t0s), side="right")
            stop = np.searchsorted(grid, np.where(ends, t1s - 0.25 * dt, t1s), side="left")
            sizes = np.maximum(stop - first, 0) + 2
            piece = np.repeat(np.arange(sel.size), sizes)
            offsets = np.cumsum(sizes) - sizes
            j = np.arange(piece.shape[0]) - offsets[piece]
            sample = np.clip(first[piece] + j - 1, 0, grid.shape[0] - 1)
            ends_of = (j == 0) | (j == sizes[piece] - 1)
            T_all = np.where(j == 0, t0s[piece], np.where(ends_of, t1s[piece], grid[sample]))
            # grid times take their samples as they are; only the pieces' ends are interpolated
            pos = self.paths.np_positions[sample][:, idx]
            vel = self.paths.np_velocities[sample][:, idx]
            pos[ends_of], vel[ends_of] = self.paths.at_np(T_all[ends_of], idx)
            k = sel[piece]
            g_all, s_all = _gap_and_speed_np(collider, *flights(T_all, k), pos, vel, collider.radius + radii[k])
            # _clear's rules on all pieces at once, then all the suspect intervals sampled again together
            arm = np.array([self.release_separation if pieces[i][5] == cname else 0.0 for i in sel])[piece]
            hit, suspect = _crossings(T_all, g_all, s_all, arm, piece, offsets)
            last = (np.cumsum(sizes) - 2)[ends]  # the final contacts, in their pieces' last intervals
            hit[last] = suspect[last] = False
            # a flight inside the collider: a contact the sampled paths missed (a chatter of ever
            # smaller bounces below their interpolation error, then the part moving into the ball)
            # (a ball released inside its hand counts once it has left it)
            if hit.any() or ((g_all < -_INSIDE) & ((arm == 0) | _armed(g_all, arm, piece, offsets))).any():
                return False
            where = np.flatnonzero(suspect)

            def gaps(T, owner, r=collider.radius):  # (M, 9) sample times of the intervals of pieces owner (M,)
                k, T = np.repeat(owner, T.shape[1]), T.reshape(-1)
                return _gap_and_speed_np(collider, *flights(T, k), *self.paths.at_np(T, idx), r + radii[k])

            if not _clear_intervals(gaps, T_all[where], T_all[where + 1], sel[piece[where]]):
                return False
        # ball pairs: each piece's bounds over its own window, all pairs compared at once
        if len(pieces) > 1:
            boxes = np.array(boxes)  # (P, 2, 3)
            radii = np.array([q[3].radius for q in pieces])
            t0s, t1s = np.array([q[1] for q in pieces]), np.array([q[2] for q in pieces])
            apart = ((boxes[:, None, 0] - boxes[None, :, 1] > (radii[:, None] + radii[None, :])[..., None]).any(-1)
                     | (boxes[None, :, 0] - boxes[:, None, 1] > (radii[:, None] + radii[None, :])[..., None]).any(-1))
            near = ~apart & (np.maximum(t0s[:, None], t0s[None, :]) < np.minimum(t1s[:, None], t1s[None, :]))
        else:
            near = np.zeros((len(pieces), len(pieces)), dtype=bool)
        for i, j in zip(*np.nonzero(np.triu(near, 1))):
            (a, s0, s1, sa, ea, _), (b, r0, r1, sb, eb, _) = pieces[i], pieces[j]
            if b == a or not self.scene.collides(a, b):
                continue
            lo, hi = max(s0, r0), min(s1, r1)
            ends_here = ea is not None and ea is eb and ea.kind == "ball" and hi in (s1, r1)

            def pair_gap(T, sa=sa, sb=sb):
                xa, va = sa.state_np(T)
                xb, vb = sb.state_np(T)
                return ball_gap(xa, xb, sa.radius, sb.radius), norm(va - vb)

            T = np.concatenate([[lo], grid[(grid > lo) & (grid < hi)], [hi]])
            if not self._clear(pair_gap, T, 0.0, ends_here):
                return False
        return True

    @classmethod
    def _clear(cls, gap_and_speed, T: np.ndarray, arm_gap: float, ends_here: bool, depth: int = 0) -> bool:
        """No approaching crossing on ``[T[0], T[-1]]`` except (when ``ends_here``) the final
        contact in the last interval; intervals where the gap could dip between samples are
        sampled again at 9 points, up to 8 levels, with :meth:`_scan`'s rules: an interval still
        suspect at the last level (8^-8 of a grid step, typically next to a contact where the
        gap is ~0) holds no crossing the detection would find either."""
        g, speed = gap_and_speed(T)
        hit, suspect = _crossings(T, g, speed, arm_gap, np.zeros(T.shape[0], dtype=np.int64), np.zeros(1, np.int64))
        if ends_here:
            hit[-1] = suspect[-1] = False
        if hit.any():
            return False
        where = np.flatnonzero(suspect)
        return _clear_intervals(lambda T, _: gap_and_speed(T.reshape(-1)), T[where], T[where + 1],
                                np.zeros(where.size, dtype=np.int64), levels=8 - depth)

    def _initial_contacts(self, segs: dict[str, _Segment]) -> list[DetectedEvent]:
        """Balls that start touching a floor-like plane and not leaving it start at rest on it
        (a ``rest`` event at the start time); a ball that starts inside a plane or a collider is
        an error the user must fix, not something to resolve silently."""
        events = []
        t0 = self.scene.start_time
        for name, seg in segs.items():
            if seg.kind != "free":
                continue
            for pname, (n, d, _e) in self.planes.items():
                if not self.scene.collides(name, pname):
                    continue
                gap = float(n @ seg.x0) - d - seg.radius
                if gap < -1e-9:
                    raise ValueError(f"ball {name!r} starts {-gap:.4g} m inside plane {pname!r}")
                vn, gn = float(n @ seg.v0), float(n @ self.g)
                if gap <= 1e-9 and gn < 0 and vn <= self.rest_speed:
                    segs[name] = _Segment("rest", seg.radius, t0, seg.x0, seg.v0 - vn * n, self.g - gn * n,
                                          rest_plane=pname, w=seg.w)
                    events.append(DetectedEvent(t0, "rest", name, pname, True))
                    break
            for cname in self.colliders:
                if not self.scene.collides(name, cname):
                    continue
                pos, vel = self._part_positions(t0, self.point_index[cname])
                g, _, _ = self._collider_gap(cname, seg.x0[None], pos[None], vel[None])
                if float(g[0]) - seg.radius < -1e-9:
                    raise ValueError(f"ball {name!r} starts {seg.radius - float(g[0]):.4g} m inside collider "
                                     f"{cname!r}; move it out, or hold it with a Grasp")
        return events

    def _check_chatter(self, events: list[DetectedEvent], kind: str, ball: str, other: str, t: float,
                       count: int = 50, gap: float = 1e-3) -> None:
        """A ball coming to rest on a moving part bounces ever faster (Zeno); planes have a rest
        state, moving parts do not, so say so instead of running into ``max_events``."""
        if kind != "collider" or len(events) < count:
            return
        recent = events[-count:]
        if all(e.kind == kind and e.ball == ball and e.other == other for e in recent) and \
                t - recent[0].time < count * gap:
            raise RuntimeError(f"ball {ball!r} is coming to rest on collider {other!r} near t = {t:.4f} s "
                               f"({count} contacts in {1000 * (t - recent[0].time):.1f} ms): resting on a moving "
                               "part is not modelled; add a Grasp to carry it, or raise the restitution")

    def _apply(self, segs: dict[str, _Segment], kind: str, ball: str, other: str, t: float) -> bool:
        seg = segs[ball]
        b = self.balls[ball]
        e_ball = float(b.restitution.detach())
        radius = b.radius
        if kind == "release":
            grasp = self.scene.grasps[other]
            idx = self.point_index[grasp.collider][0]
            x, v, w = self._held_state(idx, seg.offset, t)
            segs[ball] = self._free(ball, t, x, v, w, released_from=grasp.collider)
            return False
        x, v = seg.state(t)
        if kind == "plane":
            n, _d, e_plane = self.planes[other]
            e = e_ball * e_plane
            vn = float(n @ v)
            v_new, w_new = surface_impulse(v, seg.w, n, torch.zeros(3, dtype=torch.float64), radius, e, b.friction)
            gn = float(n @ self.g)
            rests = gn < 0 and -e * vn <= self.rest_speed
            if rests:
                segs[ball] = _Segment("rest", radius, t, x, v_new - float(n @ v_new) * n, self.g - gn * n,
                                      rest_plane=other, w=w_new)
            else:
                segs[ball] = self._free(ball, t, x, v_new, w_new)
            return rests
        if kind in ("collider", "catch"):
            cname = self._collider_of(kind, other)
            idx = self.point_index[cname]
            pos, vel = self._points_at.pop((cname, t), None) or self._part_positions(t, idx)
            _, n, vq = self._collider_gap(cname, x[None], pos[None], vel[None])
            n, vq = n[0], vq[0]
            if kind == "catch":
                self.used_catches.add(other)
                state = self._point_state(idx[0], t)
                offset = catch_offset(state.position, state.rotation, x)
                hold = float(self.scene.grasps[other].hold.detach())
                segs[ball] = _Segment("held", radius, t, x, v, self.g.clone(), grasp=other, release=t + hold,
                                      offset=offset, w=seg.w)
            else:
                e = e_ball * float(self.colliders[cname].restitution.detach())
                v_new, w_new = surface_impulse(v, seg.w, n, vq, radius, e, b.friction)
                segs[ball] = self._free(ball, t, x, v_new, w_new)
            return False
        if kind == "ball":
            so = segs[other]
            xo, vo = so.state(t)
            bo = self.balls[other]
            n = ball_normal(x, xo)
            v_new, vo_new = ball_impulse(v, vo, n, e_ball * float(bo.restitution.detach()), b.mass, bo.mass)
            segs[ball] = self._free(ball, t, x, v_new, seg.w)
            segs[other] = self._free(other, t, xo, vo_new, so.w)
            return False
        raise AssertionError(kind)

    def _apply_plain(self, segs: dict[str, _Segment], kind: str, ball: str, other: str, t: float) -> bool:
        """:meth:`_apply` in NumPy on the refinement's Taylor frames, for the events the fast path
        follows (releases, catches and impacts on spheres, ball pairs; frictionless, no air
        forces): the same equations without a tensor op per 3-vector. False (nothing done) for
        anything else, which :meth:`_apply` then handles."""
        b = self.balls[ball]
        seg = segs[ball]
        if b.friction != 0.0 or ball in self.ode_balls or self._refine_frames is None or kind == "plane":
            return False
        if kind == "release":
            grasp = self.scene.grasps[other]
            idx = self.point_index[grasp.collider][0]
            if idx not in self._refine_frames:
                return False
            p, R, v, w = self._taylor(idx, t)
            x, v = held_state(p, R, v, w, as_numpy(seg.offset))
            segs[ball] = self._free_plain(ball, t, x, v, w, grasp.collider)
            return True
        x0, v0, a = seg._plain()[3:]
        tau = t - seg.t0
        x, v = x0 + (v0 + 0.5 * a * tau) * tau, v0 + a * tau
        if kind in ("collider", "catch"):
            cname = self._collider_of(kind, other)
            idx = self.point_index[cname]
            if not self.colliders[cname].point_core or idx[0] not in self._refine_frames:
                return False
            self._points_at.pop((cname, t), None)
            if kind == "catch":
                self.used_catches.add(other)
                p, R, _, _ = self._taylor(idx[0], t)
                hold = float(self.scene.grasps[other].hold.detach())
                held = _Segment("held", b.radius, t, torch.from_numpy(x), torch.from_numpy(v), self.g.clone(),
                                grasp=other, release=t + hold, offset=torch.from_numpy(catch_offset(p, R, x)), w=seg.w)
                segs[ball] = held
                return True
            p, vq = self._taylor_point(idx[0], t)
            _, n, vq = collider_contact(self.colliders[cname], x, [p], [vq])
            e = float(b.restitution.detach()) * float(self.colliders[cname].restitution.detach())
            v_new, _ = surface_impulse(v, None, n, vq, b.radius, e)  # frictionless: the spin is kept
            segs[ball] = self._free_plain(ball, t, x, v_new, seg.w, None)
            return True
        if kind == "ball":
            so = segs[other]
            bo = self.balls[other]
            if bo.friction != 0.0 or other in self.ode_balls:
                return False
            xo0, vo0, ao = so._plain()[3:]
            tau_o = t - so.t0
            xo, vo = xo0 + (vo0 + 0.5 * ao * tau_o) * tau_o, vo0 + ao * tau_o
            n = ball_normal(x, xo)
            e = float(b.restitution.detach()) * float(bo.restitution.detach())
            v_new, vo_new = ball_impulse(v, vo, n, e, b.mass, bo.mass)
            segs[ball] = self._free_plain(ball, t, x, v_new, seg.w, None)
            segs[other] = self._free_plain(other, t, xo, vo_new, so.w, None)
            return True
        return False

    def _free_plain(self, ball: str, t: float, x: np.ndarray, v: np.ndarray, w, released_from: str | None
                    ) -> _Segment:
        """A ballistic flight from NumPy values (its plain copies filled in); spin ``w`` a tensor,
        an array or None."""
        a = self._g_plain
        if isinstance(w, np.ndarray):
            w = torch.from_numpy(w)
        return _Segment("free", self.balls[ball].radius, t, torch.from_numpy(x), torch.from_numpy(v), self.g.clone(),
                        released_from=released_from, w=w, _floats=(x.tolist(), v.tolist(), a.tolist(), x, v, a))

    def _collider_of(self, kind: str, other: str) -> str:
        """The collider of a ``collider`` event (``other``) or a catch or release (its grasp's)."""
        return other if kind == "collider" else self._grasp_collider[other]

    def _taylor(self, index: int, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The exact frame of point ``index`` at the event being refined, extended to ``t`` by
        Taylor expansion (third order in position, second in rotation and rates: a throwing hand's
        jerk is ~1e4 m/s^3 and ``t`` may be ~1e-7 s away)."""
        t0, p, R, v, w, a, alpha, jerk, a_half, jerk_sixth, alpha_half, WR, AR = self._refine_frames[index]
        d = t - t0
        return (p + d * (v + d * (a_half + d * jerk_sixth)), R + d * (WR + d * AR),
                v + d * (a + (0.5 * d) * jerk), w + d * (alpha + d * alpha_half))

    def _taylor_contact(self, collider, indices: list[int], x: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
        """``collider``'s core point nearest the ball centre ``x`` and its velocity at ``t`` on
        the refinement's frames of its points ``indices``."""
        frames = [self._taylor_point(i, t) for i in indices]
        return collider.core_point(x, [f[0] for f in frames], [f[1] for f in frames])

    def _taylor_point(self, index: int, t: float) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`_taylor`'s position and velocity only (the Newton steps need no rotation)."""
        t0, p, _, v, _, a, _, jerk, *_ = self._refine_frames[index]
        d = t - t0
        return p + d * (v + d * (0.5 * a + d * (jerk / 6))), v + d * (a + (0.5 * d) * jerk)

    def _part_positions(self, t: float, indices: list[int]) -> tuple[Tensor, Tensor]:
        if self._refine_frames is not None:
            frames = [self._taylor_point(i, t) for i in indices]
            return torch.from_numpy(np.stack([f[0] for f in frames])), torch.from_numpy(np.stack([f[1] for f in frames]))
        if self.exact:
            return self.paths.exact(t, indices)
        pos, vel = self.paths.at_scalar(t, indices)
        return torch.tensor(pos, dtype=torch.float64), torch.tensor(vel, dtype=torch.float64)

    def _point_state(self, index: int, t: float):
        from ..motion import BodyPartState, body_part_states
        if self._refine_frames is not None:
            return BodyPartState(*(torch.from_numpy(f) for f in self._taylor(index, t)))
        if not self.exact:
            return BodyPartState(*(torch.from_numpy(np.asarray(f, dtype=np.float64))
                                   for f in self.paths.frame_np(t, index)))
        s = body_part_states([self.paths.points[index]], torch.tensor(t, dtype=torch.float64))[0]
        return type(s)(*(f.detach() for f in s))

    def _held_state(self, index: int, offset: Tensor, t: float) -> tuple[Tensor, Tensor, Tensor]:
        if not self.exact and self._refine_frames is None:
            x, v, w = self.paths.held_np(t, index, np.array(offset.tolist()))
            return (torch.from_numpy(x), torch.from_numpy(v), torch.from_numpy(w))
        s = self._point_state(index, t)
        return (*held_state(s.position, s.rotation, s.linear_velocity, s.angular_velocity, offset), s.angular_velocity)


def track_events(scene, t_end: float, predicted: list[DetectedEvent], *, grid_dt: float = 1 / 60,
                 rest_speed: float = 0.02, refinements: int = 4) -> list[DetectedEvent] | None:
    """The story ``predicted`` (an earlier story with its times moved to first order, e.g. by
    an edit step's time Jacobian) at the scene's current parameters, if it still is the story:
    its times refined to the exact roots (:meth:`_Detector.refine`) and no other event found by
    vectorised gap checks (:meth:`_Detector.verify`). None when the story may have changed:
    detect afresh. Much cheaper than :func:`detect_events` (no sequential search).

    Each refinement replays the story on the parts' exact frames at the times the previous one
    ended (Taylor-extended from there); up to ``refinements`` of them run until the times move
    by less than 2e-7 s. ``refinements=1`` returns the first (its times ~1e-10 s from the roots
    after a typical edit step, but not checked): for a caller that polishes the times itself,
    as :func:`~torchhoi.sim.linear.linearize` does with exact kinematics, at no extra cost."""
    if any(e.time > t_end for e in predicted) or any(b.has_air_forces for b in scene.balls.values()):
        return None  # ODE flights: not followed here (before any kinematics is sampled)
    part_times = [e.time for e in predicted if e.kind in ("collider", "catch", "release")]
    detector = _Detector(scene, t_end, grid_dt, rest_speed, "auto", exact=False, frame_times=part_times)
    events = list(predicted)
    for k in range(refinements):  # each pass evaluates the parts where the previous one ended
        refined = detector.refine(events, max_shift=5e-3)
        if refined is None:
            return None
        shift = max((abs(a.time - b.time) for a, b in zip(refined, events)), default=0.0)
        events = refined
        # Taylor moves of up to 2e-7 s leave ~1e-10 m/s (a release on a knot, where the jerk jumps)
        if shift < 2e-7 or k + 1 == refinements == 1:
            break
    else:
        return None
    return events if detector.verify(events) else None


def detect_events(scene, t_end: float, *, grid_dt: float = 1 / 240, rest_speed: float = 0.02,
                  max_events: int = 10_000, flight: str = "auto", exact: bool = True) -> list[DetectedEvent]:
    """The ordered event sequence of ``scene`` up to ``t_end`` (detached values only).
    ``flight="ode"`` flies every ball by the ODE (else only balls with air forces).

    ``exact=False`` finds the story on sampled frames (one kinematics pass over the grid; held
    balls ride on interpolated frames, no exact kinematics per event), then refines all event
    times at once (:meth:`_Detector.refine`: one batched exact kinematics call at the detected
    times and Newton steps along the story), to ~1e-14 s where the sampled times were ~1e-7 s
    off; if an event does not converge (a near miss the interpolated paths turned into a
    contact), the story is detected again exactly. The fast edit path uses it.

    Over a long chain of catches and throws the interpolated hands' errors add up (the cascade's
    tenth catch is found 2.6e-4 s off, past one refinement's reach): such a story is first
    followed as an edit step's is (:func:`track_events`: refinements until the times settle, then
    the story check), and detected exactly only if that fails too."""
    if not exact and not all(c.point_core for c in scene.colliders.values()):
        # capsules take the exact search: on a fast bat's interpolated path the sampled search meets
        # near misses that the exact one does not, and then runs both (1.12x the baseball drag)
        exact = True
    detector = _Detector(scene, t_end, grid_dt, rest_speed, flight, exact)
    events = detector.run(max_events)
    if not exact:
        refined = detector.refine(events)
        if refined is not None and not detector.verify(refined):
            refined = None  # a contact the sampled paths missed: search exactly
        if refined is None and flight == "auto":  # times further off than one refinement follows
            refined = track_events(scene, t_end, events, grid_dt=grid_dt, rest_speed=rest_speed)
        if refined is None:  # a contact of the sampled paths that the exact ones do not make (a
            # near miss within the interpolation error): the sampled story cannot be trusted
            return _Detector(scene, t_end, grid_dt, rest_speed, flight, True).run(max_events)
        events = refined
    return events
