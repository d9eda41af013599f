"""``simulate``: detect, then differentiate: the scene's trajectory ``S(t, u)`` with exact gradients.

Pass 1 (:func:`~torchhoi.sim.detect.detect_events`) finds the event sequence on detached values.
Pass 2 (:func:`replay`) rebuilds the trajectory from the parameters as a plain tensor program
that follows that sequence. Each event attaches its gradient with one Newton step on its gap
(Jain & Liu, sections 4 and 6.2; DESIGN.md section 2 items 2 and 4)::

    t_c = t* - g(t*, q(t*; u); u) / g_dot          (g_dot detached)

whose value is ``t*`` and whose derivative is exactly ``dt_c/du = -g_u / g_t`` (implicit function
theorem). Body-part states for all event times come from one batched forward-kinematics call at
the detached times ``t*``, extended to ``t_c`` to first order (``c(t_c) = c(t*) + c_dot (t_c - t*)``,
value unchanged, derivative exact). Impulses (eq. 4 and 9), in the moving part's frame::

    v_rel = v - v_part,   v+ = v - (1 + e) (v_rel . n) n         (parts and planes)
    ball-ball: j = -(1 + e) ((v_a - v_b) . n) / (1/m_a + 1/m_b),  v_a += j n / m_a,  v_b -= j n / m_b

with ``e`` the product of the two restitutions. Grasps ride on the part (``x = c + R o`` with the
local offset ``o`` fixed at the catch) and release from the part's state at the release time.
"""
from __future__ import annotations

import weakref
from typing import TYPE_CHECKING, NamedTuple, Sequence

import torch
from torch import Tensor

from .._collector import collector_paused
from .._functional import call_with, float64_copies, unique_tensors
from ..motion import BodyPart
from ..motion.chains import part_states
from ..rotations import matrix_to_quat, quat_conjugate, quat_integrate, quat_mul, skew
from .bodies import collider_points
from .contact import (ball_gap, ball_impulse, ball_normal, catch_offset, collider_contact, held_state, plane_gap,
                      plane_roots, rest_projection, surface_impulse)
from .detect import DetectedEvent, SegmentKind, detect_events, track_events
from .flight import AirForces, ode_flight
from .trajectory import BallState, Event, Story, Trajectory, _Segment

if TYPE_CHECKING:
    from .scene import Scene

__all__ = ["simulate", "replay", "detect_story", "Story", "Trajectory", "Event", "BallState"]

_ACCEL_STEP = 1e-7  # central-difference step (s) for the detached part accelerations: small, because
# events sit on spline knots where the jerk jumps (a 1e-5 s step is ~1e-3 off there, 1e-7 ~1e-5; roundoff ~1e-8)


