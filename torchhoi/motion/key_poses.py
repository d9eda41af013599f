"""Author a crude motion from a handful of key poses (the paper's input need not be precise).

A key pose gives values to some DOFs at a time, e.g. ``{"RightArm.Zrotation": -70,
"RightForeArm.Xrotation": 40}`` (angles in degrees unless ``degrees=False``; lengths in the
skeleton's units); every DOF a key does not mention keeps the ``base`` pose (a clip frame, or
zeros). Between keys each DOF follows a monotone cubic (PCHIP: no overshoot past the key values),
``periodic=True`` closes the loop for cyclic motions (juggling), and the result is sampled and
fitted by :meth:`SplineMotion.fit`, so it is a motion model like any captured one.
"""
from __future__ import annotations

import math
from typing import Mapping, Sequence

import torch
from torch import Tensor

from ..bvh import Clip
from ..skeleton import Skeleton
from .spline import SplineMotion

__all__ = ["key_pose_motion", "key_pose_clip"]


def key_pose_clip(skeleton: Skeleton, keys: Sequence[tuple[float, Mapping[str, float]]], *,
                  base: Tensor | None = None, fps: float = 120.0, degrees: bool = True,
                  periodic: bool = False) -> Clip:
    """The sampled clip through ``keys`` ``[(time, {dof_name: value}), ...]`` (times increasing)."""
    if len(keys) < 2:
        raise ValueError("need at least two key poses")
    times = [float(t) for t, _ in keys]
    if any(b <= a for a, b in zip(times, times[1:])):
        raise ValueError(f"key times must increase strictly, got {times}")
    pose = torch.zeros(skeleton.n_dofs, dtype=torch.float64) if base is None else \
        torch.as_tensor(base, dtype=torch.float64).clone()
    if pose.shape != (skeleton.n_dofs,):
        raise ValueError(f"base pose must have shape ({skeleton.n_dofs},), got {tuple(pose.shape)}")
    values = pose.expand(len(keys), -1).clone()
    for k, (_, setting) in enumerate(keys):
        for name, value in setting.items():
            if name not in skeleton.dof_names:
                raise KeyError(f"no DOF {name!r}; DOFs look like {skeleton.dof_names[3]!r}")
            i = skeleton.dof_names.index(name)
            v = float(value)
            if not math.isfinite(v):
                raise ValueError(f"key value for {name!r} at t = {times[k]} is not finite")
            values[k, i] = math.radians(v) if degrees and skeleton.is_rotation_dof[i] else v
    # A DOF mentioned in some keys but not others holds its last given value (not the base).
    for i in range(skeleton.n_dofs):
        named = [k for k, (_, setting) in enumerate(keys) if skeleton.dof_names[i] in setting]
        for k in range(len(keys)):
            if named and k not in named:
                earlier = [j for j in named if j < k]
                values[k, i] = values[earlier[-1] if earlier else named[0], i]
    if periodic:
        values[-1] = values[0]
    n = int(round((times[-1] - times[0]) * fps)) + 1
    t = times[0] + torch.arange(n, dtype=torch.float64) / fps
    dofs = torch.stack([_pchip(torch.tensor(times, dtype=torch.float64), values[:, i], t, periodic)
                        for i in range(skeleton.n_dofs)], dim=-1)
    return Clip(dofs, 1.0 / fps)


def _pchip(x: Tensor, y: Tensor, t: Tensor, periodic: bool) -> Tensor:
    """Monotone piecewise cubic through ``(x, y)`` at ``t`` (flat or periodic end slopes)."""
    h = x[1:] - x[:-1]
    d = (y[1:] - y[:-1]) / h
    m = torch.zeros_like(y)
    for k in range(1, len(y) - 1):
        if d[k - 1] * d[k] > 0:
            w1, w2 = 2 * h[k] + h[k - 1], h[k] + 2 * h[k - 1]
            m[k] = (w1 + w2) / (w1 / d[k - 1] + w2 / d[k])
    if periodic and len(y) > 2 and d[0] * d[-1] > 0:
        w1, w2 = 2 * h[0] + h[-1], h[0] + 2 * h[-1]
        m[0] = m[-1] = (w1 + w2) / (w1 / d[-1] + w2 / d[0])
    k = ((t[:, None] >= x[1:-1]).sum(-1)).clamp(0, len(h) - 1)
    s = ((t - x[k]) / h[k]).clamp(0, 1)
    s2, s3 = s * s, s * s * s
    return ((2 * s3 - 3 * s2 + 1) * y[k] + (s3 - 2 * s2 + s) * h[k] * m[k] + (-2 * s3 + 3 * s2) * y[k + 1]
            + (s3 - s2) * h[k] * m[k + 1])


def key_pose_motion(skeleton: Skeleton, keys: Sequence[tuple[float, Mapping[str, float]]], *,
                    base: Tensor | None = None, knot_spacing: int = 12, fps: float = 120.0,
                    degrees: bool = True, periodic: bool = False, repeat: int = 1) -> SplineMotion:
    """A :class:`SplineMotion` through the key poses (see the module docstring); ``repeat``
    loops a periodic key cycle that many times."""
    if repeat < 1:
        raise ValueError(f"repeat must be >= 1, got {repeat}")
    if repeat > 1:
        if not periodic:
            raise ValueError("repeat needs periodic=True (the cycle must close)")
        period = float(keys[-1][0]) - float(keys[0][0])
        keys = [(t + r * period, pose) for r in range(repeat) for t, pose in (keys if r == 0 else keys[1:])]
    clip = key_pose_clip(skeleton, keys, base=base, fps=fps, degrees=degrees, periodic=periodic)
    motion = SplineMotion.fit(skeleton, clip, knot_spacing, unwrap=False)
    motion.start_time = float(keys[0][0])
    return motion
