"""Write Biovision Hierarchy (BVH) files: the skeleton's hierarchy and a clip's frames, every value
with full float64 precision (``repr``), so that :func:`torchhoi.bvh.read_bvh` of the written file
gives back the same numbers. Degrees and file units as :mod:`torchhoi.bvh` reads them."""
from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

import torch

if TYPE_CHECKING:
    from .bvh import Clip
    from .skeleton import Skeleton

__all__ = ["format_bvh", "write_bvh"]


def _fmt(x: float) -> str:
    # repr is the shortest text that reads back to the same float64: lossless round trips.
    return repr(float(x))


def format_bvh(skeleton: Skeleton, clip: Clip, *, scale: float | None = None) -> str:
    """BVH text for ``skeleton`` and ``clip``; see :func:`write_bvh`."""
    scale = skeleton.source_scale if scale is None else float(scale)
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a positive finite number, got {scale!r}")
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

    out = ["HIERARCHY"]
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


def write_bvh(path: str | os.PathLike, skeleton: Skeleton, clip: Clip, *, scale: float | None = None) -> None:
    """Write ``skeleton`` and ``clip`` as a BVH file, atomically (temporary file, then rename).

    Args:
        scale: library units per file unit, as in :func:`read_bvh`; default: the scale the
            skeleton was read with (``skeleton.source_scale``), so read -> write -> read
            reproduces the file's values. Values are written with full float64 precision.
    """
    text = format_bvh(skeleton, clip, scale=scale)
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
