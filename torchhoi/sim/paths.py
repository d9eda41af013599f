"""Sampled body-part paths for event detection (pass 1; detached values only).

All collider points are evaluated once per simulation on a uniform time grid (one forward
kinematics pass per motion); between grid times a point's path is the cubic Hermite curve through
the sampled positions and velocities (error O(dt^4)). Detection searches these curves and then
polishes each root with exact evaluations (:meth:`PartPaths.exact`).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from torch import Tensor

from ..motion import BodyPart, body_part_states
from .contact.grasp import held_state

__all__ = ["PartPaths", "as_numpy", "hermite_np", "skew_np"]


def as_numpy(t: Tensor) -> np.ndarray:
    """A detached float64 tensor's values as an array: a view where it has storage, a copy inside
    ``torch.func`` transforms (whose wrapped tensors have none: ``.numpy()`` fails on them,
    ``.tolist()`` does not)."""
    try:
        return t.numpy()
    except RuntimeError:
        return np.array(t.tolist(), dtype=np.float64)


def hermite_np(T: np.ndarray, X: np.ndarray, V: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cubic Hermite interpolation of samples ``X``, ``V`` ``(S, ...)`` at increasing times ``T``
    ``(S,)``, evaluated (with its derivative) at times ``t`` ``(N,)`` inside ``[T[0], T[-1]]``."""
    i = np.clip(np.searchsorted(T, t, side="right") - 1, 0, T.shape[0] - 2)
    h = (T[i + 1] - T[i]).reshape(-1, *([1] * (X.ndim - 1)))
    return _hermite(X[i], X[i + 1], V[i], V[i + 1], (t - T[i]).reshape(h.shape) / h, h)


def _hermite(p0, p1, v0, v1, s, h):
    """The cubic through ``(p0, v0)`` and ``(p1, v1)`` an interval ``h`` apart, and its
    derivative, at the fraction ``s`` of the interval (arrays or tensors, broadcasting)."""
    m0, m1 = v0 * h, v1 * h
    s2 = s * s
    s3 = s2 * s
    pos = (2 * s3 - 3 * s2 + 1) * p0 + (s3 - 2 * s2 + s) * m0 + (3 * s2 - 2 * s3) * p1 + (s3 - s2) * m1
    vel = ((6 * s2 - 6 * s) * (p0 - p1) + (3 * s2 - 4 * s + 1) * m0 + (3 * s2 - 2 * s) * m1) / h
    return pos, vel


