"""Foot skating: measure feet sliding while planted, and remove it by a least-squares IK step.

Symbols: foot points ``x_p(t)`` (ankle, toe tip; any body parts), frames ``t_f``, the up axis
(+Y), a foot *in contact* when its height is within ``contact_height`` of its lowest height over
the clip. Sliding speed is the horizontal speed ``|v_xz|`` during contact; slide distance its
integral over contact frames. Blending two clips introduces skating (Jain & Liu, section 5.2).

Clean-up (:func:`remove_foot_skating`): for every contact interval the target is the point's mean
horizontal position over the interval; the residual ``C(u) = x_xz(t_f; u) - target`` at the
contact frames is driven to zero by Gauss-Newton steps of smallest parameter change,
``du = -J^T (J J^T + lambda I)^{-1} C`` with ``J = dC/du`` from one ``torch.func.jacrev`` over the
model's parameters (the same machinery as the editor), so it works for any motion model.
"""
from __future__ import annotations

import copy
from typing import NamedTuple, Sequence

import torch
from torch import Tensor, nn

from .base import MotionModel
from .body_part import BodyPart, body_part_states

__all__ = ["FootSkating", "measure_foot_skating", "foot_parts", "remove_foot_skating", "FootSkatingCleanup"]


class FootSkating(NamedTuple):
    """Per frame and foot point: ``contact`` ``(F, P)`` bool, horizontal ``speed`` ``(F, P)`` m/s;
    per point: ``mean_contact_speed`` ``(P,)`` m/s and ``slide_distance`` ``(P,)`` m."""

    contact: Tensor
    speed: Tensor
    mean_contact_speed: Tensor
    slide_distance: Tensor


def measure_foot_skating(positions: Tensor, frame_time: float, *, contact_height: float = 0.03,
                         contact_speed: float | None = 1.0, contact: Tensor | None = None,
                         up_axis: int = 1) -> FootSkating:
    """Skating of foot points ``positions`` ``(F, P, 3)`` sampled every ``frame_time`` seconds.

    A point is in contact where its height is within ``contact_height`` of its planted height
    (its 10th-percentile height over the clip, robust to a toe dipping through the floor) and,
    unless ``contact_speed`` is None, its horizontal speed is below ``contact_speed`` (swing
    phases pass low over the floor fast). Pass ``contact`` ``(F, P)`` to use known contacts (for
    example those of the source clip of a blend) instead.
    """
    if positions.dim() != 3 or positions.shape[-1] != 3:
        raise ValueError(f"positions must be (frames, points, 3), got {tuple(positions.shape)}")
    p = positions.detach()
    horizontal = [a for a in range(3) if a != up_axis]
    velocity = torch.gradient(p[..., horizontal], spacing=frame_time, dim=0)[0]
    speed = torch.linalg.vector_norm(velocity, dim=-1)
    if contact is None:
        height = p[..., up_axis]
        planted = torch.quantile(height, 0.1, dim=0)
        contact = height <= planted + contact_height
        if contact_speed is not None:
            contact = contact & (speed <= contact_speed)
    elif contact.shape != speed.shape:
        raise ValueError(f"contact must have shape {tuple(speed.shape)}, got {tuple(contact.shape)}")
    in_contact = contact.to(speed.dtype)
    mean = (speed * in_contact).sum(0) / in_contact.sum(0).clamp(min=1)
    return FootSkating(contact, speed, mean, (speed * in_contact).sum(0) * frame_time)


def foot_parts(motion: MotionModel) -> list[BodyPart]:
    """Heel and toe points of each foot, found by name: every joint named ``*foot*`` (the ankle;
    CMU ``LeftFoot``, DAZ ``lFoot``) and every end site below a ``*foot*`` or ``*toe*`` joint (the
    toe tip; CMU ``LeftToeBase_end``, DAZ ``lFoot_end``)."""
    skeleton = motion.skeleton
    parts = [BodyPart.on(motion, j) for j, n in enumerate(skeleton.joint_names) if "foot" in n.lower()]
    for s, j in enumerate(skeleton.end_site_parents.tolist()):
        n = skeleton.joint_names[j].lower()
        if "foot" in n or "toe" in n:
            parts.append(BodyPart.on(motion, j, skeleton.end_site_offsets[s], name=skeleton.end_site_names[s]))
    if not parts:
        raise ValueError("no joint name contains 'foot' or 'toe'; pass the foot parts explicitly")
    return parts


