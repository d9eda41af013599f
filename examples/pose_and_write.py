"""Load a real kick, find the kick by forward kinematics, edit one joint, write the result as BVH.

    python examples/pose_and_write.py --out out/

Shows the foundation layer: units on import, the synthetic T-pose dropped, batched forward
kinematics with analytic velocities, the DOF layout, and a lossless BVH writer.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import torch

import torchhoi


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out"), help="folder for the edited BVH")
    args = parser.parse_args(argv)

    skeleton, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_10_03_soccer_kick_daz.bvh"),
                                       scale=torchhoi.CENTIMETRE, drop_first_frame=True)
    # DOF velocities by central differences of the samples; FK turns them into joint velocities.
    h_dot = torch.gradient(clip.dofs, spacing=clip.frame_time, dim=0)[0]
    frames = skeleton.forward_kinematics(clip.dofs, h_dot)
    foot = skeleton.end_site_names.index("rFoot_end")
    speed = torch.linalg.vector_norm(frames.end_site_velocities[:, foot], dim=-1)
    kick = int(speed.argmax())
    print(f"right-foot speed peaks at {speed[kick]:.1f} m/s, t = {kick * clip.frame_time:.2f} s (frame {kick})")

    # Turn the head 30 degrees towards the kicking foot for the whole clip.
    turned = clip.dofs.clone()
    turned[:, skeleton.dof_index("head", "Yrotation")] -= torch.deg2rad(torch.tensor(30.0, dtype=torch.float64))
    head = skeleton.joint_index("head")
    before = frames.rotations[kick, head, :, 2]
    after = skeleton.forward_kinematics(turned[kick]).rotations[head, :, 2]
    angle = torch.rad2deg(torch.arccos((before * after).sum().clamp(-1, 1)))
    print(f"head's forward axis turned by {angle:.1f} degrees at the kick")

    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "kick_head_turned.bvh"
    torchhoi.write_bvh(path, skeleton, torchhoi.Clip(turned, clip.frame_time))  # back in cm, as read
    print(f"wrote {path} ({clip.n_frames} frames, {skeleton.n_dofs} channels)")
    return path


if __name__ == "__main__":
    main()
