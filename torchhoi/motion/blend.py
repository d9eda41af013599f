"""``BlendMotion``: clips aligned, time-warped onto the first, and blended (Jain & Liu, eq. 10).

Symbols: clip motions ``h_0 .. h_{n-1}`` (each its own editable :class:`SplineMotion`), time warps
``w_k`` (reference time -> clip k time, :class:`TimeWarp`), blend weights ``alpha_k`` and a window
``a(t)`` that is 1 on ``[t_s, t_e]``, 0 before ``t_s - tau`` and after ``t_e + tau``, with C2
quintic transitions of width ``tau``::

    h(t) = h_0(t) + a(t) sum_k alpha_k (h_k(w_k(t)) - h_0(t))                      (eq. 10)

So ``alpha = 0`` is clip 0 and, for two clips, ``alpha = 1`` inside the window is clip 1 warped
onto clip 0's timing. ``alpha`` is stored as ``alpha_param = alpha / alpha_scale``: with the edit's
metric on the stored parameters, a larger ``alpha_scale`` makes the weight cheaper to move
relative to control points. The velocity is analytic (chain rule through warps and window).
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor, nn

from ..bvh import Clip
from ..rotations import euler_to_matrix, matrix_to_euler
from ..skeleton import Skeleton
from .angles import euler_filter, match_branches
from .base import MotionModel
from .spline import SplineMotion
from .warp import TimeWarp

__all__ = ["BlendMotion", "align_clip"]


def _smootherstep(x: Tensor) -> tuple[Tensor, Tensor]:
    x = x.clamp(0, 1)
    return x * x * x * (x * (6 * x - 15) + 10), 30 * x * x * (1 - x) * (1 - x)


def _root_channels(skeleton: Skeleton) -> tuple[list[int], list[int], str]:
    """DOF indices of the root's X, Y, Z position channels and of its rotation channels, and its order."""
    name = skeleton.joint_names[0]
    base = skeleton.dof_slices[name].start
    ch = skeleton.channels[0]
    position = {c[0]: base + k for k, c in enumerate(ch) if c.endswith("position")}
    rot = [base + k for k, c in enumerate(ch) if c.endswith("rotation")]
    order = skeleton.rotation_order(0)
    if sorted(position) != ["X", "Y", "Z"] or len(rot) != 3 or len(set(order)) != 3:
        raise ValueError(f"aligning needs a root with X/Y/Z position and three rotation channels; "
                         f"root {name!r} has {', '.join(ch) or 'none'}")
    return [position[a] for a in "XYZ"], rot, order


def align_clip(skeleton: Skeleton, dofs: Tensor, frame: int, reference: Tensor) -> Tensor:
    """Turn a clip ``(F, n_dofs)`` about the vertical (+Y) and shift it horizontally so that at
    ``frame`` its root has the heading (local +Z projected on the floor) and floor position of
    the pose ``reference`` ``(n_dofs,)``. Heights are kept."""
    pos, rot, order = _root_channels(skeleton)
    d = dofs.to(torch.float64)
    R = euler_to_matrix(d[:, rot], order)
    R_ref = euler_to_matrix(reference.to(torch.float64)[rot], order)

    def heading(M: Tensor) -> Tensor:
        return torch.atan2(M[..., 0, 2], M[..., 2, 2])

    psi = heading(R_ref) - heading(R[frame])
    c, s = torch.cos(psi), torch.sin(psi)
    zero, one = torch.zeros_like(c), torch.ones_like(c)
    yaw = torch.stack([c, zero, s, zero, one, zero, -s, zero, c]).reshape(3, 3)
    offset = skeleton.offsets[0].to(torch.float64)
    t = offset + d[:, pos]
    floor = torch.tensor([1.0, 0.0, 1.0], dtype=torch.float64)
    t_ref = offset + reference.to(torch.float64)[pos]
    moved = (yaw @ ((t - t[frame] * floor)[..., None])).squeeze(-1) + t_ref * floor
    out = d.clone()
    out[:, pos] = moved - offset
    out[:, rot] = matrix_to_euler(yaw @ R, order)
    return euler_filter(skeleton, out).to(dofs.dtype)


