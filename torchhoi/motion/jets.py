"""Kinematic jets: body-part states at given times with their analytic Jacobians (no autograd).

The fast edit path (:mod:`torchhoi.sim.linear`) needs, at a few dozen (time, part) pairs, the
part's world state *and* its derivatives with respect to the flat control vector ``u``. Autograd
through forward kinematics costs 5-9 ms (DESIGN.md section 2 item 4); this module computes them
in closed form with a few dozen batched tensor ops.

Forward kinematics runs only over the joints on the requested parts' chains. For a point ``x``
on joint ``k`` and the chain entries ``l = 1..L`` from the root to ``k`` (each joint's channels in
channel order), entry ``l`` has a rotation axis ``omega_l`` (world frame; zero for a translation
channel), the column ``J_l = omega_l x (x - p_l)`` (``p_l`` the joint's origin) or the
translation direction, and the DOF rate ``hd_l``. With::

    V_l = sum_{m >= l} J_m hd_m,     W_<l = sum_{m < l} omega_m hd_m,     W_>l = sum_{m > l} omega_m hd_m

the derivatives with respect to the DOFs ``h`` and their rates ``hd`` are exactly::

    dx/dh_l = J_l,                   dv/dh_l = omega_l x V_l + W_<l x J_l,     dv/dhd_l = J_l
    dw/dh_l = omega_l x W_>l,        dw/dhd_l = omega_l,                        dtheta/dh_l = omega_l

(``theta``: the world-frame rotation vector of a perturbation, ``dR = [dtheta]_x R``). They follow
from ``dJ_m/dh_l = omega_l x J_m`` for ``l <= m`` and ``omega_m x J_l`` for ``m < l`` (a rigid
rotation of the sub-chain, and the Jacobi identity). The DOFs depend on ``u`` through the
motion: :meth:`SplineMotion.dof_blocks` gives ``dh/dc = B(t)`` (the B-spline basis, separable
per DOF); parameters without such blocks (blend weights, time warps) get theirs by
``torch.func.jacfwd``. Accelerations (values only, for first-order extension in time) follow
from the same identities, ``a = sum_m (W_<=m x J_m + omega_m x V_>m) hd_m + J_m hdd_m`` and
``alpha = sum_m (W_<m x omega_m) hd_m + omega_m hdd_m``, with the DOFs' second derivatives
``hdd`` by central differences of their rates (the motion alone; the kinematics runs at the
requested times only). :func:`torchhoi.sim.simulate.replay` differences the parts' velocities
instead; the two agree to the differences' roundoff (~1e-9 relative).
"""
from __future__ import annotations

import warnings
import weakref
from typing import NamedTuple, Sequence

import torch
from torch import Tensor

from .._functional import call_with
from .body_part import BodyPart
from .chains import _Chains, _chains, _kinematics_any, compiled_sizes, point_values, set_compiled

__all__ = ["PointJets", "JetColumns", "point_jets", "point_jet_columns", "dof_rows", "point_values", "set_compiled", "compiled_sizes"]

_ACCEL_STEP = 1e-7  # as torchhoi.sim.simulate: events sit on spline knots, where the jerk jumps


class PointJets(NamedTuple):
    """States at ``N`` requests and their Jacobians ``(N, 3, n_u)`` with respect to ``u``."""

    position: Tensor
    rotation: Tensor
    velocity: Tensor
    angular_velocity: Tensor
    acceleration: Tensor
    angular_acceleration: Tensor
    d_position: Tensor
    d_rotation: Tensor
    d_velocity: Tensor
    d_angular_velocity: Tensor


