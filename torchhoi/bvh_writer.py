"""Write Biovision Hierarchy (BVH) files: the skeleton's hierarchy and a clip's frames, every value
with full float64 precision (``repr``), so that :func:`torchhoi.bvh.read_bvh` of the written file
gives back the same numbers. Degrees and file units as :mod:`torchhoi.bvh` reads them.

Options for other tools: ``units=`` writes lengths in one named unit (from metres) and says so in a
comment line under ``HIERARCHY`` (``# ...``: torchhoi's and Blender's readers skip it);
``rotation_order=`` re-expresses every joint's rotation in one Euler order (readers that assume one
order per file then read it right): each joint's rotation ``R`` (the product of its rotation
channels in file order) is written as the three angles of ``R`` in that order, joints with fewer
than three rotation channels gaining constant-0 ones, so forward kinematics is unchanged (to ~1e-12).
"""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import torch

from ._files import atomic_write
from .rotations import EULER_ORDERS, axis_angle_to_matrix, matrix_to_euler
from .units import metres_per

if TYPE_CHECKING:
    from .bvh import Clip
    from .skeleton import Skeleton

__all__ = ["format_bvh", "single_rotation_order", "write_bvh"]


def single_rotation_order(skeleton: Skeleton, clip: Clip, order: str) -> tuple[Skeleton, Clip]:
    """``skeleton`` and ``clip`` with every joint's rotation channels in the Euler ``order`` (e.g.
    ``"ZXY"``), after its position channels; the same poses (see the module docstring). Angles
    are made continuous over the clip (wraps and Tait-Bryan flips undone)."""
    from .bvh import Clip as _Clip
    from .motion.angles import euler_filter
    from .skeleton import Skeleton as _Skeleton
    order = order.upper()
    if order not in EULER_ORDERS:
        raise ValueError(f"rotation_order must be one of {', '.join(EULER_ORDERS)}, got {order!r}")
    dofs = clip.dofs.detach().to(torch.float64)
    columns, channels, editable = [], [], []
    for j, name in enumerate(skeleton.joint_names):
        base = skeleton.dof_slices[name].start
        chans = list(skeleton.channels[j])
        positions = [k for k, c in enumerate(chans) if c.endswith("position")]
        rotations = [k for k, c in enumerate(chans) if c.endswith("rotation")]
        columns += [dofs[:, base + k] for k in positions]
        editable += [bool(skeleton.editable[base + k]) for k in positions]
        new = [chans[k] for k in positions]
        if rotations:
            R = torch.eye(3, dtype=torch.float64).expand(dofs.shape[0], 3, 3)
            for k in rotations:
                R = R @ axis_angle_to_matrix("XYZ".index(chans[k][0]), dofs[:, base + k])
            angles = matrix_to_euler(R, order)
            columns += list(angles.unbind(-1))
            free = any(bool(skeleton.editable[base + k]) for k in rotations)
            editable += [free] * 3
            new += [f"{axis}rotation" for axis in order]
        channels.append(new)
    out = _Skeleton(skeleton.joint_names, skeleton.parents.tolist(), skeleton.offsets, channels,
                    end_site_parents=skeleton.end_site_parents.tolist(), end_site_offsets=skeleton.end_site_offsets,
                    end_site_names=skeleton.end_site_names, editable=torch.tensor(editable, dtype=torch.bool),
                    source_scale=skeleton.source_scale)
    values = torch.stack(columns, -1) if columns else dofs[:, :0]
    return out, _Clip(euler_filter(out, values), clip.frame_time, clip.synthetic_first_frame)


def _fmt(x: float) -> str:
    # repr is the shortest text that reads back to the same float64: lossless round trips.
    return repr(float(x))


