"""The story check: whether a refined story is the whole story (no flight meets a plane, a
collider or another ball anywhere but at its events), by vectorised gap checks on the samples."""
from __future__ import annotations

import numpy as np

from .events import EventKind, DetectedEvent, SegmentKind
from .piece_checks import Pieces, collider_blocked, near_pairs, pairs_blocked, planes_blocked
from ..paths import as_numpy
from .segments import _flight_boxes


class _PathFrames:
    """One scene's sampled part paths as :mod:`.piece_checks`' ``frames`` (one world)."""

    def __init__(self, paths) -> None:
        self.paths = paths

    def sampled(self, world, sample, points):
        return self.paths.np_positions[sample][:, points], self.paths.np_velocities[sample][:, points]

    def interpolate(self, world, T, points):
        return self.paths.at_np(T, points)


class _StoryCheck:
    """The detector's story check (a mixin of :class:`~torchhoi.sim.detect.detector._Detector`)."""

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
            if e.kind in (EventKind.CATCH, EventKind.COLLIDER):
                queue = pending.get((e.ball, self._collider_of(e.kind, e.other)), [])
                due = next((g for g in queue if e.time >= self.scene.grasps[g].catch_after), None)
                if e.kind == EventKind.CATCH:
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
                if seg.kind in (SegmentKind.FREE, SegmentKind.REST) and t1 > t0:
                    pieces.append((ball, t0, t1, seg, end, seg.released_from))
                    begins.append(begin)
        if not pieces:
            return True
        if any(q[3].ode is not None for q in pieces):
            return False  # ODE flights are not followed (track_events refuses them): detect afresh
        # the pieces' flights as arrays, and their bounds for the broad phases
        starts, stops = np.array([q[1] for q in pieces]), np.array([q[2] for q in pieces])
        plain = [q[3]._plain() for q in pieces]
        lo_b, hi_b = _flight_boxes([q[3] for q in pieces], starts, stops)
        arrays = Pieces([q[0] for q in pieces], np.zeros(len(pieces), dtype=np.int64), starts, stops,
                        *(np.array([f[i] for f in plain]) for i in (3, 4, 5)),
                        np.array([q[3].t0 for q in pieces]), np.array([q[3].radius for q in pieces]),
                        [q[4] for q in pieces], begins, [q[5] for q in pieces], [q[3].rest_planes for q in pieces])
        planes = {n: (as_numpy(v[0]), v[1]) for n, v in self.planes.items()}
        if planes_blocked(arrays, planes, self.scene.collides).any():
            return False
        frames = _PathFrames(self.paths)
        for cname, collider in self.colliders.items():
            idx = self.point_index[cname]
            lows, highs = self.paths.boxes(starts, stops, idx)
            reach_of = (collider.radius + collider.core_pad + arrays.radius)[:, None]
            near = np.array([self.scene.collides(q[0], cname) for q in pieces]) & \
                ~((lo_b - highs > reach_of).any(1) | (lows - hi_b > reach_of).any(1))
            sel = np.flatnonzero(near)
            if collider_blocked(arrays, cname, collider, idx, sel, frames, grid, self.paths.dt, self._collider_of,
                                self.release_separation).any():
                return False
        # ball pairs: each piece's bounds over its own window, all pairs compared at once
        A, B = near_pairs(arrays, lo_b, hi_b, np.arange(len(pieces))[None], self.scene.collides)
        return not pairs_blocked(arrays, A, B, grid).any()
