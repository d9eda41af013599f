"""The articulated skeleton and its batched, differentiable forward kinematics.

Symbols: ``J`` joints, ``E`` end sites, ``h`` the flat DOF vector ``(..., n_dofs)`` (the BVH
channels in file order: lengths in scaled units, angles in radians), ``h_dot`` its time
derivative. Joint ``j`` has parent ``parent[j] < j`` (``-1`` for a root), a constant ``offset``
in its parent's frame, optional translation channels that add to the offset, and up to three (or
more) rotation channels composed left to right in the order its ``CHANNELS`` line lists them::

    R_local(j) = R_a0(h[i0]) @ R_a1(h[i1]) @ ...         (intrinsic, BVH order per joint)
    R(j)       = R(parent) @ R_local(j)
    p(j)       = p(parent) + R(parent) @ (offset(j) + translation(j))

Forward kinematics is a pure function of tensors: the tree is flattened once into index tensors
and evaluated one depth level at a time (one batched matmul per level, never a Python loop over
joints or frames). With ``h_dot`` it also propagates velocities analytically (forward mode):
``w(j) = w(parent) + R(parent) w_local(j)`` and
``v(j) = v(parent) + w(parent) x (R(parent) t(j)) + R(parent) t_dot(j)``.
"""
from __future__ import annotations

from typing import NamedTuple, Sequence

import torch
from torch import Tensor, nn


__all__ = ["CHANNEL_NAMES", "Skeleton", "JointFrames"]

#: BVH channel names in canonical spelling.
CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
_AXIS = {"X": 0, "Y": 1, "Z": 2}
# Row-major entries of the rotation about X, Y, Z as indices into the bank (0, 1, cos, sin, -sin).
_ELEMENTARY_ENTRIES = torch.tensor([
    [1, 0, 0, 0, 2, 4, 0, 3, 2],  # X: [[1, 0, 0], [0, c, -s], [0, s, c]]
    [2, 0, 3, 0, 1, 0, 4, 0, 2],  # Y: [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    [2, 4, 0, 3, 2, 0, 0, 0, 1],  # Z: [[c, -s, 0], [s, c, 0], [0, 0, 1]]
])


class JointFrames(NamedTuple):
    """World-frame kinematics of every joint for a batch of poses.

    ``positions`` ``(..., J, 3)`` and ``rotations`` ``(..., J, 3, 3)`` hold the J joints in
    ``Skeleton.joint_names`` order (end sites are *not* among them); ``end_site_positions``
    ``(..., E, 3)`` holds the end sites in ``Skeleton.end_site_names`` order. The velocity fields
    are ``None`` unless DOF velocities were given to :meth:`Skeleton.forward_kinematics`; angular
    velocities are in the world frame.
    """

    positions: Tensor
    rotations: Tensor
    end_site_positions: Tensor
    linear_velocities: Tensor | None = None
    angular_velocities: Tensor | None = None
    end_site_velocities: Tensor | None = None

    def points(self, joints: Tensor | Sequence[int], local_offsets: Tensor) -> tuple[Tensor, Tensor | None]:
        """World positions (and velocities) of points fixed to joints.

        Args:
            joints: ``(P,)`` joint indices.
            local_offsets: ``(P, 3)`` (or broadcastable ``(..., P, 3)``) offsets in each joint's frame.
        Returns:
            ``(positions, velocities)``, each ``(..., P, 3)``; velocities are ``None`` when the
            frames carry none.
        """
        joints = torch.as_tensor(joints, dtype=torch.long, device=self.positions.device)
        R = self.rotations[..., joints, :, :]
        arm = (R @ local_offsets[..., None]).squeeze(-1)
        positions = self.positions[..., joints, :] + arm
        if self.linear_velocities is None:
            return positions, None
        w = self.angular_velocities[..., joints, :]
        velocities = self.linear_velocities[..., joints, :] + torch.linalg.cross(w, arm, dim=-1)
        return positions, velocities


def rotation_from_slots(angles: Tensor, entries: Tensor) -> tuple[Tensor, Tensor]:
    """Local rotations ``E_0 E_1 ... E_{S-1}`` ``(..., k, 3, 3)`` and the elementary rotations
    ``E`` ``(..., k, S, 3, 3)`` from each slot's angle ``(..., k, S)`` and axis entries
    ``(k, S, 9)`` (:meth:`Skeleton.rotation_slots`): every entry is gathered from the bank
    ``(0, 1, cos, sin, -sin)`` of its angle."""
    sin = torch.sin(angles)
    bank = torch.stack([torch.zeros_like(angles), torch.ones_like(angles), torch.cos(angles), sin, -sin], -1)
    E = torch.gather(bank, -1, entries.expand(*angles.shape, 9)).unflatten(-1, (3, 3))
    R = E[..., 0, :, :]
    for s in range(1, E.shape[-3]):
        R = R @ E[..., s, :, :]
    return R, E