def _part_states(scene, detected: Sequence[DetectedEvent], times: Tensor, start: Tensor, orientations: bool = True):
    """Differentiable states of every collider point at the detected times of part events
    (``times``: every event's) and at the ``start`` (for balls held from it), in one
    forward-kinematics pass, plus detached linear and angular accelerations (central
    differences); each part event's slot; and each point's state at the start (with
    ``orientations=False``, no quaternions: ``None``)."""
    points = collider_points(list(scene.colliders.values()))
    rows = [k for k, e in enumerate(detected) if e.kind in ("collider", "catch", "release")]
    part_events = [detected[k] for k in rows]
    if not points or not (rows or any(g.held_from_start for g in scene.grasps.values())):
        return {}, {}, {}
    T = times[rows]
    h = _ACCEL_STEP
    n = T.shape[0]
    shadow = float64_copies(scene)
    if shadow is None and not torch.is_grad_enabled():
        # rows: the part events, the start (its slot n), then the events -h and +h, in one pass
        states = part_states(points, torch.cat([T, start.reshape(1), T - h, T + h]))
        around = [(s.velocity[n + 1:], s.angular_velocity[n + 1:]) for s in states]
    else:
        # with a graph, the differences' times by a pass of their own without one (they are
        # detached: in the graph's pass they were 2/3 of its kinematics' backward, per row
        # under jacrev); a float32 (or CUDA) scene takes them in float64 (a 1e-7 s step is below
        # float32's resolution)
        states = part_states(points, torch.cat([T, start.reshape(1)]))
        T_d = T.detach() if shadow is None else T.detach().to("cpu", torch.float64)
        around_times = torch.cat([T_d - h, T_d + h])
        with torch.no_grad():
            found = (part_states(points, around_times) if shadow is None
                     else call_with(scene, shadow, part_states, points, around_times))
        around = [(s.velocity, s.angular_velocity) for s in found]
    out, at_start = {}, {}
    for p, s, (v, w) in zip(points, states, around):
        acc = ((v[n:] - v[:n]) / (2 * h)).detach().to(T)
        ang_acc = ((w[n:] - w[:n]) / (2 * h)).detach().to(T)
        # each field's rate (detached; the rotation's is skew(w) R), and every field split into
        # its events' slots once (a slot's states are then read, not gathered, per event)
        # (without a graph the pass also holds the differences' times: those rows are left out;
        # with one, the fields are exactly the slots, taken whole: no slice in the graph)
        fields = (s.position, s.rotation, s.velocity, s.angular_velocity)
        if fields[0].shape[0] > n + 1:
            fields = tuple(f[:n + 1] for f in fields)
        w_d = fields[3][:n].detach()
        R_dot = skew(w_d) @ fields[1][:n].detach()
        rates = (s.velocity[:n].detach(), R_dot, acc, ang_acc)
        if orientations:
            q = matrix_to_quat(fields[1])  # (the orientations a catch and a release read, all slots in one call)
            q_dot = 0.5 * quat_mul(torch.cat([torch.zeros_like(w_d[:, :1]), w_d], -1), q[:n].detach())  # (0, w) q / 2
            fields, rates = (*fields, q), (*rates, q_dot)
        out[id(p)] = [_PointAt(*f) for f in zip(*(x.unbind(0) for x in fields))], \
            [_PointAt(*f) for f in zip(*(x.unbind(0) for x in rates))]
        at_start[id(p)] = out[id(p)][0][n]
    # slot of each part event (by identity) in the batched evaluation
    return {id(e): k for k, e in enumerate(part_events)}, {"states": out}, at_start


class _PointAt(NamedTuple):
    position: Tensor
    rotation: Tensor
    velocity: Tensor
    angular_velocity: Tensor
    quaternion: Tensor | None = None  # the rotation's (w, x, y, z) (None: orientations not integrated)


def _point_at(parts: dict, point: BodyPart, slot: int, delta: Tensor | None = None) -> _PointAt:
    """A collider point's state at ``t* + delta`` (first order in ``delta``, whose value is ~0;
    ``None``: at ``t*``)."""
    states, rates = parts["states"][id(point)]
    state = states[slot]
    if delta is None:
        return state
    rate = rates[slot]
    return _PointAt(*(None if x is None else x + r * delta for x, r in zip(state, rate)))


def replay(scene: Scene, detected: Sequence[DetectedEvent], t_end: float | None = None, *, flight: str = "auto",
           times: Tensor | None = None, exact_planes: bool = False, orientations: bool = True) -> Trajectory:
    """Pass 2: the differentiable trajectory that follows ``detected`` (pure tensor program; works
    under ``jacrev``, ``jacfwd`` and ``vmap``). Its values are exact at the parameters the events
    were detected with; at other parameters it is one Newton step (first order) from them.
    ``times`` ``(E,)``: the events' detected times ``t*`` instead of theirs (detached values;
    under ``vmap`` each world's own, :func:`~torchhoi.sim.simulate_batch`). ``exact_planes``:
    each bounce on a plane at the closed-form root of the flight before it (``plane_roots``)
    instead of its given time, so that a whole chain of bounces lands on its roots in one replay
    (the many-worlds tracker's passes; at detected times it changes nothing). ``orientations=False``:
    the balls' orientations are not integrated (every :class:`BallState` of the trajectory has
    ``orientation=None``), for a caller that reads none (the editor, unless a constraint declares
    :attr:`~torchhoi.edit.Constraint.reads_orientations`): ~20% of a replay's graph under ``jacrev``.

    The trajectory is a snapshot: it reads copies of the scene's parameters (``clone``, through
    which gradients flow to them), so a graph built on it stays valid when the parameters are
    written in place afterwards (an optimiser's or an editor's step): ``backward()`` gives the
    gradient at the parameters it was made with, and its states read them too."""
    snapshot = {k: t.clone() for k, t in unique_tensors(scene).items() if t.requires_grad} \
        if torch.is_grad_enabled() else None  # (no graph, nothing to keep valid)
    if snapshot:
        return call_with(scene, snapshot, _replay, scene, detected, t_end, flight, times, exact_planes, orientations)
    return _replay(scene, detected, t_end, flight, times, exact_planes, orientations)


