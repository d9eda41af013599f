"""``LatentMotion``: a motion drawn through a pose prior, its latent codes as the controls.

Symbols: codes ``c_0 .. c_{K-1}`` ``(K, L)`` (the parameter ``codes``, what an edit moves) on
uniform cubic B-spline knots every ``dt_k`` seconds, the latent path
``z(t) = sum_j B_j(s) c_{i+j}`` (:mod:`~torchhoi.motion.bspline`; C2, each time on 4 codes), the
prior's decoder ``y = d(z)`` (:class:`~torchhoi.motion.PosePrior`), and a ``base`` motion::

    h(t)[m]  = d(z(t))[m]           for the driven DOFs m: modelled by the prior and editable
    h(t)[o]  = base(t)[o]           every other DOF (the root's path, locked joints)
    dh/dt[m] = d'(z(t)) z'(t)       (forward mode: :meth:`~torchhoi.motion.PosePrior.decode_with_rate`)

so every pose the edit reaches is one the prior decodes: joints move together as in the data,
inside its ranges, and the codes are penalised by the prior's own density (``|c|^2`` under the
identity metric is the code's negative log-prior). With ``residual=True`` the driven DOFs are
instead ``base(t)[m] + d(z(t))[m] - d(z_0(t))[m]`` (``z_0`` the codes it was made with, a
buffer): the input is kept exactly, however far from the data it lies (a crude key-posed
motion), an edit of the codes adds a change the prior decodes, and the base's own controls stay
controls: weight them above the codes (:meth:`~torchhoi.sim.Scene.set_weight`) and the edit
moves the way the data does wherever that can meet the constraints, the spline where it cannot. For the editor's rows (:mod:`~torchhoi.motion.jets`)
:meth:`LatentMotion.local_jacobians` gives the Jacobians on their local support (``4 L`` of the
``K L`` codes a time, scattered into the rows; :meth:`~LatentMotion.parameter_jacobians` spreads
them over every code)::

    dh/dc_{i+j}  = J(t) B_j(s),      d(dh/dt)/dc_{i+j} = H(t) B_j(s) + J(t) B'_j(s) / dt_k

with ``J = d'(z)`` and ``H = d/dz (d'(z) z')`` from one forward-over-forward pass (``L`` tangents
instead of ``K L``). Outside the knots the path is clamped (the end pose held, zero velocity).

:func:`fit_latent` finds codes for a motion or clip: encode its frames, least-squares knots
through the codes, then Gauss-Newton on the driven DOFs (Levenberg-Marquardt damping).
"""
from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from ..bvh import Clip
from . import bspline
from .base import LocalJacobians, MotionModel
from .pose_prior import PosePrior
from .spline import SplineMotion

__all__ = ["LatentMotion", "code_metric", "fit_latent"]


