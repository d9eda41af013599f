"""The ``python -m torchhoi`` command line.

``demo [SCENE ...] --out DIR`` edits the built-in scenes with their scripted sessions and writes
before/after GIFs, BVH, CSV and ``report.json``; ``render --list`` names the built-in scenes; ``render SCENE --out DIR [--time T] [--gif]`` writes
``DIR/SCENE.png`` (and ``DIR/SCENE.gif``) off-screen.

``info [CLIP ...] [--scale S] [--tree]`` describes BVH clips (shipped names or paths): skeleton,
DOF layout, rotation orders, frames and duration, units, and a few sanity numbers in metres (hip
height, floor, how far the root travels). With no clip it describes every shipped clip.

``demo`` and ``render`` run torch on one intra-op thread unless ``OMP_NUM_THREADS`` is set (their
tensors are small: a second thread slows the sessions 1.6-3.5x on two cores).
"""
from __future__ import annotations

import argparse
import os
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
    skeleton, clip = read_bvh(path, scale=scale)
    frames = skeleton.forward_kinematics(clip.dofs)
    unit = "m" if scale is not None else "file units"
    orders: dict[str, int] = {}
    for j in range(skeleton.n_joints):
        order = skeleton.rotation_order(j) or "-"
        orders[order] = orders.get(order, 0) + 1
    motion = frames.positions[1:] if clip.synthetic_first_frame else frames.positions
    root = motion[:, 0]
    lines = [
        f"{path.name}",
        f"  skeleton   {skeleton.n_joints} joints, {skeleton.n_end_sites} end sites, root {skeleton.joint_names[0]!r}",
        "  rotation   orders per joint: " + ", ".join(f"{o} x{n}" for o, n in sorted(orders.items())),
        f"  DOFs       {skeleton.n_dofs} channels, {int(skeleton.editable.sum())} editable "
        f"({skeleton.n_dofs - int(skeleton.editable.sum())} constant over the motion are locked)",
        f"  frames     {clip.n_frames} at {clip.fps:.4g} fps = {clip.duration:.3f} s "
        + ("(frame 0 is a synthetic rest pose: left out of the locks and the numbers below)"
           if clip.synthetic_first_frame else "(no synthetic rest pose in frame 0)"),
        f"  units      {'%.6g m per file unit' % scale if scale is not None else 'file units (pass --scale)'}",
        f"  hips       height {root[:, 1].median():.3f} {unit} (median over the motion's frames)",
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


def render(args) -> int:
    """``render --list`` or ``render SCENE --out DIR [--time T] [--gif]``: off-screen PNG (and GIF)."""
    from .scenes import SCENES

    if args.list or not args.scene:
        for name, entry in SCENES.items():
            print(f"{name:10s} {entry.about} ({entry.horizon:g} s)")
        return 0 if args.list else 2
    if args.scene not in SCENES:
        print(f"error: no built-in scene {args.scene!r}; try: {', '.join(SCENES)}")
        return 2
    from .edit import Editor
    from .viz import Viewer, export_movie, render_png

    build, horizon = SCENES[args.scene].build, SCENES[args.scene].horizon
    args.out.mkdir(parents=True, exist_ok=True)
    viewer = Viewer(Editor(build(), horizon), off_screen=True, interactive=False,
                    window_size=(args.width, args.height))
    try:
        t = horizon * 0.7 if args.time is None else args.time
        png = args.out / f"{args.scene}.png"
        render_png(viewer, png, t)
        print(f"wrote {png} (t = {t:.3f} s)")
        if args.gif:
            gif = args.out / f"{args.scene}.gif"
            n = export_movie(viewer, gif, fps=args.fps)
            print(f"wrote {gif} ({n} frames at {args.fps:g} fps)")
    finally:
        viewer.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m torchhoi", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    info = sub.add_parser("info", help="describe BVH clips (default: every shipped clip)")
    info.add_argument("clips", nargs="*", help=f"paths or shipped names ({', '.join(data.names())})")
    info.add_argument("--scale", type=float, default=None, help="metres per file length unit")
    info.add_argument("--tree", action="store_true", help="print the joint tree with channels")
    demo = sub.add_parser("demo", help="edit the built-in scenes with their scripted sessions, render before/after")
    demo.add_argument("scenes", nargs="*", help="scene names (default: all; see render --list)")
    demo.add_argument("--out", type=Path, default=Path("out"), help="output folder")
    demo.add_argument("--no-video", action="store_true", help="skip the movies")
    demo.add_argument("--no-natural", action="store_true",
                      help="skip the second run of each session with a person kept inside the data")
    demo.add_argument("--prior", action="store_true",
                      help="also run each session with a person through the shipped pose prior, kept inside the "
                           "data (prior.mp4; the juggling session ~8 minutes)")
    demo.add_argument("--fps", type=float, default=30.0, help="movie frame rate")
    demo.add_argument("--size", default="1280x720", help="movie size, WIDTHxHEIGHT pixels")
    rend = sub.add_parser("render", help="render a built-in scene off-screen to PNG (and GIF)")
    rend.add_argument("scene", nargs="?", help="built-in scene name (see --list)")
    rend.add_argument("--list", action="store_true", help="name the built-in scenes")
    rend.add_argument("--out", type=Path, default=Path("out"), help="output folder")
    rend.add_argument("--time", type=float, default=None, help="time of the PNG (s)")
    rend.add_argument("--gif", action="store_true", help="also write the whole clip as a GIF")
    rend.add_argument("--fps", type=float, default=15.0, help="GIF frame rate")
    rend.add_argument("--width", type=int, default=640)
    rend.add_argument("--height", type=int, default=480)
    args = parser.parse_args(argv)

    if args.command in ("demo", "render") and "OMP_NUM_THREADS" not in os.environ:
        # one intra-op thread unless asked otherwise: an edit step's tensors are small and a second
        # thread costs more than it gives (the juggling session's step median 68-78 against 121-149
        # ms with two on two cores; soccer's session through the prior 45 against 158 s)
        torch.set_num_threads(1)
    if args.command == "render":
        return render(args)
    if args.command == "demo":
        from .demo import run_demo

        try:
            width, height = (int(v) for v in args.size.lower().split("x"))
        except ValueError:
            print(f"error: --size must be WIDTHxHEIGHT, got {args.size!r}")
            return 2
        try:
            report = run_demo(args.scenes, args.out, video=not args.no_video, fps=args.fps, width=width,
                              height=height, natural=not args.no_natural,
                              prior=args.prior)
        except KeyError as exc:
            print(f"error: {exc.args[0]}")
            return 2
        for name, r in report["scenes"].items():
            print(f"{name}: {r['edit_steps']} edit steps ({r['accepted_steps']} accepted, median "
                  f"{r['step_ms_median']:.0f} ms), {r['n_contacts']} contacts, {r['n_controls']} controls, "
                  f"max residual {r['max_residual']:.2e}")
            for key, label in (("natural", "kept inside the data"), ("prior", "through the prior, kept inside")):
                if key in r:
                    n = r[key]
                    print(f"  {label}: {n['status']}; naturalness {n['naturalness']:.3f} (spline "
                          f"{n['naturalness_spline']:.3f}, input {n['naturalness_input']:.3f}, data "
                          f"{n['data_range']:g}), largest joint change {n['max_joint_change_deg']:.1f} deg (spline "
                          f"{n['max_joint_change_deg_spline']:.1f}), residual {n['max_residual']:.1e}")
        print(f"wrote {report['report']} and {report['index']}")
        return 0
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
