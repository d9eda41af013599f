"""A network's rotations as quaternions or 6-D vectors, turned into a skeleton's Euler DOFs.

Learned priors rarely emit Euler angles (they wrap at +-pi and lock at gimbal poles); they emit a
unit quaternion ``(w, x, y, z)`` or the 6-D representation (the rotation matrix's first two
columns, Zhou et al., "On the Continuity of Rotation Representations", CVPR 2019), made a
rotation by Gram-Schmidt::

    b1 = a1 / |a1|,   b2 = (a2 - (b1 . a2) b1) / |...|,   b3 = b1 x b2,   R = [b1 b2 b3]

:class:`RotationLayout` says where each joint's numbers sit in a network's output and turns the
output into the skeleton's DOF vector: per joint in skeleton order its position channels (as
DOFs, in channel order), then, for a joint with rotation channels, 4 or 6 numbers, converted with
:func:`~torchhoi.rotations.matrix_to_euler` in the joint's own rotation order. Every rotating
joint needs all three rotation channels (a hinge cannot take an arbitrary rotation).
Differentiable (``jacrev``, ``vmap``); no in-place writes.
"""
from __future__ import annotations

import torch
from torch import Tensor

from ..rotations import matrix_to_euler, quat_to_matrix
from ..skeleton import Skeleton

__all__ = ["RotationLayout", "six_d_to_matrix"]

_SIZES = {"quaternion": 4, "6d": 6}


def six_d_to_matrix(x: Tensor) -> Tensor:
    """Rotation matrices ``(..., 3, 3)`` of 6-D vectors ``(..., 6)`` (two columns, Gram-Schmidt)."""
    a1, a2 = x[..., :3], x[..., 3:]
    b1 = a1 / a1.norm(dim=-1, keepdim=True)
    b2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = b2 / b2.norm(dim=-1, keepdim=True)
    return torch.stack([b1, b2, torch.linalg.cross(b1, b2, dim=-1)], dim=-1)


class RotationLayout:
    """Where a network's ``kind`` (``"quaternion"`` or ``"6d"``) outputs for ``skeleton`` sit, and
    their conversion to DOFs (see the module docstring); :attr:`size` is the output's length.

    >>> import torchhoi
    >>> skeleton, _ = torchhoi.read_bvh(torchhoi.data.path("cmu_02_02_walk.bvh"), scale=torchhoi.CMU_UNIT)
    >>> RotationLayout(skeleton, "6d").size          # 3 root positions + 6 for each of 31 rotating joints
    189
    """

    def __init__(self, skeleton: Skeleton, kind: str) -> None:
        if kind not in _SIZES:
            raise ValueError(f"rotations must be 'euler', 'quaternion' or '6d', got {kind!r}")
        self.kind, width = kind, _SIZES[kind]
        positions_out, positions_dof = [], []
        by_order: dict[str, tuple[list[int], list[list[int]]]] = {}  # order -> (output starts, DOF triples)
        at = 0
        for j, name in enumerate(skeleton.joint_names):
            start = skeleton.dof_slices[name].start
            rot = [k for k, c in enumerate(skeleton.channels[j]) if c.endswith("rotation")]
            for k, c in enumerate(skeleton.channels[j]):
                if c.endswith("position"):
                    positions_out.append(at)
                    positions_dof.append(start + k)
                    at += 1
            if rot:
                if len(rot) != 3:
                    raise ValueError(f"joint {name!r} has {len(rot)} rotation channels: a {kind} output needs all "
                                     "three on every rotating joint")
                starts, dofs = by_order.setdefault(skeleton.rotation_order(j), ([], []))
                starts.append(at)
                dofs.append([start + k for k in rot])
                at += width
        self.size, self.n_dofs, self._width = at, skeleton.n_dofs, width
        self._positions = torch.tensor(positions_out, dtype=torch.long)
        self._orders = [(order, torch.tensor(s, dtype=torch.long)[:, None] + torch.arange(width), d)
                        for order, (s, d) in by_order.items()]
        placed = positions_dof + [i for _, _, d in self._orders for triple in d for i in triple]
        self._inverse = torch.argsort(torch.tensor(placed, dtype=torch.long))  # concatenation -> DOF order
        if len(placed) != skeleton.n_dofs:
            raise ValueError("every DOF must be a position or a rotation channel")

    def __call__(self, out: Tensor) -> Tensor:
        """DOFs ``(..., n_dofs)`` of a network output ``(..., size)``."""
        if out.shape[-1] != self.size:
            raise ValueError(f"a {self.kind} output for this skeleton has {self.size} numbers, got {out.shape[-1]}")
        to_matrix = quat_to_matrix if self.kind == "quaternion" else six_d_to_matrix
        parts = [out[..., self._positions]]
        for order, index, _ in self._orders:
            angles = matrix_to_euler(to_matrix(out[..., index]), order)  # (..., joints, 3)
            parts.append(angles.reshape(*angles.shape[:-2], -1))
        return torch.cat(parts, -1)[..., self._inverse]
