"""Training a :class:`~torchhoi.motion.PosePrior` on BVH clips of one rig, with held-out windows.

Data: every frame of each clip (``euler_filter``-ed, so a joint's angles are continuous), its
body DOFs ``y`` (non-root joints; see :mod:`~torchhoi.motion.pose_prior`). Held out: every
fifth window of ``window`` frames (0.5 s at 120 fps) of every clip, and ``guard`` frames either
side of it are used for neither (neighbouring frames at 120 fps are near copies). Loss per pose,
with ``x = (y - mean) / std`` and ``z ~ q(z | y)`` (one reparameterised sample)::

    |decode_n(z) - x|^2 / D  +  w_p |FK(y_hat) - FK(y)|^2 / (1 cm)^2 / P  +  beta KL(q(z | y) || N(0, I))

``FK`` the joint positions in the body frame (root DOFs zero), ``P`` their count: the position
term makes errors near the root (which move every joint) cost what they do to the body.
Adam, cosine learning rate, minibatches drawn by a seeded generator: the same clips, settings
and torch build give the same weights. :func:`heldout_error` is the mean joint-position error
of the held-out poses encoded (``mu``) and decoded.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import torch
from torch import Tensor

from ..bvh import read_bvh
from ..skeleton import Skeleton
from .angles import euler_filter
from .pose_prior import PosePrior

__all__ = ["PoseData", "calibrate", "pose_data", "train_pose_prior", "heldout_error"]


@dataclass
class PoseData:
    """Poses for training: ``skeleton`` (the rig), ``dofs`` ``(F, n_dofs)`` every frame,
    ``heldout`` ``(F,)`` and ``train`` ``(F,)`` masks (disjoint; guard frames in neither),
    ``clip`` ``(F,)`` each frame's clip index, ``names`` the clips."""

    skeleton: Skeleton
    dofs: Tensor
    train: Tensor
    heldout: Tensor
    clip: Tensor
    names: list[str]

    @property
    def body(self) -> Tensor:
        """Indices of the body DOFs (every joint's but the root's)."""
        return torch.arange(self.skeleton.dof_slices[self.skeleton.joint_names[0]].stop, self.skeleton.n_dofs)


def pose_data(files: Sequence[str | Path], scale: float, *, window: int = 60, every: int = 5, guard: int = 12,
              drop_first_frame: bool = True) -> PoseData:
    """Read ``files`` (BVH, one rig: the same joints and channels, else ``ValueError`` naming the
    file) at ``scale`` and split their frames (see the module docstring)."""
    skeleton, frames, held, train, clip_of, names = None, [], [], [], [], []
    for k, file in enumerate(files):
        skel, clip = read_bvh(file, scale=scale, drop_first_frame=drop_first_frame)
        if skeleton is None:
            skeleton = skel
        elif skel.dof_names != skeleton.dof_names:
            raise ValueError(f"{file}: another rig than {files[0]} (its DOFs differ); a prior is trained on one rig")
        dofs = euler_filter(skel, clip.dofs)
        block = torch.arange(dofs.shape[0]) // window
        out = block % every == every // 2
        near = out.clone()
        for shift in range(1, guard + 1):  # frames within `guard` of a held-out one
            near[shift:] |= out[:-shift]
            near[:-shift] |= out[shift:]
        frames.append(dofs)
        held.append(out)
        train.append(~near)
        clip_of.append(torch.full((dofs.shape[0],), k))
        names.append(Path(file).name)
    if skeleton is None:
        raise ValueError("no files to train on")
    return PoseData(skeleton, torch.cat(frames), torch.cat(train), torch.cat(held), torch.cat(clip_of), names)


def _body_positions(skeleton: Skeleton, body: Tensor, y: Tensor) -> Tensor:
    """Joint positions ``(N, J, 3)`` of body DOFs ``y`` ``(N, D)`` with the root at rest."""
    h = torch.zeros(y.shape[0], skeleton.n_dofs, dtype=y.dtype).index_copy(1, body, y)
    return skeleton.forward_kinematics(h).positions


