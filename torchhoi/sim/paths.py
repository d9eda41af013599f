"""Sampled body-part paths for event detection (pass 1; detached values only).

All collider points are evaluated once per simulation on a uniform time grid (one forward
kinematics pass per motion); between grid times a point's path is the cubic Hermite curve through
the sampled positions and velocities (error O(dt^4)). Detection searches these curves and then
polishes each root with exact evaluations (:meth:`PartPaths.exact`).
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor

from ..motion import BodyPart, body_part_states

__all__ = ["PartPaths"]


class PartPaths:
    """Positions and velocities of ``points`` on a grid of spacing ``dt`` over ``[start, end]``."""

    def __init__(self, points: Sequence[BodyPart], start: float, end: float, dt: float) -> None:
        self.points = list(points)
        n = max(2, int(round((end - start) / dt)) + 1)
        self.times = torch.linspace(start, end, n, dtype=torch.float64)
        self.dt = float(self.times[1] - self.times[0])
        self.start, self.end = float(start), float(end)
        if self.points:
            states = body_part_states(self.points, self.times)
            self.positions = torch.stack([s.position for s in states], 1).detach()  # (G, P, 3)
            self.velocities = torch.stack([s.linear_velocity for s in states], 1).detach()
        else:
            self.positions = self.velocities = torch.zeros(n, 0, 3, dtype=torch.float64)

    def at(self, t: Tensor) -> tuple[Tensor, Tensor]:
        """Interpolated positions and velocities ``(N, P, 3)`` at times ``t`` ``(N,)`` (clamped to the grid)."""
        u = ((t - self.start) / self.dt).clamp(0, self.times.shape[0] - 1)
        i = torch.floor(u).long().clamp(max=self.times.shape[0] - 2)
        s = (u - i)[:, None, None]
        p0, p1 = self.positions[i], self.positions[i + 1]
        m0, m1 = self.velocities[i] * self.dt, self.velocities[i + 1] * self.dt
        s2, s3 = s * s, s * s * s
        pos = (2 * s3 - 3 * s2 + 1) * p0 + (s3 - 2 * s2 + s) * m0 + (-2 * s3 + 3 * s2) * p1 + (s3 - s2) * m1
        vel = ((6 * s2 - 6 * s) * p0 + (3 * s2 - 4 * s + 1) * m0 + (-6 * s2 + 6 * s) * p1 + (3 * s2 - 2 * s) * m1) / self.dt
        return pos, vel

    def exact(self, t: float, indices: Sequence[int]) -> tuple[Tensor, Tensor]:
        """Exact positions and velocities ``(len(indices), 3)`` at one time (forward kinematics)."""
        states = body_part_states([self.points[i] for i in indices], torch.tensor(t, dtype=torch.float64))
        return (torch.stack([s.position for s in states]).detach(),
                torch.stack([s.linear_velocity for s in states]).detach())
