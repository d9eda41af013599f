"""The fast edit path: a detected story's trajectory with its Jacobian ``dS/du`` in closed form.

:func:`~torchhoi.sim.simulate.replay` builds the differentiable trajectory as a tensor program
and the editor takes its rows with ``torch.func.jacrev``; every op then runs again, vmapped, in
the backward pass (6-13 us each, DESIGN.md section 2 item 4), and forward kinematics goes through
autograd. :class:`LinearTrajectory` follows the same story and computes every quantity as a pair
``(value, d/du)`` with explicit first-order algebra: the same equations as ``replay`` (the
implicit-function event time, impulses, grasps), differentiated by hand::

    flight:   x(t) = x0 + v0 tau + a tau^2 / 2,   dx = dx0 + tau dv0 + v(t) (dt - dt0)
    event:    t_c = t* - g / g_dot,               dt_c = -(dg/du) / g_dot            (g_dot detached)
    impact:   v+ = v - (1 + e) ((v - v_q) . n) n  (and its product rule in v, v_q, n, e)
    catch:    o = R_c^T (x - p_c),                do = R_c^T (dy + y x dtheta),  y = x - p_c
    held:     x = p + R o,                        dx = dp + dtheta x (R o) + R do

Body-part states and their Jacobians at every event and query time come from one call of
:func:`~torchhoi.motion.jets.point_jets` per motion (analytic forward kinematics). Constraints
ask for ball states, part states and event times (:meth:`ball_state`, :meth:`part_state`,
:meth:`event_time`; :meth:`ball_positions` for rows along given directions, a gap's); they are
first run in a recording pass that only collects the times, so that
all kinematics is evaluated in one batch.

Supported: closed-form flights (no drag, lift or ODE), frictionless impacts, sphere and capsule
colliders,
planes (editable normals and offsets; rests only on fixed ones), grasps, ball-ball impacts,
characters whose motions
provide :meth:`~torchhoi.motion.MotionModel.dof_blocks` or forward-mode Jacobians.
:class:`Unsupported` says what is not, and the editor then takes the ``jacrev`` path. The two
paths agree to ~1e-9 relative, the roundoff of their independent differenced part accelerations
(tests/test_linear.py).
"""
from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import torch
from torch import Tensor

from ..motion import BodyPart
from ..motion.jets import PointJets, point_jets, point_values
from .contact import collider_contact, surface_impulse
from .detect import DetectedEvent
from .flight import ballistic

__all__ = ["LinearTrajectory", "Unsupported", "StateJet", "control_columns", "linearize", "rows_on"]

D = torch.float64


class Unsupported(Exception):
    """The scene needs something the closed-form path does not model (the reason is the message)."""


class StateJet(NamedTuple):
    """Positions and velocities ``(T, 3)`` and their Jacobians ``(T, 3, n_u)``."""

    position: Tensor
    d_position: Tensor
    velocity: Tensor
    d_velocity: Tensor


def control_columns(scene) -> tuple[dict[str, slice], int]:
    """``{parameter name: slice of u}`` for the scene's control parameters, and ``len(u)``."""
    columns = scene.control_slices()
    return columns, max((sl.stop for sl in columns.values()), default=0)


class _Seg(NamedTuple):
    kind: str  # free | rest | held
    t0: Tensor
    dt0: Tensor
    x0: Tensor
    dx0: Tensor
    v0: Tensor
    dv0: Tensor
    a: Tensor
    point: BodyPart | None = None
    offset: Tensor | None = None
    d_offset: Tensor | None = None


_LEVI = torch.zeros(3, 3, 3, dtype=D)
for _i, _j, _k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
    _LEVI[_i, _j, _k], _LEVI[_i, _k, _j] = -1.0, 1.0  # _skew(b)[i, j] = -eps_ijk b_k


_PLACEHOLDERS: dict[int, StateJet] = {}


def _skew(b: Tensor) -> Tensor:
    """``[b]_x`` ``(..., 3, 3)`` in one op (``_skew(b) @ c == b x c``)."""
    if b.dim() == 1:
        return _LEVI @ b  # (3 us; the batched form below costs 9 on a single vector)
    return (_LEVI @ b[..., None, :, None]).squeeze(-1)


