"""The detector: the scene's balls, planes, colliders and grasps on detached values, the sampled
part paths, and what an event does to a ball's segment (impulses, catches, releases, rests)."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import torch
from torch import Tensor

from ..bodies import collider_points
from ..contact import (ball_gap, ball_impulse, ball_normal, plane_gap, catch_offset, collider_contact, held_state, rest_projection,
                       resting_planes, surface_impulse)
from ..contact.rest import TOUCH, joins_rest
from ..flight import AirForces, ode_event, ode_flight
from ..paths import PartPaths
from .events import EventKind, _REFINE_STEP, _TIME_TIE, DetectedEvent, SegmentKind, SimulationError
from .impact_batch import _ImpactBatch
from .refine import _Refinement
from .search import _Search
from .segments import _Segment
from .story_check import _StoryCheck


_SLACK = 1e-6  # what edits may leave a restitution at 1 (or 0) with: the rows do not bound it


_PUSHED = 8  # impacts of one ball and one part at one instant before that is refused (see _check_chatter)


def check_scene(scene, t_end: float) -> None:
    """Refuse what would simulate to nonsense, saying what: a horizon that is not a finite time
    at or after the start, non-finite ball states, restitutions outside ``[0, 1]`` (parameters
    may have been changed since construction: by an optimiser, an edit, a loaded file)."""
    if not isinstance(t_end, (int, float)) or not math.isfinite(t_end):
        raise ValueError(f"t_end must be a finite time in seconds, got {t_end!r}")
    if t_end < scene.start_time:
        raise ValueError(f"t_end = {t_end:g} s is before the scene's start time {scene.start_time:g} s")
    for kind, bodies in (("ball", scene.balls), ("plane", scene.planes), ("collider", scene.colliders)):
        for name, body in bodies.items():
            for pname, p in body.named_parameters(recurse=False):
                values = p.detach().tolist()
                flat = values if isinstance(values, list) else [values]
                if not all(math.isfinite(x) for x in flat):
                    raise ValueError(f"{kind} {name!r}: {pname} is not finite ({values})")
                if pname == "restitution" and not -_SLACK <= values <= 1.0 + _SLACK:
                    raise ValueError(f"{kind} {name!r}: restitution must be in [0, 1], got {values!r}")


class _Detector(_Search, _Refinement, _ImpactBatch, _StoryCheck):
    """Pass 1 on one scene: :meth:`run` searches the story; :meth:`refine` and :meth:`verify`
    follow a predicted one (see the package docstring)."""

    def __init__(self, scene, t_end: float, grid_dt: float, rest_speed: float, flight: str = "auto",
                 exact: bool = True, frame_times: list[float] | None = None) -> None:
        if flight not in ("auto", "ode"):
            raise ValueError(f"flight must be 'auto' or 'ode', got {flight!r}")
        check_scene(scene, t_end)
        self.scene = scene
        self.t_end = t_end
        self.rest_speed = rest_speed
        self.g = scene.gravity.detach()
        self._g_plain = np.array(self.g.tolist())
        self._g_list = self.g.tolist()  # (shared by the free flights' plain copies: read only)
        self.ball_names = list(scene.balls)
        self._index = {n: i for i, n in enumerate(self.ball_names)}
        # which ball pairs collide (not excluded), as a matrix for the vectorised pair search
        self._pairs_collide = np.array([[scene.collides(a, b) for b in self.ball_names] for a in self.ball_names],
                                       dtype=bool).reshape(len(self.ball_names), len(self.ball_names))
        #: s of the ball-pair search's window (see :meth:`_Search.run`)
        self.pair_window = 0.05
        self._radii = np.array([scene.balls[n].radius for n in self.ball_names])
        self.balls = {n: scene.balls[n] for n in self.ball_names}
        self.ode_balls = {n for n, b in self.balls.items() if flight == "ode" or b.has_air_forces}
        # frictionless balls on closed-form flights (the refinement takes their impacts a level at once)
        self._plain_balls = {n for n, b in self.balls.items() if b.friction == 0.0 and n not in self.ode_balls}
        self._restitution = {n: float(b.restitution.detach()) for n, b in self.balls.items()}
        self._plane_collides: np.ndarray | None = None  # (balls, planes): which meet (made on first use)
        self._plane_table: tuple | None = None  # the planes as arrays (impact_batch, made on first use)
        self._g_free = self.g.clone()  # a free flight's acceleration (one tensor that no segment changes)
        self.planes = {n: (p.unit_normal().detach(), float(p.offset.detach()), float(p.restitution.detach()))
                       for n, p in scene.planes.items()}
        self._planes_np = {n: (np.array(v[0].tolist()), v[1]) for n, v in self.planes.items()}
        self._planes_plain = {n: (v[0].tolist(), v[1]) for n, v in self.planes.items()}  # (normals as floats)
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
        seg = _Segment(SegmentKind.FREE, b.radius, t, x, v, self.g.clone(), w=w, **kw)
        if ball in self.ode_balls:
            forces = AirForces(self.g, b.drag, b.lift, w)
            if self._meets_planes_only(ball):
                return self._ode_to_plane(seg, ball, forces)
            grid = self.paths.times
            times = torch.cat([grid[grid > t], torch.tensor([max(self.t_end, t) + self.paths.dt], dtype=torch.float64)])
            X, V = ode_flight(forces, x, v, t, times)
            T = np.concatenate([[t], np.array(times.tolist())])
            seg.ode = (forces, T, np.array([x.tolist()] + X.tolist()), np.array([v.tolist()] + V.tolist()))
        return seg

    def _meets_planes_only(self, ball: str) -> bool:
        """Whether nothing but planes can meet ``ball`` (no collider, no other ball collides with it)."""
        scene = self.scene
        return not any(scene.collides(ball, c) for c in self.colliders) and \
            not any(scene.collides(ball, o) for o in self.ball_names if o != ball)

    def _ode_to_plane(self, seg: _Segment, ball: str, forces: AirForces) -> _Segment:
        """An ODE flight that only planes can end, integrated once to its first contact by
        :func:`~torchhoi.sim.flight.ode_event` (the planes' gap functions as the event function),
        the time then moved to the gap's root by a Newton step; kept on the segment as its two
        samples and its ``plane_event`` ``(t, plane, x, v)``."""
        b = self.balls[ball]
        planes = [(p, n, d) for p, (n, d, _e) in self.planes.items() if self.scene.collides(ball, p)]
        gaps = [lambda x, n=n, d=d: plane_gap(x, b.radius, n, d) for _, n, d in planes]
        t_e, x_e, v_e, k = ode_event(forces, seg.x0, seg.v0, seg.t0, max(self.t_end, seg.t0) + self.paths.dt, gaps)
        if k is not None:
            _, n, d = planes[k]
            tau = -float(plane_gap(x_e, b.radius, n, d)) / float(n @ v_e)  # ~ -1e-9 / |g_dot|
            a = forces.acceleration(v_e)
            t_e, x_e, v_e = t_e + tau, x_e + (v_e + 0.5 * a * tau) * tau, v_e + a * tau
            seg.plane_event = (t_e, planes[k][0], x_e, v_e)
        seg.ode = (forces, np.array([seg.t0, t_e]), np.array([seg.x0.tolist(), x_e.tolist()]),
                   np.array([seg.v0.tolist(), v_e.tolist()]))
        return seg

    def _collider_gap(self, name: str, x: Tensor, pos: Tensor, vel: Tensor):
        """Gap, contact normal and contact-point velocity for ball centres ``x`` ``(N, 3)`` and the
        collider's points ``pos``, ``vel`` ``(N, k, 3)``."""
        k = pos.shape[1]
        return collider_contact(self.colliders[name], x, [pos[:, i] for i in range(k)], [vel[:, i] for i in range(k)])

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
                segs[grasp.ball] = replace(seg, kind=SegmentKind.HELD, grasp=gname, release=float(grasp.release_time.detach()),
                                           offset=grasp.offset.detach())
        return segs

    def _initial_contacts(self, segs: dict[str, _Segment]) -> list[DetectedEvent]:
        """Balls that start touching a floor-like plane and not leaving it start at rest on it
        (a ``rest`` event at the start time); a ball that starts inside a plane or a collider is
        an error the user must fix, not something to resolve silently."""
        events = []
        t0 = self.scene.start_time
        for name, seg in segs.items():
            if seg.kind != SegmentKind.FREE:
                continue
            for pname, (n, d, _e) in self.planes.items():
                if not self.scene.collides(name, pname):
                    continue
                gap = float(n @ seg.x0) - d - seg.radius
                if gap < -TOUCH:
                    raise ValueError(f"ball {name!r} starts {-gap:.4g} m inside plane {pname!r}")
            rest_on = self._rest_on(name, seg.x0, seg.v0)
            if rest_on:
                segs[name] = self._settle(name, t0, seg.x0, seg.v0, seg.w)[0]
                events.append(DetectedEvent(t0, EventKind.REST, name, rest_on[0], rest_on))
        for cname in self.colliders:  # every free ball against a collider at once (its frames at t0 once)
            names = [n for n, seg in segs.items() if seg.kind != SegmentKind.HELD and self.scene.collides(n, cname)]
            if not names:
                continue
            pos, vel = self._part_positions(t0, self.point_index[cname])
            x = torch.stack([segs[n].x0 for n in names])
            g, _, _ = self._collider_gap(cname, x, pos[None].expand(len(names), *pos.shape),
                                         vel[None].expand(len(names), *vel.shape))
            for n, gap in zip(names, g.tolist()):
                if gap - segs[n].radius < -1e-9:
                    raise ValueError(f"ball {n!r} starts {segs[n].radius - gap:.4g} m inside collider "
                                     f"{cname!r}; move it out, or hold it with a Grasp")
        free = [n for n in self.ball_names if segs[n].kind != SegmentKind.HELD]
        if len(free) > 1:  # every pair's gap at once (the same definition on arrays), then the overlaps in order
            x = np.array([segs[n].x0.tolist() for n in free])
            r = np.array([segs[n].radius for n in free])
            gaps = ball_gap(x[:, None], x[None], r[:, None], r[None])
            for i, j in zip(*np.nonzero(np.triu(gaps < -TOUCH, 1))):
                a, b = free[i], free[j]
                if self.scene.collides(a, b):
                    raise ValueError(f"balls {a!r} and {b!r} start overlapping by {-gaps[i, j]:.4g} m; move them "
                                     "apart (touching is fine: they collide if they approach)")
        return events

    def _check_chatter(self, events: list[DetectedEvent], kind: str, ball: str, other: str, t: float,
                       count: int = 50, gap: float = 1e-3) -> None:
        """A ball coming to rest on a moving part bounces ever faster (Zeno); planes have a rest
        state, moving parts do not, so say so instead of running into ``max_events``. A part that
        pushes a ball (into a floor, say) meets it again and again at one instant: after
        ``_PUSHED`` such impacts the times, each a Newton step on an ever slower approach, are no
        longer worth their digits (3x a step): say so too."""
        if kind != EventKind.COLLIDER:
            return
        same_instant = 0
        for e in reversed(events):
            if abs(e.time - t) > _TIME_TIE * 10:
                break
            same_instant += e.kind == kind and e.ball == ball and e.other == other
        if same_instant >= _PUSHED:
            raise SimulationError(f"ball {ball!r} is pushed along by collider {other!r} at t = {t:.6f} s "
                                  f"({same_instant} impacts at one instant): sustained contact with a moving "
                                  "part is not modelled; add a Grasp to carry it, or let the part strike it")
        if len(events) < count:
            return
        recent = events[-count:]
        if all(e.kind == kind and e.ball == ball and e.other == other for e in recent) and \
                t - recent[0].time < count * gap:
            raise SimulationError(f"ball {ball!r} is coming to rest on collider {other!r} near t = {t:.4f} s "
                               f"({count} contacts in {1000 * (t - recent[0].time):.1f} ms): resting on a moving "
                               "part is not modelled; add a Grasp to carry it, or raise the restitution")

    def _apply(self, segs: dict[str, _Segment], kind: str, ball: str, other: str, t: float
               ) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """What the event does to the balls' segments; the planes each then rests on (ball, other)."""
        seg = segs[ball]
        b = self.balls[ball]
        e_ball = float(b.restitution.detach())
        radius = b.radius
        if kind == EventKind.RELEASE:
            grasp = self.scene.grasps[other]
            idx = self.point_index[grasp.collider][0]
            x, v, w = self._held_state(idx, seg.offset, t)
            segs[ball] = self._free(ball, t, x, v, w, released_from=grasp.collider)
            return (), ()
        x, v = seg.state(t)
        if kind == EventKind.PLANE:
            n, _d, e_plane = self.planes[other]
            v_new, w_new = surface_impulse(v, seg.w, n, torch.zeros(3, dtype=torch.float64), radius, e_ball * e_plane,
                                           b.friction)
            segs[ball], rest_on = self._settle(ball, t, x, v_new, w_new, hit=other)
            return rest_on, ()
        if kind in (EventKind.COLLIDER, EventKind.CATCH):
            cname = self._collider_of(kind, other)
            idx = self.point_index[cname]
            pos, vel = self._points_at.pop((cname, t), None) or self._part_positions(t, idx)
            _, n, vq = self._collider_gap(cname, x[None], pos[None], vel[None])
            n, vq = n[0], vq[0]
            if kind == EventKind.CATCH:
                self.used_catches.add(other)
                state = self._point_state(idx[0], t)
                offset = catch_offset(state.position, state.rotation, x)
                hold = float(self.scene.grasps[other].hold.detach())
                segs[ball] = _Segment(SegmentKind.HELD, radius, t, x, v, self.g.clone(), grasp=other, release=t + hold,
                                      offset=offset, w=seg.w)
            else:
                e = e_ball * float(self.colliders[cname].restitution.detach())
                v_new, w_new = surface_impulse(v, seg.w, n, vq, radius, e, b.friction)
                self._refuse_rest_on_part(ball, cname, idx, t, x, v_new, float(n @ (v_new - vq)))
                segs[ball], rest_on = self._settle(ball, t, x, v_new, w_new)
                return rest_on, ()
            return (), ()
        if kind == EventKind.BALL:
            so = segs[other]
            xo, vo = so.state(t)
            bo = self.balls[other]
            n = ball_normal(x, xo)
            v_new, vo_new = ball_impulse(v, vo, n, e_ball * float(bo.restitution.detach()), b.mass, bo.mass)
            segs[ball], rest_on = self._settle(ball, t, x, v_new, seg.w)
            segs[other], other_rest_on = self._settle(other, t, xo, vo_new, so.w)
            return rest_on, other_rest_on
        raise AssertionError(kind)

    def _refuse_rest_on_part(self, ball: str, cname: str, idx: list[int], t: float, x: Tensor, v: Tensor,
                             vn: float) -> None:
        """Refuse a ball that leaves a moving part as it would stay on a plane: slowly
        (``|g_dot| = |vn| <= rest_speed``, ``vn`` the relative normal speed after the impulse) with
        the gap curving back (``g_ddot < 0``: :func:`~torchhoi.sim.contact.rest.joins_rest`, the
        planes' rule, with the gap's curvature along the new flight for gravity's normal part,
        which is a plane's). Its bounces would shrink ever faster (Zeno) below what the search
        resolves, and the part would move into it: resting on a moving part is not modelled.
        The curvature by forward differences of the exact gap (part paths, ballistic flight) over
        ``h`` = 1 ms, only for the rare slow departures."""
        if abs(vn) > self.rest_speed:
            return
        h = min(1e-3, (self.t_end - t) / 2)
        if h < 1e-6:
            return  # (no later contact is searched for)
        gaps = []
        for s in (0.0, h, 2 * h):
            pos, vel = self._part_positions(t + s, idx)
            xs = x + v * s + 0.5 * self.g * s * s
            gaps.append(float(self._collider_gap(cname, xs[None], pos[None], vel[None])[0][0]))
        curvature = (gaps[0] - 2 * gaps[1] + gaps[2]) / (h * h)
        if joins_rest(vn, curvature, self.rest_speed):
            raise SimulationError(f"ball {ball!r} is coming to rest on collider {cname!r} near t = {t:.4f} s (it "
                                  f"leaves at {vn:.3g} m/s and the gap curves back at {curvature:.3g} m/s^2: its "
                                  "bounces shrink ever faster): resting on a moving part is not modelled; add a "
                                  "Grasp to carry it, or raise the restitution")

    def _rest_on(self, ball: str, x, v, hit: str | None = None) -> tuple[str, ...]:
        """The planes a ball at ``x`` with velocity ``v`` rests on (see :meth:`_settle`)."""
        radius = self.balls[ball].radius
        x0, x1, x2 = x.tolist()  # (plain floats: a NumPy dot of two 3-vectors costs ~1 us)
        touching = [(p, n) for p, (n, d) in self._planes_plain.items()
                    if p == hit or (self.scene.collides(ball, p) and
                                    abs(n[0] * x0 + n[1] * x1 + n[2] * x2 - d - radius) <= TOUCH)]
        return resting_planes(v, self._g_plain, touching, self.rest_speed) if touching else ()

    def _settle(self, ball: str, t: float, x, v, w, hit: str | None = None) -> tuple[_Segment, tuple[str, ...]]:
        """The ball's segment from ``(t, x)`` with its new velocity ``v`` and spin ``w`` (tensors
        or NumPy arrays): at rest on the touched planes it cannot leave
        (:func:`~torchhoi.sim.contact.resting_planes`; ``hit``: a plane it just bounced off,
        touched by construction), else a free flight; and the planes it rests on."""
        rest_on = self._rest_on(ball, x, v, hit)
        return self._segment_after(ball, t, x, v, w, rest_on), rest_on

    def _segment_after(self, ball: str, t: float, x, v, w, rest_on: tuple[str, ...]) -> _Segment:
        """The ball's segment from ``(t, x)`` with velocity ``v`` and spin ``w`` (tensors or NumPy
        arrays), resting on the planes ``rest_on`` (sliding along them: velocity and gravity
        projected, :func:`~torchhoi.sim.contact.rest_projection`) or, with none, a free flight."""
        if not rest_on:
            if isinstance(x, np.ndarray):
                return self._free_plain(ball, t, x, v, w, None)
            return self._free(ball, t, x, v, w)
        if isinstance(x, np.ndarray):
            P = rest_projection([self._planes_np[p][0] for p in rest_on])
            x, v, a = torch.from_numpy(x), torch.from_numpy(P @ v), torch.from_numpy(P @ self._g_plain)
            w = torch.from_numpy(w) if isinstance(w, np.ndarray) else w
        else:
            P = rest_projection([self.planes[p][0] for p in rest_on])
            v, a = P @ v, P @ self.g
        return _Segment(SegmentKind.REST, self.balls[ball].radius, t, x, v, a, rest_planes=rest_on, w=w)

    def _collider_of(self, kind: str, other: str) -> str:
        """The collider of a ``collider`` event (``other``) or a catch or release (its grasp's)."""
        return other if kind == EventKind.COLLIDER else self._grasp_collider[other]

    def _part_positions(self, t: float, indices: list[int]) -> tuple[Tensor, Tensor]:
        if self._refine_frames is not None:
            frames = [self._taylor_point(i, t) for i in indices]
            return torch.from_numpy(np.stack([f[0] for f in frames])), torch.from_numpy(np.stack([f[1] for f in frames]))
        if self.exact:
            return self.paths.exact(t, indices)
        pos, vel = self.paths.at_scalar(t, indices)
        return torch.tensor(pos, dtype=torch.float64), torch.tensor(vel, dtype=torch.float64)

    def _point_state(self, index: int, t: float):
        from ...motion import BodyPartState, body_part_states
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
        return (*held_state(s.position, s.rotation, s.velocity, s.angular_velocity, offset), s.angular_velocity)
