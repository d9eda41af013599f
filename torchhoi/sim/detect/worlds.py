"""One story followed in many worlds at once: which of ``W`` worlds (the scene with some of its
parameters replaced per world) tell a given story, and at what event times.

For all worlds together (``torch.func.vmap`` over the worlds' parameter values, no graph):

1. **Times.** The differentiable replay (:func:`~torchhoi.sim.simulate.replay`) is one Newton
   step on every event's gap, ``t_c = t* - g / g_dot``, and (``exact_planes``) puts every bounce
   on a plane at its flight's closed-form root; replaying at ``t* <- t_c`` until no event's step
   moves its time by more than ``_CONVERGED`` (quadratic convergence; a plane bounce's step is
   from its root, whatever time it was given) puts every event on its root in every world: the
   physics' own definitions, no second refinement. A release from the start begins at the
   world's own release time, so a story of releases and bounces is on its roots in one replay.
2. **The story check**, per world, on the replayed values: the events in story order within the
   horizon, each impact approaching (``g_dot < 0``), no bounce that would come to rest
   (``|n . v+| <= rest_speed`` on a touched plane: a resting story is detected per world), the
   catches the grasps make (:class:`~torchhoi.sim.Grasp` ``catch_after``), and no flight meeting a
   plane, a collider or another ball anywhere but at its events (:mod:`.piece_checks`, the one
   scene's rules, all worlds' pieces in one set; the parts' paths sampled on the detection grid
   by one batched kinematics call).

A world that fails is not wrong, only not this story: the caller detects it on its own.
"""
from __future__ import annotations

import functools
import math

import numpy as np
import torch
from torch import Tensor

from ..._functional import call_with
from ...motion import body_part_states
from ..bodies import collider_points
from ..contact import resting_planes
from ..contact.rest import TOUCH, joins_rest
from ..paths import _hermite
from .events import EventKind, DetectedEvent, SegmentKind
from .piece_checks import Pieces, collider_blocked, near_pairs, pairs_blocked, planes_blocked
from .segments import _flight_box_arrays

__all__ = ["follow_story"]

_CONVERGED = 1e-10  # s: a world whose times a replay still moves by more (after _PASSES) is not on this story's roots
_PASSES = 10


class _WorldFrames:
    """Sampled part paths of many worlds, ``(W, G, P, 3)``, as :mod:`.piece_checks`' ``frames``."""

    def __init__(self, pos: np.ndarray, vel: np.ndarray, start: float, dt: float) -> None:
        self.pos, self.vel, self.start, self.dt = pos, vel, start, dt

    def sampled(self, world, sample, points):
        pts = np.asarray(points)[None, :]
        return self.pos[world[:, None], sample[:, None], pts], self.vel[world[:, None], sample[:, None], pts]

    def interpolate(self, world, T, points):
        G = self.pos.shape[1]
        u = np.clip((T - self.start) / self.dt, 0.0, G - 1)
        i = np.minimum(u.astype(np.int64), G - 2)
        w, i, pts = world[:, None], i[:, None], np.asarray(points)[None, :]
        P, V = self.pos, self.vel
        return _hermite(P[w, i, pts], P[w, i + 1, pts], V[w, i, pts], V[w, i + 1, pts], (u[:, None] - i)[..., None],
                        self.dt)


def _moves_starts(names) -> bool:
    """Whether worlds with these parameters differ in how balls start against planes."""
    return any(n.startswith(("balls.", "planes.")) or n == "gravity" for n in names)


def _supported(scene, story: list[DetectedEvent], names) -> bool:
    """Stories this follows (others are detected per world): closed-form flights; balls at rest
    from the start only where no world moves a ball, a plane or gravity."""
    return not any(b.has_air_forces for b in scene.balls.values()) and \
        not (_moves_starts(names) and any(e.kind == EventKind.REST for e in story))


