"""``python tools/joint_ranges.py [--check]``: the per-joint motion ranges of the shipped clips,
written to ``torchhoi/data/joint_ranges.json`` (what :mod:`torchhoi.motion.naturalness` compares
motions with).

For every clip of ``torchhoi.data.CLIPS`` (read at its unit, the rest-pose frame 0 dropped where
the file has one, resampled to 120 fps by its spline fit): each non-root joint's angle from the
rest pose, angular speed and angular acceleration (:func:`~torchhoi.motion.naturalness.joint_motion`),
their 99th percentile over the clip's frames; per joint name, the largest of those over the
clips that have the joint (the most extreme captured clip's). Joints that never move in the data
(locked channels) get no range. ``--check``
compares a fresh computation with the shipped file instead of writing it (deterministic: same
numbers to 1e-9).
"""
from __future__ import annotations

import argparse
import json
import sys

import torch

import torchhoi
from torchhoi.data import CLIPS, path
from torchhoi.motion import SplineMotion
from torchhoi.motion.naturalness import _RANGES_FILE, QUANTITIES, joint_motion

FPS = 120.0
PERCENTILE = 0.99  # of a clip's frames: a captured clip's few glitches stay out of the range


def compute() -> dict:
    ranges: dict[str, dict[str, float]] = {}
    for name, scale in CLIPS.items():
        skeleton, clip = torchhoi.read_bvh(path(name), scale=scale, drop_first_frame="auto")
        motion = SplineMotion.fit(skeleton, clip)
        with torch.no_grad():
            stats = joint_motion(skeleton, motion(motion.times(FPS)), 1 / FPS)
        for k, joint in enumerate(stats["joints"]):
            for q in QUANTITIES:
                value = float(torch.quantile(stats[q][:, k], PERCENTILE))
                ranges.setdefault(joint, {})[q] = max(ranges.get(joint, {}).get(q, 0.0), value)
    joints = {j: {q: round(v[q], 9) for q in QUANTITIES} for j, v in sorted(ranges.items()) if v["angle"] > 1e-6}
    return {"about": f"per joint name: the largest over the shipped clips of the {PERCENTILE:.0%} percentile over a "
                     "clip's frames of the joint's angle from the rest pose (rad), angular speed (rad/s) and angular "
                     f"acceleration (rad/s^2), at {FPS:g} fps (tools/joint_ranges.py)", "clips": sorted(CLIPS),
            "joints": joints}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="compare with the shipped file instead of writing it")
    args = parser.parse_args(argv)
    fresh = compute()
    if args.check:
        shipped = json.loads(_RANGES_FILE.read_text())
        bad = [(j, q) for j, v in fresh["joints"].items() for q in QUANTITIES
               if abs(v[q] - shipped["joints"].get(j, {}).get(q, float("nan"))) > 1e-9 * max(1.0, abs(v[q]))
               or not shipped["joints"].get(j)]
        print("joint ranges match the shipped file" if not bad else f"differ: {bad[:10]}")
        return 1 if bad or set(shipped["joints"]) != set(fresh["joints"]) else 0
    _RANGES_FILE.write_text(json.dumps(fresh, indent=1) + "\n")
    print(f"wrote {_RANGES_FILE} ({len(fresh['joints'])} joints)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