def _replay(scene: Scene, detected: Sequence[DetectedEvent], t_end: float | None, flight: str, times: Tensor | None,
            exact_planes: bool, orientations: bool = True) -> Trajectory:
    """:func:`replay` on the scene's tensors as they are."""
    g = scene.gravity
    t_end = scene.end_time if t_end is None else t_end
    if times is None:
        times = g.new_tensor([e.time for e in detected])  # the scene's dtype and device (so is all below)
    elif times.shape[-1:] != (len(detected),):
        raise ValueError(f"times has shape {tuple(times.shape)}; expected ({len(detected)},), one per event")
    times = times.detach().to(g.dtype)
    start = g.new_tensor(scene.start_time)
    slot_of, parts, at_start = _part_states(scene, detected, times, start, orientations)
    current: dict[str, _Segment] = {}
    segments: dict[str, list[_Segment]] = {}
    catch_time: dict[str, Tensor] = {}
    def free(ball: str, t0: Tensor, x: Tensor, v: Tensor, w: Tensor, q0: Tensor) -> _Segment:
        b = scene.balls[ball]
        forces = AirForces(g, b.drag, b.lift, w) if flight == "ode" or b.has_air_forces else None
        return _Segment(SegmentKind.FREE, t0, x, v, g, w, q0, forces=forces)

    def orientation_at(seg: _Segment, t: Tensor, hand: Tensor | None = None) -> Tensor | None:
        """The ball's orientation at ``t`` within ``seg`` (held: turning with the hand, whose
        orientation then is ``hand``); None where orientations are not integrated."""
        if not orientations:
            return None
        if seg.kind == SegmentKind.HELD:
            return quat_mul(hand, quat_mul(quat_conjugate(seg.point_q0), seg.q0))
        return quat_integrate(seg.q0, seg.w, t - seg.t0)

    for name, b in scene.balls.items():
        current[name] = free(name, start, b.position, b.velocity, b.spin, b.orientation if orientations else None)
    held = [(gname, grasp) for gname, grasp in scene.grasps.items() if grasp.held_from_start]
    for gname, grasp in held:
        s = at_start[id(scene.colliders[grasp.collider].points[0])]
        current[grasp.ball] = _Segment(SegmentKind.HELD, start, *held_state(s.position, s.rotation, s.velocity,
                                                                  s.angular_velocity, grasp.offset),
                                       g, s.angular_velocity, scene.balls[grasp.ball].orientation if orientations else None,
                                       scene.colliders[grasp.collider].points[0], grasp.offset, s.quaternion)
        catch_time[gname] = start
    for name in scene.balls:
        segments[name] = [current[name]]

    def begin(ball: str, seg: _Segment) -> None:
        current[ball] = seg
        segments[ball].append(seg)

    def settle(ball: str, rest_on: tuple[str, ...], t0: Tensor, x: Tensor, v: Tensor, w: Tensor, q0: Tensor) -> Tensor:
        """Begin the ball's segment after its velocity changed to ``v``: resting on the planes
        ``rest_on`` (velocity and gravity projected onto them, contact.rest) or free; returns the
        velocity it begins with."""
        impulse_velocities[-1][ball] = v
        if not rest_on:
            begin(ball, free(ball, t0, x, v, w, q0))
            return v
        P = rest_projection([scene.planes[p].unit_normal() for p in rest_on])
        begin(ball, _Segment(SegmentKind.REST, t0, x, P @ v, P @ g, w, q0))
        return P @ v

    events: list[Event] = []
    # per event, for the many-worlds story check: each ball's velocity before a rest's projection
    # (the rest decisions) and the gap's rate at t* (approaching impacts: < 0; 0 where no gap)
    impulse_velocities: list[dict[str, Tensor]] = []
    gap_rates: list[Tensor] = []
    # each event's time step from the t* it started from (detached): a Newton step, a release's
    # distance from its given time (its hand's state is Taylor-extended over it), 0 for a rest;
    # every one ~0 is the replay at its fixed point (the many-worlds tracker's convergence test)
    steps: list[Tensor] = []
    for e, t_star in zip(detected, times.unbind(-1)):
        impulse_velocities.append({})
        gap_rates.append(torch.zeros_like(t_star))
        steps.append(torch.zeros_like(t_star))
        seg = current[e.ball]
        ball = scene.balls[e.ball]
        if e.kind == "release":
            grasp = scene.grasps[e.other]
            t_r = grasp.release_time if grasp.held_from_start else catch_time[e.other] + grasp.hold
            point = seg.point
            state = _point_at(parts, point, slot_of[id(e)], t_r - t_star)
            steps[-1] = (t_r - t_star).detach()
            x, v = held_state(state.position, state.rotation, state.velocity, state.angular_velocity, seg.offset)
            begin(e.ball, free(e.ball, t_r, x, v, state.angular_velocity, orientation_at(seg, t_r, state.quaternion)))
            events.append(Event(t_r, e.kind, e.ball, e.other, (x, v), (x, v), simultaneous=e.simultaneous))
            continue

        def at(s: _Segment, t: Tensor) -> tuple[Tensor, Tensor]:
            if s.forces is not None:
                x, v = ode_flight(s.forces, s.x0, s.v0, s.t0, t.reshape(1))
                return x[0], v[0]
            tau = t - s.t0
            return s.x0 + s.v0 * tau + 0.5 * s.a * tau * tau, s.v0 + s.a * tau

        def at_contact(s: _Segment, x_s: Tensor, v_s: Tensor, t_c: Tensor) -> tuple[Tensor, Tensor]:
            """The state at ``t_c``: closed form, or (ODE) first order from ``t*`` (value exact)."""
            if s.forces is None:
                return at(s, t_c)
            delta = t_c - t_star
            acc = s.forces.acceleration(v_s).detach()
            return x_s + v_s.detach() * delta, v_s + acc * delta

        if e.kind == "rest":  # starts at rest on planes: no impact, no Newton step
            v_rest = settle(e.ball, e.rest_on, seg.t0, seg.x0, seg.v0, seg.w, seg.q0)
            events.append(Event(seg.t0, e.kind, e.ball, e.other, (seg.x0, seg.v0), (seg.x0, v_rest), True))
            continue
        if exact_planes and e.kind == "plane" and seg.forces is None:  # t* at the flight's own root
            plane = scene.planes[e.other]
            root = plane_roots(seg.x0.detach(), seg.v0.detach(), seg.a.detach(), seg.t0.detach(),
                               plane.unit_normal().detach(), plane.offset.detach(), ball.radius, seg.t0.detach() + 1e-9)
            t_star = torch.where(torch.isfinite(root), root, t_star)
        x_s, v_s = at(seg, t_star)
        if e.kind == "plane":
            plane = scene.planes[e.other]
            n = plane.unit_normal()
            gap = plane_gap(x_s, ball.radius, n, plane.offset)
            gap_dot = (n * v_s).sum()
        elif e.kind in ("collider", "catch"):
            cname = e.other if e.kind == "collider" else scene.grasps[e.other].collider
            collider = scene.colliders[cname]
            slot = slot_of[id(e)]
            pts = [_point_at(parts, p, slot) for p in collider.points]

            def contact(x: Tensor, pts: list[_PointAt]):
                gap, n, vq = collider_contact(collider, x, [p.position for p in pts], [p.velocity for p in pts])
                return gap - ball.radius, n, vq

            gap, n, vq = contact(x_s, pts)
            gap_dot = (n * (v_s - vq)).sum()
        elif e.kind == "ball":
            other_seg = current[e.other]
            xo_s, vo_s = at(other_seg, t_star)
            gap, n = ball_gap(x_s, xo_s, ball.radius, scene.balls[e.other].radius), ball_normal(x_s, xo_s)
            gap_dot = (n * (v_s - vo_s)).sum()
        else:
            raise AssertionError(e.kind)

        gap_rates[-1] = gap_dot.detach()
        t_c = t_star - gap / gap_dot.detach()  # the implicit-function Newton step
        steps[-1] = (t_c - t_star).detach()
        x, v = at_contact(seg, x_s, v_s, t_c)
        e_ball = ball.restitution
        q_c = orientation_at(seg, t_c) if seg.kind != SegmentKind.HELD else None
        if e.kind == "plane":
            plane = scene.planes[e.other]
            v_new, w_new = surface_impulse(v, seg.w, n, torch.zeros_like(v), ball.radius,
                                           e_ball * plane.restitution, ball.friction)
            v_new = settle(e.ball, e.rest_on, t_c, x, v_new, w_new, q_c)
            events.append(Event(t_c, e.kind, e.ball, e.other, (x, v), (x, v_new), e.rests, e.simultaneous))
        elif e.kind in ("collider", "catch"):
            delta = t_c - t_star
            pts_c = [_point_at(parts, p, slot, delta) for p in collider.points]
            _, n_c, vq_c = contact(x, pts_c)
            if e.kind == "catch":
                anchor = pts_c[0]
                offset = catch_offset(anchor.position, anchor.rotation, x)
                catch_time[e.other] = t_c
                begin(e.ball, _Segment(SegmentKind.HELD, t_c, x, v, g, anchor.angular_velocity, q_c, collider.points[0], offset,
                                       anchor.quaternion))
                events.append(Event(t_c, e.kind, e.ball, e.other, (x, v), (x, v), simultaneous=e.simultaneous))
            else:
                v_new, w_new = surface_impulse(v, seg.w, n_c, vq_c, ball.radius, e_ball * collider.restitution,
                                               ball.friction)
                v_new = settle(e.ball, e.rest_on, t_c, x, v_new, w_new, q_c)
                events.append(Event(t_c, e.kind, e.ball, e.other, (x, v), (x, v_new), e.rests, e.simultaneous))
        else:
            other = scene.balls[e.other]
            xo, vo = at_contact(other_seg, xo_s, vo_s, t_c)
            n_b = ball_normal(x, xo)
            v_new, vo_new = ball_impulse(v, vo, n_b, e_ball * other.restitution, ball.mass, other.mass)
            v_new = settle(e.ball, e.rest_on, t_c, x, v_new, seg.w, q_c)
            vo_new = settle(e.other, e.other_rest_on, t_c, xo, vo_new, other_seg.w, orientation_at(other_seg, t_c))
            events.append(Event(t_c, e.kind, e.ball, e.other, (x, v), (x, v_new), simultaneous=e.simultaneous,
                                other_after=(xo, vo_new), other_before=(xo, vo)))
    trajectory = Trajectory(scene, events, segments, list(detected), t_end, orientations=orientations)
    trajectory._impulse_velocities, trajectory._gap_rates, trajectory._steps = impulse_velocities, gap_rates, steps
    return trajectory