def follow_story(scene, story: list[DetectedEvent], values: dict[str, Tensor], t_end: float, *,
                 grid_dt: float, rest_speed: float) -> tuple[np.ndarray, np.ndarray]:
    """Which of the worlds ``values`` (parameter name -> ``(W, ...)`` detached values) tell
    ``story`` (see the module docstring), and their event times: ``(ok (W,), times (W, E))``."""
    from ..simulate import _replay
    W = next(iter(values.values())).shape[0]
    E = len(story)
    if not _supported(scene, story, values):
        return np.zeros(W, dtype=bool), np.zeros((W, E))
    points = collider_points(list(scene.colliders.values()))
    n = max(2, int(round((max(t_end, scene.start_time + grid_dt) - scene.start_time) / grid_dt)) + 1)
    grid_t = torch.linspace(scene.start_time, max(t_end, scene.start_time + grid_dt), n, dtype=torch.float64)
    # the part paths are sampled only where a ball may meet a collider (a thrower's own hand is often excluded)
    sampled = any(scene.collides(b, c) for b in scene.balls for c in scene.colliders)
    layout: dict = {}

    def arrays(T: Tensor, with_frames: bool) -> dict[str, Tensor]:
        traj = _replay(scene, story, t_end, "auto", T, True, orientations=False)  # (no graph: no snapshot)
        ev = traj.events
        out = {"t": torch.stack([e.time for e in ev]) if ev else T}
        if ev:
            out["xa"] = torch.stack([e.after.position for e in ev])
            zero = torch.zeros_like(ev[0].before.position)
            out["ox"] = torch.stack([e.other_before.position if e.other_before is not None else zero for e in ev])
            # the velocities the impulses gave (before a rest's projection): the rest decisions'
            impulses = traj._impulse_velocities
            out["vi"] = torch.stack([impulses[k].get(e.ball, zero) for k, e in enumerate(ev)])
            out["ovi"] = torch.stack([impulses[k].get(e.other, zero) for k, e in enumerate(ev)])
            out["rates"] = torch.stack(traj._gap_rates)  # the replay's own g_dot at each event
            out["steps"] = torch.stack(traj._steps)  # and its time step from the t* it started from
        segs = [(b, k, s) for b, line in traj.segments.items() for k, s in enumerate(line)]
        layout["segments"] = [(b, k, s.kind) for b, k, s in segs]
        out["t0"] = torch.stack([s.t0 for _, _, s in segs])
        for name in ("x0", "v0", "a"):
            out[name] = torch.stack([getattr(s, name) for _, _, s in segs])
        if scene.planes:
            out["normals"] = torch.stack([p.unit_normal() for p in scene.planes.values()])
            out["offsets"] = torch.stack([p.offset for p in scene.planes.values()])
        if with_frames and sampled:
            states = body_part_states(points, grid_t)
            out["frame_pos"] = torch.stack([s.position for s in states], 1)
            out["frame_vel"] = torch.stack([s.velocity for s in states], 1)
        return out

    names = list(values)
    vals = tuple(values[k] for k in names)

    def run(vals, T, frames: bool) -> dict[str, Tensor]:
        return torch.func.vmap(lambda v, t: call_with(scene, dict(zip(names, v)), arrays, t, frames))(vals, T)

    T = torch.tensor([e.time for e in story], dtype=torch.float64).expand(W, E).clone()
    for k, e in enumerate(story):  # a release from the start is at its grasp's time: each world's own
        grasp = scene.grasps[e.other] if e.kind == EventKind.RELEASE else None
        if grasp is not None and grasp.held_from_start:
            # (the replay Taylor-extends the hand's state from the given time to the release, so a
            # world whose release moved 50 ms took a pass more to land on its later roots)
            moved_by = values.get(f"grasps.{e.other}.release_time")
            T[:, k] = moved_by.reshape(W).to(T) if moved_by is not None else grasp.release_time.detach().to(T)
    moved = torch.full((W,), math.inf, dtype=torch.float64)
    store: dict[str, np.ndarray] = {}
    active = torch.arange(W)
    with torch.no_grad():
        for k in range(_PASSES):  # Newton steps until they move no time by more than _CONVERGED
            out = run(tuple(v[active] for v in vals), T[active], k == 0)  # (the part paths once)
            # converged where no event's step moves it (a bounce on a plane starts at its flight's
            # closed-form root, not at the time given for it: that time is not measured)
            step = out["steps"].abs().amax(-1) if E else torch.zeros(active.numel(), dtype=torch.float64)
            moved[active] = torch.nan_to_num(step, nan=math.inf)
            T[active] = out["t"] if E else T[active]
            for name, value in out.items():  # every world's values at its last replay
                if k == 0:
                    store[name] = value.numpy().copy()
                else:
                    store[name][active.numpy()] = value.numpy()
            active = active[torch.isfinite(moved[active]) & (moved[active] > _CONVERGED)]
            if not active.numel():
                break
    ok = (moved.numpy() < _CONVERGED) & np.isfinite(store["t"]).all(-1)
    ok &= _events_hold(scene, story, store, t_end, rest_speed)
    if _moves_starts(values):
        ok &= _start_clear(scene, story, store, layout["segments"])
    collides = functools.lru_cache(maxsize=None)(scene.collides)
    ok &= _flights_clear(scene, story, store, layout["segments"], t_end, grid_t.numpy(), collides)
    return ok, T.numpy()