def _chain_columns(chains: _Chains, which: Tensor, p, R, R_par, axes_local, hd: Tensor):
    """Each request's point ``x`` and rotation, its chain entries' world axes ``omega``
    (zero for translations), columns ``J = dx/dh`` and DOF rates ``(N, L, ...)``, and the entries'
    DOF indices."""
    N = which.shape[0]
    n = torch.arange(N)[:, None]
    k = chains.point_joint[which]
    Rj = R[torch.arange(N), k]
    x = p[torch.arange(N), k] + (Rj @ chains.offsets[which][:, :, None]).squeeze(-1)
    ej, kind, slot, dof = (t[which] for t in (chains.entry_joint, chains.entry_kind, chains.entry_slot,
                                              chains.entry_dof))
    R_par_e = R_par[n, ej]  # (N, L, 3, 3); a translation channel moves along its parent's axis
    rot_axis = (R_par_e @ axes_local[n, ej, slot.clamp(max=axes_local.shape[2] - 1), :, None]).squeeze(-1)
    trans_axis = R_par_e.gather(-1, slot.clamp(max=2)[..., None, None].expand(*slot.shape, 3, 1)).squeeze(-1)
    omega = rot_axis * (kind == 1)[..., None].to(x.dtype)
    J = torch.linalg.cross(omega, x[:, None, :] - p[n, ej], dim=-1) + trans_axis * (kind == 2)[..., None].to(x.dtype)
    rate = torch.cat([hd, torch.zeros(N, 1, dtype=x.dtype)], -1)[n, dof][..., None]
    return x, Rj @ chains.rotations[which], omega, J, rate, dof


class JetColumns(NamedTuple):
    """The Jacobian of :class:`PointJets`' four fields (position, rotation, velocity, angular
    velocity: 12 rows a request) in sparse form: request ``n``'s entry ``k`` is the derivative
    with respect to ``u[index[n, k]]``, ``values[n, :, k]`` (``index`` ``(N, K)``, ``values``
    ``(N, 12, K)``; a column may appear in several parts, whose entries then add)."""

    index: Tensor
    values: Tensor


def point_jets(points: Sequence[BodyPart], which: Tensor, times: Tensor, columns: dict[str, slice], n_u: int,
               *, prefix: str) -> PointJets:
    """States of ``points[which[n]]`` at ``times[n]`` ``(N,)`` and their Jacobians with respect
    to the flat control vector (``n_u`` entries; ``columns`` maps the scene's control parameter
    names to their slices, ``prefix`` is the motion's name in the scene, e.g.
    ``"characters.juggler."``). All points ride on the same motion."""
    states, parts = point_jet_columns(points, which, times, columns, prefix=prefix)
    N = times.shape[0]
    D = torch.zeros(N, 4, 3, n_u, dtype=states[0].dtype)  # position, rotation, velocity, angular velocity
    flat = D.view(N, 12, n_u)
    for part in parts:
        flat.scatter_add_(2, part.index[:, None, :].expand(N, 12, -1), part.values)
    return PointJets(*states, D[:, 0], D[:, 1], D[:, 2], D[:, 3])