def simulate(scene: Scene, t_end: float | None = None, *, grid_dt: float = 1 / 240, rest_speed: float = 0.02,
             max_events: int = 10_000, flight: str = "auto", orientations: bool = True) -> Trajectory:
    """Simulate ``scene`` from its start time to ``t_end`` (default ``scene.end_time``).

    Args:
        grid_dt: spacing (s) of the sampled body-part paths that event detection scans.
        rest_speed: a ball touching floor-like planes (gravity pushing into them) that leaves
            them slower than this (m/s) after any event (a bounce, a hit, another ball) rests on
            them: it slides with gravity's tangential part and generates no further bounces
            there (:mod:`torchhoi.sim.contact.rest`).
        max_events: give up (``RuntimeError``) beyond this many events.
        flight: ``"auto"`` (closed-form ballistic flight, the ODE of :mod:`torchhoi.sim.flight`
            for balls with drag or lift) or ``"ode"`` (every ball by the ODE; autograd only).
        orientations: ``False``: the balls' orientations are not integrated (:func:`replay`).
    A scene simulated before with the same horizon, options and parts first follows its last
    story (:func:`~torchhoi.sim.detect.track_events`: the times refined at the current
    parameters, then the story check), as a training loop's next step would; it is detected
    afresh when that fails.

    Returns:
        :class:`Trajectory`; ``torch.func.jacrev`` of anything computed from it (through
        ``torch.func.functional_call(scene, params, (t_end,))``) gives exact first derivatives.

    >>> import torchhoi
    >>> scene = torchhoi.Scene()
    >>> _ = scene.add_ball("ball", torchhoi.Ball([0.0, 1.0, 0.0], [0.3, 0.0, 0.0]))   # radius 0.035 m
    >>> _ = scene.add_plane("ground", torchhoi.Plane())
    >>> trajectory = simulate(scene, 1.0)
    >>> [(str(e.kind), e.other, round(float(e.time.detach()), 4)) for e in trajectory.events]  # sqrt(2 * 0.965 / 9.81)
    [('plane', 'ground', 0.4436)]
    >>> [round(v, 3) for v in trajectory.events[0].after.velocity.tolist()]   # restitution 0.8
    [0.3, 3.481, 0.0]
    >>> trajectory.events[0].time.backward()        # d t_c / d (every parameter), by the implicit function
    >>> round(float(scene.balls["ball"].position.grad[1]), 4)   # -1 / v_c: start higher, land later
    0.2298
    """
    t_end = scene.end_time if t_end is None else float(t_end)
    with collector_paused():  # (as an edit step: many small objects kept, almost no cycles)
        detected = detect_story(scene, t_end, grid_dt=grid_dt, rest_speed=rest_speed, max_events=max_events,
                                flight=flight)
        return replay(scene, detected, t_end, flight=flight, orientations=orientations)


