"""``TimeWarp``: a monotone map from one clip's time to another's through keyframe pairs.

Symbols: source keys ``s_0 < ... < s_{m-1}`` (times in the reference clip, fixed buffers) and
target keys ``w_0 < ... < w_{m-1}`` (the matching times in the warped clip), parameterised as
``w_0`` plus cumulative sums of ``exp(theta_k)``, so every parameter value gives a strictly
increasing warp (an optimiser cannot fold time). Between keys the warp is piecewise linear or,
with ``smooth=True``, a monotone cubic Hermite curve (PCHIP tangents: weighted harmonic means of the
neighbouring slopes, inside the Fritsch-Carlson monotonicity region); outside the keys it continues
linearly with the end slopes, so it is C1 everywhere in the smooth case.
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor, nn

__all__ = ["TimeWarp"]


class TimeWarp(nn.Module):
    """``w(t)``: reference-clip time -> warped-clip time.

    Args:
        source_keys: ``(m,)`` increasing keyframe times in the reference clip, ``m >= 2``.
        target_keys: ``(m,)`` increasing matching times in the warped clip.
        smooth: monotone cubic (C1) instead of piecewise linear.
    """

    def __init__(self, source_keys: Tensor | Sequence[float], target_keys: Tensor | Sequence[float], *,
                 smooth: bool = True) -> None:
        super().__init__()
        s = torch.as_tensor(source_keys, dtype=torch.float64).flatten()
        w = torch.as_tensor(target_keys, dtype=torch.float64).flatten()
        if s.shape != w.shape or s.numel() < 2:
            raise ValueError(f"need at least 2 matching keys, got {s.numel()} source and {w.numel()} target keys")
        if not (torch.diff(s) > 0).all() or not (torch.diff(w) > 0).all():
            raise ValueError(f"keyframe times must increase strictly: source {s.tolist()}, target {w.tolist()}")
        self.smooth = smooth
        self.register_buffer("source_keys", s)
        self.target_start = nn.Parameter(w[:1].clone())
        self.log_increments = nn.Parameter(torch.log(torch.diff(w)))

    @classmethod
    def identity(cls, start: float, end: float, smooth: bool = True) -> "TimeWarp":
        """The warp that maps ``[start, end]`` onto itself, ``w(t) = t``."""
        return cls([start, end], [start, end], smooth=smooth)

    def target_keys(self) -> Tensor:
        """``(m,)`` the warped clip's keyframe times (strictly increasing for any parameters)."""
        return torch.cat([self.target_start, self.target_start + torch.cumsum(torch.exp(self.log_increments), 0)])

    def _pieces(self, t: Tensor):
        s = self.source_keys.to(t.dtype)
        w = self.target_keys().to(t.dtype)
        h = s[1:] - s[:-1]
        slope = (w[1:] - w[:-1]) / h  # (m-1,) secants, all > 0
        # Segment index by comparisons (vmap-safe, no .item()); outside the keys: end segments.
        k = (t[..., None] >= s[1:-1]).sum(-1)
        return s, w, h, slope, k

    def _tangents(self, h: Tensor, slope: Tensor) -> Tensor:
        if slope.shape[0] == 1:
            return torch.cat([slope, slope])
        w1 = 2 * h[1:] + h[:-1]
        w2 = h[1:] + 2 * h[:-1]
        interior = (w1 + w2) / (w1 / slope[:-1] + w2 / slope[1:])
        return torch.cat([slope[:1], interior, slope[-1:]])

    def value_and_derivative(self, t: Tensor, *, rate: bool = True) -> tuple[Tensor, Tensor | None]:
        """``(w(t), dw/dt)``, each the shape of ``t``, in one pass (the definition both
        :meth:`forward` and :meth:`derivative` read; a blend needs both at every time: ~40% of
        the two separately, which each looked up the pieces and tangents); ``rate=False``: the
        value alone (``None`` for the rate)."""
        s, w, h, slope, k = self._pieces(t)
        x = t - s[k]
        if not self.smooth:
            return w[k] + slope[k] * x, slope[k] if rate else None
        m = self._tangents(h, slope)
        hk, wk, wk1, mk, mk1 = h[k], w[k], w[k + 1], m[k], m[k + 1]
        z = (x / hk).clamp(0, 1)
        z2 = z * z
        z3 = z2 * z
        inside = wk * (2 * z3 - 3 * z2 + 1) + hk * mk * (z3 - 2 * z2 + z) + wk1 * (-2 * z3 + 3 * z2) + hk * mk1 * (z3 - z2)
        before, after = t < s[0], t > s[-1]
        value = torch.where(before, w[0] + m[0] * (t - s[0]), torch.where(after, w[-1] + m[-1] * (t - s[-1]), inside))
        if not rate:
            return value, None
        inside_rate = (wk * (6 * z2 - 6 * z) + hk * mk * (3 * z2 - 4 * z + 1) + wk1 * (-6 * z2 + 6 * z)
                       + hk * mk1 * (3 * z2 - 2 * z)) / hk
        return value, torch.where(before, m[0].expand_as(t), torch.where(after, m[-1].expand_as(t), inside_rate))

    def forward(self, t: Tensor) -> Tensor:
        """Warped times, same shape as ``t``."""
        return self.value_and_derivative(t, rate=False)[0]

    def derivative(self, t: Tensor) -> Tensor:
        """``dw/dt``, same shape as ``t``; strictly positive."""
        return self.value_and_derivative(t)[1]