def _per_ball(story: list[DetectedEvent]) -> dict[str, list[int]]:
    """Each ball's own events (indices into the story; a ball-ball impact in both balls')."""
    out: dict[str, list[int]] = {}
    for k, e in enumerate(story):
        for b in e.balls:
            out.setdefault(b, []).append(k)
    return out


def _events_hold(scene, story: list[DetectedEvent], a: dict, t_end: float, rest_speed: float) -> np.ndarray:
    """Per world: each ball's events in its story's order within the horizon (events of
    independent balls may change places: the replay is the same), impacts approaching, the rest
    decisions the story's, the catches the grasps make."""
    W = a["t0"].shape[0]
    ok = np.ones(W, dtype=bool)
    if not story:
        return ok
    T = a["t"]
    ok &= (T.min(-1) >= scene.start_time - 1e-12) & (T.max(-1) <= t_end)
    for line in _per_ball(story).values():
        if len(line) > 1:
            gaps = np.diff(T[:, line], axis=1)
            tied = np.array([story[i].simultaneous and story[j].simultaneous for i, j in zip(line, line[1:])])
            ok &= ((gaps >= -1e-12) & (tied | (gaps > 1e-9))).all(-1)  # a new tie: detected on its own
    planes = list(scene.planes)
    pending = {}
    for gname, g in sorted(scene.grasps.items(), key=lambda item: item[1].catch_after):
        if not g.held_from_start:
            pending.setdefault((g.ball, g.collider), []).append(gname)
    for k, e in enumerate(story):
        if e.kind in (EventKind.PLANE, EventKind.BALL, EventKind.COLLIDER, EventKind.CATCH):
            ok &= a["rates"][:, k] < 0  # an impact approaching (the replay's g_dot at the settled time)
        if e.kind in (EventKind.COLLIDER, EventKind.CATCH):
            cname = e.other if e.kind == EventKind.COLLIDER else scene.grasps[e.other].collider
            queue = pending.get((e.ball, cname), [])
            due = np.zeros(W, dtype=bool)  # a grasp earlier in the queue is already due
            for g in queue:
                now = T[:, k] >= scene.grasps[g].catch_after
                if e.kind == EventKind.CATCH and g == e.other:
                    ok &= now & ~due
                    break
                due |= now
            else:
                if e.kind == EventKind.CATCH:
                    ok[:] = False  # (a catch the grasps do not make)
            if e.kind == EventKind.COLLIDER:
                ok &= ~due
            elif e.other in queue:
                queue.remove(e.other)
        if e.kind in (EventKind.PLANE, EventKind.COLLIDER, EventKind.BALL):
            moved = [(e.ball, e.rest_on, a["xa"][:, k], a["vi"][:, k])]
            if e.kind == EventKind.BALL:
                moved.append((e.other, e.other_rest_on, a["ox"][:, k], a["ovi"][:, k]))
            for ball, rest_on, xb, vb in moved:
                hit = e.other if e.kind == EventKind.PLANE else None
                ok &= _rests_as_told(scene, planes, a, ball, rest_on, hit, xb, vb, rest_speed)
    return ok


def _rests_as_told(scene, planes: list[str], a: dict, ball: str, rest_on: tuple, hit: str | None, x: np.ndarray,
                   v: np.ndarray, rest_speed: float) -> np.ndarray:
    """Per world, whether a ball at ``x`` leaving an impact with velocity ``v`` rests on the
    planes ``rest_on`` (:func:`~torchhoi.sim.contact.resting_planes`, as the detector decides it):
    on one touched plane in closed form for all worlds, the one definition per world otherwise."""
    r = scene.balls[ball].radius
    g = np.asarray(scene.gravity.detach().tolist())
    touching = np.stack([(np.full(x.shape[0], p == hit)) | (scene.collides(ball, p) & (
        np.abs((a["normals"][:, j] * x).sum(-1) - a["offsets"][:, j] - r) <= TOUCH)) for j, p in enumerate(planes)], 1) \
        if planes else np.zeros((x.shape[0], 0), dtype=bool)
    count = touching.sum(-1)
    ok = np.where(count == 0, not rest_on, False)
    one = np.flatnonzero(count == 1)
    if one.size:
        j = touching[one].argmax(-1)
        n = a["normals"][one, j]
        rests = joins_rest((n * v[one]).sum(-1), n @ g, rest_speed)
        told = np.array([rest_on == (planes[i],) for i in j]) if rest_on else np.zeros(one.size, dtype=bool)
        ok[one] = rests == told
    for w in np.flatnonzero(count > 1):  # a wedge: the rule's own loop
        found = resting_planes(v[w], g, [(p, a["normals"][w, j]) for j, p in enumerate(planes) if touching[w, j]],
                               rest_speed)
        ok[w] = tuple(found) == tuple(rest_on)
    return ok


