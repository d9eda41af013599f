"""``SplineMotion``: one uniform cubic B-spline per DOF, fitted to a clip (Jain & Liu, section 5.1).

Symbols: ``K`` control points per DOF, ``dt_k`` the knot interval (seconds; about ``knot_spacing``
frames), ``u = (t - t0) / dt_k`` the spline parameter in ``[0, K - 3]``. Editable DOFs
(``skeleton.editable``) have their control points in the parameter ``control`` ``(K, n_editable)``;
locked DOFs keep theirs in the buffer ``locked_control``, so an edit never moves them.

Euler channels are made continuous before fitting (:func:`~torchhoi.motion.angles.euler_filter`:
no 360-degree wraps or gimbal flips reach the spline). Outside
``[t0, t0 + (K - 3) dt_k]`` the motion is extrapolated by ``extrapolation="clamp"`` (hold the end
pose, zero velocity; the default) or ``"linear"`` (continue with the end velocity, C1).
"""
from __future__ import annotations

from typing import Sequence

import math

import torch
from torch import Tensor, nn

from ..bvh import Clip
from ..skeleton import Skeleton
from . import bspline
from .angles import euler_filter
from .base import MotionModel

__all__ = ["SplineMotion"]


class SplineMotion(MotionModel):
    """DOFs as uniform cubic B-splines of time.

    Args:
        skeleton: whose DOFs are splined; its ``editable`` mask decides which control points are
            parameters.
        control: ``(K, n_dofs)`` B-spline **control points** (radians and scaled lengths), ``K >= 4``:
            not values at the knots (a cubic B-spline does not pass through its control points;
            :meth:`fit` finds them from frames). The spline spans ``K - 3`` knot intervals.
        knot_interval: seconds between knots.
        start_time: time (s) of the first knot.
        extrapolation: ``"clamp"`` or ``"linear"`` (see the module docstring).

    >>> import torch, torchhoi
    >>> skeleton, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_02_02_walk.bvh"), scale=torchhoi.CMU_UNIT)
    >>> motion = SplineMotion.fit(skeleton, clip.trimmed(1, 121), knot_spacing=12)  # 1 s of walking
    >>> motion.n_control, motion.time_range
    (13, (0.0, 0.9916627))
    >>> motion(torch.tensor([0.5], dtype=torch.float64)).shape   # DOFs at t = 0.5 s
    torch.Size([1, 96])
    """

    def __init__(self, skeleton: Skeleton, control: Tensor, knot_interval: float, *, start_time: float = 0.0,
                 extrapolation: str = "clamp") -> None:
        super().__init__(skeleton)
        if control.dim() != 2 or control.shape[1] != skeleton.n_dofs or control.shape[0] < 4:
            raise ValueError(f"control must be (K >= 4, {skeleton.n_dofs}), got {tuple(control.shape)}")
        if not knot_interval > 0:
            raise ValueError(f"knot_interval must be positive, got {knot_interval!r}")
        if extrapolation not in ("clamp", "linear"):
            raise ValueError(f"extrapolation must be 'clamp' or 'linear', got {extrapolation!r}")
        editable = skeleton.editable.cpu()
        self.knot_interval = float(knot_interval)
        self.start_time = float(start_time)
        self.extrapolation = extrapolation
        self.control = nn.Parameter(control[:, editable].clone())
        self.register_buffer("locked_control", control[:, ~editable].clone())
        order = torch.cat([torch.nonzero(editable).flatten(), torch.nonzero(~editable).flatten()])
        self.register_buffer("_dof_order", torch.argsort(order), persistent=False)
        self.register_buffer("editable_dofs", torch.nonzero(editable).flatten(), persistent=False)

    # ------------------------------------------------------------------ construction
    @classmethod
    def fit(cls, skeleton: Skeleton, clip: Clip, knot_spacing: int = 12, *, extrapolation: str = "clamp",
            unwrap: bool = True) -> "SplineMotion":
        """Least-squares fit to every frame of ``clip`` with a knot at most every ``knot_spacing``
        frames (the knot interval divides the clip's duration evenly, so the spline's domain is
        exactly the clip's). Use ``read_bvh(..., drop_first_frame=True)`` for cgspeed files, whose
        frame 0 is a synthetic T-pose that would otherwise be fitted too."""
        if knot_spacing < 1:
            raise ValueError(f"knot_spacing must be >= 1 frame, got {knot_spacing}")
        if clip.n_frames < 2:
            raise ValueError("fitting needs a clip of at least 2 frames")
        dofs = clip.dofs.to(torch.float64)
        if unwrap:
            dofs = euler_filter(skeleton, dofs)
        n_segments = max(1, math.ceil((clip.n_frames - 1) / knot_spacing))
        interval = clip.duration / n_segments
        u = clip.times.to(torch.float64) / interval
        A = bspline.design_matrix(u, n_segments + 3)
        control = torch.linalg.lstsq(A, dofs, driver="gelsd").solution
        return cls(skeleton, control, interval, extrapolation=extrapolation)

    # ------------------------------------------------------------------ evaluation
    @property
    def n_control(self) -> int:
        """The number of B-spline control points ``K`` (knots span ``K - 3`` intervals)."""
        return self.control.shape[0]

    @property
    def time_range(self) -> tuple[float, float]:
        return self.start_time, self.start_time + (self.n_control - 3) * self.knot_interval

    def control_points(self, dofs: Tensor | None = None) -> Tensor:
        """All control points ``(K, n_dofs)`` (editable and locked) in the DOF layout (``dofs``:
        only those columns)."""
        order = self._dof_order if dofs is None else self._dof_order[dofs]
        return torch.cat([self.control, self.locked_control.to(self.control.dtype)], dim=1)[:, order]

    def _parameter(self, t: Tensor) -> tuple[Tensor, Tensor]:
        u = (t - self.start_time) / self.knot_interval
        return u, u.clamp(0, self.n_control - 3)

    def forward(self, t: Tensor) -> Tensor:
        c = self.control_points()
        u, u_in = self._parameter(t)
        h = bspline.evaluate(c, u_in)
        if self.extrapolation == "linear":
            h = h + (u - u_in)[..., None] * bspline.evaluate(c, u_in, derivative=1)
        return h

    def velocity(self, t: Tensor) -> Tensor:
        c = self.control_points()
        u, u_in = self._parameter(t)
        v = bspline.evaluate(c, u_in, derivative=1) / self.knot_interval
        if self.extrapolation == "clamp":
            v = v * (u == u_in)[..., None].to(v.dtype)
        return v

    def acceleration(self, t: Tensor) -> Tensor:
        """``d2h/dt2`` ``(*t.shape, n_dofs)`` (zero outside the domain for both extrapolations)."""
        c = self.control_points()
        u, u_in = self._parameter(t)
        a = bspline.evaluate(c, u_in, derivative=2) / self.knot_interval ** 2
        return a * (u == u_in)[..., None].to(a.dtype)

    def _weights(self, t: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Rows ``(N, 4)`` of the control points at times ``t`` ``(N,)`` and the weights ``(N, 4)``
        of ``h`` and ``dh/dt`` on them (extrapolation included)."""
        u, u_in = self._parameter(t)
        n_segments = self.n_control - 3
        i, s = bspline.segment(u_in, n_segments)
        rows = i[:, None] + torch.arange(4, device=i.device)
        w_h, w_d = bspline.basis_and_derivative(s)
        if self.extrapolation == "linear":
            return rows, w_h + (u - u_in)[:, None] * w_d, w_d / self.knot_interval
        return rows, w_h, w_d * ((u == u_in)[:, None].to(w_d.dtype) / self.knot_interval)

    def dofs_and_rates(self, t: Tensor, dofs: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """``(h(t), dh/dt)`` ``(N, n_dofs)`` for times ``t`` ``(N,)`` in one pass (fewer ops than
        :meth:`forward` and :meth:`velocity` separately; the fast path's kinematics); with
        ``dofs`` ``(M,)``, only those columns, from those columns of the control points."""
        rows, w_h, w_hd = self._weights(t.reshape(-1))
        c = self.control_points(dofs).to(w_h.dtype)
        # each time's 4 control points, weighted (a dense (2N, K) basis product costs ~1.5x more)
        h = torch.bmm(torch.stack([w_h, w_hd], 1), c[rows])  # (N, 2, M)
        return h[:, 0].reshape(*t.shape, c.shape[1]), h[:, 1].reshape(*t.shape, c.shape[1])

    def dof_blocks(self, t: Tensor) -> list[tuple[str, Tensor, Tensor, Tensor, Tensor]]:
        """``h = B(t) c`` is linear in the control points: the basis is the Jacobian (see
        :meth:`MotionModel.dof_blocks`)."""
        rows, w_h, w_hd = self._weights(t.reshape(-1))
        return [("control", self.editable_dofs, rows, w_h, w_hd)]

    def translate(self, offset: Tensor | Sequence[float]) -> None:
        """Move the whole motion by ``offset`` ``(3,)`` (skeleton units) in the world: the root's
        X/Y/Z position channels of every control point, editable or locked, shift by it (the
        B-spline basis sums to one, so the root path moves rigidly). Not an edit: no gradient."""
        offset = torch.as_tensor(offset, dtype=torch.float64).reshape(-1)
        if offset.shape != (3,) or not torch.isfinite(offset).all():
            raise ValueError(f"offset must be 3 finite numbers, got {offset.tolist()}")
        root = self.skeleton.joint_names[0]
        base = self.skeleton.dof_slices[root].start
        channels = {c[0]: base + k for k, c in enumerate(self.skeleton.channels[0]) if c.endswith("position")}
        if sorted(channels) != ["X", "Y", "Z"]:
            raise ValueError(f"translating needs X/Y/Z position channels on the root {root!r}")
        editable = self.editable_dofs.tolist()
        locked = [i for i in range(self.n_dofs) if i not in editable]
        with torch.no_grad():
            for axis, i in zip("XYZ", (channels[a] for a in "XYZ")):
                delta = offset["XYZ".index(axis)]
                if i in editable:
                    self.control[:, editable.index(i)] += delta.to(self.control.dtype)
                else:
                    self.locked_control[:, locked.index(i)] += delta.to(self.locked_control.dtype)

    def extra_repr(self) -> str:
        start, end = self.time_range
        return (f"control={tuple(self.control.shape)} (editable DOFs of {self.n_dofs}), "
                f"knot_interval={self.knot_interval:.4g}s, time_range=({start:.4g}, {end:.4g}), "
                f"extrapolation={self.extrapolation!r}")
