"""A story found on sampled paths, refined: every event's time moved to its exact root by Newton
steps on the parts' exact frames (Taylor-extended), the story replayed on plain values."""
from __future__ import annotations

import math

import numpy as np
import torch

from ..contact import catch_offset, collider_contact, held_state, surface_impulse
from ..flight import ballistic
from ..paths import as_numpy
from .events import EventKind, _REFINE_STEP, DetectedEvent, SegmentKind, story_levels
from .segments import _Segment, _plane_root, _skew_rows, _taylor_plain


class _Refinement:
    """The detector's refinement (a mixin of :class:`~torchhoi.sim.detect.detector._Detector`)."""

    def refine(self, events: list[DetectedEvent], newton_steps: int = 3, max_shift: float = 1e-4
               ) -> list[DetectedEvent] | None:
        """Exact times for a story found on sampled paths (``exact=False``): the parts' exact
        frames at all detected part-event times come from one batched kinematics call (and
        their accelerations from central differences); the story is then replayed on plain
        values with every event moved by Newton steps on its exact gap, the parts extended to
        the new times by Taylor expansion (their times moved by ~1e-7 s). Returns None if an
        event does not converge (the caller keeps the sampled times)."""
        from ...motion.chains import point_values
        h = _REFINE_STEP
        part = [(k, e) for k, e in enumerate(events) if e.kind in (EventKind.COLLIDER, EventKind.CATCH, EventKind.RELEASE)]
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
        if [(e.ball, e.rest_on) for e in initial] != [(e.ball, e.rest_on) for e in events if e.kind == EventKind.REST]:
            return None
        # per ball: (start time, segment, the event that began it) for verify()
        self.timeline = {b: [(self.scene.start_time, seg, None)] for b, seg in segs.items()}
        out: list = [None] * len(events)
        try:
            # level by level (a level's events touch different balls, each after its balls' earlier
            # events): its bounces and ball pairs at once, anything else one by one
            for level in story_levels(events):
                batch = []
                for k in level:
                    if self._batched_impact(events[k]):
                        batch.append(k)
                    elif not self._refine_event(k, events[k], segs, frames, points_of, out, newton_steps, max_shift):
                        return None
                if batch and not self._refine_impacts(batch, events, segs, out, newton_steps, max_shift):
                    return None
        finally:
            self._refine_frames = None
        return out

    def _refine_event(self, k: int, e: DetectedEvent, segs: dict[str, _Segment], frames: dict, points_of: dict,
                      out: list, newton_steps: int, max_shift: float) -> bool:
        """:meth:`refine` of the story's event ``k`` on its own (``out[k]``, the balls' segments and
        timeline): False where it no longer is that event."""
        if e.kind == EventKind.REST:  # at rest from the start
            out[k] = e.at(self.scene.start_time)
            return True
        if k in frames:
            self._refine_frames = frames[k]
        seg = segs[e.ball]
        t = e.time
        if e.kind == EventKind.RELEASE:
            t = seg.release
        elif e.kind == EventKind.PLANE:
            n, d, _ = self.planes[e.other]
            # the first approaching root of the flight (the prediction may be past it)
            t = _plane_root(seg, n, d, seg.radius, max(seg.t0, e.time - max_shift))
            if t is None:
                return False
        else:
            if e.kind == EventKind.BALL:
                reach = seg.radius + segs[e.other].radius
            else:
                collider = self.colliders[self._collider_of(e.kind, e.other)]
                reach = seg.radius + collider.radius
            # a core that is one point (a sphere's centre): plain floats, no nearest-point search
            sphere = self._refine_plain[k][points_of[k][0]] if e.kind != EventKind.BALL and collider.point_core \
                else None
            for _ in range(newton_steps):  # on plain floats
                x, v = seg.scalar_state(t)
                if e.kind == EventKind.BALL:
                    xo, vo = segs[e.other].scalar_state(t)
                elif sphere is not None:
                    xo, vo = _taylor_plain(sphere, t)
                else:
                    xo, vo = (f.tolist() for f in self._taylor_contact(collider, points_of[k], np.array(x), t))
                y = [x[0] - xo[0], x[1] - xo[1], x[2] - xo[2]]
                dist = math.sqrt(y[0] * y[0] + y[1] * y[1] + y[2] * y[2])
                g_dot = (y[0] * (v[0] - vo[0]) + y[1] * (v[1] - vo[1]) + y[2] * (v[2] - vo[2])) / dist
                if not g_dot < 0:
                    return False
                t = t - (dist - reach) / g_dot
        if not abs(t - e.time) < max_shift:
            return False
        rests = self._apply_plain(segs, e.kind, e.ball, e.other, t)
        if rests is None:
            rests = self._apply(segs, e.kind, e.ball, e.other, t)
        if rests != (e.rest_on, e.other_rest_on):
            return False  # a bounce that now comes to rest, or a rest that now bounces
        out[k] = e.at(t)
        for b in e.balls:
            self.timeline[b].append((t, segs[b], out[k]))
        return True

    def _apply_plain(self, segs: dict[str, _Segment], kind: str, ball: str, other: str, t: float
                     ) -> tuple[tuple[str, ...], tuple[str, ...]] | None:
        """:meth:`_apply` in NumPy (the refinement's Taylor frames for the parts) for the part
        events the fast path follows (releases, catches and impacts on spheres; frictionless, no
        air forces): the same definitions without a tensor op per 3-vector (bounces and ball
        pairs: :meth:`_refine_impacts`, a level's at once). The planes the balls then rest on (as
        :meth:`_apply`), or None (nothing done) for anything else, which :meth:`_apply` then handles."""
        if kind not in (EventKind.RELEASE, EventKind.COLLIDER, EventKind.CATCH):
            return None
        b = self.balls[ball]
        seg = segs[ball]
        if b.friction != 0.0 or ball in self.ode_balls:
            return None
        if self._refine_frames is None:
            return None
        if kind == EventKind.RELEASE:
            grasp = self.scene.grasps[other]
            idx = self.point_index[grasp.collider][0]
            if idx not in self._refine_frames:
                return None
            p, R, v, w = self._taylor(idx, t)
            x, v = held_state(p, R, v, w, as_numpy(seg.offset))
            segs[ball] = self._free_plain(ball, t, x, v, w, grasp.collider)
            return (), ()
        x0, v0, a = seg._plain()[3:]
        x, v = ballistic(x0, v0, a, t - seg.t0)
        if kind in (EventKind.COLLIDER, EventKind.CATCH):
            cname = self._collider_of(kind, other)
            idx = self.point_index[cname]
            if not self.colliders[cname].point_core or idx[0] not in self._refine_frames:
                return None
            self._points_at.pop((cname, t), None)
            if kind == EventKind.CATCH:
                self.used_catches.add(other)
                p, R, _, _ = self._taylor(idx[0], t)
                hold = float(self.scene.grasps[other].hold.detach())
                held = _Segment(SegmentKind.HELD, b.radius, t, torch.from_numpy(x), torch.from_numpy(v), self.g.clone(),
                                grasp=other, release=t + hold, offset=torch.from_numpy(catch_offset(p, R, x)), w=seg.w)
                segs[ball] = held
                return (), ()
            p, vq = self._taylor_point(idx[0], t)
            _, n, vq = collider_contact(self.colliders[cname], x, [p], [vq])
            e = float(b.restitution.detach()) * float(self.colliders[cname].restitution.detach())
            v_new, _ = surface_impulse(v, None, n, vq, b.radius, e)  # frictionless: the spin is kept
            segs[ball], rest_on = self._settle(ball, t, x, v_new, seg.w)
            return rest_on, ()
        return None

    def _free_plain(self, ball: str, t: float, x: np.ndarray, v: np.ndarray, w, released_from: str | None,
                    plain: tuple[list, list] | None = None) -> _Segment:
        """A ballistic flight from NumPy values (its plain copies filled in: ``plain``, the lists
        of ``x`` and ``v`` where the caller made them); spin ``w`` a tensor, an array or None."""
        a = self._g_plain
        if isinstance(w, np.ndarray):
            w = torch.from_numpy(w)
        x_list, v_list = plain if plain is not None else (x.tolist(), v.tolist())
        return _Segment(SegmentKind.FREE, self.balls[ball].radius, t, torch.from_numpy(x), torch.from_numpy(v),
                        self._g_free, released_from=released_from, w=w,
                        _floats=(x_list, v_list, self._g_list, x, v, a))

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