class _ParameterLookup:
    """``scene``'s parameters by name, looked up by path on first use (a walk over all modules,
    ``named_parameters()``, costs more than the few look-ups a story makes)."""

    def __init__(self, scene) -> None:
        self.scene = scene
        self.found: dict[str, Tensor] = {}

    def __getitem__(self, name: str) -> Tensor:
        hit = self.found.get(name)
        if hit is None:
            try:
                hit = self.found[name] = self.scene.get_parameter(name)
            except AttributeError:
                raise KeyError(name) from None
        return hit


class LinearTrajectory:
    """The trajectory of ``scene`` along the ``detected`` story with explicit Jacobians.

    Build it, run each constraint's ``linearize(self)`` once with :attr:`recording` on (it only
    collects what to evaluate), call :meth:`evaluate`, and run them again for values and rows.
    """

    def __init__(self, scene, detected: Sequence[DetectedEvent], t_end: float) -> None:
        self.scene = scene
        self.detected = list(detected)
        self.t_end = t_end
        self.columns, self.n_u = control_columns(scene)
        for name, ball in scene.balls.items():
            if ball.has_air_forces:
                raise Unsupported(f"ball {name!r} has air forces (ODE flight)")
            if ball.friction != 0.0:
                raise Unsupported(f"ball {name!r} has friction (spin-coupled impulses)")
        moving = {name for name in scene.planes
                  if any(c.startswith(f"planes.{name}.") and not c.endswith("restitution") for c in self.columns)}
        for e in detected:
            if (e.kind == "rest" or e.rests) and e.other in moving:
                raise Unsupported(f"a ball rests on plane {e.other!r}, whose geometry is a control")
            if e.kind == "catch" and not scene.colliders[scene.grasps[e.other].collider].point_core:
                raise Unsupported(f"grasp {e.other!r} catches with a collider whose core is not one point")
        self._params = _ParameterLookup(scene)
        self._param_cache: dict[str, tuple[Tensor, Tensor]] = {}
        self._zero_u = torch.zeros(self.n_u, dtype=D)
        self._prefix = {id(m): f"characters.{n}." for n, m in scene.characters.items()}
        self.recording = True
        self._requests: list[tuple[BodyPart, float]] = []
        self._jets: dict[int, tuple] = {}
        self._parts: dict[tuple, BodyPart] = {}  # part_state's points, one per (character, joint, offset)
        # per ball: the segments' detected start times, kinds and holding points (for lookups)
        self._plan = self._segment_plan()
        for e in self.detected:
            if e.kind == "collider":  # a sphere's centre or a capsule's two ends
                for point in scene.colliders[e.other].points:
                    self._request(point, e.time)
            elif e.kind in ("catch", "release"):
                self._request(self._event_point(e), e.time)
        for grasp in scene.grasps.values():
            if grasp.held_from_start:
                self._request(scene.colliders[grasp.collider].points[0], scene.start_time)

    # ------------------------------------------------------------------ parameters
    def param(self, name: str) -> tuple[Tensor, Tensor]:
        """A scene parameter's value and its Jacobian ``(*shape, n_u)`` (identity if it is a control)."""
        hit = self._param_cache.get(name)
        if hit is not None:
            return hit
        value = self._params[name].detach().to(D)
        sl = self.columns.get(name)
        if sl is None:
            d = self._zero_u if value.dim() == 0 else self._zero_u.expand(*value.shape, self.n_u)
        else:
            d = torch.zeros(*value.shape, self.n_u, dtype=D)
            d.reshape(-1, self.n_u)[:, sl] = torch.eye(value.numel(), dtype=D)
        self._param_cache[name] = value, d
        return value, d

    # ------------------------------------------------------------------ kinematics requests
    def _event_point(self, e: DetectedEvent) -> BodyPart:
        """The holding point of a catch or release (its grasp's collider)."""
        return self.scene.colliders[self.scene.grasps[e.other].collider].points[0]

    def _request(self, point: BodyPart, t: float) -> None:
        self._requests.append((point, float(t)))

    def _segment_plan(self) -> dict[str, list[tuple[float, str, BodyPart | None]]]:
        scene = self.scene
        plan = {b: [(scene.start_time, "free", None)] for b in scene.balls}
        for g in scene.grasps.values():
            if g.held_from_start:
                plan[g.ball] = [(scene.start_time, "held", scene.colliders[g.collider].points[0])]
        for e in self.detected:
            if e.kind == "release":
                plan[e.ball].append((e.time, "free", None))
            elif e.kind == "catch":
                plan[e.ball].append((e.time, "held", self._event_point(e)))
            elif e.kind == "ball":
                plan[e.ball].append((e.time, "free", None))
                plan[e.other].append((e.time, "free", None))
            elif e.kind == "rest":
                plan[e.ball][-1] = (plan[e.ball][-1][0], "rest", None)
            else:
                plan[e.ball].append((e.time, "rest" if e.rests else "free", None))
        return plan

    def evaluate(self) -> None:
        """Evaluate all requested kinematics (one analytic jets call per motion), then the story."""
        groups: dict[int, list[int]] = {}
        for k, (point, _) in enumerate(self._requests):
            groups.setdefault(id(point.motion), []).append(k)
        self._where: list[tuple[int, int]] = [(0, 0)] * len(self._requests)
        for key, indices in groups.items():
            motion = self._requests[indices[0]][0].motion
            if id(motion) not in self._prefix:
                raise Unsupported("a body part rides on a motion that is not a character of the scene")
            points, slot, which, seen = [], {}, [], {}
            for i, k in enumerate(indices):
                p = self._requests[k][0]
                pkey = seen.get(id(p))  # the same part object asked again (an event's hand): its key
                if pkey is None:
                    pkey = seen[id(p)] = (p.joint, tuple(p.offset.tolist()), tuple(p.rotation.reshape(-1).tolist()))
                if pkey not in slot:
                    slot[pkey] = len(points)
                    points.append(p)
                which.append(slot[pkey])
                self._where[k] = (key, i)
            times = torch.tensor([self._requests[k][1] for k in indices], dtype=D)
            self._jets[key] = point_jets(points, torch.tensor(which, dtype=torch.long), times, self.columns, self.n_u,
                                         prefix=self._prefix[id(motion)])
        self.recording = False
        self._cursor = 0
        self._run()
        self.constraints_start = self._cursor  # where the constraints' requests begin

    def _take(self, n: int) -> tuple:
        """The next ``n`` requested jets, batched (fields ``(n, ...)``), in request order."""
        ids = self._where[self._cursor: self._cursor + n]
        self._cursor += n
        keys = {key for key, _ in ids}
        if len(keys) == 1:
            key = ids[0][0]
            first = ids[0][1] if ids else 0
            if all(i == first + k for k, (_, i) in enumerate(ids)):  # consecutive requests: views
                return tuple(f[first: first + len(ids)] for f in self._jets[key])
            index = torch.tensor([i for _, i in ids], dtype=torch.long)
            return tuple(f[index] for f in self._jets[key])
        return tuple(torch.stack([self._jets[key][f][i] for key, i in ids]) for f in range(len(PointJets._fields)))

    # ------------------------------------------------------------------ the story
    def _flight(self, s: _Seg, t: Tensor, dt: Tensor | None) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Closed-form state at times ``t`` (``()`` or ``(T,)``) whose Jacobian is ``dt`` (None: fixed)."""
        if t.dim() == 0:  # one time: fused updates with the elapsed time as a float (one op each)
            d = float(t - s.t0)
            v = torch.add(s.v0, s.a, alpha=d)
            x = torch.add(torch.add(s.x0, s.v0, alpha=d), s.a, alpha=0.5 * d * d)
            if dt is None:
                return (x, torch.addr(torch.add(s.dx0, s.dv0, alpha=d), v, s.dt0, alpha=-1.0), v,
                        torch.addr(s.dv0, s.a, s.dt0, alpha=-1.0))
            shift = dt - s.dt0
            return x, torch.addr(torch.add(s.dx0, s.dv0, alpha=d), v, shift), v, torch.addr(s.dv0, s.a, shift)
        tau = (t - s.t0)[..., None]
        v = s.v0 + s.a * tau
        x = s.x0 + (s.v0 + 0.5 * s.a * tau) * tau
        shift = (-s.dt0 if dt is None else dt - s.dt0)[..., None, :]
        return x, s.dx0 + tau[..., None] * s.dv0 + v[..., :, None] * shift, v, s.dv0 + s.a[:, None] * shift

    @staticmethod
    def _later(s: _Seg, x, dx, v, dv, delta: Tensor | float, d_time: Tensor):
        """A flight state moved from ``t*`` (Jacobians at fixed time) to ``t* + delta`` whose
        Jacobian is ``d_time`` (exact: the flight is quadratic)."""
        d = float(delta)
        v_new = torch.add(v, s.a, alpha=d)
        return torch.add(torch.add(x, v, alpha=d), s.a, alpha=0.5 * d * d), \
            torch.addr(torch.add(dx, dv, alpha=d), v_new, d_time), v_new, torch.addr(dv, s.a, d_time)

    def _contact(self, s: _Seg, t_star, xs, dxs, vs, dvs, q, dq, vq, reach):
        """The implicit-function event time on the gap ``|x - q| - reach`` (``q``'s velocity
        ``vq``; ``g_dot`` detached): ``delta = t_c - t*`` (a float), ``t_c``, ``dt_c`` and the
        ball's state at ``t_c``."""
        y = xs - q
        dist = float(torch.linalg.vector_norm(y))
        n = y / dist
        g_dot = float(n @ (vs - vq))
        dt_c = (n / g_dot) @ (dq - dxs)
        delta = (reach - dist) / g_dot
        return delta, t_star + delta, dt_c, self._later(s, xs, dxs, vs, dvs, delta, dt_c)

    @staticmethod
    def _bounce(v, dv, vq, dvq, y, dy, eps, d_eps, eye):
        """``v+ = v - (1 + eps) ((v - vq) . n) n`` with ``n = y / |y|``, and its Jacobian."""
        dist = torch.linalg.vector_norm(y)
        n = y / dist
        return LinearTrajectory._reflect(v, dv, v - vq, dv - dvq, n, (eye - torch.outer(n, n)) @ dy / dist, eps, d_eps)

    @staticmethod
    def _reflect(v, dv, rel, d_rel, n, dn, eps, d_eps):
        """``v+ = v - (1 + eps) (rel . n) n`` for the velocity ``rel`` relative to the surface
        along the unit normal ``n``, and its Jacobian (``d_rel``, ``dn``, ``d_eps`` given)."""
        sn = rel @ n
        d_sn = n @ d_rel + rel @ dn
        k, f = float(1 + eps), float(sn)
        return v - (1 + eps) * sn * n, torch.addr(torch.add(dv, dn, alpha=-k * f), n, k * d_sn + f * d_eps, alpha=-1.0)

    @staticmethod
    def _part_at(jet: tuple, delta: float, d_time: Tensor):
        """A point's state at ``t* + delta`` (first order; ``d_time`` the time's Jacobian)."""
        p, R, v, w, acc, ang, dp, dth, dv, dw = jet
        return (torch.add(p, v, alpha=delta), torch.add(R, _skew(w) @ R, alpha=delta), torch.add(v, acc, alpha=delta),
                torch.add(w, ang, alpha=delta),
                torch.addr(dp, v, d_time), torch.addr(dth, w, d_time), torch.addr(dv, acc, d_time),
                torch.addr(dw, ang, d_time))

    @staticmethod
    def _at_request(jet: tuple) -> tuple:
        """A point's state exactly at its requested time(s) (no extension)."""
        p, R, v, w, _, _, dp, dth, dv, dw = jet
        return p, R, v, w, dp, dth, dv, dw

    @staticmethod
    def _held(s: _Seg, part) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """The held ball's state: the material point ``o`` of the part (``x = p + R o``)."""
        p, R, v, w, dp, dth, dv, dw = part
        arm = R @ s.offset
        K = _skew(arm)
        d_arm = R @ s.d_offset - K @ dth
        W = _skew(w)
        spin = W @ arm if arm.dim() == 1 else (W @ arm[..., None]).squeeze(-1)  # w x (R o)
        return p + arm, dp + d_arm, v + spin, dv - K @ dw + W @ d_arm

    def _run(self) -> None:
        scene = self.scene
        g = scene.gravity.detach().to(D)
        zero_u = self._zero_u
        eye = torch.eye(3, dtype=D)
        start = torch.tensor(scene.start_time, dtype=D)
        segs: dict[str, list[_Seg]] = {}
        for name in scene.balls:
            x0, dx0 = self.param(f"balls.{name}.position")
            v0, dv0 = self.param(f"balls.{name}.velocity")
            segs[name] = [_Seg("free", start, zero_u, x0, dx0, v0, dv0, g)]
        catch_time: dict[str, tuple[Tensor, Tensor]] = {}
        event_jets = {}
        part_events = [e for e in self.detected if e.kind in ("collider", "catch", "release")]
        counts = [len(scene.colliders[e.other].points) if e.kind == "collider" else 1 for e in part_events]
        if part_events:  # the same request order as __init__
            jets = list(zip(*[f.unbind(0) for f in self._take(sum(counts))]))
            k = 0
            for e, c in zip(part_events, counts):
                event_jets[id(e)] = jets[k] if c == 1 else jets[k: k + c]
                k += c
        for gname, grasp in scene.grasps.items():
            if grasp.held_from_start:
                jet = tuple(f[0] for f in self._take(1))
                o, do = self.param(f"grasps.{gname}.offset")
                s = _Seg("held", start, zero_u, jet[0], jet[6], jet[2], jet[8], g,
                         scene.colliders[grasp.collider].points[0], o, do)
                x, dx, v, dv = self._held(s, self._at_request(jet))
                segs[grasp.ball] = [s._replace(x0=x, dx0=dx, v0=v, dv0=dv)]
                catch_time[gname] = (start, zero_u)
        self.events: list[tuple[DetectedEvent, Tensor, Tensor]] = []
        times = torch.tensor([e.time for e in self.detected], dtype=D).unbind(0) if self.detected else ()

        for e, t_star in zip(self.detected, times):
            s = segs[e.ball][-1]
            ball = scene.balls[e.ball]
            if e.kind == "release":
                grasp = scene.grasps[e.other]
                if grasp.held_from_start:
                    t_r, dt_r = self.param(f"grasps.{e.other}.release_time")
                else:
                    t_c, dt_c = catch_time[e.other]
                    hold, d_hold = self.param(f"grasps.{e.other}.hold")
                    t_r, dt_r = t_c + hold, dt_c + d_hold
                x, dx, v, dv = self._held(s, self._part_at(event_jets[id(e)], float(t_r - t_star), dt_r))
                segs[e.ball].append(_Seg("free", t_r, dt_r, x, dx, v, dv, g))
                self.events.append((e, t_r, dt_r))
                continue
            if e.kind == "rest":
                n = scene.planes[e.other].unit_normal().detach()
                P = eye - torch.outer(n, n)
                segs[e.ball][-1] = s._replace(kind="rest", v0=P @ s.v0, dv0=P @ s.dv0, a=P @ g)
                self.events.append((e, s.t0, s.dt0))
                continue
            xs, dxs, vs, dvs = self._flight(s, t_star, None)
            e_b, de_b = self.param(f"balls.{e.ball}.restitution")
            if e.kind == "plane":
                normal, d_normal = self.param(f"planes.{e.other}.normal")
                offset, d_offset = self.param(f"planes.{e.other}.offset")
                norm = torch.linalg.vector_norm(normal)
                n = normal / norm
                dn = (eye - torch.outer(n, n)) @ d_normal / norm
                g_dot = n @ vs
                dt_c = (d_offset - n @ dxs - xs @ dn) / g_dot
                delta = (offset + ball.radius - n @ xs) / g_dot
                t_c = t_star + delta
                x, dx, v, dv = self._later(s, xs, dxs, vs, dvs, delta, dt_c)
                e_p, de_p = self.param(f"planes.{e.other}.restitution")
                eps, d_eps = e_b * e_p, e_p * de_b + e_b * de_p
                v_new, dv_new = self._reflect(v, dv, v, dv, n, dn, eps, d_eps)  # the plane is at rest
                if e.rests:
                    P = eye - torch.outer(n, n)
                    segs[e.ball].append(_Seg("rest", t_c, dt_c, x, dx, P @ v_new, P @ dv_new, P @ g))
                else:
                    segs[e.ball].append(_Seg("free", t_c, dt_c, x, dx, v_new, dv_new, g))
            elif e.kind == "collider" and not scene.colliders[e.other].point_core:
                t_c, dt_c = self._collider_impact(e, s, ball, t_star, xs, dxs, vs, dvs, event_jets[id(e)], e_b,
                                                  de_b, segs, g)
            elif e.kind in ("collider", "catch"):
                p, R, vp, wp, acc, ang, dp, dth, dvp, dwp = event_jets[id(e)]
                cname = e.other if e.kind == "collider" else scene.grasps[e.other].collider
                collider = scene.colliders[cname]
                delta, t_c, dt_c, (x, dx, v, dv) = self._contact(s, t_star, xs, dxs, vs, dvs, p, dp, vp,
                                                                 collider.radius + ball.radius)
                pc = torch.add(p, vp, alpha=delta)
                y, dy = x - pc, torch.addr(dx - dp, vp, dt_c, alpha=-1.0)
                if e.kind == "catch":
                    Rc = torch.add(R, _skew(wp) @ R, alpha=delta)
                    RcT = Rc.T
                    o = RcT @ y
                    do = RcT @ (dy + _skew(y) @ torch.addr(dth, wp, dt_c))
                    catch_time[e.other] = (t_c, dt_c)
                    segs[e.ball].append(_Seg("held", t_c, dt_c, x, dx, v, dv, g, collider.points[0], o, do))
                else:
                    e_c, de_c = self.param(f"colliders.{cname}.restitution")
                    v_new, dv_new = self._bounce(v, dv, vp + acc * delta, torch.addr(dvp, acc, dt_c), y, dy,
                                                 e_b * e_c, e_c * de_b + e_b * de_c, eye)
                    segs[e.ball].append(_Seg("free", t_c, dt_c, x, dx, v_new, dv_new, g))
            elif e.kind == "ball":
                so = segs[e.other][-1]
                other = scene.balls[e.other]
                xo, dxo, vo, dvo = self._flight(so, t_star, None)
                delta, t_c, dt_c, (x, dx, v, dv) = self._contact(s, t_star, xs, dxs, vs, dvs, xo, dxo, vo,
                                                                 ball.radius + other.radius)
                xo, dxo, vo, dvo = self._later(so, xo, dxo, vo, dvo, delta, dt_c)
                y, dy = x - xo, dx - dxo
                dist = torch.linalg.vector_norm(y)
                n = y / dist
                dn = (eye - torch.outer(n, n)) @ dy / dist
                e_o, de_o = self.param(f"balls.{e.other}.restitution")
                eps, d_eps = e_b * e_o, e_o * de_b + e_b * de_o
                rel, d_rel = v - vo, dv - dvo
                vn = n @ rel
                d_vn = n @ d_rel + rel @ dn
                k = 1.0 / (1.0 / ball.mass + 1.0 / other.mass)
                j = -(1 + eps) * vn * k
                dj = -(d_eps * vn + (1 + eps) * d_vn) * k
                segs[e.ball].append(_Seg("free", t_c, dt_c, x, dx, v + j / ball.mass * n,
                                         dv + (torch.outer(n, dj) + j * dn) / ball.mass, g))
                segs[e.other].append(_Seg("free", t_c, dt_c, xo, dxo, vo - j / other.mass * n,
                                          dvo - (torch.outer(n, dj) + j * dn) / other.mass, g))
            else:
                raise AssertionError(e.kind)
            self.events.append((e, t_c, dt_c))
        self.segments = segs
        self._stacked: dict[str, tuple] = {}
        self._times: list[float] | None = None

    def _collider_impact(self, e, s, ball, t_star, xs, dxs, vs, dvs, jets, e_b, de_b, segs, g):
        """An impact on a collider whose core is not one point (a capsule's segment): its event
        time and post-impact velocity from the collider's own definitions
        (:func:`~torchhoi.sim.contact.collider_contact`, :func:`~torchhoi.sim.contact.surface_impulse`),
        their local Jacobians by ``torch.func.jacrev`` chained with the states' Jacobians::

            dt_c = -(g_x . dx + sum_i g_p_i . dp_i) / g_dot,        (g_dot detached)
            dv+ = F_x dx + F_v dv + sum_i (F_p_i dp_i + F_v_i dv_i) + F_e de

        at the points' states extended to ``t_c`` (first order, as the sphere's)."""
        collider = self.scene.colliders[e.other]
        k = len(jets)
        P, V = [j[0] for j in jets], [j[2] for j in jets]

        def gap(x, *points):
            return collider_contact(collider, x, points, V)[0] - ball.radius

        def impulse(x, v, eps, *pv):
            _, n, vq = collider_contact(collider, x, pv[:k], pv[k:])
            return surface_impulse(v, None, n, vq, ball.radius, eps)[0]

        with torch.inference_mode(False):  # the closed-form pass runs in inference mode; torch.func needs autograd
            xs_, P_ = xs.clone(), [p.clone() for p in P]
            g_value = gap(xs_, *P_)
            jac = torch.func.jacrev(gap, argnums=tuple(range(k + 1)))(xs_, *P_)
            _, n, vq = collider_contact(collider, xs_, P_, V)
            g_dot = float(n @ (vs - vq))
        dg = jac[0] @ dxs + sum(jac[1 + i] @ jets[i][6] for i in range(k))
        delta = -float(g_value) / g_dot
        t_c, dt_c = t_star + delta, -dg / g_dot
        x, dx, v, dv = self._later(s, xs, dxs, vs, dvs, delta, dt_c)
        # the points at t_c (first order in delta, whose value is ~0) and their Jacobians
        P_c = [torch.add(j[0], j[2], alpha=delta) for j in jets]
        dP_c = [torch.addr(j[6], j[2], dt_c) for j in jets]
        V_c = [torch.add(j[2], j[4], alpha=delta) for j in jets]
        dV_c = [torch.addr(j[8], j[4], dt_c) for j in jets]
        e_c, de_c = self.param(f"colliders.{e.other}.restitution")
        eps, d_eps = e_b * e_c, e_c * de_b + e_b * de_c
        with torch.inference_mode(False):
            args = [t.clone() for t in (x, v, torch.as_tensor(eps, dtype=D), *P_c, *V_c)]
            v_new = impulse(*args)
            F = torch.func.jacrev(impulse, argnums=tuple(range(len(args))))(*args)
        dv_new = F[0] @ dx + F[1] @ dv + F[2][:, None] * d_eps[None, :] + \
            sum(F[3 + i] @ dP_c[i] + F[3 + k + i] @ dV_c[i] for i in range(k))
        segs[e.ball].append(_Seg("free", t_c, dt_c, x, dx, v_new.detach(), dv_new, g))
        return t_c, dt_c

    # ------------------------------------------------------------------ queries
    def _segment_index(self, ball: str, t: float) -> int:
        plan = self._plan[ball]
        k = 0
        for i, (t0, _, _) in enumerate(plan):
            if t >= t0:
                k = i
        return k

    def ball_state(self, ball: str, times: Sequence[float]) -> StateJet:
        """The ball's position and velocity at ``times`` (fixed floats) with their Jacobians."""
        if ball not in self._plan:
            raise KeyError(f"no ball {ball!r}; balls: {', '.join(self._plan)}")
        times = [float(t) for t in times]
        if self.recording:
            for t in times:
                k = self._segment_index(ball, t)
                if self._plan[ball][k][1] == "held":
                    self._request(self._plan[ball][k][2], t)
            return self._placeholder(len(times))
        segs = self.segments[ball]
        index = [self._segment_index(ball, t) for t in times]
        if all(segs[k].kind != "held" for k in index):  # all in flight: one gather, one evaluation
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
        segs = self.segments[ball]
        held = [i for i, k in enumerate(index) if segs[k].kind == "held"]
        jets = self._take(len(held)) if held else None
        groups = []
        for k in sorted(set(index)):
            rows = [i for i in range(len(index)) if index[i] == k]
            part = None
            if segs[k].kind == "held":
                pick = torch.tensor([held.index(i) for i in rows], dtype=torch.long)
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
            x, dx, v, dv = self._flight(self.segments[ball][index[0]], torch.tensor(times[0], dtype=D), None)
            return StateJet(x[None], dx[None], v[None], dv[None])
        stacked = self._stacked.get(ball)
        if stacked is None:
            segs = self.segments[ball]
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
        held = list({id(s.point): s.point for segs in self.segments.values() for s in segs
                     if s.kind == "held"}.values())
        frames: dict[int, tuple[Tensor, Tensor]] = {}
        by_motion: dict[int, list[BodyPart]] = {}
        for p in held:
            by_motion.setdefault(id(p.motion), []).append(p)
        for group in by_motion.values():
            pos, rot, _, _ = point_values(group, times)
            frames.update({id(p): (pos[:, k], rot[:, k]) for k, p in enumerate(group)})
        out = {}
        for ball, segs in self.segments.items():
            starts = torch.stack([s.t0 for s in segs])
            index = ((times[:, None] >= starts).sum(-1) - 1).clamp(0, len(segs) - 1)
            x0, v0, a = (torch.stack([getattr(s, f) for s in segs])[index] for f in ("x0", "v0", "a"))
            x, _ = ballistic(x0, v0, a, (times - starts[index])[:, None])
            for k, s in enumerate(segs):
                if s.kind == "held":
                    p, R = frames[id(s.point)]
                    x = torch.where((index == k)[:, None], p + (R @ s.offset[:, None]).squeeze(-1), x)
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

    def event_time(self, kind: str, ball: str, other: str, occurrence: int) -> tuple[Tensor, Tensor]:
        """The ``occurrence``-th ``kind`` event of ``ball`` with ``other``: its time and Jacobian ``(n_u,)``."""
        seen = 0
        for e in self.detected:
            if (e.kind, e.ball, e.other) == (kind, ball, other):
                if seen == occurrence:
                    if self.recording:
                        return torch.tensor(e.time, dtype=D), torch.zeros(1, dtype=D)
                    _, t, dt = next(item for item in self.events if item[0] is e)
                    return t, dt
                seen += 1
        raise LookupError(f"the story has no {kind} event #{occurrence} of {ball!r} with {other!r}")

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

    def _event_times(self) -> list[float]:
        """The events' Newton-corrected times as floats (one conversion for all of them)."""
        if self._times is None:
            self._times = torch.stack([t for _, t, _ in self.events]).tolist() if self.events else []
        return self._times

    def refined(self) -> list[DetectedEvent]:
        """The story with each event at its Newton-corrected time (what :meth:`evaluate` found)."""
        times = {id(e): t for (e, _, _), t in zip(self.events, self._event_times())}
        return [e.at(times[id(e)]) for e in self.detected]

    def time_error(self) -> float:
        """Largest ``|t_c - t*|`` of the story's events (s): how far from its roots it was evaluated."""
        return max((abs(t - e.time) for (e, _, _), t in zip(self.events, self._event_times())), default=0.0)