def point_jet_columns(points: Sequence[BodyPart], which: Tensor, times: Tensor, columns: dict[str, slice], *,
                      prefix: str, accelerations: bool = True) -> tuple[tuple[Tensor, ...], list[JetColumns]]:
    """:func:`point_jets`' states (``accelerations=False``: without the two accelerations, whose
    DOF second derivatives cost two more evaluations of the motion) and its Jacobian as the
    sparse :class:`JetColumns` parts it is made of (a request's B-spline support, a motion's
    local columns, the dense ones)."""
    motion = points[0].motion
    skeleton = motion.skeleton
    chains = _chains(skeleton, tuple(p.joint for p in points), points)
    N = times.shape[0]
    h_step = _ACCEL_STEP
    with torch.no_grad():
        if accelerations:
            # the DOFs' second derivatives by central differences of their rates (the motion
            # alone: no kinematics at the shifted times), the accelerations then in closed form below
            h3, hd3 = motion.dofs_and_rates(torch.cat([times, times - h_step, times + h_step]))
            h, hd = h3[:N], hd3[:N]
            hdd = (hd3[2 * N:] - hd3[N:2 * N]) / (2 * h_step)
        else:
            h, hd = motion.dofs_and_rates(times)
        p, R, R_par, axes_local = _kinematics_any(skeleton, chains, h)
        x, Rx, omega, J, rate, dof = _chain_columns(chains, which, p, R, R_par, axes_local, hd)
        Jr, Wr = J * rate, omega * rate
        vx, wx = Jr.sum(1), Wr.sum(1)
        V_from = Jr.flip(1).cumsum(1).flip(1)
        W_upto = Wr.cumsum(1)
        W_before, W_after = W_upto - Wr, W_upto[:, -1:] - W_upto
        states: tuple[Tensor, ...] = (x, Rx, vx, wx)
        if accelerations:
            # dJ_m/dt = W_<=m x J_m + omega_m x V_>m and d omega_m/dt = W_<m x omega_m (the
            # identities above, summed against the rates)
            rate2 = torch.cat([hdd, torch.zeros(N, 1, dtype=x.dtype)], -1)[torch.arange(N)[:, None], dof][..., None]
            acc = ((torch.linalg.cross(W_upto, J, dim=-1) + torch.linalg.cross(omega, V_from - Jr, dim=-1)) * rate
                   + J * rate2).sum(1)
            ang_acc = (torch.linalg.cross(W_before, omega, dim=-1) * rate + omega * rate2).sum(1)
            states = (*states, acc, ang_acc)
        dv_dh = torch.linalg.cross(omega, V_from, dim=-1) + torch.linalg.cross(W_before, J, dim=-1)
        dw_dh = torch.linalg.cross(omega, W_after, dim=-1)

        by_h = torch.stack([J, omega, dv_dh, dw_dh], 1)  # (N, 4, L, 3)
        by_hd = torch.stack([torch.zeros_like(J), torch.zeros_like(J), J, omega], 1)
        parts = []
        blocks, local, dense = _control_parameters(motion, times, columns, prefix)
        for full, dofs, rows, W_h, W_hd in blocks:
            # e -> chain entry holding DOF dofs[e] (or L: a zero column), per point, then per request
            E = dofs.shape[0]
            lmap = _entry_map(chains, dofs)[which]  # (N, E)
            zero = torch.zeros(N, 4, 1, 3, dtype=x.dtype)
            gh = torch.cat([by_h, zero], 2).gather(2, lmap[:, None, :, None].expand(N, 4, -1, 3))  # (N, 4, E, 3)
            ghd = torch.cat([by_hd, zero], 2).gather(2, lmap[:, None, :, None].expand(N, 4, -1, 3))
            # (N, 12, R, E): only the R rows of the local support carry weight
            block = gh.permute(0, 1, 3, 2).reshape(N, 12, 1, E) * W_h[:, None, :, None] + \
                ghd.permute(0, 1, 3, 2).reshape(N, 12, 1, E) * W_hd[:, None, :, None]
            index = columns[full].start + rows[:, :, None] * E + torch.arange(E)  # (N, R, E)
            parts.append(JetColumns(index.reshape(N, -1), block.reshape(N, 12, -1)))
        for full, jac in local:  # each DOF's columns on its own support: (N, 4, 3, C) blocks
            M = jac.dofs.shape[0]
            lmap = _entry_map(chains, jac.dofs)[which]  # (N, M): the chain entry holding DOF m, or L
            zero = torch.zeros(N, 4, 1, 3, dtype=x.dtype)
            gh = torch.cat([by_h, zero], 2).gather(2, lmap[:, None, :, None].expand(N, 4, M, 3))  # (N, 4, M, 3)
            ghd = torch.cat([by_hd, zero], 2).gather(2, lmap[:, None, :, None].expand(N, 4, M, 3))
            block = torch.einsum("nqmc,nmk->nqck", gh, jac.d_h.to(x.dtype)) + \
                torch.einsum("nqmc,nmk->nqck", ghd, jac.d_hd.to(x.dtype))
            parts.append(JetColumns(columns[full].start + jac.columns, block.reshape(N, 12, -1)))
        if dense:
            d_h, d_hd = _dense_dof_jacobians(motion, [name[len(prefix):] for name in dense], times)
            zero = torch.zeros(N, 1, d_h.shape[-1], dtype=x.dtype)
            gh = torch.cat([d_h, zero], 1)[torch.arange(N)[:, None], dof]  # (N, L, Pd)
            ghd = torch.cat([d_hd, zero], 1)[torch.arange(N)[:, None], dof]
            cols = torch.einsum("nqlc,nlp->nqcp", by_h, gh) + torch.einsum("nqlc,nlp->nqcp", by_hd, ghd)
            index = torch.cat([torch.arange(columns[name].start, columns[name].stop) for name in dense])
            parts.append(JetColumns(index.expand(N, -1), cols.reshape(N, 12, -1)))
        # the offset arm of the point: x = p_j + R_j o moves with the joint's rotation (already in
        # J through x), and the point's rotation perturbation is the joint's.
        return states, parts


