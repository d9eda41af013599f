"""Chain-only forward kinematics: the joints on a few body parts' chains from the root, flattened
once into index tensors (:class:`_Chains`), their world frames at batches of times in a few dozen
batched ops, and :func:`point_values`, the parts' detached frames and velocities (the sampled paths
of event detection, the display); :func:`part_states`, the same kernel with gradients (the
replay's part states: only the chains' joints enter the graph, whose backward under ``jacrev``
runs once per row). :mod:`torchhoi.motion.jets` adds their Jacobians."""
from __future__ import annotations

from typing import NamedTuple, Sequence

import torch
from torch import Tensor

from .body_part import BodyPart, BodyPartState

__all__ = ["part_states", "part_values", "point_values", "set_compiled", "compiled_sizes"]


class _Chains(NamedTuple):
    subset: Tensor  # (S,) the chains' joints, level-major
    offsets: Tensor  # (P, 3) each point's offset in its joint's frame
    rotations: Tensor  # (P, 3, 3) each point's rotation in its joint's frame
    levels: list  # per depth: (joint ids (M,), parent slots in the previous level (M,), how to read them)
    entry_joint: Tensor  # (P, L) index into the flattened subset (level-major)
    entry_kind: Tensor  # (P, L) 0 pad, 1 rotation slot s, 2 translation axis
    entry_slot: Tensor  # (P, L) rotation slot or translation axis
    entry_dof: Tensor  # (P, L) DOF index (n_dofs for padding)
    point_joint: Tensor  # (P,) flattened subset index of each point's joint
    dofs: Tensor  # (M,) the DOFs the chains read (the grid's kernel takes h in these columns only)
    rot_index: Tensor  # (S, slots) each subset joint's rotation channels in those columns (M: none)
    trans_index: Tensor  # (S, 3) its translation channels there (M: none)


_CACHE: dict = {}


def _chains(skeleton, joints: tuple[int, ...], points: Sequence[BodyPart]) -> _Chains:
    dtype = skeleton.offsets.dtype  # the motion's (float64, or float32 in a float32 scene)
    offsets = torch.stack([q.offset for q in points]).to(dtype)
    rotations = torch.stack([q.rotation for q in points]).to(dtype)
    key = (id(skeleton), joints)
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is skeleton:
        return hit[1]._replace(offsets=offsets, rotations=rotations)
    with torch.inference_mode(False):  # ordinary index tensors, whichever mode asks first (autograd saves them)
        chains = _build_chains(skeleton, joints, offsets, rotations)
    _CACHE[key] = (skeleton, chains)
    return chains


def _build_chains(skeleton, joints: tuple[int, ...], offsets: Tensor, rotations: Tensor) -> _Chains:
    parents = skeleton.parents.tolist()
    needed: set[int] = set()
    for j in joints:
        while j >= 0 and j not in needed:
            needed.add(j)
            j = parents[j]
    depth = {}
    for j in sorted(needed):
        depth[j] = 0 if parents[j] < 0 else depth[parents[j]] + 1
    levels, slot_of, flat = [], {}, {}
    for d in range(max(depth.values()) + 1):
        members = [j for j in sorted(needed) if depth[j] == d]
        for s, j in enumerate(members):
            slot_of[j] = (d, s)
            flat[j] = len(flat)
        parent_slots = [slot_of[parents[j]][1] if parents[j] >= 0 else 0 for j in members]
        previous = len(levels[-1][0]) if levels else 0
        # how a level reads its parents: "same" slots (a view), one parent for all ("expand", a
        # view) or a gather; chains are mostly single joints, and a gather copies
        how = ("same" if parent_slots == list(range(previous)) else
               "expand" if previous == 1 else "index")
        levels.append((torch.tensor(members, dtype=torch.long), torch.tensor(parent_slots, dtype=torch.long), how))
    n = skeleton.n_dofs
    rows = []
    for j in joints:
        chain = []
        k = j
        while k >= 0:
            chain.append(k)
            k = parents[k]
        entries = []
        for k in reversed(chain):
            base = skeleton.dof_slices[skeleton.joint_names[k]].start
            slot = 0
            for c, name in enumerate(skeleton.channels[k]):
                if name.endswith("position"):
                    entries.append((flat[k], 2, "XYZ".index(name[0]), base + c))
                else:
                    entries.append((flat[k], 1, slot, base + c))
                    slot += 1
        rows.append(entries)
    L = max(len(r) for r in rows)
    pad = [(0, 0, 0, n)]
    table = torch.tensor([r + pad * (L - len(r)) for r in rows], dtype=torch.long)  # (P, L, 4)
    subset = torch.cat([m for m, _, _ in levels])
    lv = skeleton._level_inverse[subset]
    rot_full, trans_full = skeleton._rot_index[lv], skeleton._trans_index[lv]  # columns of h, n: none
    read = sorted((set(rot_full.reshape(-1).tolist()) | set(trans_full.reshape(-1).tolist())) - {n})
    column = torch.full((n + 1,), len(read), dtype=torch.long)
    column[read] = torch.arange(len(read))
    chains = _Chains(subset, offsets, rotations, levels, table[..., 0], table[..., 1], table[..., 2], table[..., 3],
                     torch.tensor([flat[j] for j in joints], dtype=torch.long), torch.tensor(read, dtype=torch.long),
                     column[rot_full], column[trans_full])
    return chains


