"""The story check's rules on flights given as arrays: which closed-form flights of a story meet a
plane, a collider or another ball anywhere but at the events that end them.

A *piece* is one free or resting flight of a ball between two of its events,
``x(t) = x0 + v0 tau + a tau^2 / 2`` (``tau = t - seg_t0``) over its window ``[t0, t1]``. One
scene's story check (:mod:`.story_check`) and many worlds' at once (:mod:`torchhoi.sim.batch`:
every world's pieces in one set, ``world`` saying whose) call the same three rules, each marking
the pieces that meet something:

* planes: every piece's first approaching root on each plane (closed form, ``plane_roots``) must
  not come before the piece's end, unless it is the plane event that ends it;
* colliders: the gap on the sampled part paths (the grid times inside the window and its ends,
  none within a quarter interval of a contact with the collider at either end) by the scans'
  rules (:func:`~.scans._crossings`: approaching crossings only, pairs that just touched or a
  released ball must move apart first, intervals where the gap could dip between samples
  sampled again);
* ball pairs: the same on the pair's common window.

``frames`` gives the parts' sampled frames: ``sampled(world, sample, points)`` (grid samples)
and ``interpolate(world, T, points)`` (between them), positions and velocities
``(N, len(points), 3)``.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..contact import ball_gap, plane_roots
from ..contact.arrays import norm
from .events import EventKind, _INSIDE, _TIME_TIE
from .scans import _armed, _blocked_owners, _crossings, _gap_and_speed_np


class Pieces(NamedTuple):
    """``K`` flights (see the module docstring): per piece its ``ball`` name, ``world`` index,
    window ``t0``/``t1``, flight ``x0``, ``v0``, ``a`` ``(K, 3)`` from ``seg_t0``, ``radius``, the
    events that ``end`` and ``begin`` it (or None), the collider it was ``released_from`` and the
    planes it rests on (``rest_planes``)."""

    ball: list
    world: np.ndarray
    t0: np.ndarray
    t1: np.ndarray
    x0: np.ndarray
    v0: np.ndarray
    a: np.ndarray
    seg_t0: np.ndarray
    radius: np.ndarray
    end: list
    begin: list
    released_from: list
    rest_planes: list

    def flights(self, T: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centres and velocities of the pieces ``k`` at the times ``T`` (one per sample)."""
        tau = (T - self.seg_t0[k])[:, None]
        a = self.a[k]
        return self.x0[k] + (self.v0[k] + 0.5 * a * tau) * tau, self.v0[k] + a * tau


def piece_samples(grid: np.ndarray, dt: float, t0: np.ndarray, t1: np.ndarray, begun: np.ndarray,
                  ends: np.ndarray) -> tuple[np.ndarray, ...]:
    """Sample layout of several windows ``[t0, t1]`` in one array: each window's start, the grid
    times strictly inside, its end; none within a quarter interval of a contact at an end
    (``begun``/``ends``). Returns ``(T, owner, offsets, sizes, sample, is_end)``: times, the
    window of each sample, each window's first sample, sample counts, the grid index of each
    inner sample and whether a sample is a window's end (not on the grid)."""
    first = np.searchsorted(grid, np.where(begun, t0 + 0.25 * dt, t0), side="right")
    stop = np.searchsorted(grid, np.where(ends, t1 - 0.25 * dt, t1), side="left")
    sizes = np.maximum(stop - first, 0) + 2
    owner = np.repeat(np.arange(t0.size), sizes)
    offsets = np.cumsum(sizes) - sizes
    j = np.arange(owner.shape[0]) - offsets[owner]
    sample = np.clip(first[owner] + j - 1, 0, grid.shape[0] - 1)
    is_end = (j == 0) | (j == sizes[owner] - 1)
    T = np.where(j == 0, t0[owner], np.where(is_end, t1[owner], grid[sample]))
    return T, owner, offsets, sizes, sample, is_end


def planes_blocked(p: Pieces, planes: dict, collides) -> np.ndarray:
    """Pieces whose flight meets a plane before its end (but the plane event that ends it).
    ``planes``: name -> (unit normal ``(3,)`` or per world ``(W, 3)``, offset (float or ``(W,)``));
    ``collides(ball, plane)``."""
    blocked = np.zeros(p.t0.shape[0], dtype=bool)
    for pname, (n, d) in planes.items():
        sel = np.array([collides(b, pname) and pname not in rest for b, rest in zip(p.ball, p.rest_planes)], dtype=bool)
        if not sel.any():
            continue
        w = p.world[sel]
        normal = n if n.ndim == 1 else n[w]
        offset = d if np.ndim(d) == 0 else d[w]
        roots = plane_roots(p.x0[sel], p.v0[sel], p.a[sel], p.seg_t0[sel], normal, offset, p.radius[sel],
                            p.t0[sel] + 1e-9, _TIME_TIE)
        ends_here = np.array([e is not None and e.kind == EventKind.PLANE and e.other == pname
                              for e, s in zip(p.end, sel) if s], dtype=bool)
        t1 = p.t1[sel]
        early = np.isfinite(roots) & (roots < t1 - 1e-9) & ~(ends_here & (np.abs(roots - t1) < 1e-9))
        blocked[np.flatnonzero(sel)[early]] = True
    return blocked


