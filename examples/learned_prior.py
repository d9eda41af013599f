"""A learned motion prior standing in for the spline: train a tiny decoder, then edit its latent.

    python examples/learned_prior.py [--steps 400] [--latent 6]

1. An auto-decoder (Park et al., DeepSDF style): one latent code per 1-second window of the shipped
   walk clip and a small MLP ``f(z, t) -> DOFs`` with Fourier time features, trained jointly with
   Adam for a few seconds.
2. ``torchhoi.motion.DecoderMotion`` wraps the trained decoder with window 0's code as its only
   parameter: the prior is now a motion model like any other.
3. An edit through the prior: raise the right hand by 5 cm at t = 0.5 s with Gauss-Newton steps on
   the code, once with the plain metric D = I and once with the decoder's pull-back metric
   G = sum_t J^T J (``pullback_metric``), which asks for the smallest change of the *motion*.
"""
from __future__ import annotations

import argparse
import math
import time

import torch
from torch import nn

import torchhoi
from torchhoi.motion import DecoderMotion, pullback_metric


class FourierDecoder(nn.Module):
    """``f(z, t)``: latent ``(..., L)`` and time ``(...)`` (s, within a window of ``length``) -> DOFs."""

    def __init__(self, latent: int, n_dofs: int, mean: torch.Tensor, std: torch.Tensor, *, length: float,
                 frequencies: int = 6, width: int = 96) -> None:
        super().__init__()
        self.length = length
        self.register_buffer("omega", math.pi * torch.arange(1, frequencies + 1, dtype=torch.float64) / length)
        self.register_buffer("mean", mean)
        self.register_buffer("std", std)
        self.net = nn.Sequential(nn.Linear(latent + 2 * frequencies + 1, width), nn.Tanh(),
                                 nn.Linear(width, width), nn.Tanh(), nn.Linear(width, n_dofs)).double()

    def forward(self, z: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        phase = t[..., None] * self.omega
        features = torch.cat([z, torch.sin(phase), torch.cos(phase), (t / self.length)[..., None]], dim=-1)
        return self.mean + self.std * self.net(features)


def train(steps: int, latent: int, seed: int = 0):
    torch.manual_seed(seed)
    skeleton, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_02_02_walk.bvh"), scale=torchhoi.CMU_UNIT,
                                       drop_first_frame=True)
    window, hop = 120, 30  # frames: 1 s windows every 0.25 s
    starts = list(range(0, clip.n_frames - window + 1, hop))
    data = torch.stack([clip.dofs[s: s + window] for s in starts])  # (W, T, n_dofs)
    # windows in their own frame: root position relative to the window's first frame
    root = [skeleton.dof_index("Hips", c) for c in ("Xposition", "Zposition")]
    data[..., root] -= data[:, :1, root]
    t = torch.arange(window, dtype=torch.float64) * clip.frame_time
    mean, std = data.mean((0, 1)), data.std((0, 1)).clamp(min=1e-3)
    decoder = FourierDecoder(latent, skeleton.n_dofs, mean, std, length=window * clip.frame_time)
    codes = nn.Parameter(0.01 * torch.randn(len(starts), latent, dtype=torch.float64))
    optimiser = torch.optim.Adam([*decoder.parameters(), codes], lr=3e-3)
    edit = skeleton.editable
    began = time.perf_counter()
    for step in range(steps):
        optimiser.zero_grad()
        out = decoder(codes[:, None, :].expand(-1, window, -1), t.expand(len(starts), -1))
        loss = ((out - data)[..., edit] / std[edit]).pow(2).mean() + 1e-4 * codes.pow(2).sum()
        loss.backward()
        optimiser.step()
    return skeleton, clip, decoder, codes.detach(), data, t, time.perf_counter() - began


def edit_hand(model: DecoderMotion, metric: torch.Tensor, time_s: float, lift: float, iterations: int = 5):
    """Gauss-Newton steps on the code so the right hand at ``time_s`` rises by ``lift`` metres."""
    hand = model.skeleton.joint_index("RightHand")
    t = torch.tensor(time_s, dtype=torch.float64)

    def hand_at(z: torch.Tensor) -> torch.Tensor:
        return model.skeleton.forward_kinematics(torch.func.functional_call(model, {"latent": z}, (t,))).positions[hand]

    z = model.latent.detach().clone()
    target = hand_at(z) + torch.tensor([0.0, lift, 0.0], dtype=torch.float64)
    D_inv = torch.linalg.inv(metric)
    for _ in range(iterations):
        J = torch.func.jacrev(hand_at)(z)  # (3, L)
        r = target - hand_at(z)
        z = z + D_inv @ J.T @ torch.linalg.solve(J @ D_inv @ J.T, r)  # min dz^T D dz s.t. J dz = r
    return z, float((hand_at(z) - target).norm())


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--latent", type=int, default=6)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)

    skeleton, clip, decoder, codes, data, t, seconds = train(args.steps, args.latent)
    model = DecoderMotion(skeleton, decoder, codes[0], time_range=(0.0, float(t[-1])), locked_pose=data[0, 0])
    with torch.no_grad():
        fit = skeleton.forward_kinematics(model(t)).positions
        truth = skeleton.forward_kinematics(data[0]).positions
    rms_mm = float(torch.linalg.vector_norm(fit - truth, dim=-1).pow(2).mean().sqrt()) * 1000
    print(f"trained {args.steps} steps in {seconds:.1f} s; window-0 joint-position RMS {rms_mm:.1f} mm")

    G = pullback_metric(model, t[::6])
    eye = torch.eye(G.shape[0], dtype=torch.float64)
    results = {"train_seconds": seconds, "fit_rms_mm": rms_mm}
    for label, metric in (("identity", eye), ("pullback", G + 1e-9 * G.trace() * eye)):
        z, miss = edit_hand(model, metric, 0.5, 0.05)
        with torch.no_grad():
            change = (torch.func.functional_call(model, {"latent": z}, (t,)) - model(t))[:, skeleton.editable]
        print(f"{label:9s} metric: hand target missed by {miss * 1000:.2f} mm; "
              f"|dz| {float((z - model.latent.detach()).norm()):.3f}, DOF change RMS {float(change.pow(2).mean().sqrt()):.4f} rad")
        results[label] = {"miss_m": miss, "dof_change_rms": float(change.pow(2).mean().sqrt())}
    return results


if __name__ == "__main__":
    main()