_AXIS_GROUPS: dict = {}


def _axis_groups(skeleton, lv: Tensor) -> tuple:
    """The joints ``lv`` (level-order positions) grouped by their channels' axis sequence:
    ``(skeleton, [(sequence, member positions)], the order that undoes the grouping, one group?)``."""
    key = (id(skeleton), tuple(lv.tolist()))
    groups = _AXIS_GROUPS.get(key)
    if groups is None or groups[0] is not skeleton:
        axes = skeleton._rot_unit_axis[lv].argmax(-1).tolist()  # (S, slots)
        by_axes: dict[tuple, list[int]] = {}
        for j, a in enumerate(axes):
            by_axes.setdefault(tuple(a), []).append(j)
        with torch.inference_mode(False):  # ordinary index tensors, whichever mode asks first (autograd saves them)
            members = [(a, torch.tensor(js, dtype=torch.long)) for a, js in by_axes.items()]
            order = torch.argsort(torch.cat([js for _, js in members]))
        groups = (skeleton, members, order, len(members) == 1)
        _AXIS_GROUPS[key] = groups
    return groups


def _local_rotations(skeleton, lv: Tensor, angles: Tensor) -> tuple[Tensor, Tensor]:
    """Each joint's local rotation ``R = R_a0(q0) R_a1(q1) ...`` ``(N, S, 3, 3)`` from its
    channels' angles ``(N, S, slots)``, and each channel's axis in the joint's frame before its
    own rotation ``(N, S, slots, 3)`` (``R_a0 ... R_a(s-1) e_as``).

    Joints are grouped by their axis sequence; within a group, multiplying by an elementary
    rotation about axis ``a`` only mixes two columns (``i, j = a+1, a+2`` mod 3)::

        P R_a(q) = [..., P_a, ..., cos q P_i + sin q P_j, ..., cos q P_j - sin q P_i, ...]

    a handful of elementwise ops per channel instead of a batched 3x3 product (which costs
    ~100 ns a matrix: the most expensive part of forward kinematics on a sampling grid)."""
    R, axes = _local_rotations_t(skeleton, lv, *(f(angles).permute(1, 2, 0) for f in (torch.cos, torch.sin)))
    return R.permute(3, 2, 0, 1), axes.permute(3, 2, 0, 1)


