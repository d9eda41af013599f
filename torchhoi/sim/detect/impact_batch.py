"""The refinement's bounces and ball pairs, a level's at once (:func:`~.events.story_levels`: a
level's events touch different balls, each after its balls' earlier events).

For a bounce the exact time is the flight's first approaching root of the plane's gap
(:func:`~torchhoi.sim.contact.plane_roots`, closed form); for a ball pair Newton steps on the
pair's gap ``g = |x_a - x_b| - r_a - r_b``, ``t <- t - g / g_dot``. Then the impulses
(:func:`~torchhoi.sim.contact.surface_impulse`, :func:`~torchhoi.sim.contact.ball_impulse`) and
the rest decision over every touched plane (:func:`~torchhoi.sim.contact.rest.joins_rest` for a
ball that touches one, :func:`~torchhoi.sim.contact.resting_planes` for more): the definitions
themselves, on ``(K, 3)`` arrays instead of one event at a time (a 64-ball box's 850 events were
~85 us each in Python, most of an edit step's story tracking). The arithmetic is the per-event
code's, operation for operation, but for the arrays' closed-form root (its square root as
``** 0.5``): refined stories equal the per-event code's to roundoff (4.4e-16 s on the box; bit for
bit on the paper scenes, whose levels take the plain-float forms below).
Frictionless balls on closed-form flights only; anything else goes one event at a time.
"""
from __future__ import annotations

import math

import numpy as np

from ..contact import ball_impulse, ball_normal, plane_gap, plane_roots, resting_planes, surface_impulse
from ..contact.rest import TOUCH, joins_rest
from ..flight import ballistic
from .events import _TIME_TIE, DetectedEvent, EventKind
from .segments import _Segment, _plane_root

#: fewer events (balls) than this take the plane roots and rest decisions one by one, on plain
#: floats: :func:`~torchhoi.sim.contact.plane_root` and the detector's ``_rest_on`` (the same
#: closed form and rule, tested against the arrays' forms); on arrays they cost ~70 NumPy calls
#: whatever their number (a soccer kick's bounces come one a level)
_FEW = 6


