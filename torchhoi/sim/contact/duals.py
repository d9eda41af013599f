"""First-order dual numbers over NumPy: the interactions' definitions evaluated with their
derivatives, forward mode, without autograd.

A :class:`Dual` is a value ``v`` (an array ``(..., )``) and its tangents ``t`` ``(d, ...)``: the
derivatives of ``v`` along ``d`` input directions, the direction axis first so that every
elementwise rule broadcasts as the values do. Each operation the definitions use
(:mod:`.arrays`: arithmetic, ``** p``, ``@``, ``.sum``, indexing, ``.swapaxes``, ``.clip``,
comparisons, and the namespace's ``cross``, ``concat``, ``where``, ``minimum``, ``copysign``,
``constant``, ``skew``) carries the tangents by its own rule of differentiation::

    (a b)' = a' b + a b',   (a / b)' = (a' - (a / b) b') / b,   (x ** p)' = p x ** (p - 1) x',
    (A @ B)' = A' @ B + A @ B',   clip(x)' = x' inside the bounds, 0 outside,

so one evaluation of a map on duals seeded with the identity gives its value and its whole
Jacobian: the rules are the elementary operations' (as torch's autograd has them), not any
interaction's, and the maps stay written once (:mod:`torchhoi.sim.linear.event_maps`). On these
small batched maps NumPy's per-call cost is a fraction of torch's and of an autograd graph's:
:func:`dual_jacobians` is what the closed-form story's local Jacobians use, tested against
``torch.autograd`` on every event kind.
"""
from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np

__all__ = ["Dual", "dual_jacobians"]


def _value(x):
    return x.v if isinstance(x, Dual) else x


class Dual:
    """A value ``v`` and its tangents ``t`` (``t.shape == (d, *v.shape)``, or broadcastable to it)."""

    __slots__ = ("v", "t")
    __array_ufunc__ = None  # (NumPy arrays and scalars defer to the reflected operators below)

    def __init__(self, v, t) -> None:
        self.v, self.t = v, t

    @property
    def shape(self) -> tuple[int, ...]:
        return np.shape(self.v)

    @property
    def ndim(self) -> int:
        return np.ndim(self.v)

    def __repr__(self) -> str:
        return f"Dual(shape={self.shape}, directions={np.shape(self.t)[0]})"

    # arithmetic
    def __add__(self, other):
        if isinstance(other, Dual):
            return Dual(self.v + other.v, self.t + other.t)
        return Dual(self.v + other, self.t)

    __radd__ = __add__

    def __sub__(self, other):
        if isinstance(other, Dual):
            return Dual(self.v - other.v, self.t - other.t)
        return Dual(self.v - other, self.t)

    def __rsub__(self, other):
        return Dual(other - self.v, -self.t)

    def __neg__(self):
        return Dual(-self.v, -self.t)

    def __mul__(self, other):
        if isinstance(other, Dual):
            return Dual(self.v * other.v, self.t * other.v + self.v * other.t)
        return Dual(self.v * other, self.t * other)

    __rmul__ = __mul__

    def __truediv__(self, other):
        if isinstance(other, Dual):
            q = self.v / other.v
            return Dual(q, (self.t - q * other.t) / other.v)
        return Dual(self.v / other, self.t / other)

    def __rtruediv__(self, other):
        q = other / self.v
        return Dual(q, -q / self.v * self.t)

    def __pow__(self, p):
        if isinstance(p, Dual):
            raise TypeError("a dual exponent is not supported")
        if p == 0.5:
            r = np.sqrt(self.v)
            return Dual(r, self.t * (0.5 / r))
        return Dual(self.v ** p, self.t * (p * self.v ** (p - 1)))

    def __abs__(self):
        return Dual(np.abs(self.v), self.t * np.sign(self.v))

    def __matmul__(self, other):
        if isinstance(other, Dual):
            return Dual(self.v @ other.v, self.t @ other.v + self.v @ other.t)
        return Dual(self.v @ other, self.t @ other)

    def __rmatmul__(self, other):
        return Dual(other @ self.v, other @ self.t)

    # comparisons: of the values (a branch, no derivative)
    def __lt__(self, other):
        return self.v < _value(other)

    def __le__(self, other):
        return self.v <= _value(other)

    def __gt__(self, other):
        return self.v > _value(other)

    def __ge__(self, other):
        return self.v >= _value(other)

    # shape
    def __getitem__(self, key):
        keys = key if isinstance(key, tuple) else (key,)
        if keys and keys[0] is Ellipsis:  # (trailing axes: the same key for the tangents)
            return Dual(self.v[key], self.t[key])
        t = self.t
        if t.shape[1:] != self.shape:  # (a leading index picks events: not from broadcast tangents)
            t = np.broadcast_to(t, (t.shape[0], *self.shape))
        return Dual(self.v[key], t[(slice(None), *keys)])

    def sum(self, axis: int):
        t = self.t
        if t.shape[1:] != self.shape:  # (seeded tangents broadcast over the events: not over a sum)
            t = np.broadcast_to(t, (t.shape[0], *self.shape))
        return Dual(self.v.sum(axis), t.sum(axis if axis < 0 else axis + 1))

    def swapaxes(self, a: int, b: int):
        if a < 0 and b < 0:
            return Dual(self.v.swapaxes(a, b), self.t.swapaxes(a, b))
        raise ValueError("a dual's axes are swapped by negative indices")

    def clip(self, lo, hi):
        return Dual(self.v.clip(lo, hi), self.t * ((self.v > lo) & (self.v < hi)))

    # the namespace's operations (arrays.py dispatches here)
    def cross(self, other, cross: Callable):
        a, b = self, other
        if not isinstance(b, Dual):
            return Dual(cross(a.v, b), cross(a.t, b))
        if not isinstance(a, Dual):
            return Dual(cross(a, b.v), cross(a, b.t))
        return Dual(cross(a.v, b.v), cross(a.t, b.v) + cross(a.v, b.t))


