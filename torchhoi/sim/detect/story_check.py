"""The story check: whether a refined story is the whole story (no flight meets a plane, a
collider or another ball anywhere but at its events), by vectorised gap checks on the samples."""
from __future__ import annotations

import numpy as np

from ..contact import ball_gap, plane_roots
from ..contact.arrays import norm
from .events import EventKind, _INSIDE, _TIME_TIE, DetectedEvent, SegmentKind
from .scans import _armed, _clear_intervals, _crossings, _gap_and_speed_np
from .segments import _flight_boxes, as_numpy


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
        # each flight's bounds, for the broad phases
        starts, stops = np.array([q[1] for q in pieces]), np.array([q[2] for q in pieces])
        if any(q[3].ode is not None for q in pieces):
            boxes = [q[3].box(q[1], q[2]) for q in pieces]
        elif pieces:
            boxes = list(zip(*_flight_boxes([q[3] for q in pieces], starts, stops)))
        else:
            boxes = []
        if pieces:  # the pieces' flights as arrays (an ODE flight's are never read: refused below)
            plain = [q[3]._plain() for q in pieces]
            X0, V0, A0 = (np.array([f[i] for f in plain]) for i in (3, 4, 5))
            seg_t0 = np.array([q[3].t0 for q in pieces])
            radii = np.array([q[3].radius for q in pieces])
            lo_b, hi_b = np.array([b[0] for b in boxes]), np.array([b[1] for b in boxes])
        # planes: every piece's first root on each plane at once; none may come before its end
        # (but the plane event that ends it)
        for pname, (n, d, _e) in self.planes.items() if pieces else ():
            sel = np.array([self.scene.collides(q[0], pname) and pname not in q[3].rest_planes for q in pieces])
            if not sel.any():
                continue
            roots = plane_roots(X0[sel], V0[sel], A0[sel], seg_t0[sel], as_numpy(n), d, radii[sel], starts[sel] + 1e-9,
                                _TIME_TIE)
            ends_here = np.array([q[4] is not None and q[4].kind == EventKind.PLANE and q[4].other == pname
                                  for q, s in zip(pieces, sel) if s])
            t1 = stops[sel]
            early = np.isfinite(roots) & (roots < t1 - 1e-9) & ~(ends_here & (np.abs(roots - t1) < 1e-9))
            if early.any():
                return False
        # colliders: every piece's samples against each collider in one interpolation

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
                return e is not None and e.kind in (EventKind.COLLIDER, EventKind.CATCH, EventKind.RELEASE) and \
                    self._collider_of(e.kind, e.other) == cname

            ends = np.array([touches(pieces[i][4]) and pieces[i][4].kind != EventKind.RELEASE for i in sel])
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
            boxes = np.array(boxes)  # (P, 2, 3); radii: the pieces' (set with the colliders' arrays)
            apart = ((boxes[:, None, 0] - boxes[None, :, 1] > (radii[:, None] + radii[None, :])[..., None]).any(-1)
                     | (boxes[None, :, 0] - boxes[:, None, 1] > (radii[:, None] + radii[None, :])[..., None]).any(-1))
            near = ~apart & (np.maximum(starts[:, None], starts[None, :]) < np.minimum(stops[:, None], stops[None, :]))
        else:
            near = np.zeros((len(pieces), len(pieces)), dtype=bool)
        pairs = [(i, j) for i, j in zip(*np.nonzero(np.triu(near, 1)))
                 if pieces[i][0] != pieces[j][0] and self.scene.collides(pieces[i][0], pieces[j][0])]
        if not pairs:
            return True
        if any(pieces[i][3].ode is not None or pieces[j][3].ode is not None for i, j in pairs):
            return self._pairs_clear(pieces, pairs, grid)  # (ODE flights: one pair at a time)
        return self._pairs_clear_batched(pieces, pairs, grid, flights, radii, starts, stops)

    def _pairs_clear_batched(self, pieces, pairs, grid, flights, radii, starts, stops) -> bool:
        """:meth:`_clear` on every near pair of closed-form pieces at once: each pair's samples
        (the start of their common window, the grid times inside it, its end) in one array, the
        crossings rules per pair, then every suspect interval sampled again together
        (:func:`_clear_intervals`); a pair's own final contact, in its last interval, is not a
        crossing."""
        A, B = np.array([i for i, _ in pairs]), np.array([j for _, j in pairs])
        lo, hi = np.maximum(starts[A], starts[B]), np.minimum(stops[A], stops[B])
        ends_here = np.array([pieces[i][4] is not None and pieces[i][4] is pieces[j][4]
                              and pieces[i][4].kind == EventKind.BALL and hi[k] in (pieces[i][2], pieces[j][2])
                              for k, (i, j) in enumerate(pairs)], dtype=bool)
        first = np.searchsorted(grid, lo, side="right")
        stop = np.searchsorted(grid, hi, side="left")
        sizes = np.maximum(stop - first, 0) + 2
        pair = np.repeat(np.arange(len(pairs)), sizes)
        offsets = np.cumsum(sizes) - sizes
        j = np.arange(pair.shape[0]) - offsets[pair]
        inner = grid[np.clip(first[pair] + j - 1, 0, grid.shape[0] - 1)]
        T_all = np.where(j == 0, lo[pair], np.where(j == sizes[pair] - 1, hi[pair], inner))

        def gaps(T: np.ndarray, owner: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            xa, va = flights(T, A[owner])
            xb, vb = flights(T, B[owner])
            return ball_gap(xa, xb, radii[A[owner]], radii[B[owner]]), norm(va - vb)

        g, speed = gaps(T_all, pair)
        hit, suspect = _crossings(T_all, g, speed, 0.0, pair, offsets)
        last = (np.cumsum(sizes) - 2)[ends_here]
        hit[last] = suspect[last] = False
        if hit.any():
            return False
        where = np.flatnonzero(suspect)
        return _clear_intervals(lambda T, owner: gaps(T.reshape(-1), np.repeat(owner, T.shape[1])),
                                T_all[where], T_all[where + 1], pair[where])

    def _pairs_clear(self, pieces, pairs, grid) -> bool:
        """:meth:`_clear` on each near pair in turn (any flight kind: ODE flights too)."""
        for i, j in pairs:
            (_, s0, s1, sa, ea, _), (_, r0, r1, sb, eb, _) = pieces[i], pieces[j]
            lo, hi = max(s0, r0), min(s1, r1)
            ends_here = ea is not None and ea is eb and ea.kind == EventKind.BALL and hi in (s1, r1)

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
