"""Forward-kinematics benchmark: batched level-by-level FK against a per-joint loop, and the
analytic FK velocity / jacrev Jacobian against central differences, measured side by side.

    .venv/bin/python tools/bench_fk.py [--frames 1000] [--repeats 7]

Prints one JSON object of medians (ms) and ratios; timings on shared machines are noisy, so read
the ratios, not the absolute numbers.
"""
from __future__ import annotations

import argparse
import json
import statistics
import time

import torch
from torch.func import jacrev

import torchhoi
from torchhoi.rotations import axis_angle_to_matrix


def per_joint_fk(skeleton: torchhoi.Skeleton, dofs: torch.Tensor) -> torch.Tensor:
    """The obvious implementation: a Python loop over joints (vectorised over frames only)."""
    positions, rotations = [], []
    parents = skeleton.parents.tolist()
    for j, channels in enumerate(skeleton.channels):
        base = skeleton.dof_slices[skeleton.joint_names[j]].start
        t = skeleton.offsets[j].expand(dofs.shape[0], 3).clone()
        R = torch.eye(3, dtype=dofs.dtype).expand(dofs.shape[0], 3, 3)
        for k, c in enumerate(channels):
            axis = "XYZ".index(c[0])
            if c.endswith("position"):
                t[:, axis] += dofs[:, base + k]
            else:
                R = R @ axis_angle_to_matrix(axis, dofs[:, base + k])
        if parents[j] < 0:
            positions.append(t)
            rotations.append(R)
        else:
            Rp = rotations[parents[j]]
            positions.append(positions[parents[j]] + (Rp @ t[..., None]).squeeze(-1))
            rotations.append(Rp @ R)
    return torch.stack(positions, 1)


def median_ms(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)

    skeleton, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_124_01_baseball_pitch.bvh"), scale=torchhoi.CMU_UNIT)
    dofs = clip.dofs[1:].repeat((args.frames + clip.n_frames - 2) // (clip.n_frames - 1), 1)[: args.frames]
    assert torch.allclose(per_joint_fk(skeleton, dofs), skeleton.forward_kinematics(dofs).positions, atol=1e-12)
    batched = median_ms(lambda: skeleton.forward_kinematics(dofs), args.repeats)
    loop = median_ms(lambda: per_joint_fk(skeleton, dofs), args.repeats)
    h_dot = torch.randn_like(dofs)
    with_vel = median_ms(lambda: skeleton.forward_kinematics(dofs, h_dot), args.repeats)

    hand = skeleton.joint_index("RightHand")
    h = dofs[0]
    f = lambda x: skeleton.forward_kinematics(x).positions[hand]  # noqa: E731
    eye = torch.eye(skeleton.n_dofs, dtype=torch.float64)
    jac = median_ms(lambda: jacrev(f)(h), args.repeats)
    fd = median_ms(lambda: torch.stack([(f(h + 1e-6 * e) - f(h - 1e-6 * e)) / 2e-6 for e in eye], -1), args.repeats)
    result = {
        "frames": args.frames, "joints": skeleton.n_joints, "dofs": skeleton.n_dofs,
        "fk_batched_ms": round(batched, 3), "fk_per_joint_loop_ms": round(loop, 3),
        "speedup_vs_loop": round(loop / batched, 2),
        "fk_with_velocities_ms": round(with_vel, 3), "velocity_overhead": round(with_vel / batched, 2),
        "hand_jacrev_ms": round(jac, 3), "hand_central_differences_ms": round(fd, 3),
        "jacrev_speedup_vs_fd": round(fd / jac, 2),
    }
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
