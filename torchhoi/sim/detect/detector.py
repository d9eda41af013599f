"""The detector: the scene's balls, planes, colliders and grasps on detached values, the sampled
part paths, and what an event does to a ball's segment (impulses, catches, releases, rests)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch
from torch import Tensor

from ..bodies import collider_points
from ..contact import ball_impulse, ball_normal, catch_offset, collider_contact, held_state, surface_impulse
from ..flight import AirForces, ode_flight
from ..paths import PartPaths
from .events import EventKind, _REFINE_STEP, DetectedEvent
from .refine import _Refinement
from .search import _Search
from .segments import _Segment
from .story_check import _StoryCheck


class _Detector(_Search, _Refinement, _StoryCheck):
    """Pass 1 on one scene: :meth:`run` searches the story; :meth:`refine` and :meth:`verify`
    follow a predicted one (see the package docstring)."""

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
                segs[grasp.ball] = replace(seg, kind="held", grasp=gname, release=float(grasp.release_time.detach()),
                                           offset=grasp.offset.detach())
        return segs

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
                    events.append(DetectedEvent(t0, EventKind.REST, name, pname, True))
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
        if kind != EventKind.COLLIDER or len(events) < count:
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
        if kind == EventKind.RELEASE:
            grasp = self.scene.grasps[other]
            idx = self.point_index[grasp.collider][0]
            x, v, w = self._held_state(idx, seg.offset, t)
            segs[ball] = self._free(ball, t, x, v, w, released_from=grasp.collider)
            return False
        x, v = seg.state(t)
        if kind == EventKind.PLANE:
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
                segs[ball] = _Segment("held", radius, t, x, v, self.g.clone(), grasp=other, release=t + hold,
                                      offset=offset, w=seg.w)
            else:
                e = e_ball * float(self.colliders[cname].restitution.detach())
                v_new, w_new = surface_impulse(v, seg.w, n, vq, radius, e, b.friction)
                segs[ball] = self._free(ball, t, x, v_new, w_new)
            return False
        if kind == EventKind.BALL:
            so = segs[other]
            xo, vo = so.state(t)
            bo = self.balls[other]
            n = ball_normal(x, xo)
            v_new, vo_new = ball_impulse(v, vo, n, e_ball * float(bo.restitution.detach()), b.mass, bo.mass)
            segs[ball] = self._free(ball, t, x, v_new, seg.w)
            segs[other] = self._free(other, t, xo, vo_new, so.w)
            return False
        raise AssertionError(kind)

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
        return (*held_state(s.position, s.rotation, s.linear_velocity, s.angular_velocity, offset), s.angular_velocity)