def format_bvh(skeleton: Skeleton, clip: Clip, *, scale: float | None = None, units: str | None = None,
               rotation_order: str | None = None, notes: Sequence[str] = ()) -> str:
    """BVH text for ``skeleton`` and ``clip``; see :func:`write_bvh`."""
    if units is not None:
        if scale is not None:
            raise ValueError("give units or scale, not both")
        scale = metres_per(units)
        notes = [f"lengths in {units} (1 unit = {scale:g} m)", *notes]
    scale = skeleton.source_scale if scale is None else float(scale)
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a positive finite number, got {scale!r}")
    if rotation_order is not None:
        skeleton, clip = single_rotation_order(skeleton, clip, rotation_order)
        notes = [*notes, f"every joint's rotation channels in the order {rotation_order.upper()}"]
    if clip.dofs.dim() != 2 or clip.dofs.shape[-1] != skeleton.n_dofs:
        raise ValueError(f"clip.dofs must have shape (frames, {skeleton.n_dofs}), got {tuple(clip.dofs.shape)}")
    offsets = (skeleton.offsets.detach().cpu().double() / scale).tolist()
    site_offsets = (skeleton.end_site_offsets.detach().cpu().double() / scale).tolist()
    site_parents = skeleton.end_site_parents.tolist()
    parents = skeleton.parents.tolist()
    children: dict[int, list[int]] = {j: [] for j in range(-1, skeleton.n_joints)}
    for j, p in enumerate(parents):
        children[p].append(j)

    sites_of: dict[int, list[int]] = {j: [] for j in range(skeleton.n_joints)}
    for s, p in enumerate(site_parents):
        sites_of[p].append(s)

    out = ["HIERARCHY"] + [f"# torchhoi: {note}" for note in notes]
    # Depth-first with an explicit stack (no recursion limit); ("close", depth) entries emit "}".
    stack: list[tuple[str, int, int]] = [("open", r, 0) for r in reversed(children[-1])]
    while stack:
        action, j, depth = stack.pop()
        pad = "\t" * depth
        if action == "close":
            out.append(f"{pad}}}")
            continue
        out.append(f"{pad}{'ROOT' if parents[j] < 0 else 'JOINT'} {skeleton.joint_names[j]}")
        out.append(f"{pad}{{")
        out.append(f"{pad}\tOFFSET {' '.join(_fmt(v) for v in offsets[j])}")
        ch = skeleton.channels[j]
        out.append(f"{pad}\tCHANNELS {len(ch)}{''.join(' ' + c for c in ch)}")
        for s in sites_of[j]:
            out.extend([f"{pad}\tEnd Site", f"{pad}\t{{",
                        f"{pad}\t\tOFFSET {' '.join(_fmt(v) for v in site_offsets[s])}", f"{pad}\t}}"])
        stack.append(("close", j, depth))
        stack.extend(("open", c, depth + 1) for c in reversed(children[j]))
    dofs = clip.dofs.detach().cpu().double()
    file_values = torch.where(skeleton.is_rotation_dof.cpu(), torch.rad2deg(dofs), dofs / scale)
    out += ["MOTION", f"Frames: {clip.n_frames}", f"Frame Time: {_fmt(clip.frame_time)}"]
    out += [" ".join(map(_fmt, row)) for row in file_values.tolist()]
    return "\n".join(out) + "\n"


def write_bvh(path: str | os.PathLike, skeleton: Skeleton, clip: Clip, *, scale: float | None = None,
              units: str | None = None, rotation_order: str | None = None, notes: Sequence[str] = ()) -> None:
    """Write ``skeleton`` and ``clip`` as a BVH file, atomically (temporary file, then rename; the
    file gets the permissions of a plain ``open``: ``0644`` under the usual umask).

    Args:
        scale: library units per file unit, as in :func:`read_bvh`; default: the scale the
            skeleton was read with (``skeleton.source_scale``), so read -> write -> read
            reproduces the file's values. Values are written with full float64 precision.
        units: instead of ``scale``, the file's length unit by name (``"m"``, ``"cm"``, ``"mm"``,
            ``"in"``; the skeleton in metres), stated in a comment line of the header.
        rotation_order: write every joint's rotation in this Euler order (e.g. ``"ZXY"``).
        notes: more comment lines for the header (``# torchhoi: <note>``).

    >>> import torchhoi, tempfile, pathlib
    >>> skeleton, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_02_02_walk.bvh"), scale=torchhoi.CMU_UNIT)
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "walk.bvh"
    >>> write_bvh(path, skeleton, clip.trimmed(0, 3), units="cm", rotation_order="ZXY")
    >>> path.read_text().splitlines()[1]
    '# torchhoi: lengths in cm (1 unit = 0.01 m)'
    """
    text = format_bvh(skeleton, clip, scale=scale, units=units, rotation_order=rotation_order, notes=notes)

    def write(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)

    atomic_write(Path(path), write)