def _tangent(x, d: int):
    """``x``'s tangents, zero for a plain array (``d`` directions)."""
    return x.t if isinstance(x, Dual) else np.zeros((d, *np.shape(x)))


def dual_concat(parts: Sequence):
    """``concat`` of arrays some of which are duals (along the last axis, leading axes broadcast)."""
    d = next(np.shape(p.t)[0] for p in parts if isinstance(p, Dual))
    values = [_value(p) for p in parts]
    lead = np.broadcast_shapes(*(np.shape(v)[:-1] for v in values))
    values = [v if np.shape(v)[:-1] == lead else np.broadcast_to(v, (*lead, np.shape(v)[-1])) for v in values]
    tangents = []
    for p, v in zip(parts, values):
        t, shape = _tangent(p, d), (d, *lead, np.shape(v)[-1])
        tangents.append(t if t.shape == shape else np.broadcast_to(t, shape))
    return Dual(np.concatenate(values, -1), np.concatenate(tangents, -1))


def dual_where(condition, a, b):
    """``a`` where ``condition`` (plain booleans), else ``b``, with the chosen one's tangents."""
    d = np.shape(a.t if isinstance(a, Dual) else b.t)[0]
    return Dual(np.where(condition, _value(a), _value(b)), np.where(condition, _tangent(a, d), _tangent(b, d)))


def dual_jacobians(fn: Callable, diff: Sequence[np.ndarray], static: dict, batched: dict) -> tuple[np.ndarray, np.ndarray]:
    """Values ``(K, m)`` and Jacobians ``(K, m, d)`` of ``fn(*diff, **static, **batched)`` in the
    arguments ``diff`` (each ``(K, ...)``, flattened and concatenated into ``d`` columns) for
    ``K`` independent events at once: one evaluation on duals seeded with the identity (the
    contract of :func:`~torchhoi.sim.linear.event_maps.batched_jacobians`, on NumPy)."""
    sizes = [math.prod(np.shape(x)[1:]) for x in diff]
    d = sum(sizes)
    eye = np.eye(d)
    duals, at = [], 0
    for x, size in zip(diff, sizes):
        x = np.asarray(x, dtype=np.float64)
        seed = eye[:, at: at + size].reshape(d, 1, *x.shape[1:])  # (the same directions for every event)
        duals.append(Dual(x, seed))
        at += size
    out = fn(*duals, **static, **batched)
    K = np.shape(diff[0])[0]
    tangents = np.broadcast_to(out.t, (d, K, out.shape[-1]))
    return out.v, np.ascontiguousarray(np.moveaxis(tangents, 0, -1))
