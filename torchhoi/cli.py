"""The ``python -m torchhoi`` command line.

``info [CLIP ...] [--scale S] [--tree]`` describes BVH clips (shipped names or paths): skeleton,
DOF layout, rotation orders, frames and duration, units, and a few sanity numbers in metres (hip
height, floor, how far the root travels). With no clip it describes every shipped clip.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import torch

from . import data
from .bvh import BVHError, read_bvh


def _resolve(clip: str, scale: float | None) -> tuple[Path, float | None]:
    if clip in data.CLIPS:
        return data.path(clip), data.CLIPS[clip] if scale is None else scale
    return Path(clip), scale


def describe_clip(path: Path, scale: float | None, tree: bool = False) -> str:
    """A human-readable summary of one BVH file (``scale`` metres per file unit, or unknown)."""
    skeleton, clip = read_bvh(path, scale=1.0 if scale is None else scale)
    frames = skeleton.forward_kinematics(clip.dofs)
    unit = "m" if scale is not None else "file units"
    orders: dict[str, int] = {}
    for j in range(skeleton.n_joints):
        order = skeleton.rotation_order(j) or "-"
        orders[order] = orders.get(order, 0) + 1
    motion = frames.positions[1:] if clip.n_frames > 1 else frames.positions
    root = motion[:, 0]
    lines = [
        f"{path.name}",
        f"  skeleton   {skeleton.n_joints} joints, {skeleton.n_end_sites} end sites, root {skeleton.joint_names[0]!r}",
        f"  rotation   orders per joint: " + ", ".join(f"{o} x{n}" for o, n in sorted(orders.items())),
        f"  DOFs       {skeleton.n_dofs} channels, {int(skeleton.editable.sum())} editable "
        f"({skeleton.n_dofs - int(skeleton.editable.sum())} constant after frame 0 are locked)",
        f"  frames     {clip.n_frames} at {clip.fps:.4g} fps = {clip.duration:.3f} s "
        f"(frame 0 is a converter T-pose in cgspeed files)",
        f"  units      {'%.6g m per file unit' % scale if scale is not None else 'file units (pass --scale)'}",
        f"  hips       height {root[:, 1].median():.3f} {unit} (median over frames 1..)",
        f"  floor      lowest joint {motion[..., 1].min():.3f} {unit}; "
        f"root travels {torch.linalg.vector_norm(root[-1] - root[0]):.3f} {unit}",
    ]
    if tree:
        depth = []
        for j, p in enumerate(skeleton.parents.tolist()):
            depth.append(0 if p < 0 else depth[p] + 1)
            ch = " ".join(skeleton.channels[j])
            lines.append(f"    {'  ' * depth[-1]}{skeleton.joint_names[j]}  [{ch}]")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m torchhoi", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    info = sub.add_parser("info", help="describe BVH clips (default: every shipped clip)")
    info.add_argument("clips", nargs="*", help=f"paths or shipped names ({', '.join(data.names())})")
    info.add_argument("--scale", type=float, default=None, help="metres per file length unit")
    info.add_argument("--tree", action="store_true", help="print the joint tree with channels")
    args = parser.parse_args(argv)

    if args.command == "info":
        status = 0
        for name in args.clips or data.names():
            path, scale = _resolve(name, args.scale)
            try:
                print(describe_clip(path, scale, tree=args.tree))
            except (BVHError, OSError) as exc:
                print(f"error: {exc}")
                status = 1
        return status
    return 2
