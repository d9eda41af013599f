"""The closed-form story: the detected events replayed with explicit first-order algebra, every
body part's kinematics and Jacobians from one analytic jets call per motion."""
from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor

from ...motion import BodyPart
from ...motion.jets import PointJets, point_jets
from ..contact import ball_impulse, ball_normal, collider_contact, rest_projection, surface_impulse
from ..detect import DetectedEvent, SegmentKind
from .algebra import _EventAlgebra, _local_jacobians
from .queries import _Queries
from .records import D, Unsupported, _ParameterLookup, _Seg, _skew, control_columns


class LinearTrajectory(_EventAlgebra, _Queries):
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
            for plane in set(e.rest_on + e.other_rest_on) & moving:
                raise Unsupported(f"a ball rests on plane {plane!r}, whose geometry is a control")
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

    def _event_point(self, e: DetectedEvent) -> BodyPart:
        """The holding point of a catch or release (its grasp's collider)."""
        return self.scene.colliders[self.scene.grasps[e.other].collider].points[0]

    def _request(self, point: BodyPart, t: float) -> None:
        self._requests.append((point, float(t)))

    def _segment_plan(self) -> dict[str, list[tuple[float, str, BodyPart | None]]]:
        scene = self.scene
        plan = {b: [(scene.start_time, SegmentKind.FREE, None)] for b in scene.balls}
        for g in scene.grasps.values():
            if g.held_from_start:
                plan[g.ball] = [(scene.start_time, SegmentKind.HELD, scene.colliders[g.collider].points[0])]
        for e in self.detected:
            if e.kind == "release":
                plan[e.ball].append((e.time, SegmentKind.FREE, None))
            elif e.kind == "catch":
                plan[e.ball].append((e.time, SegmentKind.HELD, self._event_point(e)))
            elif e.kind == "ball":
                plan[e.ball].append((e.time, SegmentKind.REST if e.rests else SegmentKind.FREE, None))
                plan[e.other].append((e.time, SegmentKind.REST if e.other_rest_on else SegmentKind.FREE, None))
            elif e.kind == "rest":
                plan[e.ball][-1] = (plan[e.ball][-1][0], SegmentKind.REST, None)
            else:
                plan[e.ball].append((e.time, SegmentKind.REST if e.rests else SegmentKind.FREE, None))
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
            segs[name] = [_Seg(SegmentKind.FREE, start, zero_u, x0, dx0, v0, dv0, g)]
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
                s = _Seg(SegmentKind.HELD, start, zero_u, jet[0], jet[6], jet[2], jet[8], g,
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
                segs[e.ball].append(_Seg(SegmentKind.FREE, t_r, dt_r, x, dx, v, dv, g))
                self.events.append((e, t_r, dt_r))
                continue
            if e.kind == "rest":
                P = self._rest_projection(e.rest_on)
                segs[e.ball][-1] = s._replace(kind=SegmentKind.REST, v0=P @ s.v0, dv0=P @ s.dv0, a=P @ g)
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
                segs[e.ball].append(self._after(e.rest_on, t_c, dt_c, x, dx, v_new, dv_new, g))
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
                    segs[e.ball].append(_Seg(SegmentKind.HELD, t_c, dt_c, x, dx, v, dv, g, collider.points[0], o, do))
                else:
                    e_c, de_c = self.param(f"colliders.{cname}.restitution")
                    v_new, dv_new = self._bounce(v, dv, vp + acc * delta, torch.addr(dvp, acc, dt_c), y, dy,
                                                 e_b * e_c, e_c * de_b + e_b * de_c, eye)
                    segs[e.ball].append(self._after(e.rest_on, t_c, dt_c, x, dx, v_new, dv_new, g))
            elif e.kind == "ball":
                so = segs[e.other][-1]
                other = scene.balls[e.other]
                xo, dxo, vo, dvo = self._flight(so, t_star, None)
                delta, t_c, dt_c, (x, dx, v, dv) = self._contact(s, t_star, xs, dxs, vs, dvs, xo, dxo, vo,
                                                                 ball.radius + other.radius)
                xo, dxo, vo, dvo = self._later(so, xo, dxo, vo, dvo, delta, dt_c)
                e_o, de_o = self.param(f"balls.{e.other}.restitution")
                eps, d_eps = e_b * e_o, e_o * de_b + e_b * de_o

                def pair(x, xo, v, vo, eps, ma=ball.mass, mb=other.mass):  # contact.ball_pair's definitions
                    return torch.cat(ball_impulse(v, vo, ball_normal(x, xo), eps, ma, mb))

                out, (Jx, Jxo, Jv, Jvo, Je) = _local_jacobians(pair, (x, xo, v, vo, torch.as_tensor(eps, dtype=D)))
                d_out = Jx @ dx + Jxo @ dxo + Jv @ dv + Jvo @ dvo + Je[:, None] * d_eps[None, :]
                segs[e.ball].append(self._after(e.rest_on, t_c, dt_c, x, dx, out[:3], d_out[:3], g))
                segs[e.other].append(self._after(e.other_rest_on, t_c, dt_c, xo, dxo, out[3:], d_out[3:], g))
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

        g_value, jac = _local_jacobians(gap, (xs, *P))
        _, n, vq = collider_contact(collider, xs, P, V)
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
        v_new, F = _local_jacobians(impulse, (x, v, torch.as_tensor(eps, dtype=D), *P_c, *V_c))
        dv_new = F[0] @ dx + F[1] @ dv + F[2][:, None] * d_eps[None, :] + \
            sum(F[3 + i] @ dP_c[i] + F[3 + k + i] @ dV_c[i] for i in range(k))
        segs[e.ball].append(self._after(e.rest_on, t_c, dt_c, x, dx, v_new, dv_new, g))
        return t_c, dt_c

    def _rest_projection(self, planes: tuple[str, ...]) -> Tensor:
        """:func:`~torchhoi.sim.contact.rest_projection` of fixed ``planes`` (detached: their
        geometry is no control, checked in ``__init__``)."""
        return rest_projection([self.scene.planes[p].unit_normal().detach() for p in planes])

    def _after(self, rest_on: tuple[str, ...], t_c, dt_c, x, dx, v, dv, g) -> "_Seg":
        """The segment a ball begins at an event: resting on the planes ``rest_on`` (velocity, its
        Jacobian and gravity projected onto them) or free."""
        if not rest_on:
            return _Seg(SegmentKind.FREE, t_c, dt_c, x, dx, v, dv, g)
        P = self._rest_projection(rest_on)
        return _Seg(SegmentKind.REST, t_c, dt_c, x, dx, P @ v, P @ dv, P @ g)
