"""``python tools/train_prior.py [--out FILE] [--steps 4000] [--latent 16] [--json]``: train the
shipped pose prior (:mod:`torchhoi.motion.pose_prior`) on the shipped CMU clips of the 31-joint
rig and write its checkpoint (default ``torchhoi/data/prior_cmu.pt``, the one the package loads).

Deterministic (seeded minibatches and initial weights, one thread): the same torch build writes
the same weights. About two minutes on one core of this machine. Prints the training report:
``train_s``, ``heldout_recon_mm`` (the mean joint-position error of the held-out 0.5 s windows,
every fifth of every clip, encoded and decoded; 12 frames either side of them unused),
``train_recon_mm`` and ``nll_p99``. Ctrl-C stops training early and still writes what it has
(the report's ``interrupted`` says so). See :mod:`torchhoi.motion.prior_training`.
"""
from __future__ import annotations

import argparse
import json
import sys

import torch

from torchhoi.bvh import CMU_UNIT
from torchhoi.data import CLIPS, path
from torchhoi.motion.pose_prior import SHIPPED_PRIOR
from torchhoi.motion.prior_training import pose_data, train_pose_prior


def shipped_rig_clips() -> list[str]:
    """The shipped clips on the CMU 31-joint rig (read at the CMU unit): every one but the DAZ kicks."""
    return [name for name, scale in sorted(CLIPS.items()) if scale == CMU_UNIT]


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(SHIPPED_PRIOR), help="checkpoint to write")
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--latent", type=int, default=16)
    parser.add_argument("--width", type=int, default=256)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print the report as JSON only")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    data = pose_data([path(n) for n in shipped_rig_clips()], CMU_UNIT)
    prior = train_pose_prior(data, latent=args.latent, width=args.width, steps=args.steps, seed=args.seed,
                             progress=not args.json)
    prior.save(args.out)
    report = dict(prior.report, checkpoint=args.out)
    if args.json:
        print(json.dumps(report))
    else:
        for key, value in report.items():
            print(f"{key}: {value}")
    return report


if __name__ == "__main__":
    main(sys.argv[1:])
