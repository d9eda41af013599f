"""How human a motion still is after an edit, measured against the shipped motion capture.

The paper's editing "does not guarantee the modified human motion to be realistic" (Jain & Liu,
section 8); an edit that keeps every contact can still turn an arm 170 degrees. For each joint
(its rotation relative to its parent, ``R_rel = R_parent^T R_joint``; the root excluded)::

    angle     theta(t) = |log R_rel(t)|                               how far from the rest pose (rad)
    speed     |w(t)|   = |log(R_rel(t)^T R_rel(t + dt))| / dt          (rad/s)
    accel.    |a(t)|   = |w(t + dt) - w(t)| / dt, w the body-frame rotation vector rate (rad/s^2)

all independent of the joint's Euler order. A motion's value of each is its 99th percentile over
its frames (a capture's few glitches do not count). :data:`JOINT_RANGES` holds, per joint name,
the largest such value among the shipped CMU clips (``torchhoi/data/joint_ranges.json``, written
by ``python tools/joint_ranges.py`` from ``torchhoi.data.CLIPS``; 120 fps, the rest-pose frame 0
of the cgspeed files left out): the most extreme captured clip's. :func:`naturalness` measures a
motion model the same way and reports each joint's value over its data range, with the feet's
skate (:func:`~torchhoi.motion.measure_foot_skating`). Joints the data does not name (another rig)
are reported without a range. With ``prior=`` (a :class:`~torchhoi.motion.PosePrior`, e.g.
:func:`~torchhoi.motion.load_prior`) the report adds the prior's negative log-likelihood of the
poses (:meth:`~torchhoi.motion.PosePrior.nll`, its 99th percentile over the frames) over the
data's own 99th percentile (``report["nll_p99"]``, every pose of the clips it was trained on): a ratio above 1 means poses less
likely than nearly all the data's. It is reported beside :attr:`Naturalness.score`, not folded
into it (a pose prior trained on five clips finds poses of any other activity unlikely).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import Tensor

from ..rotations import matrix_to_rotvec
from ..skeleton import Skeleton
from .base import MotionModel
from .foot_skating import foot_parts, measure_foot_skating
from .pose_prior import PosePrior

__all__ = ["DATA_RANGE", "JOINT_RANGES", "Naturalness", "joint_motion", "max_joint_change_deg", "naturalness",
           "relative_rotations", "rotation_statistics"]

_RANGES_FILE = Path(__file__).resolve().parent.parent / "data" / "joint_ranges.json"
#: ``{joint name: {"angle": rad, "speed": rad/s, "acceleration": rad/s^2}}`` from the shipped clips
#: (see the module docstring; joints that never move in the data have none)
JOINT_RANGES: dict[str, dict[str, float]] = json.loads(_RANGES_FILE.read_text())["joints"] if _RANGES_FILE.exists() else {}
QUANTITIES = ("angle", "speed", "acceleration")
#: the largest :attr:`Naturalness.score` among the shipped clips: 1, since each range is the most
#: extreme clip's value
DATA_RANGE = 1.0


def joint_motion(skeleton: Skeleton, dofs: Tensor, dt: float) -> dict[str, Tensor]:
    """Per non-root joint, for DOFs ``(T, n_dofs)`` sampled every ``dt`` seconds: ``angle``
    ``(T, J')``, ``speed`` ``(T - 1, J')`` and ``acceleration`` ``(T - 2, J')`` (see the module
    docstring), and ``joints`` their names (``J'`` = the joints with a parent)."""
    child = [j for j, p in enumerate(skeleton.parents.tolist()) if p >= 0]
    rel = skeleton.local_rotations(dofs.detach().to(torch.float64), child)
    return {"joints": [skeleton.joint_names[j] for j in child], **rotation_statistics(rel, dt)}


def rotation_statistics(rel: Tensor, dt: float) -> dict[str, Tensor]:
    """The module docstring's ``angle`` ``(T, k)``, ``speed`` ``(T - 1, k)`` and
    ``acceleration`` ``(T - 2, k)`` of rotations ``R_rel`` ``(T, k, 3, 3)`` sampled every ``dt``
    seconds: the one definition (:class:`~torchhoi.edit.WithinData` differentiates it)."""
    angle = matrix_to_rotvec(rel).norm(dim=-1)
    rate = matrix_to_rotvec(rel[:-1].transpose(-1, -2) @ rel[1:]) / dt  # body-frame rotation rates
    return {"angle": angle, "speed": rate.norm(dim=-1), "acceleration": ((rate[1:] - rate[:-1]) / dt).norm(dim=-1)}


def relative_rotations(skeleton: Skeleton, frames) -> tuple[list[int], Tensor]:
    """The joints with a parent and their rotations relative to it, ``R_parent^T R_joint``
    ``(T, J', 3, 3)``, from forward kinematics ``frames`` (equal to
    :meth:`~torchhoi.Skeleton.local_rotations` of the poses)."""
    parents = skeleton.parents.tolist()
    child = [j for j, p in enumerate(parents) if p >= 0]
    R = frames.rotations
    return child, R[:, [parents[j] for j in child]].transpose(-1, -2) @ R[:, child]


def max_joint_change_deg(before: MotionModel, after: MotionModel, *, fps: float = 120.0) -> float:
    """How far an edit turned a joint: the largest angle (degrees) between a joint's rotation
    relative to its parent in ``before`` and in ``after`` (the same skeleton), over the joints
    with a parent and ``before``'s frames at ``fps`` (the local rotations naturalness reads).

    >>> import copy, torch
    >>> import torchhoi
    >>> motion = torchhoi.scenes.SCENES["kick"].build().characters["kicker"]
    >>> turned = copy.deepcopy(motion)
    >>> max_joint_change_deg(motion, turned)
    0.0
    """
    with torch.no_grad():
        times = before.times(fps)
        child = [j for j, p in enumerate(before.skeleton.parents.tolist()) if p >= 0]
        a = before.skeleton.local_rotations(before(times).double(), child)
        b = after.skeleton.local_rotations(after(times).double(), child)
        return math.degrees(float(matrix_to_rotvec(a.transpose(-1, -2) @ b).norm(dim=-1).max()))


@dataclass(frozen=True)
class Naturalness:
    """A motion against the data's ranges. Per joint (``joints``): its ``value`` of ``angle``
    (rad), ``speed`` (rad/s) and ``acceleration`` (rad/s^2) (the 99th percentile over the sampled
    times), and ``ratio`` of each to the data's range (NaN where the data has no range for it); ``worst`` the
    ``(ratio, joint, quantity)`` furthest out, ``foot_skate`` the mean horizontal speed (m/s) of
    each foot point while planted (None when no joint is named like a foot)."""

    joints: list[str]
    value: dict[str, Tensor]
    ratio: dict[str, Tensor]
    worst: tuple[float, str, str]
    foot_skate: Tensor | None = None
    outside: list[tuple[str, str, float]] = field(default_factory=list)
    prior_nll: float | None = None
    prior_nll_ratio: float | None = None

    @property
    def score(self) -> float:
        """One number, lower is more natural: the largest ratio of any joint's value to the data's
        range (0 where the data has no range for any joint). :data:`DATA_RANGE` (1) is the largest
        score of the shipped clips themselves: a motion scoring at or under it moves as the data does."""
        return 0.0 if self.worst[0] != self.worst[0] else self.worst[0]

    @property
    def within_data(self) -> bool:
        """No joint moves further, faster or more abruptly than the most extreme shipped clip's."""
        return not self.outside


def naturalness(motion: MotionModel, times: Tensor | None = None, *, fps: float = 120.0,
                prior: PosePrior | None = None) -> Naturalness:
    """:class:`Naturalness` of ``motion`` sampled at ``times`` (evenly spaced; default its
    :attr:`~torchhoi.motion.MotionModel.time_range` at ``fps``); ``prior`` adds its likelihood.

    >>> import torchhoi
    >>> from torchhoi.motion import SplineMotion
    >>> skeleton, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_02_02_walk.bvh"), scale=torchhoi.CMU_UNIT,
    ...                                    drop_first_frame=True)
    >>> report = naturalness(SplineMotion.fit(skeleton, clip))
    >>> report.within_data, round(report.worst[0], 3) <= 1.0      # a captured walk lies inside the data's ranges
    (True, True)
    """
    if times is None:
        times = motion.times(fps)
    times = torch.as_tensor(times, dtype=torch.float64).reshape(-1)
    if times.numel() < 3:
        raise ValueError("naturalness needs at least 3 evenly spaced times")
    steps = times[1:] - times[:-1]
    dt = float(steps.mean())
    if not dt > 0 or float((steps - dt).abs().max()) > 1e-9 * max(1.0, dt):
        raise ValueError("naturalness needs evenly spaced, increasing times")
    with torch.no_grad():
        dofs = motion(times).to(torch.float64)
        stats = joint_motion(motion.skeleton, dofs, dt)
        value = {q: torch.quantile(stats[q], 0.99, dim=0) for q in QUANTITIES}
        ranges = [JOINT_RANGES.get(j, {}) for j in stats["joints"]]
        ratio = {q: value[q] / torch.tensor([r[q] if r.get(q, 0.0) > 1e-6 else float("nan") for r in ranges],
                                            dtype=torch.float64)  # never moved in the data: no range
                 for q in QUANTITIES}
        skate = None
        try:
            feet = foot_parts(motion)
        except ValueError:
            feet = []
        if feet:
            frames = motion.skeleton.forward_kinematics(dofs)
            positions, _ = frames.points([p.joint for p in feet], torch.stack([p.offset for p in feet]))
            skate = measure_foot_skating(positions, dt).mean_contact_speed
    outside = [(j, q, float(ratio[q][k])) for q in QUANTITIES for k, j in enumerate(stats["joints"])
               if bool(ratio[q][k] > 1.0 + 1e-6)]  # (a joint held at the data's own value reads 1 + roundoff)
    candidates = [(float(ratio[q][k]), j, q) for q in QUANTITIES for k, j in enumerate(stats["joints"])
                  if bool(torch.isfinite(ratio[q][k]))]
    worst = max(candidates) if candidates else (float("nan"), "", "")
    nll = ratio_nll = None
    if prior is not None:
        with torch.no_grad():
            nll = float(torch.quantile(prior.nll(dofs[:, prior.modelled_dofs(motion.skeleton)]), 0.99))
        ratio_nll = nll / prior.report["nll_p99"] if prior.report.get("nll_p99") else None
    return Naturalness(stats["joints"], value, ratio, worst, skate, outside, nll, ratio_nll)
