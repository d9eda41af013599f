"""How well SplineMotion.fit reproduces each shipped clip: joint-position RMS and max error (mm).

    .venv/bin/python tools/spline_fit_report.py [--spacings 6 12 15] [--reorder]

Frame 0 (the converters' T-pose) is dropped. With ``--reorder`` each clip is first re-expressed in
the Euler orders that keep it away from gimbal lock (``torchhoi.motion.reorder_rotations``).
Prints one JSON object: clip -> spacing -> {rms_mm, max_mm, worst_joint, worst_time_s}.
"""
from __future__ import annotations

import argparse
import json

import torch

import torchhoi
from torchhoi.motion import SplineMotion, reorder_rotations


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spacings", type=int, nargs="+", default=[6, 12, 15])
    parser.add_argument("--reorder", action="store_true")
    args = parser.parse_args(argv)
    report: dict = {}
    for name in torchhoi.data.names():
        skeleton, clip = torchhoi.read_bvh(torchhoi.data.path(name), scale=torchhoi.data.CLIPS[name],
                                           drop_first_frame=True)
        truth = skeleton.forward_kinematics(clip.dofs).positions
        if args.reorder:
            skeleton, clip = reorder_rotations(skeleton, clip)
        report[name] = {}
        for spacing in args.spacings:
            with torch.no_grad():
                motion = SplineMotion.fit(skeleton, clip, knot_spacing=spacing)
                err = torch.linalg.vector_norm(skeleton.forward_kinematics(motion(clip.times)).positions - truth, dim=-1)
            frame, joint = divmod(int(err.argmax()), err.shape[1])
            report[name][spacing] = {"rms_mm": round(float(err.pow(2).mean().sqrt()) * 1000, 2),
                                     "max_mm": round(float(err.max()) * 1000, 1),
                                     "worst_joint": skeleton.joint_names[joint],
                                     "worst_time_s": round(frame * clip.frame_time, 3)}
    print(json.dumps(report, indent=1))
    return report


if __name__ == "__main__":
    main()