def detect_story(scene: Scene, t_end: float, *, grid_dt: float = 1 / 240, rest_speed: float = 0.02,
                 max_events: int = 10_000, flight: str = "auto") -> list[DetectedEvent]:
    """The event sequence :func:`simulate` replays (detached; options as there): the editor's
    detection (the story on the sampled part paths, its times refined by Newton steps on exact
    kinematics: 2-4x faster than the search on exact kinematics, times at the roots to ~1e-15 s),
    the exact search where the sampled one cannot be trusted. A scene detected before with the
    same horizon, options and parts first follows its last story, as an edit step does (a
    training loop's next step): :func:`~torchhoi.sim.detect.track_events`, then afresh if that fails."""
    t_end = float(t_end)
    exact = flight != "auto" or any(b.has_air_forces for b in scene.balls.values())
    detected = None
    key = (t_end, grid_dt, rest_speed, max_events, flight, scene.start_time, scene.structure(), _identities(scene))
    if not exact:
        last = _LAST_STORY.get(scene)
        if last is not None and last[0] == key:
            detected = track_events(scene, t_end, last[1], grid_dt=grid_dt, rest_speed=rest_speed)
            if detected is not None and any(a.time > b.time for a, b in zip(detected, detected[1:])):
                detected = None  # events of different balls changed places: detect, for detection's order
    if detected is None:
        detected = detect_events(scene, t_end, grid_dt=grid_dt, rest_speed=rest_speed, max_events=max_events,
                                 flight=flight, exact=exact)
    if not exact:
        _LAST_STORY[scene] = (key, detected)
    return detected


#: each scene's last simulated story (with what it was detected for), which the next ``simulate``
#: of the same scene tries first: :func:`~torchhoi.sim.detect.track_events` refines its times at
#: the scene's current parameters and checks that no other event happens (the editor's story
#: tracking), and only if that fails is the story detected afresh
_LAST_STORY: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _identities(scene) -> tuple:
    """The scene's parts as objects (a part replaced under the same name is another scene)."""
    return tuple(id(m) for group in (scene.balls, scene.planes, scene.colliders, scene.grasps, scene.characters)
                 for m in group.values())