class BlendMotion(MotionModel):
    """Blend of time-warped motions (eq. 10); see the module docstring.

    Args:
        motions: ``n >= 2`` motion models over the same skeleton; ``motions[0]`` is the reference.
        warps: ``n - 1`` :class:`TimeWarp` (reference time -> clip k time).
        window: ``(t_s, t_e)`` reference times where the blend weight is fully on.
        transition: width ``tau > 0`` (s) of the smooth transitions in and out.
        alpha: initial weight(s), one per warped clip.
        alpha_scale: ``alpha = alpha_scale * alpha_param``.
    """

    def __init__(self, motions: Sequence[MotionModel], warps: Sequence[TimeWarp], *, window: tuple[float, float],
                 transition: float = 0.25, alpha: float | Sequence[float] = 1.0, alpha_scale: float = 1.0) -> None:
        if len(motions) < 2 or len(warps) != len(motions) - 1:
            raise ValueError(f"need n >= 2 motions and n - 1 warps, got {len(motions)} and {len(warps)}")
        skeleton = motions[0].skeleton
        for m in motions[1:]:
            if m.skeleton.joint_names != skeleton.joint_names or m.skeleton.channels != skeleton.channels:
                raise ValueError("all blended motions must use the same skeleton (joint names and channels)")
        super().__init__(skeleton)
        t_s, t_e = float(window[0]), float(window[1])
        if not t_s <= t_e:
            raise ValueError(f"window must satisfy t_s <= t_e, got {window}")
        if not transition > 0:
            raise ValueError(f"transition must be positive, got {transition!r}")
        if not alpha_scale > 0:
            raise ValueError(f"alpha_scale must be positive, got {alpha_scale!r}")
        self.motions = nn.ModuleList(motions)
        self.warps = nn.ModuleList(warps)
        self.window = (t_s, t_e)
        self.transition = float(transition)
        self.alpha_scale = float(alpha_scale)
        a = torch.as_tensor(alpha, dtype=torch.float64).flatten().expand(len(warps)).clone()
        self.alpha_param = nn.Parameter(a / self.alpha_scale)

    @property
    def alpha(self) -> Tensor:
        """``(n - 1,)`` blend weights."""
        return self.alpha_param * self.alpha_scale

    @property
    def time_range(self) -> tuple[float, float]:
        return self.motions[0].time_range

    def window_weight(self, t: Tensor) -> tuple[Tensor, Tensor]:
        """``a(t)`` and ``da/dt``, same shape as ``t``."""
        (t_s, t_e), tau = self.window, self.transition
        rise, rise_dot = _smootherstep((t - (t_s - tau)) / tau)
        fall, fall_dot = _smootherstep(((t_e + tau) - t) / tau)
        return rise * fall, (rise_dot * fall - rise * fall_dot) / tau

    def forward(self, t: Tensor) -> Tensor:
        h0 = self.motions[0](t)
        a, _ = self.window_weight(t)
        out = h0
        for k, (motion, warp) in enumerate(zip(self.motions[1:], self.warps)):
            out = out + (a * self.alpha[k])[..., None] * (motion(warp(t)) - h0)
        return out

    def velocity(self, t: Tensor) -> Tensor:
        h0 = self.motions[0](t)
        v0 = self.motions[0].velocity(t)
        a, a_dot = self.window_weight(t)
        out = v0
        for k, (motion, warp) in enumerate(zip(self.motions[1:], self.warps)):
            tk, rate = warp.value_and_derivative(t)
            hk_dot = motion.velocity(tk) * rate[..., None]
            out = out + self.alpha[k] * (a_dot[..., None] * (motion(tk) - h0) + a[..., None] * (hk_dot - v0))
        return out

    def _active(self) -> list[int]:
        """Warped clips whose weight is not exactly zero, on detached values (the fast path's
        evaluations; a zero weight contributes exactly nothing)."""
        return [k for k, a in enumerate(self.alpha.detach().tolist()) if a != 0.0]

    def dofs_and_rates(self, t: Tensor, dofs: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """``(h, dh/dt)`` in one pass (``dofs``: only those columns); without gradients, clips
        with weight exactly 0 are skipped (they add exactly nothing to the values; with
        gradients on, every clip is evaluated: a zero weight still has a derivative)."""
        h0, v0 = self.motions[0].dofs_and_rates(t, dofs)
        active = list(range(len(self.warps))) if torch.is_grad_enabled() else self._active()
        if not active:
            return h0, v0
        a, a_dot = self.window_weight(t)
        h, v = h0, v0
        for k in active:
            motion, warp = self.motions[k + 1], self.warps[k]
            tk, rate = warp.value_and_derivative(t)
            hk, vk = motion.dofs_and_rates(tk, dofs)
            alpha = self.alpha[k]
            h = h + (a * alpha)[..., None] * (hk - h0)
            v = v + alpha * (a_dot[..., None] * (hk - h0) + a[..., None] * (vk * rate[..., None] - v0))
        return h, v

    def dof_blocks(self, t: Tensor) -> list[tuple[str, Tensor, Tensor, Tensor, Tensor]]:
        """Eq. 10 is linear in each clip's separable parameters: with ``S = sum_k alpha_k``,
        ``h = (1 - a S) h_0(t) + a sum_k alpha_k h_k(w_k(t))``, so clip 0's blocks are scaled by
        ``1 - a S`` (rate: ``(1 - a S) W_hd - a_dot S W_h``) and clip k's, evaluated at the warped
        time, by ``a alpha_k`` (rate: ``alpha_k (a_dot W_h + a w_k' W_hd)``). The weights and
        warps themselves are left to forward mode."""
        t = t.reshape(-1)
        active = self._active()
        if not active:
            return [(f"motions.0.{name}", *rest) for name, *rest in self.motions[0].dof_blocks(t)]
        a, a_dot = self.window_weight(t)
        alpha = self.alpha.detach()
        S = alpha.sum()
        out = []
        for name, dofs, rows, W_h, W_hd in self.motions[0].dof_blocks(t):
            keep = (1 - a * S)[:, None]
            out.append((f"motions.0.{name}", dofs, rows, keep * W_h, keep * W_hd - (a_dot * S)[:, None] * W_h))
        for k in active:
            motion, warp = self.motions[k + 1], self.warps[k]
            if not any(p.numel() for p in motion.parameters()):
                continue  # a locked clip: nothing of it is a control
            tk, rate = (x.detach() for x in warp.value_and_derivative(t))
            for name, dofs, rows, W_h, W_hd in motion.dof_blocks(tk):
                out.append((f"motions.{k + 1}.{name}", dofs, rows, (a * alpha[k])[:, None] * W_h,
                            alpha[k] * (a_dot[:, None] * W_h + (a * rate)[:, None] * W_hd)))
        return out

    @classmethod
    def fit(cls, skeleton: Skeleton, clips: Sequence[Clip], keyframes: Sequence[Sequence[float]], *,
            window: tuple[float, float], transition: float = 0.25, alpha: float | Sequence[float] = 1.0,
            alpha_scale: float = 1.0, knot_spacing: int = 12, smooth_warp: bool = True,
            align: bool = True) -> "BlendMotion":
        """Fit one spline per clip and blend them.

        Args:
            skeleton: shared by all clips (same joint names and channels).
            clips: ``n >= 2`` clips; ``clips[0]`` sets the timing.
            keyframes: per clip, the times (s, in that clip's own time) of the same ``m >= 2``
                events (foot strikes, a kick), increasing.
            align: turn and shift clips 1.. so that at their first keyframe the root's heading and
                floor position match clip 0's at its first keyframe.
        Every clip is made Euler-continuous and put on the angle branches of clip 0 at the first
        keyframe, so the DOF-space blend interpolates between like angles.
        """
        if len(clips) < 2 or len(keyframes) != len(clips):
            raise ValueError(f"need n >= 2 clips and one keyframe list per clip, got {len(clips)} and {len(keyframes)}")
        m = len(keyframes[0])
        if any(len(k) != m for k in keyframes) or m < 2:
            raise ValueError("every clip needs the same number (>= 2) of keyframes")

        def frame_of(clip: Clip, time: float) -> int:
            if not 0 <= time <= clip.duration:
                raise ValueError(f"keyframe time {time} s lies outside the clip (0 .. {clip.duration:.3f} s)")
            return int(round(time / clip.frame_time))

        for clip, keys in zip(clips, keyframes):
            for key in keys:
                frame_of(clip, key)
        reference = euler_filter(skeleton, clips[0].dofs)
        ref_pose = reference[frame_of(clips[0], keyframes[0][0])]
        motions = [SplineMotion.fit(skeleton, Clip(reference, clips[0].frame_time), knot_spacing, unwrap=False)]
        warps = []
        for clip, keys in zip(clips[1:], keyframes[1:]):
            frame = frame_of(clip, keys[0])
            dofs = euler_filter(skeleton, clip.dofs)
            if align:
                dofs = align_clip(skeleton, dofs, frame, ref_pose)
            dofs = match_branches(skeleton, dofs, frame, ref_pose)
            motions.append(SplineMotion.fit(skeleton, Clip(dofs, clip.frame_time), knot_spacing, unwrap=False))
            warps.append(TimeWarp(keyframes[0], keys, smooth=smooth_warp))
        return cls(motions, warps, window=window, transition=transition, alpha=alpha, alpha_scale=alpha_scale)

    def extra_repr(self) -> str:
        return (f"window={self.window}, transition={self.transition:g}s, alpha={self.alpha.detach().tolist()}, "
                f"alpha_scale={self.alpha_scale:g}")