def collider_blocked(p: Pieces, cname: str, collider, points: list[int], sel: np.ndarray, frames, grid: np.ndarray,
                     dt: float, collider_of, release_separation: float) -> np.ndarray:
    """Pieces (of those ``sel``, indices) whose flight meets collider ``cname`` (its ``points`` in
    ``frames``) anywhere but at the contact that ends it. ``collider_of(kind, other)``: the
    collider of a part event."""
    blocked = np.zeros(p.t0.shape[0], dtype=bool)
    if not sel.size:
        return blocked

    def touches(e) -> bool:  # the event is a contact with this collider
        return e is not None and e.kind in (EventKind.COLLIDER, EventKind.CATCH, EventKind.RELEASE) and \
            collider_of(e.kind, e.other) == cname

    ends = np.array([touches(p.end[i]) and p.end[i].kind != EventKind.RELEASE for i in sel], dtype=bool)
    begun = np.array([touches(p.begin[i]) for i in sel], dtype=bool)
    # no samples within a quarter interval of a contact with this collider at either end of a
    # piece: the gap is ~0 there, and the interval next to such a sample looks like a dip to zero
    # that no subdivision resolves (events sit on spline knots, often on grid times); the final
    # interval, with the contact, is not checked for crossings, the first one not until the ball
    # has moved off (arming). Grid times take their samples as they are; only the ends are interpolated.
    T_all, piece, offsets, sizes, sample, is_end = piece_samples(grid, dt, p.t0[sel], p.t1[sel], begun, ends)
    k = sel[piece]
    pos, vel = frames.sampled(p.world[k], sample, points)
    pos[is_end], vel[is_end] = frames.interpolate(p.world[k][is_end], T_all[is_end], points)
    reach = collider.radius + p.radius
    g_all, s_all = _gap_and_speed_np(collider, *p.flights(T_all, k), pos, vel, reach[k])
    arm = np.array([release_separation if p.released_from[i] == cname else 0.0 for i in sel])[piece]
    hit, suspect = _crossings(T_all, g_all, s_all, arm, piece, offsets)
    last = (np.cumsum(sizes) - 2)[ends]  # the final contacts, in their pieces' last intervals
    hit[last] = suspect[last] = False
    # a flight inside the collider: a contact the sampled paths missed (a chatter of ever smaller
    # bounces below their interpolation error, then the part moving into the ball); a ball
    # released inside its hand counts once it has left it
    inside = (g_all < -_INSIDE) & ((arm == 0) | _armed(g_all, arm, piece, offsets))
    blocked[sel[np.union1d(piece[:-1][hit], piece[inside])]] = True
    where = np.flatnonzero(suspect)

    def gaps(T, owner):  # (M, 9) sample times of the intervals of pieces owner (M,)
        kk, T = np.repeat(owner, T.shape[1]), T.reshape(-1)
        return _gap_and_speed_np(collider, *p.flights(T, kk), *frames.interpolate(p.world[kk], T, points), reach[kk])

    blocked[_blocked_owners(gaps, T_all[where], T_all[where + 1], k[where])] = True
    return blocked