def _kinematics(skeleton, chains: _Chains, h: Tensor):
    """World positions ``(N, S, 3)`` and rotations ``(N, S, 3, 3)`` of the chains' joints (level-
    major subset order) at poses ``h`` ``(N, n_dofs)``, with each joint's parent rotation and
    its channels' local axes ``(N, S, slots, 3)``: what the jets' chain columns are built from
    (:func:`_point_frames` is the grid's kernel, with velocities)."""
    pad = torch.zeros(h.shape[0], 1, dtype=h.dtype)
    hp = torch.cat([h, pad], dim=-1)
    subset = chains.subset
    lv = skeleton._level_inverse[subset]  # level-order positions of the subset joints
    angles = hp[:, skeleton._rot_index[lv]]  # (N, S, slots)
    prefix, axes_local = _local_rotations(skeleton, lv, angles)
    t_local = skeleton.offsets[subset].to(h.dtype) + hp[:, skeleton._trans_index[lv]]
    # each joint's local frame as columns rotation | offset, carried to the world by one batched
    # product per level
    local = torch.cat([prefix, t_local[..., None]], -1)  # (N, S, 3, 4)
    Rs, ps, Rp = [], [], []
    start = 0
    for d, (members, parent_slots, how) in enumerate(chains.levels):
        M = members.shape[0]
        sl = slice(start, start + M)
        start += M

        def parent(x: Tensor) -> Tensor:
            if how == "same":
                return x
            if how == "expand":
                return x.expand(x.shape[0], M, *x.shape[2:])
            return x[:, parent_slots]

        if d == 0:
            R_par = torch.eye(3, dtype=h.dtype).expand(h.shape[0], M, 3, 3)
            R, p = prefix[:, sl], t_local[:, sl]
        else:
            R_par = parent(Rs[-1])
            world = R_par @ local[:, sl]
            R, p = world[..., :3], parent(ps[-1]) + world[..., 3]
        Rs.append(R)
        ps.append(p)
        Rp.append(R_par)
    return torch.cat(ps, 1), torch.cat(Rs, 1), torch.cat(Rp, 1), axes_local


def _local_rotations_t(skeleton, lv: Tensor, cos: Tensor, sin: Tensor) -> tuple[Tensor, Tensor]:
    """:func:`_local_rotations` in the time-last layout of :func:`_point_frames` (both use this
    one): ``cos``, ``sin`` of the channels' angles ``(S, slots, N)`` give the local rotations
    ``(3, 3, S, N)`` (row, column) and the channels' axes before their own rotation
    ``(slots, 3, S, N)``."""
    _, members, order, single = _axis_groups(skeleton, lv)
    N = cos.shape[-1]
    eye = torch.eye(3, dtype=cos.dtype, device=cos.device)
    rotations, axes_out = [], []
    for sequence, js in members:
        c, s_ = (cos, sin) if single else (cos[js], sin[js])
        M = c.shape[0]
        cols = [eye[k][:, None, None].expand(3, M, N) for k in range(3)]
        axes = []
        for slot, a in enumerate(sequence):
            axes.append(cols[a])
            i, j = (a + 1) % 3, (a + 2) % 3
            cq, sq = c[:, slot], s_[:, slot]
            cols[i], cols[j] = cq * cols[i] + sq * cols[j], cq * cols[j] - sq * cols[i]
        rotations.append(torch.stack(cols, 1))
        axes_out.append(torch.stack(axes, 0))
    if single:
        return rotations[0], axes_out[0]
    return torch.cat(rotations, 2)[:, :, order], torch.cat(axes_out, 2)[:, :, order]


