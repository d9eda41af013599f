"""A ball's segment during detection (free, resting or held) on detached values: its state as
tensors, NumPy arrays and plain floats, its bounds over a window, and the closed-form plane root."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor

from ..contact import plane_root
from ..flight import ode_flight
from ..paths import hermite_np
from .events import _TIME_TIE, SegmentKind


@dataclass
class _Segment:
    kind: SegmentKind
    radius: float
    t0: float
    x0: Tensor
    v0: Tensor
    a: Tensor
    rest_planes: tuple[str, ...] = ()  # a resting ball's planes
    grasp: str | None = None
    release: float = math.inf
    offset: Tensor | None = field(default=None, repr=False)
    released_from: str | None = None  # the collider that just let go: masked until they separate
    w: Tensor | None = field(default=None, repr=False)  # spin (world frame), constant in flight
    ode: tuple | None = field(default=None, repr=False)  # (forces, sample times, X, V) of an ODE flight
    plane_event: tuple | None = field(default=None, repr=False)  # an ODE flight's end on a plane: (t, plane, x, v)
    _floats: tuple | None = field(default=None, repr=False)

    def _plain(self) -> tuple:
        if self._floats is None:
            x0, v0, a = self.x0.tolist(), self.v0.tolist(), self.a.tolist()
            self._floats = (x0, v0, a, np.array(x0), np.array(v0), np.array(a))
        return self._floats

    def _hermite(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """ODE flights: cubic Hermite interpolation of the solver's samples."""
        _, T, X, V = self.ode
        return hermite_np(T, X, V, t)

    def state_np(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.ode is not None:
            return self._hermite(np.asarray(t, dtype=np.float64))
        _, _, _, x0, v0, a = self._plain()
        tau = (t - self.t0)[:, None]
        return x0 + v0 * tau + 0.5 * a * tau * tau, v0 + a * tau

    def box(self, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds of the centre over ``[t0, t1]`` (exact for the closed form)."""
        if self.ode is not None:
            _, T, X, _ = self.ode
            inside = X[(T >= t0) & (T <= t1)]
            ends = self.state_np(np.array([t0, t1]))[0]
            pts = np.concatenate([inside, ends]) if inside.size else ends
            return pts.min(0), pts.max(0)
        _, _, _, x0, v0, a = self._plain()
        taus = [t0 - self.t0, t1 - self.t0]
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for c in range(3):
            cand = list(taus)
            if a[c] != 0:
                vertex = -v0[c] / a[c]
                if taus[0] < vertex < taus[1]:
                    cand.append(vertex)
            vals = [x0[c] + v0[c] * u + 0.5 * a[c] * u * u for u in cand]
            lo[c], hi[c] = min(vals), max(vals)
        return lo, hi

    def scalar_state(self, t: float) -> tuple[list[float], list[float]]:
        if self.ode is not None:
            x, v = self._hermite(np.array([t]))
            return x[0].tolist(), v[0].tolist()
        x0, v0, a = self._plain()[:3]
        tau = t - self.t0
        return ([x0[c] + v0[c] * tau + 0.5 * a[c] * tau * tau for c in range(3)],
                [v0[c] + a[c] * tau for c in range(3)])

    def state(self, t: Tensor | float) -> tuple[Tensor, Tensor]:
        if self.plane_event is not None and float(t) == self.plane_event[0]:
            return self.plane_event[2], self.plane_event[3]  # (the flight's end, integrated once)
        if self.ode is not None:
            x, v = ode_flight(self.ode[0], self.x0, self.v0, self.t0, torch.as_tensor(t, dtype=torch.float64).reshape(1))
            return x[0], v[0]
        tau = torch.as_tensor(t, dtype=torch.float64) - self.t0
        tau = tau[..., None]
        return self.x0 + self.v0 * tau + 0.5 * self.a * tau * tau, self.v0 + self.a * tau


def _flight_boxes(segs: list[_Segment], t0: np.ndarray, t1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`_Segment.box` of closed-form flights ``segs`` over ``[t0[k], t1[k]]``, vectorised:
    ``(K, 3)`` bounds (:func:`_flight_box_arrays`)."""
    plain = [s._plain() for s in segs]
    x0, v0, a = (np.array([q[i] for q in plain]) for i in (3, 4, 5))
    return _flight_box_arrays(x0, v0, a, np.array([s.t0 for s in segs]), t0, t1)


def _flight_box_arrays(x0: np.ndarray, v0: np.ndarray, a: np.ndarray, start: np.ndarray, t0: np.ndarray,
                       t1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounds ``(K, 3)`` of flights ``x0 + v0 tau + a tau^2 / 2`` (``tau = t - start``) over
    ``[t0, t1]``: from both ends and the parabola's vertex where it lies inside."""
    start = start[:, None]
    tau0, tau1 = t0[:, None] - start, t1[:, None] - start

    def at(tau):
        return x0 + v0 * tau + 0.5 * a * tau * tau

    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # (a ~1e-300: the vertex is at infinity)
        vertex = np.where(a != 0, -v0 / a, np.nan)
    inside = (tau0 < vertex) & (vertex < tau1)
    ends = np.stack([at(tau0), at(tau1)])
    peak = np.where(inside, at(np.where(inside, vertex, 0.0)), ends[0])
    return np.minimum(ends.min(0), peak), np.maximum(ends.max(0), peak)


def _skew_rows(w: np.ndarray) -> np.ndarray:
    """``[w]_x`` of every 3-vector in ``w`` ``(..., 3)``: ``(..., 3, 3)``."""
    out = np.zeros((*w.shape, 3))
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    out[..., 1, 0], out[..., 2, 0], out[..., 2, 1] = w[..., 2], -w[..., 1], w[..., 0]
    return out


def _taylor_plain(frame: tuple, t: float) -> tuple[list[float], list[float]]:
    """A point's position and velocity at ``t`` from its exact frame ``(t0, p, v, a, jerk)`` (plain
    floats): the third-order expansion of :meth:`_Detector._taylor_point`."""
    t0, p, v, a, j = frame
    d = t - t0
    return ([p[i] + d * (v[i] + d * (0.5 * a[i] + d * (j[i] / 6))) for i in range(3)],
            [v[i] + d * (a[i] + (0.5 * d) * j[i]) for i in range(3)])


def _plane_root(seg: _Segment, n: Tensor, d: float, r: float, t_now: float) -> float | None:
    """:func:`~torchhoi.sim.contact.plane_root` of a closed-form segment (on its plain-float copies)."""
    x0, v0, a, _, _, _ = seg._plain()  # (plain floats)
    return plane_root(x0, v0, a, seg.t0, n.tolist() if isinstance(n, Tensor) else n, d, r, t_now, _TIME_TIE)
