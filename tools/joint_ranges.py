"""``python tools/joint_ranges.py [--check]``: the per-joint motion ranges of the shipped clips,
written to ``torchhoi/data/joint_ranges.json`` (what :mod:`torchhoi.motion.naturalness` compares
motions with).

For every clip of ``torchhoi.data.CLIPS`` (read at its unit, the rest-pose frame 0 dropped where
the file has one, resampled to 120 fps by its spline fit): each non-root joint's angle from the
rest pose, angular speed and angular acceleration (:func:`~torchhoi.motion.naturalness.joint_motion`),
their 99th percentile over the clip's frames; per joint name, the largest of those over the
clips that have the joint (the most extreme captured clip's), each clip counted with its mirror
image too (a left-handed pitch: :func:`mirrored`), the DAZ-rig kicks' bones for speed and
acceleration under the CMU names of the same bones (:func:`same_bones`). Joints that never move
in the data (locked channels) get no range. ``--check``
compares a fresh computation with the shipped file instead of writing it (deterministic: same
numbers to 1e-9).
"""
from __future__ import annotations

import argparse
import json
import math
import sys

import torch

import torchhoi
from torchhoi.data import CLIPS, path
from torchhoi.motion import SplineMotion
from torchhoi.motion.naturalness import _RANGES_FILE, QUANTITIES, joint_motion

FPS = 120.0
PERCENTILE = 0.99  # of a clip's frames: a captured clip's few glitches stay out of the range
#: the DAZ-rig kicks' bones under the CMU rig's names: their speed and acceleration count for the
#: same bone (rest-pose independent: a constant offset of the rest frame leaves |w| and |dw/dt|
#: alone); their angle from the rest pose does not (the rigs' rest poses differ)
DAZ_TO_CMU = {"Thigh": "UpLeg", "Shin": "Leg", "Foot": "Foot", "Collar": "Shoulder", "Shldr": "Arm",
              "ForeArm": "ForeArm", "Hand": "Hand"}
DAZ_CENTRE = {"neck": "Neck", "head": "Head"}
REST_INDEPENDENT = ("speed", "acceleration")


def mirrored(joint: str) -> str | None:
    """The joint's name on the body's other side (``LeftArm`` / ``RightArm``, ``LHipJoint`` /
    ``RHipJoint``, DAZ ``lThigh`` / ``rThigh``), or None for a joint on the midline. A mirrored
    clip (a left-handed pitch) moves each joint as the original moves its mirror: the angle of a
    rotation, its speed and acceleration are unchanged by the reflection."""
    for a, b in (("Left", "Right"), ("Right", "Left")):
        if joint.startswith(a):
            return b + joint[len(a):]
    if len(joint) > 1 and joint[0] in "LRlr" and joint[1].isupper():
        return {"L": "R", "R": "L", "l": "r", "r": "l"}[joint[0]] + joint[1:]
    return None


def same_bones(joint: str) -> list[tuple[str, tuple[str, ...]]]:
    """``(name, quantities)``: the names (and quantities) that a clip's value for ``joint``
    counts for: its own, its mirror's, and for a DAZ-rig bone the CMU rig's name of the same bone
    (speed and acceleration only)."""
    names = [(joint, QUANTITIES)]
    if mirrored(joint):
        names.append((mirrored(joint), QUANTITIES))
    if joint in DAZ_CENTRE:
        names.append((DAZ_CENTRE[joint], REST_INDEPENDENT))
    elif len(joint) > 1 and joint[0] in "lr" and joint[1:] in DAZ_TO_CMU:
        side = "Left" if joint[0] == "l" else "Right"
        for s in (side, "Right" if side == "Left" else "Left"):
            names.append((s + DAZ_TO_CMU[joint[1:]], REST_INDEPENDENT))
    return names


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
                for name, quantities in same_bones(joint):
                    if q in quantities:
                        ranges.setdefault(name, {q: 0.0 for q in QUANTITIES})
                        ranges[name][q] = max(ranges[name][q], value)
    # rounded up at 1e-9: a clip's own ratio to its range never reads above 1 by the rounding
    joints = {j: {q: math.ceil(v[q] * 1e9) / 1e9 for q in QUANTITIES} for j, v in sorted(ranges.items()) if v["angle"] > 1e-6}
    return {"about": f"per joint name: the largest over the shipped clips and their mirror images of the "
                     f"{PERCENTILE:.0%} percentile over a clip's frames of the joint's angle from the rest pose (rad), "
                     f"angular speed (rad/s) and angular acceleration (rad/s^2), at {FPS:g} fps; the DAZ-rig kicks' "
                     "bones count for speed and acceleration under the CMU rig's names (tools/joint_ranges.py)",
            "clips": sorted(CLIPS),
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
