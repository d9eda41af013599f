"""A ball caught by a hand (a collider's first point) and held until its release.

At the catch the ball's offset in the hand's frame is fixed, ``o = R_c^T (x - p_c)`` (hand
position ``p``, rotation ``R``); while held it rides on the hand and leaves with the hand's
velocity at the release (Jain & Liu section 5)::

    x = p + R o,      v = v_p + w x (R o)

(``v_p``, ``w``: the hand's linear and angular velocity, world frame). Grasps held from the
start use the same map with their ``offset`` parameter.
"""
from __future__ import annotations

from .arrays import cross

__all__ = ["catch_offset", "held_position", "held_state"]


def catch_offset(p, R, x):
    """``R^T (x - p)``: the ball centre ``x`` ``(..., 3)`` in the hand's frame ``(p, R)``."""
    return (R.swapaxes(-1, -2) @ (x - p)[..., None])[..., 0]


def held_position(p, R, offset):
    """``p + R o``: where a ball held at ``offset`` by a hand at ``(p, R)`` is."""
    return p + (R @ offset[..., None])[..., 0]


def held_state(p, R, v, w, offset):
    """Position and velocity of a ball held at ``offset`` by a hand at ``(p, R)`` moving at ``(v, w)``."""
    arm = (R @ offset[..., None])[..., 0]
    return p + arm, v + cross(w, arm)