def train_pose_prior(data: PoseData, *, latent: int = 16, width: int = 256, steps: int = 4000, batch: int = 256,
                     lr: float = 2e-3, beta: float = 1e-3, position_weight: float = 0.01, seed: int = 0,
                     progress: bool = True) -> PosePrior:
    """Train a prior on ``data``'s training poses (module docstring); Ctrl-C stops early and
    returns the prior as trained so far (its report says so). The report holds the settings,
    ``train_s``, ``heldout_recon_mm``, ``train_recon_mm`` and ``nll_p99`` (:func:`calibrate`)."""
    from tqdm.auto import tqdm

    generator = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)  # the networks' initial weights
    body = data.body
    y_train = data.dofs[data.train][:, body]
    mean, std = y_train.mean(0), y_train.std(0).clamp(min=0.05)
    names = [data.skeleton.dof_names[i] for i in body.tolist()]
    prior = PosePrior(names, latent, width, mean, std)
    p_train = _body_positions(data.skeleton, body, y_train)
    params = [*prior.encoder.parameters(), *prior.decoder.parameters()]
    optimiser = torch.optim.Adam(params, lr=lr)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, steps)
    began = time.perf_counter()
    done, interrupted = 0, False
    bar = tqdm(range(steps), desc="training the pose prior", unit="step", disable=not progress)
    try:
        for _ in bar:
            pick = torch.randint(0, y_train.shape[0], (batch,), generator=generator)
            y = y_train[pick]
            x = (y - mean) / std
            mu, logvar = prior.encode(y)
            z = mu + torch.randn(mu.shape, generator=generator, dtype=mu.dtype) * torch.exp(0.5 * logvar)
            x_hat = prior.decoder(z)
            reconstruction = (x_hat - x).pow(2).mean()
            p_hat = _body_positions(data.skeleton, body, mean + std * x_hat)
            position = (p_hat - p_train[pick]).pow(2).sum(-1).mean() / 0.01 ** 2
            kl = 0.5 * (mu.pow(2) + logvar.exp() - 1 - logvar).sum(-1).mean()
            loss = reconstruction + position_weight * position + beta * kl
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            schedule.step()
            done += 1
            if done % 200 == 0:
                bar.set_postfix(loss=f"{float(loss.detach()):.4f}")
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
    seconds = time.perf_counter() - began
    prior.requires_grad_(False)
    calibrate(prior, data)
    prior.report = {"clips": data.names, "latent": latent, "width": width, "steps": done, "batch": batch, "lr": lr,
                    "beta": beta, "position_weight": position_weight, "seed": seed, "interrupted": interrupted,
                    "train_s": seconds, "torch": str(torch.__version__),
                    "train_frames": int(data.train.sum()), "heldout_frames": int(data.heldout.sum()),
                    "train_recon_mm": heldout_error(prior, data, data.train),
                    "heldout_recon_mm": heldout_error(prior, data),
                    "nll_p99": prior.report["nll_p99"]}
    return prior


def calibrate(prior: PosePrior, data: PoseData) -> None:
    """Set the prior's reconstruction ``sigma`` to its held-out poses' RMS (normalised units: the
    likelihood's noise as measured on poses it did not train on) and ``report["nll_p99"]`` to the
    99th percentile of :meth:`~torchhoi.motion.PosePrior.nll` over every pose of ``data``."""
    body = data.body
    held = data.dofs[data.heldout][:, body]
    with torch.no_grad():
        if held.shape[0]:
            mu, _ = prior.encode(held)
            prior.sigma = float(((prior.decoder(mu) - (held - prior.mean) / prior.std).pow(2).mean()).sqrt())
        nll = prior.nll(data.dofs[:, body])
    prior.report = dict(prior.report, nll_p99=float(torch.quantile(nll, 0.99)))


def heldout_error(prior: PosePrior, data: PoseData, mask: Tensor | None = None) -> float:
    """Mean joint-position error (mm, body frame) of ``data``'s poses under ``mask`` (default the
    held-out ones) encoded to ``mu`` and decoded."""
    mask = data.heldout if mask is None else mask
    body = data.body
    y = data.dofs[mask][:, body]
    if y.shape[0] == 0:
        return math.nan
    with torch.no_grad():
        mu, _ = prior.encode(y)
        error = _body_positions(data.skeleton, body, prior.decode(mu)) - _body_positions(data.skeleton, body, y)
    return float(error.norm(dim=-1).mean()) * 1000
