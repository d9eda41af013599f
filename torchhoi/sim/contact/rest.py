"""Resting contact: a ball that touches planes gravity pushes it into, too slowly to leave them,
rests on them (it slides along them and generates no further bounces there).

Resting is a state like flight: whatever changes a ball's velocity (a bounce, a part's hit, another
ball, a release) ends in the same decision over every plane the ball touches (gap ``|g| <= tol``)::

    rests on n_i   iff   n_i . g < 0   and   |n_i . v+| <= v_rest        (v+: after the impulse)

and, with ``P`` the projection of the planes chosen so far, on a further touched plane that the
projected motion presses into slowly (``|n . P v+| <= v_rest`` and ``n . P v+ < 0`` or
``n . P g < 0``: a wedge's overhanging side); then drops a plane that gravity, slid along the
others, lifts the ball off (``n_i . (P g) > 0`` with ``P`` the others' projection). A touching plane the ball moves into faster than ``v_rest``
is not a rest: the ball's flight meets it at once (its bounce is the next event). While resting
on the planes ``N`` the ball's velocity and acceleration are projected onto their common tangent
space, ``v = P v+``, ``a = P g``, with::

    one plane:    P = I - n n^T
    two planes:   P = d d^T,   d = (n_1 x n_2) / |n_1 x n_2|      (sliding along the crease)
    three+:       P = 0                                          (wedged: at rest)

:func:`rest_projection` is written once over tensors (differentiable in the normals) and NumPy
arrays; :func:`resting_planes` is the decision, on detached floats.
"""
from __future__ import annotations

import numpy as np
import torch

from .arrays import cross, norm

__all__ = ["joins_rest", "rest_projection", "resting_planes"]

#: planes closer than this (m) to the ball's surface are touched
TOUCH = 1e-9


def rest_projection(normals):
    """The projection onto the tangent space common to the unit ``normals`` (a sequence of
    ``(3,)`` tensors or arrays, at least one): ``(3, 3)``, as the module docstring."""
    n0 = normals[0]
    if isinstance(n0, torch.Tensor):
        eye = torch.eye(3, dtype=n0.dtype, device=n0.device)
    else:
        eye = np.eye(3)
    if len(normals) >= 3:
        return 0.0 * eye
    if len(normals) == 2:  # a crease (never two parallel planes: resting_planes keeps one)
        c = cross(normals[0], normals[1])
        d = c / norm(c)
        return d[:, None] * d[None, :]
    return eye - n0[:, None] * n0[None, :]


def joins_rest(vn: float | np.ndarray, gn: float | np.ndarray, rest_speed: float) -> bool | np.ndarray:
    """Whether a plane joins the ones a ball rests on, from the ball's motion along its normal
    ``vn = n . P v`` and gravity's ``gn = n . P g`` (projected onto the planes already chosen):
    it moves into it slowly and approaches it (floats or arrays, elementwise)."""
    return (abs(vn) <= rest_speed) & ((gn < 0) | (vn < 0))


def resting_planes(v, gravity, touching: list[tuple[str, object]], rest_speed: float) -> tuple[str, ...]:
    """Which of the ``touching`` planes ``[(name, unit normal), ...]`` a ball with velocity ``v``
    (after its impulse) rests on, under ``gravity`` (all 3-vectors, detached: NumPy or tensors).

    Planes join while the motion projected onto those already chosen (``P v``, ``P g``) moves into
    them slowly (``|n . P v| <= v_rest``) and approaches them (``n . P v < 0`` or ``n . P g < 0``):
    a floor first, then an overhanging wall that sliding along the floor would press into (a
    wedge: the ball settles in its crease instead of bouncing between the two at one instant
    forever). A plane leaves again where the motion along the others moves off it."""
    if len(touching) == 1:  # (the loop below with one plane: it joins, or not; the story's most bounces)
        name, n = touching[0]
        n, v1, g1 = ([float(c) for c in _plain(x)] for x in (n, v, gravity))
        return (name,) if joins_rest(sum(a * b for a, b in zip(n, v1)), sum(a * b for a, b in zip(n, g1)),
                                     rest_speed) else ()
    v, g = np.asarray(_plain(v)), np.asarray(_plain(gravity))
    normals = {name: np.asarray(_plain(n)) for name, n in touching}
    on: list[str] = []
    eye = np.eye(3)
    grew = True
    while grew:
        grew = False
        P = rest_projection([normals[o] for o in on]) if on else eye
        for name, n in normals.items():
            if name in on or any(abs(n @ normals[o]) >= 1 - 1e-9 for o in on):
                continue
            if joins_rest(n @ (P @ v), n @ (P @ g), rest_speed):
                on.append(name)
                grew = True
                break
    for name in list(on):
        others = [normals[o] for o in on if o != name]
        if others:
            P = rest_projection(others)
            if normals[name] @ (P @ g) > 1e-12 and normals[name] @ (P @ v) >= 0:
                on.remove(name)  # sliding along the others lifts it off this one
    return tuple(on)


def _plain(x):
    """Values as an array (``.tolist()``: ``torch.func``'s wrapped tensors have no storage)."""
    return np.array(x.detach().tolist()) if isinstance(x, torch.Tensor) else x