def dof_rows(motion, times: Tensor, weights: Tensor, owner: Tensor, n_rows: int, columns: dict[str, slice],
             n_u: int, *, prefix: str) -> Tensor:
    """Rows ``r_m = sum_{n : owner[n] = m} weights[n] . dh(times[n]) / du`` ``(n_rows, n_u)``: a
    function of the motion's DOFs ``h`` at sample times, differentiated by its weights
    ``(N, n_dofs)`` (its gradient in the pose at ``times[n]``), chained to the flat control
    vector (``columns``, ``n_u`` and ``prefix`` as in :func:`point_jets`): the separable blocks of
    :meth:`~torchhoi.motion.MotionModel.dof_blocks` (each time's 4 control rows) scattered, any
    other parameter by :func:`_dense_dof_jacobians`. No kinematics: for constraints on the
    joints' own rotations (:class:`~torchhoi.edit.WithinData`)."""
    N, n_dofs = weights.shape
    out = torch.zeros(n_rows * n_u, dtype=weights.dtype)
    padded = torch.cat([weights, torch.zeros(N, 1, dtype=weights.dtype)], -1)  # (a DOF -1: no DOF)
    blocks, local, dense = _control_parameters(motion, times, columns, prefix)
    for full, dofs, rows, W_h, _ in blocks:
        E = dofs.shape[0]
        g = padded[:, torch.where(dofs >= 0, dofs, torch.full_like(dofs, n_dofs))]  # (N, E)
        index = owner[:, None, None] * n_u + columns[full].start + rows[:, :, None] * E + torch.arange(E)
        out.scatter_add_(0, index.reshape(-1), (W_h[:, :, None] * g[:, None, :]).reshape(-1))
    for full, jac in local:  # weights . dh/dp on each time's support, scattered to its row
        values = torch.einsum("nm,nmc->nc", weights[:, jac.dofs], jac.d_h.to(weights.dtype))
        index = owner[:, None] * n_u + columns[full].start + jac.columns
        out.scatter_add_(0, index.reshape(-1), values.reshape(-1))
    out = out.view(n_rows, n_u)
    if dense:
        d_h, _ = _dense_dof_jacobians(motion, [name[len(prefix):] for name in dense], times)  # (N, n_dofs, P)
        per_row = torch.zeros(n_rows, d_h.shape[-1], dtype=weights.dtype).index_add_(
            0, owner, torch.einsum("nd,ndp->np", weights, d_h))
        offset = 0
        for name in dense:
            size = columns[name].stop - columns[name].start
            out[:, columns[name]] = per_row[:, offset: offset + size]
            offset += size
    return out


def _control_parameters(motion, times: Tensor, columns: dict[str, slice], prefix: str) -> tuple[list, list, list[str]]:
    """How the motion's control parameters are differentiated at ``times``: its separable blocks
    (:meth:`~torchhoi.motion.MotionModel.dof_blocks`) that are controls, as ``(full name, dofs,
    rows, W_h, W_hd)``; those it gives on their local support (a model's ``local_jacobians``,
    :class:`~torchhoi.motion.base.LocalJacobians`), as ``(full name, local)``; and the full names of
    its other control parameters (the dense ones, :func:`_dense_dof_jacobians`)."""
    blocks, covered = [], set()
    for name, dofs, rows, W_h, W_hd in motion.dof_blocks(times):
        full = prefix + name
        covered.add(full)
        if full in columns and dofs.numel():
            blocks.append((full, dofs, rows, W_h, W_hd))
    local_of = getattr(motion, "local_jacobians", None)
    local, dense = [], []
    for name, sl in columns.items():
        if not name.startswith(prefix) or name in covered or sl.stop <= sl.start:
            continue
        jac = None if local_of is None else local_of(name[len(prefix):], times)
        if jac is not None:
            local.append((name, jac))
        else:
            dense.append(name)
    return blocks, local, dense