def _point_frames(skeleton, chains: _Chains, h: Tensor, hd: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Positions ``(N, P, 3)``, rotations ``(N, P, 3, 3)``, velocities and angular velocities of
    the chains' points at poses ``h`` with DOF rates ``hd`` ``(N, M)`` in the chains' columns
    ``chains.dofs`` only: :func:`_kinematics` for many times and few points (a sampling grid).

    The arrays are laid out time-last (``(3, S, N)`` positions, ``(3, 3, S, N)`` rotations), so
    that every op runs over contiguous rows of ``N`` numbers; a level's frames are the parent's
    rotation times the local columns ``rotation | offset | angular rate | translation rate``
    written as three broadcast products (a batched 3x3 product over ``N x S`` small matrices, or
    the ``(N, S, 3)`` layout's strided rows, cost ~2x more on a grid of 600 times)."""
    N = h.shape[0]
    pad = torch.zeros(1, N, dtype=h.dtype, device=h.device)
    hp, rp = torch.cat([h.T, pad]), torch.cat([hd.T, pad])  # (M + 1, N): row M reads as zero
    lv = skeleton._level_inverse[chains.subset]
    rot_index, trans_index = chains.rot_index, chains.trans_index  # (S, slots), (S, 3) rows of hp
    angles = hp[rot_index]  # (S, slots, N)
    R_local, axes = _local_rotations_t(skeleton, lv, torch.cos(angles), torch.sin(angles))
    t_local = skeleton.offsets[chains.subset].to(h.dtype).T[:, :, None] + hp[trans_index].transpose(0, 1)
    w_local = (axes * rp[rot_index].transpose(0, 1)[:, None]).sum(0)  # (3, S, N)
    local = torch.cat([R_local, t_local[:, None], w_local[:, None], rp[trans_index].transpose(0, 1)[:, None]], 1)
    # pieces by split and unbind, not slices: a slice's backward is a zero tensor of the whole,
    # filled and summed once per slice (the graph's backward runs once per row under jacrev)
    by_level = local.split([m.shape[0] for m, _, _ in chains.levels], 2)
    Rs, ps, ws, vs = [], [], [], []
    for d, ((members, parent_slots, how), L) in enumerate(zip(chains.levels, by_level)):
        M = members.shape[0]
        if d == 0:
            R, rest = L.split([3, 3], 1)
            p, w, v = rest.unbind(1)
        else:
            parent = [Rs[-1], ps[-1], ws[-1], vs[-1]]
            if how == "expand":
                parent = [x.expand(*x.shape[:-2], M, N) for x in parent]
            elif how == "index":
                parent = [x[..., parent_slots, :] for x in parent]
            P, p_par, w_par, v_par = parent
            (P0, P1, P2), (L0, L1, L2) = P.unbind(1), L.unbind(0)
            world = P0[:, None] * L0 + P1[:, None] * L1 + P2[:, None] * L2  # (3, 6, M, N)
            R, rest = world.split([3, 3], 1)
            arm, w_arm, v_arm = rest.unbind(1)
            p = p_par + arm
            w = w_par + w_arm
            v = v_par + torch.linalg.cross(w_par, arm, dim=0) + v_arm
        Rs.append(R)
        ps.append(p)
        ws.append(w)
        vs.append(v)
    # each point's joint by (level, slot): no concatenation of all the levels
    sizes = [m.shape[0] for m, _, _ in chains.levels]
    where = []
    for k in chains.point_joint.tolist():
        d = 0
        while k >= sizes[d]:
            k -= sizes[d]
            d += 1
        where.append((d, k))
    Rj = torch.stack([Rs[d][:, :, k] for d, k in where], 2)  # (3, 3, P, N)
    arm = (Rj * chains.offsets.T[None, :, :, None]).sum(1)  # (3, P, N)
    wj = torch.stack([ws[d][:, k] for d, k in where], 1)
    x = torch.stack([ps[d][:, k] for d, k in where], 1) + arm
    v = torch.stack([vs[d][:, k] for d, k in where], 1) + torch.linalg.cross(wj, arm, dim=0)
    Rx = (Rj[:, :, None] * chains.rotations.permute(1, 2, 0)[None, :, :, :, None]).sum(1)  # (3, 3, P, N)
    return x.permute(2, 1, 0), Rx.permute(3, 2, 0, 1), v.permute(2, 1, 0), wj.permute(2, 1, 0)


_COMPILED: dict = {"on": False, "functions": {}}


def set_compiled(enabled: bool) -> None:
    """Run the kinematics kernels under ``torch.compile`` (optional; eager is the default).
    Batch sizes are padded to powers of two (at least 64), so each size compiles once and an
    editing session does not recompile; the first use of a size costs ~10-20 s."""
    _COMPILED["on"] = bool(enabled)


def compiled_sizes() -> list[int]:
    """The padded batch sizes compiled so far (each compiled once)."""
    return sorted({key[-1] for key in _COMPILED["functions"]})


def _kinematics_any(skeleton, chains: _Chains, h: Tensor, hd: Tensor | None = None, kernel=_kinematics):
    """``kernel(skeleton, chains, h)`` (or with DOF rates, ``kernel(..., h, hd)``: the grid's
    :func:`_point_frames`), compiled on padded sizes when :func:`set_compiled` is on."""
    def run(h: Tensor, hd: Tensor | None):
        return kernel(skeleton, chains, h) if hd is None else kernel(skeleton, chains, h, hd)

    if not _COMPILED["on"]:
        return run(h, hd)
    N = h.shape[0]
    size = max(64, 1 << (N - 1).bit_length())
    pad = lambda x: torch.cat([x, x[-1:].expand(size - N, -1)]) if x is not None else None  # noqa: E731
    # the compiled function keeps this call's chains: their points' offsets and rotations are part
    # of what it was compiled for
    key = (kernel.__name__, id(skeleton), tuple(chains.subset.tolist()), tuple(chains.point_joint.tolist()),
           tuple(chains.offsets.reshape(-1).tolist()), tuple(chains.rotations.reshape(-1).tolist()), hd is None, size)
    fn = _COMPILED["functions"].get(key)
    if fn is None:
        fn = torch.compile(run, dynamic=False)
        _COMPILED["functions"][key] = fn
    return tuple(out[:N] for out in fn(pad(h), pad(hd)))


def point_values(points: Sequence[BodyPart], times: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Detached positions ``(T, P, 3)``, rotations ``(T, P, 3, 3)``, velocities and angular
    velocities of every point (all on one motion) at every time ``(T,)``: one chain-only
    kinematics pass (the sampled paths of event detection): :func:`_point_states` without a graph."""
    with torch.no_grad():
        return _point_states(points, times)


def _point_states(points: Sequence[BodyPart], times: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """:func:`point_values` with gradients where they are on (the kernel on the chains' DOF columns)."""
    motion = points[0].motion
    chains = _chains(motion.skeleton, tuple(p.joint for p in points), points)
    times = times.to(motion.skeleton.offsets.dtype)  # in the motion's dtype (a display's float64 times on a float32 scene)
    if chains.offsets.device != times.device:  # (points are made on the CPU; a scene may be on a GPU)
        chains = chains._replace(offsets=chains.offsets.to(times.device), rotations=chains.rotations.to(times.device))
    h, hd = motion.dofs_and_rates(times, chains.dofs)  # the chains' columns (~40 of ~100 on a body)
    return _kinematics_any(motion.skeleton, chains, h, hd, kernel=_point_frames)


def part_states(points: Sequence[BodyPart], t: Tensor) -> list[BodyPartState]:
    """:func:`~torchhoi.motion.body_part_states` by chain-only kinematics (fields ``(*t.shape,
    ...)``), differentiable in ``t`` and the motions' parameters (under ``jacrev`` and ``vmap``
    too): one pass per motion through the joints on the points' chains only (within
    :func:`~torchhoi.motion.linearized.linearized_kinematics`, its first-order expansion where that
    applies)."""
    from .linearized import point_states  # (it builds on this module)
    return _by_motion(points, t, point_states)


def part_values(points: Sequence[BodyPart], t: Tensor) -> list[BodyPartState]:
    """:func:`~torchhoi.motion.body_part_states` as detached values (fields ``(*t.shape, ...)``),
    for points on any motions: one chain-only :func:`point_values` pass per motion."""
    return _by_motion(points, t, point_values)


def _by_motion(points: Sequence[BodyPart], t: Tensor, evaluate) -> list[BodyPartState]:
    out: dict[int, BodyPartState] = {}
    by_motion: dict[int, list[BodyPart]] = {}
    for p in points:
        by_motion.setdefault(id(p.motion), []).append(p)
    for group in by_motion.values():
        fields = evaluate(group, t.reshape(-1))
        for k, p in enumerate(group):
            out[id(p)] = BodyPartState(*(f[:, k].reshape(*t.shape, *f.shape[2:]) for f in fields))
    return [out[id(p)] for p in points]