def skew_np(w: np.ndarray) -> np.ndarray:
    """``[w]_x`` of a 3-vector in NumPy (``skew_np(w) @ c == cross(w, c)``)."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


class PartPaths:
    """Positions and velocities of ``points`` on a grid of spacing ``dt`` over ``[start, end]``.

    With ``frames=True`` the points' rotations and angular velocities are sampled too (chain-only
    kinematics, :func:`~torchhoi.motion.chains.point_values`), so that held balls and catch offsets
    can be interpolated (:meth:`frame_np`, :meth:`held_np`) instead of evaluated exactly: the
    fast path's detection, whose event times the differentiable pass then refines by its Newton
    step on exact values.
    """

    def __init__(self, points: Sequence[BodyPart], start: float, end: float, dt: float, *,
                 frames: bool = False, extra_times: Tensor | None = None) -> None:
        self.points = list(points)
        n = max(2, int(round((end - start) / dt)) + 1)
        self.times = torch.linspace(start, end, n, dtype=torch.float64)
        self.dt = float(self.times[1] - self.times[0])
        self.start, self.end = float(start), float(end)
        self.np_rotations = self.np_angular = None
        self.extra = None  # (times, positions, rotations, velocities, angular velocities) at extra_times
        if self.points and frames:
            from ..motion.chains import point_values
            by_motion: dict[int, list[int]] = {}
            for i, p in enumerate(self.points):
                by_motion.setdefault(id(p.motion), []).append(i)
            times = self.times if extra_times is None else torch.cat([self.times, extra_times])
            if len(by_motion) == 1:  # one character (the usual case): its points in order already
                pos, rot, vel, ang = point_values(self.points, times)
            else:
                fields = [[] for _ in range(4)]
                order = []
                for indices in by_motion.values():
                    for f, value in zip(fields, point_values([self.points[i] for i in indices], times)):
                        f.append(value)
                    order += indices
                rank = torch.argsort(torch.tensor(order))
                pos, rot, vel, ang = (torch.cat(f, 1)[:, rank] for f in fields)
            if extra_times is not None:  # frames at other times, from the same kinematics pass
                self.extra = (extra_times, *(as_numpy(f[n:]) for f in (pos, rot, vel, ang)))
                pos, rot, vel, ang = pos[:n], rot[:n], vel[:n], ang[:n]
            self.positions, self.velocities = pos, vel
            self.np_rotations, self.np_angular = as_numpy(rot), as_numpy(ang)
        elif self.points:
            states = body_part_states(self.points, self.times)
            self.positions = torch.stack([s.position for s in states], 1).detach()  # (G, P, 3)
            self.velocities = torch.stack([s.velocity for s in states], 1).detach()
        else:
            self.positions = self.velocities = torch.zeros(n, 0, 3, dtype=torch.float64)
        if frames:  # NumPy views (copies inside torch.func transforms), no plain-float lists
            self.np_times = as_numpy(self.times)
            self.np_positions = as_numpy(self.positions).reshape(n, -1, 3)
            self.np_velocities = as_numpy(self.velocities).reshape(n, -1, 3)
            self._p = self._v = None  # at_scalar reads the arrays
            return
        # NumPy and plain-float copies for the scans and the scalar root refinement (a tensor op
        # costs microseconds, several times a NumPy op on these small arrays). tolist() works on
        # tensors inside torch.func transforms, .numpy() does not.
        self._p = self.positions.tolist()
        self._v = self.velocities.tolist()
        self.np_times = np.array(self.times.tolist())
        self.np_positions = np.array(self._p).reshape(n, -1, 3)
        self.np_velocities = np.array(self._v).reshape(n, -1, 3)

    def at(self, t: Tensor) -> tuple[Tensor, Tensor]:
        """Interpolated positions and velocities ``(N, P, 3)`` at times ``t`` ``(N,)`` (clamped to the grid)."""
        u = ((t - self.start) / self.dt).clamp(0, self.times.shape[0] - 1)
        i = torch.floor(u).long().clamp(max=self.times.shape[0] - 2)
        return _hermite(self.positions[i], self.positions[i + 1], self.velocities[i], self.velocities[i + 1],
                        (u - i)[:, None, None], self.dt)

    def at_np(self, t: np.ndarray, indices: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`at` in NumPy for some points: ``(N, len(indices), 3)`` (the grid is uniform, so
        the interval is a floor, not a search)."""
        n = self.np_times.shape[0]
        u = np.clip((t - self.start) / self.dt, 0.0, n - 1)
        i = np.minimum(u.astype(np.int64), n - 2)
        rows, cols = i[:, None], np.asarray(indices)[None, :]  # only the samples needed, not whole columns
        P, V = self.np_positions, self.np_velocities
        return _hermite(P[rows, cols], P[rows + 1, cols], V[rows, cols], V[rows + 1, cols], (u - i)[:, None, None],
                        self.dt)

    def box(self, t0: float, t1: float, indices: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of the points' paths over ``[t0, t1]``: the samples inside and around it, padded
        by the largest displacement between neighbouring samples (what the Hermite curve between
        two samples can add is at most about a quarter of it)."""
        n = self.np_times.shape[0]
        i0 = max(int(np.floor((t0 - self.start) / self.dt)), 0)
        i1 = min(int(np.ceil((t1 - self.start) / self.dt)) + 1, n)
        if i1 <= i0:
            i0, i1 = max(min(i0, n - 1), 0), max(min(i0, n - 1), 0) + 1
        P = self.np_positions[i0:i1, indices].reshape(-1, 3)
        step = np.abs(self.np_velocities[i0:i1, indices]).max() * self.dt if i1 > i0 else 0.0
        return P.min(0) - step, P.max(0) + step

    def boxes(self, t0: np.ndarray, t1: np.ndarray, indices: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`box` for many windows ``[t0[k], t1[k]]`` at once: ``(K, 3)`` bounds."""
        n = self.np_times.shape[0]
        i0 = np.maximum(np.floor((t0 - self.start) / self.dt).astype(np.int64), 0)
        i1 = np.minimum(np.ceil((t1 - self.start) / self.dt).astype(np.int64) + 1, n)
        empty = i1 <= i0
        i0 = np.where(empty, np.clip(i0, 0, n - 1), i0)
        i1 = np.where(empty, i0 + 1, i1)
        # per-sample bounds over the points, then each window's by one reduceat over (start, end)
        # pairs (a row past the end keeps every end index valid)
        pad = lambda x: np.concatenate([x, x[-1:]])  # noqa: E731
        if len(indices) == 1:
            lo = hi = pad(self.np_positions[:, indices[0]])
            speed = pad(np.abs(self.np_velocities[:, indices[0]]).max(1))
        else:
            P = self.np_positions[:, indices]  # (G, I, 3)
            lo, hi = pad(P.min(1)), pad(P.max(1))
            speed = pad(np.abs(self.np_velocities[:, indices]).max(axis=(1, 2)))
        pairs = np.stack([i0, i1], 1).reshape(-1)
        step = np.maximum.reduceat(speed, pairs)[::2] * self.dt
        return (np.minimum.reduceat(lo, pairs)[::2] - step[:, None],
                np.maximum.reduceat(hi, pairs)[::2] + step[:, None])

    def at_scalar(self, t: float, indices: Sequence[int]) -> tuple[list[list[float]], list[list[float]]]:
        """:meth:`at` for one time and some points, in plain floats."""
        if self._p is None:  # frames mode keeps arrays only
            pos, vel = self.at_np(np.array([t]), indices)
            return pos[0].tolist(), vel[0].tolist()
        u = min(max((t - self.start) / self.dt, 0.0), len(self._p) - 1)
        i = min(int(u), len(self._p) - 2)
        s = u - i
        s2, s3 = s * s, s * s * s
        h00, h10, h01, h11 = 2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2, s3 - s2
        d00, d10, d01, d11 = 6 * s2 - 6 * s, 3 * s2 - 4 * s + 1, -6 * s2 + 6 * s, 3 * s2 - 2 * s
        dt = self.dt
        pos, vel = [], []
        for k in indices:
            p0, p1, v0, v1 = self._p[i][k], self._p[i + 1][k], self._v[i][k], self._v[i + 1][k]
            pos.append([h00 * p0[c] + h10 * dt * v0[c] + h01 * p1[c] + h11 * dt * v1[c] for c in range(3)])
            vel.append([(d00 * p0[c] + d01 * p1[c]) / dt + d10 * v0[c] + d11 * v1[c] for c in range(3)])
        return pos, vel

    def _bracket(self, t: float) -> tuple[int, float]:
        u = min(max((t - self.start) / self.dt, 0.0), self.np_times.shape[0] - 1)
        i = min(int(u), self.np_times.shape[0] - 2)
        return i, u - i

    def frame_np(self, t: float, index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Interpolated position, rotation, velocity and angular velocity of point ``index`` at
        ``t`` (needs ``frames=True``): cubic Hermite for position and rotation (``dR/dt = [w]_x R``),
        linear for the angular velocity."""
        i, s = self._bracket(t)
        dt = self.dt
        R0, R1 = self.np_rotations[i, index], self.np_rotations[i + 1, index]
        w0, w1 = self.np_angular[i, index], self.np_angular[i + 1, index]
        s2, s3 = s * s, s * s * s
        h = (2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2, s3 - s2)
        R = h[0] * R0 + h[1] * dt * (skew_np(w0) @ R0) + h[2] * R1 + h[3] * dt * (skew_np(w1) @ R1)
        p, v = self.at_scalar(t, [index])
        return np.array(p[0]), R, np.array(v[0]), (1 - s) * w0 + s * w1

    def held_np(self, t: float, index: int, offset: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity and angular velocity at ``t`` of the material point at ``offset``
        (in the part's frame) of point ``index``: exact at the two neighbouring samples, cubic
        Hermite between them (needs ``frames=True``)."""
        i, s = self._bracket(t)
        k = slice(i, i + 2)  # the two samples, each the ball held as the grasp holds it
        xs, vs = held_state(self.np_positions[k, index], self.np_rotations[k, index], self.np_velocities[k, index],
                            self.np_angular[k, index], offset)
        x, v = hermite_np(self.np_times[i:i + 2], xs, vs, np.array([t]))
        return x[0], v[0], (1 - s) * self.np_angular[i, index] + s * self.np_angular[i + 1, index]

    def exact(self, t: float, indices: Sequence[int]) -> tuple[Tensor, Tensor]:
        """Exact positions and velocities ``(len(indices), 3)`` at one time (forward kinematics)."""
        states = body_part_states([self.points[i] for i in indices], torch.tensor(t, dtype=torch.float64))
        return (torch.stack([s.position for s in states]).detach(),
                torch.stack([s.velocity for s in states]).detach())
