"""Continuity of Euler-angle channels before they are splined, blended or differentiated.

Converters write each frame's Euler angles independently, in ``(-180, 180]`` degrees, so a
channel can jump by 360 degrees (a wrap) and a joint whose middle angle passes +-90 degrees flips
to the other equivalent triple: for intrinsic Tait-Bryan angles ``(a, b, c)`` and
``(a + pi, pi - b, c + pi)`` are the same rotation (``R_i(pi) R_j(pi - b) R_k(pi) = R_j(b)``).
Both are real jumps in the numbers and none in the motion; a spline through them is wrong by
metres. :func:`euler_filter` picks, frame by frame, the triple and the 2*pi multiples closest to the
previous frame, so every channel is continuous and forward kinematics is unchanged.
"""
from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

from ..skeleton import Skeleton

__all__ = ["unwrap_angles", "euler_filter", "match_branches"]

_TWO_PI = 2 * math.pi


def unwrap_angles(dofs: Tensor, is_rotation: Tensor) -> Tensor:
    """Remove 2*pi jumps between consecutive frames of the rotation DOFs of ``dofs`` ``(F, n_dofs)``."""
    d = dofs[1:] - dofs[:-1]
    wrapped = torch.remainder(d + math.pi, _TWO_PI) - math.pi
    correction = torch.cumsum(torch.where(is_rotation, wrapped - d, torch.zeros_like(d)), dim=0)
    return dofs + torch.cat([torch.zeros_like(dofs[:1]), correction], dim=0)


def _nearest(x: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """``x`` plus the multiple of 2*pi that brings it closest to ``reference``."""
    return x - _TWO_PI * np.round((x - reference) / _TWO_PI)


def euler_filter(skeleton: Skeleton, dofs: Tensor) -> Tensor:
    """Continuous Euler channels for a clip ``(F, n_dofs)``: wraps removed on every rotation
    channel, and Tait-Bryan flips undone on joints with three distinct rotation axes. Forward
    kinematics of the result equals that of the input (to rounding)."""
    out = unwrap_angles(dofs.detach().to(torch.float64), skeleton.is_rotation_dof.cpu()).numpy().copy()
    triples = []
    for j, channels in enumerate(skeleton.channels):
        base = skeleton.dof_slices[skeleton.joint_names[j]].start
        rot = [base + k for k, c in enumerate(channels) if c.endswith("rotation")]
        if len(rot) == 3 and len({channels[k - base][0] for k in rot}) == 3:
            triples.append(rot)
    if triples and out.shape[0] > 1:
        idx = np.array(triples)  # (T, 3)
        a = out[:, idx]  # (F, T, 3)
        flip = np.array([math.pi, math.pi, math.pi])  # (a, b, c) -> (a + pi, pi - b, c + pi)
        sign = np.array([1.0, -1.0, 1.0])
        previous = a[0]
        for f in range(1, a.shape[0]):
            same = _nearest(a[f], previous)
            other = _nearest(flip + sign * a[f], previous)
            use_other = (np.abs(other - previous).sum(-1) < np.abs(same - previous).sum(-1))[:, None]
            a[f] = np.where(use_other, other, same)
            previous = a[f]
        out[:, idx] = a
    return torch.from_numpy(out).to(dofs.dtype)


def match_branches(skeleton: Skeleton, dofs: Tensor, frame: int, reference: Tensor) -> Tensor:
    """Express a clip ``(F, n_dofs)`` on the Euler branches closest to a reference pose
    ``(n_dofs,)`` at ``frame``: per Tait-Bryan joint the triple or its flip, per rotation channel a
    multiple of 2*pi, each applied to every frame alike (so the clip stays continuous and its
    poses unchanged). Needed before blending two clips, whose converters may have chosen
    different but equivalent angles."""
    out = dofs.detach().to(torch.float64).numpy().copy()
    ref = reference.detach().to(torch.float64).numpy()
    for j, channels in enumerate(skeleton.channels):
        base = skeleton.dof_slices[skeleton.joint_names[j]].start
        rot = [base + k for k, c in enumerate(channels) if c.endswith("rotation")]
        if len(rot) == 3 and len({channels[k - base][0] for k in rot}) == 3:
            a = out[:, rot]
            flipped = np.array([math.pi, math.pi, math.pi]) + np.array([1.0, -1.0, 1.0]) * a
            shift_a = _nearest(a[frame], ref[rot]) - a[frame]
            shift_f = _nearest(flipped[frame], ref[rot]) - flipped[frame]
            if np.abs(flipped[frame] + shift_f - ref[rot]).sum() < np.abs(a[frame] + shift_a - ref[rot]).sum():
                out[:, rot] = flipped + shift_f
            else:
                out[:, rot] = a + shift_a
        else:
            for k in rot:
                out[:, k] += _nearest(out[frame, k], ref[k]) - out[frame, k]
    return torch.from_numpy(out).to(dofs.dtype)