def near_pairs(p: Pieces, lo: np.ndarray, hi: np.ndarray, places: np.ndarray, collides) -> tuple[np.ndarray, np.ndarray]:
    """The pairs ``(A, B)`` of pieces (of different balls of one world that collide) whose bounds
    ``lo``/``hi`` ``(K, 3)`` over overlapping windows come within their radii (the broad phase).
    ``places`` ``(W, P)``: each world's pieces in one layout (a place holds the same ball in
    every world; -1: none there); pairs are returned ordered by world, then by the two places
    (the lower first). One scene: ``arange(K)[None]``.

    Sweep and prune: every piece that is there, sorted by world and then by its box's lower x;
    each is paired only with those after it in that order whose lower x is within its upper x plus
    the largest reach (any pair within reach on x is one of them: the one sorted first is the
    anchor), and those candidates are tested on all three axes and their windows. Comparing every
    pair of places instead cost 96 ms a story check for the 64-ball box's 965 pieces."""
    W, P = places.shape
    world, place = np.nonzero(places >= 0)
    empty = np.zeros(0, dtype=places.dtype)
    if world.size < 2:
        return empty, empty
    k = places[world, place]
    L, H, r = lo[k].astype(float), hi[k].astype(float), p.radius[k].astype(float)
    reach_max = 2.0 * float(r.max())
    finite = np.isfinite(L) & np.isfinite(H)
    low = float(L[finite].min()) if finite.any() else 0.0
    high = float(H[finite].max()) if finite.any() else 0.0
    pad = reach_max + 1.0
    L, H = np.clip(L, low - pad, high + pad), np.clip(H, low - pad, high + pad)  # (an unbounded box meets all)
    stride = (high - low) + 4.0 * pad  # worlds apart on the sort key: no window reaches the next world
    key = world * stride + L[:, 0]
    order = np.argsort(key, kind="stable")
    key = key[order]
    end = np.searchsorted(key, world[order] * stride + H[order, 0] + reach_max, side="right")
    counts = np.maximum(end - np.arange(order.size) - 1, 0)
    anchor = np.repeat(np.arange(order.size), counts)
    first = np.repeat(np.arange(order.size) + 1 - (np.cumsum(counts) - counts), counts)
    a, b = order[anchor], order[first + np.arange(anchor.size)]
    reach = (r[a] + r[b])[:, None]
    near = (world[a] == world[b]) & ~((L[a] - H[b] > reach) | (L[b] - H[a] > reach)).any(-1) & \
        (np.maximum(p.t0[k[a]], p.t0[k[b]]) < np.minimum(p.t1[k[a]], p.t1[k[b]]))
    a, b = a[near], b[near]
    names = sorted({p.ball[x] for x in k.tolist()})
    index = {name: n for n, name in enumerate(names)}
    ball = np.array([index[p.ball[x]] for x in k.tolist()])
    pair = ball[a] * len(names) + ball[b]
    unique, back = np.unique(pair, return_inverse=True)
    meets = np.array([names[u // len(names)] != names[u % len(names)] and bool(collides(names[u // len(names)],
                                                                                      names[u % len(names)]))
                      for u in unique.tolist()], dtype=bool)
    keep = meets[back] if unique.size else np.zeros(0, dtype=bool)
    a, b = a[keep], b[keep]
    i, j = np.minimum(place[a], place[b]), np.maximum(place[a], place[b])
    w = world[a]
    ranked = np.lexsort((j, i, w))
    w, i, j = w[ranked], i[ranked], j[ranked]
    return places[w, i], places[w, j]


def pairs_blocked(p: Pieces, A: np.ndarray, B: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """The scans' rules on pairs of pieces ``(A[m], B[m])`` at once over their common windows:
    each pair's samples (the window's start, the grid times inside, its end), then every suspect
    interval sampled again together; a pair's own final contact, in its last interval, is not a
    crossing. Marks both pieces of a pair that meet."""
    blocked = np.zeros(p.t0.shape[0], dtype=bool)
    if not A.size:
        return blocked
    lo, hi = np.maximum(p.t0[A], p.t0[B]), np.minimum(p.t1[A], p.t1[B])
    ends_here = np.array([p.end[i] is not None and p.end[i] is p.end[j] and p.end[i].kind == EventKind.BALL
                          and hi[m] in (p.t1[i], p.t1[j]) for m, (i, j) in enumerate(zip(A, B))], dtype=bool)
    none = np.zeros(A.size, dtype=bool)
    T_all, pair, offsets, sizes, _, _ = piece_samples(grid, 0.0, lo, hi, none, none)

    def gaps(T: np.ndarray, owner: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xa, va = p.flights(T, A[owner])
        xb, vb = p.flights(T, B[owner])
        return ball_gap(xa, xb, p.radius[A[owner]], p.radius[B[owner]]), norm(va - vb)

    g, speed = gaps(T_all, pair)
    hit, suspect = _crossings(T_all, g, speed, 0.0, pair, offsets)
    last = (np.cumsum(sizes) - 2)[ends_here]
    hit[last] = suspect[last] = False
    met = np.unique(pair[:-1][hit])
    where = np.flatnonzero(suspect)
    met = np.union1d(met, _blocked_owners(lambda T, owner: gaps(T.reshape(-1), np.repeat(owner, T.shape[1])),
                                          T_all[where], T_all[where + 1], pair[where]))
    blocked[A[met]] = blocked[B[met]] = True
    return blocked