class FootSkatingCleanup(NamedTuple):
    """Result of :func:`remove_foot_skating`: the cleaned ``motion`` (a copy), skating ``before``
    and ``after``, and the max horizontal residual (m) at the pinned frames after each iteration."""

    motion: MotionModel
    before: FootSkating
    after: FootSkating
    residuals: list[float]


def _positions(motion: MotionModel, parts: Sequence[BodyPart], t: Tensor) -> Tensor:
    return torch.stack([s.position for s in body_part_states(parts, t)], dim=-2)  # (F, P, 3)


def _contact_targets(positions: Tensor, contact: Tensor) -> Tensor:
    """Per frame and point, the mean horizontal position of the contact interval it lies in."""
    targets = torch.zeros_like(positions[..., [0, 2]])
    for p in range(contact.shape[1]):
        c = contact[:, p].tolist()
        f = 0
        while f < len(c):
            if not c[f]:
                f += 1
                continue
            g = f
            while g < len(c) and c[g]:
                g += 1
            targets[f:g, p] = positions[f:g, p][:, [0, 2]].mean(0)
            f = g
    return targets


def remove_foot_skating(motion: MotionModel, times: Tensor, parts: Sequence[BodyPart] | None = None, *,
                        contact: Tensor | None = None, contact_height: float = 0.03, contact_speed: float | None = 1.0,
                        iterations: int = 4, stride: int = 2, parameters: Sequence[str] | None = None,
                        legs_only: bool = True, damping: float = 1e-6) -> FootSkatingCleanup:
    """Pin planted feet (see the module docstring) and return the cleaned copy of ``motion``.

    Args:
        motion: any motion model; it is not modified.
        times: ``(F,)`` evenly spaced frame times that define contacts and sliding.
        parts: foot points on ``motion`` (default :func:`foot_parts`).
        contact: ``(F, P)`` known contacts; default: detected as in :func:`measure_foot_skating`.
        stride: pin every ``stride``-th contact frame (fewer rows; the spline keeps the rest).
        parameters: names of the parameters to change (default: those ending in ``control``).
        legs_only: change only the DOFs of the joints between the root and the feet (classic
            foot IK: the body keeps its path, the legs absorb the correction); with ``False``
            every editable DOF may move (smallest change of all control points).
        damping: initial Levenberg damping relative to the mean diagonal of ``J J^T``; it grows
            tenfold whenever a step would not reduce the residual (the step is then retried).
    """
    parts = list(parts) if parts is not None else foot_parts(motion)
    if any(p.motion is not motion for p in parts):
        raise ValueError("every foot part must belong to the motion being cleaned")
    frame_time = float(times[1] - times[0])
    with torch.no_grad():
        before_positions = _positions(motion, parts, times)
    before = measure_foot_skating(before_positions, frame_time, contact_height=contact_height,
                                  contact_speed=contact_speed, contact=contact)
    targets = _contact_targets(before_positions, before.contact)
    keep = torch.zeros(before.contact.shape[0], dtype=torch.bool)
    keep[::stride] = True
    frames, points = torch.nonzero(before.contact & keep[:, None], as_tuple=True)
    if frames.numel() == 0:
        return FootSkatingCleanup(motion, before, before, [])
    pin_frames, row_frame = torch.unique(frames, return_inverse=True)
    t_pin = times[pin_frames]
    target = targets[frames, points]

    cleaned = copy.deepcopy(motion)
    cleaned_parts = [BodyPart(cleaned, p.joint, p.offset, p.rotation, p.name) for p in parts]
    names = list(parameters) if parameters is not None else \
        [n for n, q in cleaned.named_parameters() if n.endswith("control") and q.requires_grad]
    if not names:
        raise ValueError("no parameters to change: the motion has none ending in 'control'; pass parameters=")
    values = {n: q.detach().clone() for n, q in cleaned.named_parameters() if n in names}
    masks = _column_masks(cleaned, names, cleaned_parts, legs_only)
    evaluate = _FootPoints(cleaned, cleaned_parts)

    def points_at(params: dict[str, Tensor], t: Tensor) -> Tensor:
        prefixed = {f"motion.{n}": v for n, v in params.items()}
        return torch.func.functional_call(evaluate, prefixed, (t,))  # (P, 2) at one time

    def residual(params: dict[str, Tensor]) -> Tensor:
        return (torch.func.vmap(points_at, in_dims=(None, 0))(params, t_pin)[row_frame, points] - target).reshape(-1)

    def jacobian(params: dict[str, Tensor]) -> Tensor:
        # Rows of one time depend on that time only: a Jacobian per time (P x 2 backward passes
        # through one pose each) is far cheaper than one backward pass per row through all times.
        J = torch.func.vmap(torch.func.jacrev(points_at), in_dims=(None, 0))(params, t_pin)
        blocks = [(J[n][row_frame, points].reshape(target.numel(), -1) * masks[n]) for n in names]
        return torch.cat(blocks, dim=1)

    C = residual(values)
    residuals = [float(C.abs().max())]
    for _ in range(iterations):
        J_flat = jacobian(values)
        JJt = J_flat @ J_flat.T
        eye = torch.eye(JJt.shape[0], dtype=JJt.dtype)
        lam = damping * JJt.diagonal().mean()
        for _attempt in range(8):
            step = -J_flat.T @ torch.linalg.solve(JJt + lam * eye, C)
            trial, offset = {}, 0
            for n in names:
                size = values[n].numel()
                trial[n] = values[n] + step[offset: offset + size].reshape(values[n].shape)
                offset += size
            C_trial = residual(trial)
            if torch.linalg.vector_norm(C_trial) < torch.linalg.vector_norm(C):
                values, C = trial, C_trial
                break
            lam = lam * 10
        else:
            break  # no damping gives a decrease: converged as far as this model allows
        residuals.append(float(C.abs().max()))
    with torch.no_grad():
        for n, q in cleaned.named_parameters():
            if n in values:
                q.copy_(values[n])
        after_positions = _positions(cleaned, cleaned_parts, times)
    after = measure_foot_skating(after_positions, frame_time, contact=before.contact)
    return FootSkatingCleanup(cleaned, before, after, residuals)


