"""Body parts and rigidly attached props: world state of a frame fixed to one joint of a motion.

Symbols: joint ``j`` with world pose ``(R_j(t), p_j(t))`` and velocities ``(v_j, w_j)`` from
forward kinematics of the motion; a part frame with local offset ``o`` and local rotation ``R_o``
(in the joint's frame)::

    x(t) = p_j + R_j o,     R(t) = R_j R_o,     v(t) = v_j + w_j x (R_j o),     w(t) = w_j

A prop (a bat in the hands) is a body part of a body part: :meth:`BodyPart.attach` composes the
offsets, so it uses the same evaluation. States are batched over any shape of times in one call
(one forward-kinematics pass), differentiable in ``t`` and in the motion's parameters. Angular
velocity is in the world frame; :func:`body_part_states` evaluates several parts of one or more
motions with one forward-kinematics pass per motion.
"""
from __future__ import annotations

import warnings

from dataclasses import dataclass, field
from typing import NamedTuple, Sequence

import torch
from torch import Tensor

from ..rotations import quat_to_matrix
from .base import MotionModel

__all__ = ["BodyPart", "BodyPartState", "body_part_states"]


class BodyPartState(NamedTuple):
    """World state of part frames: ``position`` ``(..., 3)`` (m), ``rotation`` ``(..., 3, 3)``,
    ``velocity`` ``(..., 3)`` (m/s), ``angular_velocity`` ``(..., 3)`` (rad/s, world frame), as a
    ball's :class:`~torchhoi.sim.BallState` names them."""

    position: Tensor
    rotation: Tensor
    velocity: Tensor
    angular_velocity: Tensor

    @property
    def linear_velocity(self) -> Tensor:
        """Deprecated name of :attr:`velocity` (goes in the next release)."""
        warnings.warn("BodyPartState.linear_velocity is deprecated; use .velocity", DeprecationWarning, stacklevel=2)
        return self.velocity


@dataclass(frozen=True, eq=False)
class BodyPart:
    """A frame fixed to joint ``joint`` of ``motion``'s skeleton.

    Build with :meth:`on`; ``offset`` ``(3,)`` and ``rotation`` ``(3, 3)`` are in the joint's frame.

    >>> import torch, torchhoi
    >>> skeleton, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_02_02_walk.bvh"), scale=torchhoi.CMU_UNIT)
    >>> motion = torchhoi.SplineMotion.fit(skeleton, clip.trimmed(1, 121))
    >>> hand = BodyPart.on(motion, "RightHand", [0.0, -0.05, 0.0])   # 5 cm below the wrist joint
    >>> state = hand.state(torch.tensor([0.2, 0.4], dtype=torch.float64))
    >>> state.position.shape, state.velocity.shape, state.rotation.shape
    (torch.Size([2, 3]), torch.Size([2, 3]), torch.Size([2, 3, 3]))
    """

    motion: MotionModel
    joint: int
    offset: Tensor = field(repr=False)
    rotation: Tensor = field(repr=False)
    name: str = ""

    @classmethod
    def on(cls, motion: MotionModel, joint: str | int, offset: Tensor | Sequence[float] | None = None,
           rotation: Tensor | None = None, *, name: str | None = None) -> "BodyPart":
        """The part at ``offset`` (default 0) of ``joint`` (name or index), turned by ``rotation``:
        a ``(3, 3)`` matrix or a ``(4,)`` quaternion (w, x, y, z); default identity."""
        skeleton = motion.skeleton
        j = skeleton.joint_index(joint) if isinstance(joint, str) else int(joint)
        if not 0 <= j < skeleton.n_joints:
            raise IndexError(f"joint index {j} out of range 0..{skeleton.n_joints - 1}")
        o = torch.zeros(3, dtype=torch.float64) if offset is None else torch.as_tensor(offset, dtype=torch.float64)
        if o.shape != (3,):
            raise ValueError(f"offset must have shape (3,), got {tuple(o.shape)}")
        return cls(motion, j, o, _as_matrix(rotation), name or skeleton.joint_names[j])

    def attach(self, offset: Tensor | Sequence[float] | None = None, rotation: Tensor | None = None, *,
               name: str | None = None) -> "BodyPart":
        """A frame rigidly attached to this part (e.g. a bat in a hand): ``offset`` and ``rotation``
        are in this part's frame."""
        o = torch.zeros(3, dtype=torch.float64) if offset is None else torch.as_tensor(offset, dtype=torch.float64)
        R = _as_matrix(rotation)
        return BodyPart(self.motion, self.joint, self.offset + self.rotation @ o, self.rotation @ R,
                        name or f"{self.name}+prop")

    def state(self, t: Tensor) -> BodyPartState:
        """The part's world state at times ``t`` (any shape): fields ``(*t.shape, 3)`` / ``(*t.shape, 3, 3)``."""
        return body_part_states([self], t)[0]


def _point_key(part: BodyPart) -> tuple:
    """What makes two body parts the same point: the motion, joint, offset and rotation."""
    return (id(part.motion), part.joint, tuple(part.offset.tolist()), tuple(part.rotation.reshape(-1).tolist()))


def _as_matrix(rotation) -> Tensor:
    if rotation is None:
        return torch.eye(3, dtype=torch.float64)
    r = torch.as_tensor(rotation, dtype=torch.float64)
    if r.shape == (4,):
        return quat_to_matrix(r)
    if r.shape != (3, 3):
        raise ValueError(f"rotation must be a (3, 3) matrix or a (4,) quaternion (w, x, y, z), got {tuple(r.shape)}")
    return r


def body_part_states(parts: Sequence[BodyPart], t: Tensor) -> list[BodyPartState]:
    """States of several parts at the same times ``t``, one forward-kinematics pass per motion."""
    out: list[BodyPartState | None] = [None] * len(parts)
    by_motion: dict[int, list[int]] = {}
    for i, part in enumerate(parts):
        by_motion.setdefault(id(part.motion), []).append(i)
    for indices in by_motion.values():
        motion = parts[indices[0]].motion
        frames = motion.kinematics(t)
        joints = [parts[i].joint for i in indices]
        offsets = torch.stack([parts[i].offset for i in indices]).to(device=t.device, dtype=t.dtype)
        positions, velocities = frames.points(joints, offsets)
        R_joint = frames.rotations[..., joints, :, :]
        local = torch.stack([parts[i].rotation for i in indices]).to(device=t.device, dtype=t.dtype)
        rotations = R_joint @ local
        w = frames.angular_velocities[..., joints, :]
        for k, i in enumerate(indices):
            out[i] = BodyPartState(positions[..., k, :], rotations[..., k, :, :], velocities[..., k, :], w[..., k, :])
    return out  # type: ignore[return-value]