def _start_clear(scene, story: list[DetectedEvent], a: dict, segments: list) -> np.ndarray:
    """Per world (whose balls or planes move): no free ball starts touching a plane (the detector
    would rest it, or refuse a ball inside one: that world is detected on its own)."""
    W = a["t0"].shape[0]
    ok = np.ones(W, dtype=bool)
    for s, (ball, k, kind) in enumerate(segments):
        if k != 0 or kind != SegmentKind.FREE:
            continue
        r = scene.balls[ball].radius
        for j, p in enumerate(scene.planes):
            if scene.collides(ball, p):
                gap = (a["normals"][:, j] * a["x0"][:, s]).sum(-1) - a["offsets"][:, j] - r
                ok &= gap > 1e-6
    return ok


def _flights_clear(scene, story: list[DetectedEvent], a: dict, segments: list, t_end: float, grid: np.ndarray,
                   collides) -> np.ndarray:
    """Per world: no free flight meets a plane, a collider or another ball but at its events."""
    W = a["t0"].shape[0]
    begins: dict[str, list] = {b: [None] for b in scene.balls}
    for e in story:  # each event begins a segment of its ball (and of the other ball of a ball-ball impact)
        for b in e.balls:
            begins[b].append(e)
    released = {}
    for e in story:
        if e.kind == EventKind.RELEASE:
            released[id(e)] = scene.grasps[e.other].collider
    rows, meta = [], []
    for s, (ball, k, kind) in enumerate(segments):
        if kind not in (SegmentKind.FREE, SegmentKind.REST):
            continue
        line = begins[ball]
        nxt = next((j for j, (b, kk, _) in enumerate(segments) if b == ball and kk == k + 1), None)
        rows.append((s, nxt))
        begin = line[k]
        rest = () if begin is None else begin.rest_on if begin.ball == ball else begin.other_rest_on
        meta.append((ball, line[k + 1] if k + 1 < len(line) else None, begin,
                     released.get(id(begin)) if begin is not None else None, rest))
    if not rows:
        return np.ones(W, dtype=bool)
    S = np.array([s for s, _ in rows])
    K = len(rows)
    t0 = a["t0"][:, S]
    t1 = np.stack([a["t0"][:, j] if j is not None else np.full(W, t_end) for _, j in rows], 1)
    keep = (t1 > t0).reshape(-1)
    world = np.repeat(np.arange(W), K)[keep]
    idx = np.tile(np.arange(K), W)[keep]
    pieces = Pieces([meta[i][0] for i in idx], world, t0.reshape(-1)[keep], t1.reshape(-1)[keep],
                    a["x0"][:, S].reshape(-1, 3)[keep], a["v0"][:, S].reshape(-1, 3)[keep],
                    a["a"][:, S].reshape(-1, 3)[keep], t0.reshape(-1)[keep],
                    np.array([scene.balls[meta[i][0]].radius for i in idx]), [meta[i][1] for i in idx],
                    [meta[i][2] for i in idx], [meta[i][3] for i in idx], [meta[i][4] for i in idx])
    blocked = np.zeros(len(idx), dtype=bool)
    if scene.planes:
        planes = {p: (a["normals"][:, j], a["offsets"][:, j]) for j, p in enumerate(scene.planes)}
        blocked |= planes_blocked(pieces, planes, collides)
    if "frame_pos" in a:
        frames = _WorldFrames(a["frame_pos"], a["frame_vel"], float(grid[0]), float(grid[1] - grid[0]))
        first = 0
        grasp_collider = {g: grasp.collider for g, grasp in scene.grasps.items()}
        collider_of = lambda kind, other: other if kind == EventKind.COLLIDER else grasp_collider[other]  # noqa: E731
        for cname, collider in scene.colliders.items():
            ids = list(range(first, first + len(collider.points)))
            first += len(collider.points)
            sel = np.flatnonzero(np.array([collides(b, cname) for b in pieces.ball], dtype=bool))
            blocked |= collider_blocked(pieces, cname, collider, ids, sel, frames, grid, float(grid[1] - grid[0]),
                                        collider_of, float(getattr(scene, "release_separation", 1e-3)))
    if len(scene.balls) > 1:
        places = np.full((W, K), -1)
        places[world, idx] = np.arange(world.size)
        lo, hi = _flight_box_arrays(pieces.x0, pieces.v0, pieces.a, pieces.seg_t0, pieces.t0, pieces.t1)
        A, B = near_pairs(pieces, lo, hi, places, collides)
        blocked |= pairs_blocked(pieces, A, B, grid)
    ok = np.ones(W, dtype=bool)
    ok[world[blocked]] = False
    return ok
