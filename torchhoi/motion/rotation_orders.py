"""Re-express joints in the Euler order that keeps their motion furthest from gimbal lock.

A joint whose middle Euler angle nears +-90 degrees is near gimbal lock: there its first and last
angles swing by up to 180 degrees over a few frames while the rotation barely moves, and no smooth
curve through the angles (a spline, a blend) follows the rotation. The DAZ conversions put the knee
bend (about X) in the middle of ZXY, so a kick with the knee bent past 90 degrees passes right
through it. Changing a joint's rotation order changes its three DOFs but not its rotation:
:func:`choose_rotation_orders` finds, per joint, the order whose middle angle stays furthest from
+-90 degrees over a clip, and :func:`reorder_rotations` returns the skeleton and clip in those
orders (forward kinematics unchanged to rounding; still a valid BVH pair for ``write_bvh``).
"""
from __future__ import annotations

import math

import torch

from ..bvh import Clip
from ..rotations import EULER_ORDERS, euler_to_matrix, matrix_to_euler
from ..skeleton import Skeleton
from .angles import euler_filter

__all__ = ["choose_rotation_orders", "reorder_rotations"]


def _rotation_slots(skeleton: Skeleton, j: int) -> list[int]:
    base = skeleton.dof_slices[skeleton.joint_names[j]].start
    return [base + k for k, c in enumerate(skeleton.channels[j]) if c.endswith("rotation")]


def _reorderable(skeleton: Skeleton, j: int) -> bool:
    slots = _rotation_slots(skeleton, j)
    order = skeleton.rotation_order(j)
    return len(slots) == 3 and len(set(order)) == 3 and bool(skeleton.editable[slots].all())


def choose_rotation_orders(skeleton: Skeleton, dofs: torch.Tensor, *, keep_margin_degrees: float = 30.0) -> dict[str, str]:
    """Per joint, the Euler order whose middle angle stays furthest from +-90 degrees over ``dofs``
    ``(F, n_dofs)``. Joints whose own order keeps at least ``keep_margin_degrees`` of margin, and
    joints with locked or fewer than three rotation channels, keep their order (and are left out)."""
    keep = math.radians(keep_margin_degrees)
    chosen: dict[str, str] = {}
    for j in range(skeleton.n_joints):
        if not _reorderable(skeleton, j):
            continue
        order = skeleton.rotation_order(j)
        R = euler_to_matrix(dofs[:, _rotation_slots(skeleton, j)].to(torch.float64), order)
        margins = {o: float((math.pi / 2 - matrix_to_euler(R, o)[:, 1].abs()).min()) for o in EULER_ORDERS}
        if margins[order] >= keep:
            continue
        best = max(EULER_ORDERS, key=lambda o: margins[o])
        if margins[best] > margins[order]:
            chosen[skeleton.joint_names[j]] = best
    return chosen


def reorder_rotations(skeleton: Skeleton, clip: Clip, orders: dict[str, str] | None = None) -> tuple[Skeleton, Clip]:
    """The same motion with the joints in ``orders`` (default: :func:`choose_rotation_orders`)
    re-expressed in their new Euler orders; other joints and all position channels are untouched.
    The new clip's angles are made continuous with :func:`~torchhoi.motion.angles.euler_filter`."""
    if orders is None:
        orders = choose_rotation_orders(skeleton, clip.dofs)
    channels = [list(ch) for ch in skeleton.channels]
    dofs = clip.dofs.clone()
    for name, order in orders.items():
        j = skeleton.joint_index(name)
        if order not in EULER_ORDERS:
            raise ValueError(f"order for {name!r} must be one of {EULER_ORDERS}, got {order!r}")
        if not _reorderable(skeleton, j):
            raise ValueError(f"joint {name!r} needs three distinct, editable rotation channels to be reordered")
        slots = _rotation_slots(skeleton, j)
        R = euler_to_matrix(clip.dofs[:, slots], skeleton.rotation_order(j))
        dofs[:, slots] = matrix_to_euler(R, order)
        base = skeleton.dof_slices[name].start
        letters = iter(order)
        for slot in slots:
            channels[j][slot - base] = f"{next(letters)}rotation"
    new = Skeleton(skeleton.joint_names, skeleton.parents.tolist(), skeleton.offsets, channels,
                   end_site_parents=skeleton.end_site_parents.tolist(), end_site_offsets=skeleton.end_site_offsets,
                   end_site_names=skeleton.end_site_names, editable=skeleton.editable,
                   source_scale=skeleton.source_scale)
    return new, Clip(euler_filter(new, dofs), clip.frame_time)