def linearize(scene, detected, t_end: float, constraints, *, tolerance: float = 1e-9, max_passes: int = 3,
              missing_ok: bool = False) -> tuple[LinearTrajectory, list[tuple[Tensor, Tensor]]]:
    """Values and rows ``(C_i, J_i)`` of every constraint along ``detected`` (raises
    :class:`Unsupported` if the scene or a constraint is outside the closed-form path).

    The rows are exact derivatives at the detected event times; when the detection was
    approximate (``detect_events(..., exact=False)``) and a Newton step moved an event by more
    than ``tolerance`` seconds, the story is evaluated again at the corrected times (each pass
    squares the error), so the rows are those at the roots. With ``missing_ok``, a constraint
    whose event is not in the story gets a NaN value (and zero rows) instead of raising."""
    for c in constraints:
        if not hasattr(c, "linearize"):
            raise Unsupported(f"constraint {c.name!r} ({type(c).__name__}) has no closed-form rows")
    previous = math.inf
    for _ in range(max_passes):
        lin = LinearTrajectory(scene, detected, t_end)
        missing = set()
        for c in constraints:
            try:
                c.linearize(lin)
            except LookupError:
                if not missing_ok:
                    raise
                missing.add(c.name)
        lin.evaluate()
        error = lin.time_error()
        # done at the tolerance, or when a pass no longer helps: over many chaotic bounces
        # (x3 sensitivity per bounce) rounding alone leaves late events ~1e-8 s from their roots
        if error <= tolerance or error > 0.1 * previous:
            break
        previous = error
        detected = lin.refined()
    return lin, rows_on(lin, constraints, missing)


def rows_on(lin: LinearTrajectory, constraints, missing=()) -> list[tuple[Tensor, Tensor]]:
    """The constraints' values and rows on an evaluated :class:`LinearTrajectory` (again: e.g.
    after a drag changed their targets, the trajectory being the same); ``missing`` names get a
    NaN value and zero rows."""
    lin._cursor = lin.constraints_start
    nan = (torch.full((1,), math.nan, dtype=D), torch.zeros(1, lin.n_u, dtype=D))
    return [nan if c.name in missing else c.linearize(lin) for c in constraints]