class _ImpactBatch:
    """A mixin of :class:`~torchhoi.sim.detect.detector._Detector` (its :meth:`refine`)."""

    def _batched_impact(self, e: DetectedEvent) -> bool:
        """Whether event ``e`` is refined with its level's others: a bounce or a ball pair of
        frictionless balls on closed-form flights."""
        if e.kind == EventKind.PLANE:
            return e.ball in self._plain_balls
        return e.kind == EventKind.BALL and e.ball in self._plain_balls and e.other in self._plain_balls

    def _refine_impacts(self, ks: list[int], events: list[DetectedEvent], segs: dict[str, _Segment], out: list,
                        newton_steps: int, max_shift: float) -> bool:
        """Refine the events ``ks`` of one level (:meth:`_batched_impact` ones): their exact times
        and what they do to their balls (``out[k]``, the balls' segments and timeline). False
        where one no longer is its event (no approaching root within ``max_shift``, or its ball
        now comes to rest where it bounced, or the other way round)."""
        bounces = [k for k in ks if events[k].kind == EventKind.PLANE]
        pairs = [k for k in ks if events[k].kind == EventKind.BALL]
        settled: list[tuple] = []  # (event, ball, t, x, v, the plane it bounced off)
        if bounces:
            es = [events[k] for k in bounces]
            x0, v0, a, t0, radius = self._flights([segs[e.ball] for e in es])
            N, offsets, e_planes, index = self._plane_arrays()
            plane = [index[e.other] for e in es]
            normal, offset = N[plane], offsets[plane]
            t_star = np.array([e.time for e in es])
            # the first approaching root of the flight (the prediction may be past it)
            t_now = np.maximum(t0, t_star - max_shift)
            if len(es) < _FEW:  # (plain floats: a NumPy call costs ~1 us, and the closed form is ~70 of them)
                roots = [_plane_root(segs[e.ball], self._planes_plain[e.other][0], self._planes_plain[e.other][1],
                                     segs[e.ball].radius, now) for e, now in zip(es, t_now.tolist())]
                t = np.array([math.nan if r is None else r for r in roots])
            else:
                t = plane_roots(x0, v0, a, t0, normal, offset, radius, t_now, _TIME_TIE)
            if not (np.abs(t - t_star) < max_shift).all():  # (no root: NaN)
                return False
            x, v = ballistic(x0, v0, a, (t - t0)[:, None])
            e_hit = np.array([self._restitution[e.ball] for e in es]) * e_planes[plane]
            v_new, _ = surface_impulse(v, None, normal, 0.0 * v, radius[:, None], e_hit[:, None])
            settled += [(k, e.ball, tk, xk, vk, e.other) for k, e, tk, xk, vk in zip(bounces, es, t.tolist(), x, v_new)]
        if pairs:
            es = [events[k] for k in pairs]
            xa0, va0, aa, ta0, ra = self._flights([segs[e.ball] for e in es])
            xb0, vb0, ab, tb0, rb = self._flights([segs[e.other] for e in es])
            reach = ra + rb
            t_star = np.array([e.time for e in es])
            t = t_star
            for _ in range(newton_steps):  # (as scalar_state and the per-event Newton step, by components)
                tau_a, tau_b = (t - ta0)[:, None], (t - tb0)[:, None]
                y = (xa0 + va0 * tau_a + 0.5 * aa * tau_a * tau_a) - (xb0 + vb0 * tau_b + 0.5 * ab * tau_b * tau_b)
                w = (va0 + aa * tau_a) - (vb0 + ab * tau_b)
                dist = np.sqrt(y[:, 0] * y[:, 0] + y[:, 1] * y[:, 1] + y[:, 2] * y[:, 2])
                g_dot = (y[:, 0] * w[:, 0] + y[:, 1] * w[:, 1] + y[:, 2] * w[:, 2]) / dist
                if not (g_dot < 0).all():
                    return False
                t = t - (dist - reach) / g_dot
            if not (np.abs(t - t_star) < max_shift).all():
                return False
            xa, va = ballistic(xa0, va0, aa, (t - ta0)[:, None])
            xb, vb = ballistic(xb0, vb0, ab, (t - tb0)[:, None])
            e_pair = np.array([self._restitution[e.ball] * self._restitution[e.other] for e in es])
            mass_a = np.array([[self.balls[e.ball].mass] for e in es])
            mass_b = np.array([[self.balls[e.other].mass] for e in es])
            va_new, vb_new = ball_impulse(va, vb, ball_normal(xa, xb), e_pair[:, None], mass_a, mass_b)
            times = t.tolist()
            settled += [(k, e.ball, tk, xk, vk, None) for k, e, tk, xk, vk in zip(pairs, es, times, xa, va_new)]
            settled += [(k, e.other, tk, xk, vk, None) for k, e, tk, xk, vk in zip(pairs, es, times, xb, vb_new)]
        balls = [s[1] for s in settled]
        x, v = np.array([s[3] for s in settled]), np.array([s[4] for s in settled])
        rests = self._rests_after(balls, x, v, [s[5] for s in settled])
        for (k, ball, *_), rest_on in zip(settled, rests):
            e = events[k]
            if rest_on != (e.rest_on if ball == e.ball else e.other_rest_on):
                return False  # a bounce that now comes to rest, or a rest that now bounces
        x_plain, v_plain = x.tolist(), v.tolist()  # (the segments' plain copies, in one call each)
        for i, ((k, ball, t, *_), rest_on) in enumerate(zip(settled, rests)):
            w = segs[ball].w
            if rest_on:
                segs[ball] = self._segment_after(ball, t, x[i], v[i], w, rest_on)
            else:
                segs[ball] = self._free_plain(ball, t, x[i], v[i], w, None, plain=(x_plain[i], v_plain[i]))
            if out[k] is None:
                out[k] = events[k].at(t)
            self.timeline[ball].append((t, segs[ball], out[k]))
        return True

    def _flights(self, segs: list[_Segment]) -> tuple[np.ndarray, ...]:
        """The closed-form flights ``segs`` as arrays: ``x0, v0, a`` ``(K, 3)``, ``t0`` and radii ``(K,)``."""
        plain = [s._plain() for s in segs]
        x0, v0, a = (np.array([p[i] for p in plain]) for i in (3, 4, 5))
        return x0, v0, a, np.array([s.t0 for s in segs]), np.array([s.radius for s in segs])

    def _rests_after(self, balls: list[str], x: np.ndarray, v: np.ndarray, hits: list[str | None]
                     ) -> list[tuple[str, ...]]:
        """:meth:`_rest_on` of balls ``balls`` at centres ``x`` ``(K, 3)`` with velocities ``v``
        after their impulses (``hits``: the plane each just bounced off, or None), at once."""
        if len(balls) < _FEW:  # (one by one on plain floats: see _FEW)
            return [self._rest_on(b, xi, vi, h) for b, xi, vi, h in zip(balls, x, v, hits)]
        N, offsets, _, index = self._plane_arrays()
        if not len(N):
            return [()] * len(balls)
        if self._plane_collides is None:  # (which balls meet which planes: once)
            self._plane_collides = np.array([[self.scene.collides(b, p) for p in index] for b in self.ball_names],
                                            dtype=bool).reshape(len(self.ball_names), len(index))
        names = list(index)
        radius = np.array([self.balls[b].radius for b in balls])
        hit = np.array([-1 if h is None else index[h] for h in hits])
        near = np.abs(plane_gap(x[:, None, :], radius[:, None], N, offsets)) <= TOUCH  # (K, planes)
        touching = (hit[:, None] == np.arange(len(N))) | (self._plane_collides[[self._index[b] for b in balls]] & near)
        count = touching.sum(1)
        out: list[tuple[str, ...]] = [()] * len(balls)
        one = np.flatnonzero(count == 1)
        if one.size:  # (most: the plane just hit) resting_planes' one-plane rule on arrays
            plane = touching[one].argmax(1)
            normal = N[plane]
            rests = joins_rest((normal * v[one]).sum(-1), (normal * self._g_plain).sum(-1), self.rest_speed)
            for i, j, r in zip(one.tolist(), plane.tolist(), rests.tolist()):
                if r:
                    out[i] = (names[j],)
        for i in np.flatnonzero(count > 1).tolist():
            out[i] = resting_planes(v[i], self._g_plain, [(p, N[j]) for j, p in enumerate(names) if touching[i, j]],
                                    self.rest_speed)
        return out

    def _plane_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, int]]:
        """The planes' unit normals ``(P, 3)``, offsets and restitutions ``(P,)`` and each name's
        row (made once per detector)."""
        if self._plane_table is None:
            names = list(self.planes)
            self._plane_table = (np.array([self._planes_np[p][0] for p in names]).reshape(len(names), 3),
                                 np.array([self._planes_np[p][1] for p in names]),
                                 np.array([self.planes[p][2] for p in names]), {p: j for j, p in enumerate(names)})
        return self._plane_table