class LatentMotion(MotionModel):
    """DOFs through a pose prior (see the module docstring).

    Args:
        prior: the pose prior; frozen.
        base: the motion giving every DOF the prior does not drive (and the time range); its
            parameters stay controls unless frozen (a base parameter that only moves driven DOFs
            moves nothing: :func:`fit_latent` freezes those).
        codes: ``(K, L)`` latent codes on the knots, ``K >= 4``.
        knot_interval: seconds between knots; the knots start at ``base``'s start time.
        residual: add the prior's change to the base instead of replacing it (module docstring).
    """

    def __init__(self, prior: PosePrior, base: MotionModel, codes: Tensor, knot_interval: float, *,
                 residual: bool = False) -> None:
        super().__init__(base.skeleton)
        codes = torch.as_tensor(codes)
        if codes.dim() != 2 or codes.shape[1] != prior.latent_size or codes.shape[0] < 4:
            raise ValueError(f"codes must be (K >= 4, {prior.latent_size}), got {tuple(codes.shape)}")
        if not knot_interval > 0:
            raise ValueError(f"knot_interval must be positive, got {knot_interval!r}")
        self.prior = prior.requires_grad_(False)
        self.base = base
        self.codes = nn.Parameter(codes.clone())
        self.residual = bool(residual)
        self.register_buffer("reference_codes", codes.detach().clone())
        self.knot_interval = float(knot_interval)
        self.start_time = float(base.time_range[0])
        outputs, driven = prior.driven(self.skeleton)
        # decoder outputs that drive a DOF, and the one-hot map putting them in the DOF layout
        self.register_buffer("_outputs", outputs, persistent=False)
        self.register_buffer("driven_dofs", driven, persistent=False)
        place = torch.zeros(len(self.driven_dofs), self.n_dofs, dtype=codes.dtype)
        place[torch.arange(len(self.driven_dofs)), self.driven_dofs] = 1.0
        self.register_buffer("_place", place, persistent=False)
        keep = torch.ones(self.n_dofs, dtype=codes.dtype)
        if not self.residual:
            keep[self.driven_dofs] = 0.0
        self.register_buffer("_keep", keep, persistent=False)

    @property
    def time_range(self) -> tuple[float, float]:
        return self.base.time_range

    @property
    def n_codes(self) -> int:
        """``K``, the number of knots."""
        return self.codes.shape[0]

    def _weights(self, t: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Rows ``(*t.shape, 4)`` of the codes at ``t`` and the weights of ``z`` and ``dz/dt`` on them."""
        u = (t - self.start_time) / self.knot_interval
        n_segments = self.n_codes - 3
        u_in = u.clamp(0, n_segments)
        i, s = bspline.segment(u_in, n_segments)
        rows = i[..., None] + torch.arange(4, device=t.device)
        w_h = bspline.basis(s)
        w_d = bspline.basis_derivative(s) * ((u == u_in)[..., None].to(s.dtype) / self.knot_interval)
        return rows, w_h, w_d

    def latent_path(self, t: Tensor) -> tuple[Tensor, Tensor]:
        """``(z(t), dz/dt)`` ``(*t.shape, L)``."""
        rows, w_h, w_d = self._weights(t)
        return _mix(self.codes[rows], w_h, w_d)

    def _decoded(self, t: Tensor) -> tuple[Tensor, Tensor]:
        """The driven DOFs' values and rates ``(*t.shape, M)``."""
        rows, w_h, w_d = self._weights(t)
        c = self.codes[rows]  # (..., 4, L)
        if self.residual:  # the reference path in the same decoder pass
            c = torch.stack([c, self.reference_codes.to(c.dtype)[rows]])
        z, z_dot = _mix(c, w_h, w_d)
        y, y_dot = self.prior.decode_with_rate(z, z_dot)
        if self.residual:
            y, y_dot = y[0] - y[1], y_dot[0] - y_dot[1]
        return y[..., self._outputs], y_dot[..., self._outputs]

    def forward(self, t: Tensor) -> Tensor:
        return self.dofs_and_rates(t)[0]

    def velocity(self, t: Tensor) -> Tensor:
        return self.dofs_and_rates(t)[1]

    def dofs_and_rates(self, t: Tensor, dofs: Tensor | None = None) -> tuple[Tensor, Tensor]:
        h0, v0 = self.base.dofs_and_rates(t)
        y, y_dot = self._decoded(t)
        place = self._place.to(y.dtype)
        keep = self._keep.to(h0.dtype)
        h, v = h0 * keep + y @ place, v0 * keep + y_dot @ place
        return (h, v) if dofs is None else (h[..., dofs], v[..., dofs])

    def dof_blocks(self, t: Tensor) -> list[tuple[str, Tensor, Tensor, Tensor, Tensor]]:
        """The base's blocks, with each DOF the prior drives marked ``-1`` (it moves nothing: no
        chain entry matches it, so its column is zero); ``codes`` come from :meth:`local_jacobians`."""
        driven = self._keep == 0
        return [(f"base.{name}", torch.where(driven[dofs], torch.full_like(dofs, -1), dofs), rows, W_h, W_hd)
                for name, dofs, rows, W_h, W_hd in self.base.dof_blocks(t)]

    def local_jacobians(self, name: str, t: Tensor) -> LocalJacobians | None:
        """The parameter ``name == "codes"``'s Jacobians at times ``t`` ``(N,)`` on their local
        support (module docstring): each time's 4 knots' codes, ``C = 4 L`` columns of the flat
        codes, for the driven DOFs only; None for any other parameter."""
        if name != "codes":
            return None
        t = t.reshape(-1)
        N, L = t.shape[0], self.codes.shape[1]
        d_h, d_hd, rows = self._code_jacobians(t, rates=True)
        columns = (rows[:, :, None] * L + torch.arange(L, device=t.device)).reshape(N, 4 * L)
        return LocalJacobians(self.driven_dofs, columns, d_h.reshape(N, -1, 4 * L), d_hd.reshape(N, -1, 4 * L))

    def parameter_jacobians(self, name: str, t: Tensor) -> tuple[Tensor, Tensor] | None:
        """``(dh/dp, d(dh/dt)/dp)`` ``(N, n_dofs, P)`` for the parameter ``name == "codes"``: the
        local form spread over every code (the knots a time does not rest on: zero); None for any
        other parameter (the generic forward-mode path)."""
        if name != "codes":
            return None
        t = t.reshape(-1)
        d_h, d_hd, rows = self._code_jacobians(t, rates=True)
        out_h = torch.zeros(t.shape[0], self.n_dofs, self.codes.numel(), dtype=d_h.dtype, device=d_h.device)
        out_hd = torch.zeros_like(out_h)
        out_h[:, self.driven_dofs] = self._spread(d_h, rows)
        out_hd[:, self.driven_dofs] = self._spread(d_hd, rows)
        return out_h, out_hd

    def _spread(self, per_knot: Tensor, rows: Tensor) -> Tensor:
        """``(N, M, 4, L)`` on each time's knots ``rows (N, 4)`` -> ``(N, M, K L)`` over every code."""
        (N, M), (K, L) = per_knot.shape[:2], self.codes.shape
        full = torch.zeros(N, M, K, L, dtype=per_knot.dtype, device=per_knot.device)
        return full.scatter_add_(2, rows[:, None, :, None].expand(N, M, 4, L), per_knot).reshape(N, M, K * L)

    def _code_jacobians(self, t: Tensor, *, rates: bool) -> tuple[Tensor, Tensor | None, Tensor]:
        """The driven DOFs' ``dh/dc`` on each time's 4 knots ``(N, M, 4, L)`` at times ``t``
        ``(N,)``, with ``rates`` ``d(dh/dt)/dc`` (else None), and the knots ``(N, 4)``: ``J``
        (and ``H``) at each time by forward mode over the decoder's value and rate, times the
        knots' basis weights."""
        outputs = self._outputs
        with torch.no_grad():
            rows, w_h, w_d = self._weights(t)
            z, z_dot = _mix(self.codes.detach()[rows], w_h, w_d)
            if not rates:
                J = torch.func.vmap(torch.func.jacfwd(lambda zz: self.prior.decode(zz)[outputs]))(z)  # (N, M, L)
                return J[:, :, None, :] * w_h[:, None, :, None], None, rows

            def value_and_rate(zz: Tensor, zd: Tensor) -> tuple[Tensor, Tensor]:
                y, y_dot = self.prior.decode_with_rate(zz, zd)
                return y[outputs], y_dot[outputs]

            J, H = torch.func.vmap(torch.func.jacfwd(value_and_rate))(z, z_dot)  # (N, M, L) each
            d_h = J[:, :, None, :] * w_h[:, None, :, None]
            d_hd = H[:, :, None, :] * w_h[:, None, :, None] + J[:, :, None, :] * w_d[:, None, :, None]
            return d_h, d_hd, rows

    def extra_repr(self) -> str:
        start, end = self.time_range
        return (f"codes={tuple(self.codes.shape)}, knot_interval={self.knot_interval:.4g}s, "
                f"driven DOFs={len(self.driven_dofs)} of {self.n_dofs}, time_range=({start:.4g}, {end:.4g})")


def fit_latent(prior: PosePrior, motion: MotionModel | tuple, *, knot_spacing: int = 12, fps: float = 120.0,
               iterations: int = 20, residual: bool = False, freeze_driven_base: bool = True) -> LatentMotion:
    """A :class:`LatentMotion` through ``prior`` following ``motion`` (a motion model, the base,
    or a ``(skeleton, clip)`` pair, whose spline fit becomes the base), knots every ``knot_spacing``
    frames at ``fps``.

    The codes: each frame's encoded ``mu``, a least-squares B-spline through them, then
    ``iterations`` damped Gauss-Newton steps on the driven DOFs' error in the prior's normalised
    units (the step kept only where it lowers it). With ``freeze_driven_base`` the base's
    parameters that move driven DOFs only are frozen (they would move nothing; not with
    ``residual``, where the fit's codes become the reference ``z_0`` and the input is kept exactly).

    >>> import torchhoi
    >>> from torchhoi.motion import load_prior
    >>> skeleton, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_02_02_walk.bvh"), scale=torchhoi.CMU_UNIT,
    ...                                    drop_first_frame=True)
    >>> walk = fit_latent(load_prior(), (skeleton, clip.trimmed(0, 121)), iterations=3)
    >>> walk.codes.shape
    torch.Size([13, 16])
    """
    if isinstance(motion, tuple):
        skeleton, clip = motion
        if not isinstance(clip, Clip):
            raise TypeError("motion must be a MotionModel or a (skeleton, clip) pair")
        motion = SplineMotion.fit(skeleton, clip, knot_spacing)
    if not isinstance(motion, MotionModel):
        raise TypeError(f"motion must be a MotionModel or a (skeleton, clip) pair, got {type(motion).__name__}")
    if knot_spacing < 1 or iterations < 0:
        raise ValueError("knot_spacing must be >= 1 frame and iterations >= 0")
    start, end = motion.time_range
    times = motion.times(fps)
    n_segments = max(1, math.ceil((times.numel() - 1) / knot_spacing))
    interval = (end - start) / n_segments if end > start else 1.0 / fps
    modelled = prior.modelled_dofs(motion.skeleton)
    if prior.driven(motion.skeleton)[0].numel() == 0:
        raise ValueError("no DOF of this motion is both modelled by the prior and editable: a latent motion would move nothing")
    with torch.no_grad():
        target = motion(times).to(torch.float64)[:, modelled]
        mu, _ = prior.encode(target)
        A = bspline.design_matrix((times - start) / interval, n_segments + 3)
        codes = torch.linalg.lstsq(A, mu, driver="gelsd").solution
    fitted = LatentMotion(prior, motion, codes, interval)
    _refine(fitted, times, target, iterations)
    if residual:
        return LatentMotion(prior, motion, fitted.codes.detach(), interval, residual=True)
    if freeze_driven_base:
        for name, dofs, *_ in fitted.base.dof_blocks(times[:1]):
            if dofs.numel() and bool((fitted._keep[dofs] == 0).all()):
                fitted.base.get_parameter(name).requires_grad_(False)
    return fitted


def code_metric(model: LatentMotion, *, fps: float = 30.0, acceleration: float = 10.0, ridge: float = 1e-3) -> Tensor:
    """An SPD metric ``(K L, K L)`` for ``model``'s codes (``scene.set_metric(<its prior group>, M)``)::

        M = sum_t J(t)^T J(t)  +  a s sum_t A(t)^T A(t)  +  r tr(.)/n I

    ``J(t) = dh_driven(t)/dc`` at ``fps`` over the time range (the pull-back of the driven DOFs:
    the smallest change of the motion), ``A(t)`` its second difference in time (``a`` =
    ``acceleration`` weighs how much smoother than small the change should be, ``s`` scales the
    term to the first's trace), ``r`` = ``ridge`` (the codes' own prior ``|c|^2``, keeping ``M``
    definite where the decoder is flat). Taken at the current codes."""
    times = model.times(fps)
    if times.numel() < 3:
        raise ValueError("code_metric needs a time range of at least 3 samples at fps")
    d_h, _, rows = model._code_jacobians(times, rates=False)
    J = model._spread(d_h, rows)  # (T, M, P)
    G = torch.einsum("tdp,tdq->pq", J, J)
    if acceleration:
        A = (J[2:] - 2 * J[1:-1] + J[:-2]) * fps ** 2
        Ga = torch.einsum("tdp,tdq->pq", A, A)
        G = G + acceleration * Ga * (G.trace() / Ga.trace().clamp(min=1e-300))
    n = G.shape[0]
    return G + ridge * (G.trace() / n) * torch.eye(n, dtype=G.dtype, device=G.device)


def _refine(model: LatentMotion, times: Tensor, target: Tensor, iterations: int) -> None:
    """Damped Gauss-Newton on ``codes`` for ``min |(h_driven(t) - target_driven) / std|^2``, the
    Jacobian from the local support (``LatentMotion._code_jacobians``)."""
    outputs = model._outputs
    scale = model.prior.std[outputs]
    goal = target[:, outputs]

    def residual() -> Tensor:
        with torch.no_grad():
            return ((model._decoded(times)[0] - goal) / scale).reshape(-1)

    damping = 1e-3
    cost = residual().pow(2).sum()
    for _ in range(iterations):
        r = residual()
        d_h, _, rows = model._code_jacobians(times, rates=False)
        J = (model._spread(d_h, rows) / scale[:, None]).reshape(r.shape[0], -1)
        JtJ, g = J.T @ J, J.T @ r
        start = model.codes.detach().clone()
        while damping <= 1e8:
            step = torch.linalg.solve(JtJ + damping * torch.diag(JtJ.diagonal() + 1e-12), -g)
            with torch.no_grad():
                model.codes.copy_(start + step.reshape(start.shape))
            new = residual().pow(2).sum()
            if bool(new < cost):
                cost, damping = new, max(damping / 3, 1e-9)
                break
            damping *= 10
        else:
            with torch.no_grad():
                model.codes.copy_(start)
            return


def _mix(c: Tensor, w_h: Tensor, w_d: Tensor) -> tuple[Tensor, Tensor]:
    """``(z, dz/dt)`` from each time's 4 codes ``c`` ``(..., 4, L)`` and their weights ``(..., 4)``."""
    return (w_h[..., None] * c).sum(-2), (w_d[..., None] * c).sum(-2)
