"""Gap scans on samples: the Illinois root on a bracket, ball-collider gaps and their rate bounds
on many samples at once, and the crossing and resampling rules every scan shares."""
from __future__ import annotations

import numpy as np

from ..contact.arrays import norm


def _illinois(f, a: float, b: float, fa: float, fb: float, tol: float = 1e-13, iterations: int = 60) -> float:
    """Root of ``f`` in ``[a, b]`` with ``fa > 0 >= fb`` (regula falsi, Illinois variant)."""
    side = 0
    for _ in range(iterations):
        c = (a * fb - b * fa) / (fb - fa) if fb != fa else 0.5 * (a + b)
        if not a < c < b:
            c = 0.5 * (a + b)
        fc = f(c)
        if fc > 0:
            a, fa = c, fc
            if side == 1:
                fb *= 0.5
            side = 1
        else:
            b, fb = c, fc
            if side == -1:
                fa *= 0.5
            side = -1
        if b - a < tol or fc == 0:
            break
    return b  # the side with non-positive gap: the contact has been reached


def _gap_and_speed_np(collider, x: np.ndarray, v: np.ndarray, pos: np.ndarray, vel: np.ndarray, reach) -> tuple:
    """Gaps ``|x - q| - reach`` of ball centres ``x`` ``(N, 3)`` to ``collider``'s core (its points
    ``pos`` ``(N, k, 3)``, ``q`` the core point nearest ``x``) and a bound on their rate: the
    relative speed at ``q`` plus the collider's :meth:`rate_spread` (a capsule's far points can be
    faster than ``q``)."""
    points = [pos[:, i] for i in range(pos.shape[1])]
    velocities = [vel[:, i] for i in range(vel.shape[1])]
    q, vq = collider.core_point(x, points, velocities)
    return norm(x - q) - reach, norm(v - vq) + collider.rate_spread(velocities)


def _crossings(T: np.ndarray, g: np.ndarray, speed: np.ndarray, arm, piece: np.ndarray, starts: np.ndarray):
    """The rules of a gap check on samples ``T`` of one or several pieces (``piece`` per sample,
    ``starts`` each piece's first sample): per interval, whether the gap crosses to contact
    (``hit``) or could dip to it between the samples (``suspect``: the mean of the ends below
    ``1.5 speed dt``), counted only once the piece is armed, its gap past ``arm`` (a pair that
    just touched, gap ~0 at the start, or a released ball within its separation, must move
    apart first)."""
    armed = _armed(g, arm, piece, starts)
    bound = 1.5 * np.maximum(speed[1:], speed[:-1]) * np.diff(T)
    positive = (piece[:-1] == piece[1:]) & armed[:-1] & (g[:-1] > 0)
    hit = positive & (g[1:] <= 0)
    return hit, positive & ~hit & (0.5 * (g[:-1] + g[1:] - bound) <= 0)


def _armed(g: np.ndarray, arm, piece: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Per sample, whether its piece's gap has exceeded ``arm`` (and 1e-9 m) since the piece began."""
    return np.maximum.accumulate(np.where(g > np.maximum(arm, 1e-9), np.arange(g.shape[0]), -1)) >= starts[piece]


def _clear_intervals(gaps, t0: np.ndarray, t1: np.ndarray, owner: np.ndarray, levels: int = 8) -> bool:
    """Whether no suspect interval holds a crossing (:func:`_blocked_owners` finds none)."""
    return not _blocked_owners(gaps, t0, t1, owner, levels, first_only=True).size


def _blocked_owners(gaps, t0: np.ndarray, t1: np.ndarray, owner: np.ndarray, levels: int = 8, *,
                    first_only: bool = False) -> np.ndarray:
    """The gap checks' resampling (:meth:`_Detector._clear`'s rules, no arming gap, no final
    contact) on many suspect intervals ``[t0, t1]`` at once, level by level, breadth first where
    a recursion per interval went depth first: each sampled again at 9 points (``gaps(T, owner)``:
    the gaps and speed bounds at the times ``T`` ``(M, 9)`` of the intervals' owners ``(M,)``,
    flattened), an approaching crossing in any of them is a hit, and the intervals still
    suspect go to the next level (up to ``levels``, as deep as the one-by-one recursion).
    Returns the owners with a hit (``first_only``: stop at the first level with one)."""
    found = np.zeros(0, dtype=np.int64)
    for _ in range(levels):
        if not t0.size:
            break
        T = t0[:, None] + (t1 - t0)[:, None] * np.linspace(0.0, 1.0, 9)
        T[:, -1] = t1
        g, speed = gaps(T, owner)
        M = t0.shape[0]
        piece = np.repeat(np.arange(M), 9)
        hit, suspect = _crossings(T.reshape(-1), g, speed, 0.0, piece, np.arange(M) * 9)
        if hit.any():
            found = np.union1d(found, owner[piece[:-1][hit]])
            if first_only:
                break
            suspect &= ~np.isin(owner[piece[:-1]], found)  # an owner already met needs no more samples
        where = np.flatnonzero(suspect)
        T = T.reshape(-1)
        t0, t1, owner = T[where], T[where + 1], owner[piece[where]]
    return found