class _FootPoints(nn.Module):
    """Horizontal positions ``(..., P, 2)`` of the foot parts at times ``t``: a module, so that
    ``torch.func.functional_call`` can swap the motion's parameters."""

    def __init__(self, motion: MotionModel, parts: Sequence[BodyPart]) -> None:
        super().__init__()
        self.motion = motion
        self.parts = list(parts)

    def forward(self, t: Tensor) -> Tensor:
        return _positions(self.motion, self.parts, t)[..., [0, 2]]


def _column_masks(motion: MotionModel, names: Sequence[str], parts: Sequence[BodyPart], legs_only: bool) -> dict[str, Tensor]:
    """Per parameter, a 0/1 mask over its flattened entries: with ``legs_only``, spline control
    points (``(K, n_editable)`` with an ``editable_dofs`` index on their module) of joints off the
    root-to-foot chains, and of the root itself, are held still."""
    skeleton = motion.skeleton
    chain: set[int] = set()
    parents = skeleton.parents.tolist()
    for part in parts:
        j = part.joint
        while parents[j] >= 0:  # stop below the root: the root does not move
            chain.add(j)
            j = parents[j]
    chain_dofs = torch.zeros(skeleton.n_dofs, dtype=torch.float64)
    for j in chain:
        chain_dofs[skeleton.dof_slices[skeleton.joint_names[j]]] = 1.0
    masks = {}
    for n in names:
        value = motion.get_parameter(n)
        owner = motion.get_submodule(n.rpartition(".")[0]) if "." in n else motion
        dofs = getattr(owner, "editable_dofs", None)
        if legs_only and dofs is not None and value.dim() == 2 and value.shape[1] == dofs.numel():
            masks[n] = chain_dofs[dofs].expand_as(value).reshape(-1).to(value.dtype)
        else:
            masks[n] = torch.ones(value.numel(), dtype=value.dtype)
    return masks