_ENTRY_MAPS: dict = {}


def _entry_map(chains: _Chains, dofs: Tensor) -> Tensor:
    """For each of the chains' points ``(P, E)``: the chain entry that holds DOF ``dofs[e]``, or
    ``L`` (a zero column) where the DOF is not on its chain (cached: it depends on the skeleton
    and the motion's editable DOFs only)."""
    key = (id(chains.entry_dof), tuple(dofs.tolist()))
    hit = _ENTRY_MAPS.get(key)
    if hit is not None and hit[0] is chains.entry_dof:
        return hit[1]
    entry_dof = chains.entry_dof  # (P, L)
    match = entry_dof[:, :, None] == dofs[None, None, :]  # (P, L, E)
    L = entry_dof.shape[1]
    lmap = torch.where(match.any(1), match.to(torch.long).argmax(1), torch.full_like(dofs, L)[None])
    _ENTRY_MAPS[key] = (entry_dof, lmap)
    return lmap


def _dense_dof_jacobians(motion, names: list[str], times: Tensor) -> tuple[Tensor, Tensor]:
    """``dh/dp`` and ``dhd/dp`` ``(N, n_dofs, P)`` for the motion's parameters ``names``: from the
    motion's own ``parameter_jacobians(name, times)`` where it gives them (a local form, e.g.
    :class:`~torchhoi.motion.LatentMotion`'s codes), the others by forward mode, or by reverse mode
    for a motion with an op that has no forward-mode rule for its derivative (``dhd/dp`` is
    forward over forward: ``nn.SiLU``'s ``silu_backward`` has none), with a warning the first time."""
    local = getattr(motion, "parameter_jacobians", None)
    own = {} if local is None else {n: local(n, times) for n in names}
    own = {n: v for n, v in own.items() if v is not None}
    if own:
        rest = [n for n in names if n not in own]
        if rest:
            generic = _forward_mode_jacobians(motion, rest, times)
            sizes = [dict(motion.named_parameters())[n].numel() for n in rest]
            for n, d_h, d_hd in zip(rest, generic[0].split(sizes, -1), generic[1].split(sizes, -1)):
                own[n] = (d_h, d_hd)
        return torch.cat([own[n][0] for n in names], -1), torch.cat([own[n][1] for n in names], -1)
    return _forward_mode_jacobians(motion, names, times)


def _forward_mode_jacobians(motion, names: list[str], times: Tensor) -> tuple[Tensor, Tensor]:
    """:func:`_dense_dof_jacobians` by ``torch.func.jacfwd`` (or ``jacrev``)."""
    params = dict(motion.named_parameters())
    shapes = [params[n].shape for n in names]
    flat = torch.cat([params[n].detach().reshape(-1) for n in names])

    def dofs(z: Tensor):
        values, offset = {}, 0
        for name, shape in zip(names, shapes):
            size = int(torch.Size(shape).numel())
            values[name] = z[offset: offset + size].reshape(shape)
            offset += size
        return torch.func.functional_call(motion, values, (times,)), call_with(motion, values, motion.velocity, times)

    if motion not in _REVERSE_MODE:
        try:
            return torch.func.jacfwd(dofs)(flat)
        except NotImplementedError as exc:  # "Trying to use forward AD with ... that does not support it"
            _REVERSE_MODE.add(motion)
            warnings.warn(f"{type(motion).__name__}: {exc} The closed-form edit path takes this motion's "
                          "parameter Jacobians by reverse mode (torch.func.jacrev) instead: the same rows, "
                          "slower in the number of DOF outputs.", RuntimeWarning, stacklevel=2)
    return torch.func.jacrev(dofs)(flat)


#: Motions whose parameter Jacobians are taken by reverse mode (forward mode failed on them once).
_REVERSE_MODE: "weakref.WeakSet" = weakref.WeakSet()