def _canonical_channel(name: str) -> str:
    for c in CHANNEL_NAMES:
        if c.lower() == name.lower():
            return c
    raise ValueError(f"unknown channel {name!r}; expected one of {', '.join(CHANNEL_NAMES)}")


class Skeleton(nn.Module):
    """A joint tree with per-joint BVH channels, its DOF layout and an editable-DOF mask.

    The module holds buffers only (offsets, index tensors, the mask), so ``.to(device)`` and
    ``.double()`` move everything; it has no parameters.

    Args:
        joint_names: ``J`` unique names.
        parents: ``J`` parent indices with ``parents[i] < i`` (``-1`` for roots).
        offsets: ``(J, 3)`` joint offsets in the parent frame.
        channels: per joint, its channel names in file order (e.g.
            ``("Zrotation", "Xrotation", "Yrotation")``); any count and order.
        end_site_parents: ``E`` joint indices carrying an end site.
        end_site_offsets: ``(E, 3)`` end-site offsets in the parent joint's frame.
        end_site_names: ``E`` names; default ``"<parent>_end"``.
        editable: ``(n_dofs,)`` bool mask of DOFs an edit may change; default all.
        source_scale: the length scale applied when the skeleton was read (file units ->
            library units); :func:`torchhoi.write_bvh` divides by it to restore file units.
    """

    def __init__(
        self,
        joint_names: Sequence[str],
        parents: Sequence[int],
        offsets: Tensor,
        channels: Sequence[Sequence[str]],
        *,
        end_site_parents: Sequence[int] = (),
        end_site_offsets: Tensor | None = None,
        end_site_names: Sequence[str] | None = None,
        editable: Tensor | None = None,
        source_scale: float = 1.0,
    ) -> None:
        super().__init__()
        J = len(joint_names)
        self.joint_names: list[str] = list(joint_names)
        if len(set(self.joint_names)) != J:
            dup = sorted({n for n in self.joint_names if self.joint_names.count(n) > 1})
            raise ValueError(f"joint names must be unique; repeated: {dup}")
        parents = [int(p) for p in parents]
        if len(parents) != J or len(channels) != J:
            raise ValueError(f"need one parent and one channel list per joint ({J} joints), "
                             f"got {len(parents)} parents and {len(channels)} channel lists")
        for i, p in enumerate(parents):
            if not -1 <= p < i:
                raise ValueError(f"parents must satisfy -1 <= parent[i] < i; joint {i} "
                                 f"({self.joint_names[i]!r}) has parent {p}")
        if J == 0:
            raise ValueError("a skeleton needs at least one joint")
        offsets = torch.as_tensor(offsets, dtype=torch.float64)
        if offsets.shape != (J, 3):
            raise ValueError(f"offsets must have shape ({J}, 3), got {tuple(offsets.shape)}")
        self.channels: list[tuple[str, ...]] = [tuple(_canonical_channel(c) for c in ch) for ch in channels]
        self.source_scale = float(source_scale)

        # DOF layout: channels of joint 0, then joint 1, ... (the BVH motion-row order).
        self.dof_names: list[str] = []
        self.dof_slices: dict[str, slice] = {}
        for name, ch in zip(self.joint_names, self.channels):
            start = len(self.dof_names)
            self.dof_names += [f"{name}.{c}" for c in ch]
            self.dof_slices[name] = slice(start, len(self.dof_names))
        n = len(self.dof_names)
        self.n_dofs = n

        # Flattened channels: each joint's translation dof per axis and rotation (dof, axis) slots;
        # absent entries point at a padding slot n (always zero) with axis 0, i.e. the identity.
        max_rot = max([sum(c.endswith("rotation") for c in ch) for ch in self.channels] + [1])
        trans_index = torch.full((J, 3), n, dtype=torch.long)
        rot_index = torch.full((J, max_rot), n, dtype=torch.long)
        rot_axis = torch.zeros((J, max_rot), dtype=torch.long)
        is_rotation = torch.zeros(n, dtype=torch.bool)
        for j, ch in enumerate(self.channels):
            slot = 0
            base = self.dof_slices[self.joint_names[j]].start
            for k, c in enumerate(ch):
                axis = _AXIS[c[0]]
                if c.endswith("position"):
                    if trans_index[j, axis] != n:
                        raise ValueError(f"joint {self.joint_names[j]!r} lists {c} twice")
                    trans_index[j, axis] = base + k
                else:
                    rot_index[j, slot] = base + k
                    rot_axis[j, slot] = axis
                    is_rotation[base + k] = True
                    slot += 1
        self.register_buffer("offsets", offsets)
        self.register_buffer("parents", torch.tensor(parents, dtype=torch.long))
        self.register_buffer("is_rotation_dof", is_rotation)

        # Depth levels. FK works on joints in level order (depth 0, then 1, ...), so each level is
        # a contiguous slice and only the parent look-up needs a gather.
        depth: list[int] = []
        for p in parents:
            depth.append(0 if p < 0 else depth[p] + 1)
        self._n_levels = max(depth) + 1
        by_level: list[list[int]] = [[] for _ in range(self._n_levels)]  # (one pass: linear in J)
        for j in range(J):
            by_level[depth[j]].append(j)
        level_order = [j for members in by_level for j in members]
        position_in_level: dict[int, int] = {}
        self._level_bounds: list[tuple[int, int]] = []
        start = 0
        for d, members in enumerate(by_level):
            for k, j in enumerate(members):
                position_in_level[j] = k
            self._level_bounds.append((start, start + len(members)))
            start += len(members)
            self.register_buffer(f"_level{d}_parent_pos",
                                 torch.tensor([position_in_level.get(parents[j], 0) for j in members],
                                              dtype=torch.long), persistent=False)
        order = torch.tensor(level_order, dtype=torch.long)
        inverse = torch.empty(J, dtype=torch.long)
        inverse[order] = torch.arange(J)
        # Index tensors derived from the structure, all in level order: buffers (they follow
        # .to(device)) but not part of the state dict, which keeps offsets, parents and the mask.
        self.register_buffer("_level_order", order, persistent=False)
        self.register_buffer("_level_inverse", inverse, persistent=False)
        self.register_buffer("_trans_index", trans_index[order], persistent=False)
        self.register_buffer("_rot_index", rot_index[order], persistent=False)
        # Elementary rotation matrices are gathered from a bank (0, 1, cos, sin, -sin) of each
        # angle: one gather builds all of them (measured 3x faster than I + sin K + (1 - cos) K^2).
        self.register_buffer("_rot_entries", _ELEMENTARY_ENTRIES[rot_axis[order]], persistent=False)
        self.register_buffer("_rot_unit_axis", torch.eye(3, dtype=torch.float64)[rot_axis[order]], persistent=False)

        # End sites.
        end_site_parents = [int(p) for p in end_site_parents]
        E = len(end_site_parents)
        for p in end_site_parents:
            if not 0 <= p < J:
                raise ValueError(f"end-site parent {p} is not a joint index (0..{J - 1})")
        if end_site_offsets is None:
            end_site_offsets = torch.zeros(E, 3, dtype=torch.float64)
        end_site_offsets = torch.as_tensor(end_site_offsets, dtype=torch.float64).reshape(E, 3)
        self.end_site_names: list[str] = (list(end_site_names) if end_site_names is not None
                                          else [f"{self.joint_names[p]}_end" for p in end_site_parents])
        if len(self.end_site_names) != E:
            raise ValueError(f"need {E} end-site names, got {len(self.end_site_names)}")
        self.register_buffer("end_site_parents", torch.tensor(end_site_parents, dtype=torch.long))
        self.register_buffer("end_site_offsets", end_site_offsets)

        if editable is None:
            editable = torch.ones(n, dtype=torch.bool)
        editable = torch.as_tensor(editable, dtype=torch.bool)
        if editable.shape != (n,):
            raise ValueError(f"editable mask must have shape ({n},), got {tuple(editable.shape)}")
        self.register_buffer("editable", editable.clone())

    # ------------------------------------------------------------------ layout and look-ups
    @property
    def n_joints(self) -> int:
        """The number of joints ``J`` (end sites not counted)."""
        return len(self.joint_names)

    @property
    def n_end_sites(self) -> int:
        """The number of end sites ``E``."""
        return len(self.end_site_names)

    def joint_index(self, name: str) -> int:
        """Index of joint ``name``; a ``KeyError`` lists the known names if it is missing."""
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise KeyError(f"no joint named {name!r}; joints are: {', '.join(self.joint_names)}") from None

    def dof_index(self, joint: str, channel: str) -> int:
        """Index in the flat DOF vector of ``joint``'s ``channel`` (e.g. ``"Xrotation"``)."""
        name = f"{joint}.{_canonical_channel(channel)}"
        try:
            return self.dof_names.index(name)
        except ValueError:
            self.joint_index(joint)
            raise KeyError(f"joint {joint!r} has no channel {channel!r}; it has "
                           f"{', '.join(self.channels[self.joint_index(joint)]) or 'none'}") from None

    def rotation_order(self, joint: str | int) -> str:
        """The axis letters of a joint's rotation channels in file order, e.g. ``"ZXY"``."""
        j = joint if isinstance(joint, int) else self.joint_index(joint)
        return "".join(c[0] for c in self.channels[j] if c.endswith("rotation"))

    def _select(self, joints: Sequence[str] | None, channels: Sequence[str] | None) -> Tensor:
        mask = torch.zeros(self.n_dofs, dtype=torch.bool)
        names = self.joint_names if joints is None else list(joints)
        wanted = None if channels is None else {_canonical_channel(c) for c in channels}
        for name in names:
            j = self.joint_index(name)
            sl = self.dof_slices[name]
            for k, c in enumerate(self.channels[j]):
                if wanted is None or c in wanted:
                    mask[sl.start + k] = True
        return mask.to(self.editable.device)

    def lock(self, joints: Sequence[str] | None = None, channels: Sequence[str] | None = None) -> "Skeleton":
        """Mark DOFs as not editable (all channels of ``joints``, or only ``channels``); returns self."""
        self.editable &= ~self._select(joints, channels)
        return self

    def unlock(self, joints: Sequence[str] | None = None, channels: Sequence[str] | None = None) -> "Skeleton":
        """Mark DOFs as editable; the inverse of :meth:`lock`; returns self."""
        self.editable |= self._select(joints, channels)
        return self

    @property
    def editable_dof_names(self) -> list[str]:
        """The names of the editable DOFs (``"<joint>.<channel>"``), in DOF order."""
        return [n for n, e in zip(self.dof_names, self.editable.tolist()) if e]

    def extra_repr(self) -> str:
        return (f"joints={self.n_joints}, end_sites={self.n_end_sites}, dofs={self.n_dofs}, "
                f"editable={int(self.editable.sum())}, source_scale={self.source_scale:g}")

    # ------------------------------------------------------------------ forward kinematics
    def _local(self, h: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Local rotations ``(..., J, 3, 3)``, translations ``(..., J, 3)`` (joints in level order)
        and the elementary rotations ``(..., J, S, 3, 3)`` they are made of."""
        pad = torch.zeros(*h.shape[:-1], 1, dtype=h.dtype, device=h.device)
        hp = torch.cat([h, pad], dim=-1)
        R_local, E = rotation_from_slots(hp[..., self._rot_index], self._rot_entries)  # (..., J, S) angles
        t_local = self.offsets[self._level_order].to(h.dtype) + hp[..., self._trans_index]
        return R_local, t_local, E

    def rotation_slots(self, joints: Sequence[int] | None = None) -> tuple[Tensor, Tensor]:
        """Where each joint's local rotation comes from: ``index (k, S)``, the DOF behind each of
        its ``S`` elementary rotations (``n_dofs`` for an unused slot: a zero angle), and
        ``entries (k, S, 9)`` for :func:`rotation_from_slots`; for ``joints`` (indices, default
        all) in that order. ``rotation_from_slots(pad(h)[..., index], entries)`` is the joints'
        rotation relative to their parents (``pad`` appends a zero DOF)."""
        pos = self._level_inverse if joints is None else self._level_inverse[torch.as_tensor(list(joints),
                                                                                              dtype=torch.long)]
        return self._rot_index[pos], self._rot_entries[pos]

    def local_rotations(self, dofs: Tensor, joints: Sequence[int] | None = None) -> Tensor:
        """Each joint's rotation relative to its parent, ``R_parent^T R_joint`` ``(..., k, 3, 3)``
        (the root's: its world rotation), for ``joints`` (indices, default all), without the
        kinematic chain."""
        index, entries = self.rotation_slots(joints)
        pad = torch.zeros(*dofs.shape[:-1], 1, dtype=dofs.dtype, device=dofs.device)
        return rotation_from_slots(torch.cat([dofs, pad], dim=-1)[..., index], entries)[0]

    def _local_rates(self, E: Tensor, h_dot: Tensor) -> tuple[Tensor, Tensor]:
        """Local angular velocity (in the parent frame) and translation rate from DOF rates."""
        pad = torch.zeros(*h_dot.shape[:-1], 1, dtype=h_dot.dtype, device=h_dot.device)
        rates = torch.cat([h_dot, pad], dim=-1)
        rot_rates = rates[..., self._rot_index]  # (..., J, S)
        axis = self._rot_unit_axis.to(h_dot.dtype)  # (J, S, 3)
        # w_local = sum_s rate_s * (E_0 ... E_{s-1}) a_s
        w_local = rot_rates[..., 0, None] * axis[:, 0]
        prefix = None
        for s in range(1, E.shape[-3]):
            prefix = E[..., s - 1, :, :] if prefix is None else prefix @ E[..., s - 1, :, :]
            w_local = w_local + rot_rates[..., s, None] * (prefix @ axis[:, s, :, None]).squeeze(-1)
        t_dot = rates[..., self._trans_index]
        return w_local, t_dot

    def forward_kinematics(self, dofs: Tensor, dof_velocities: Tensor | None = None) -> JointFrames:
        """World positions and rotations of every joint (and end site) for poses ``dofs``.

        Args:
            dofs: ``(..., n_dofs)`` DOF vectors (scaled lengths, radians).
            dof_velocities: optional ``(..., n_dofs)`` time derivatives; when given, the linear
                and (world-frame) angular velocities of joints and end sites are computed too.
        Returns:
            :class:`JointFrames` with ``positions`` ``(..., J, 3)``, ``rotations``
            ``(..., J, 3, 3)``, ``end_site_positions`` ``(..., E, 3)`` and the velocities.
        """
        if dofs.shape[-1] != self.n_dofs:
            raise ValueError(f"expected dofs with last dimension {self.n_dofs}, got shape {tuple(dofs.shape)}")
        if dof_velocities is not None and dof_velocities.shape != dofs.shape:
            raise ValueError(f"dof_velocities shape {tuple(dof_velocities.shape)} != dofs shape {tuple(dofs.shape)}")
        R_local, t_local, E = self._local(dofs)
        with_vel = dof_velocities is not None
        if with_vel:
            w_local, t_dot = self._local_rates(E, dof_velocities)

        Rs, ps, ws, vs = [], [], [], []
        for d, (lo, hi) in enumerate(self._level_bounds):
            R_l = R_local[..., lo:hi, :, :]
            t_l = t_local[..., lo:hi, :]
            if d == 0:
                R, p = R_l, t_l
                if with_vel:
                    w, v = w_local[..., lo:hi, :], t_dot[..., lo:hi, :]
            else:
                pp = getattr(self, f"_level{d}_parent_pos")
                R_par = Rs[-1][..., pp, :, :]
                R = R_par @ R_l
                arm = (R_par @ t_l[..., None]).squeeze(-1)
                p = ps[-1][..., pp, :] + arm
                if with_vel:
                    w_par = ws[-1][..., pp, :]
                    w = w_par + (R_par @ w_local[..., lo:hi, :, None]).squeeze(-1)
                    v = (vs[-1][..., pp, :] + torch.linalg.cross(w_par, arm, dim=-1)
                         + (R_par @ t_dot[..., lo:hi, :, None]).squeeze(-1))
            Rs.append(R)
            ps.append(p)
            if with_vel:
                ws.append(w)
                vs.append(v)
        inv = self._level_inverse
        rotations = torch.cat(Rs, dim=-3)[..., inv, :, :]
        positions = torch.cat(ps, dim=-2)[..., inv, :]
        frames = JointFrames(positions, rotations, positions[..., :0, :])
        if with_vel:
            frames = frames._replace(linear_velocities=torch.cat(vs, dim=-2)[..., inv, :],
                                     angular_velocities=torch.cat(ws, dim=-2)[..., inv, :])
        site_pos, site_vel = frames.points(self.end_site_parents, self.end_site_offsets.to(dofs.dtype))
        return frames._replace(end_site_positions=site_pos, end_site_velocities=site_vel)

    def forward(self, dofs: Tensor, dof_velocities: Tensor | None = None) -> JointFrames:
        """Same as :meth:`forward_kinematics`."""
        return self.forward_kinematics(dofs, dof_velocities)
