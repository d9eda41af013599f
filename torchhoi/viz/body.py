"""A shaded body for a skeleton: capsules per bone, a head, hands, as one triangle mesh.

The mesh is built once, in the joints' own frames: the bone from joint ``q`` to its child ``j`` is a
capsule from ``q``'s origin to ``offsets[j]`` (the child's place in ``q``'s frame), owned by ``q``;
the head is a sphere between the head joint and its children, each hand a small sphere. Every
frame, each vertex and normal is moved by its owner joint's world rotation ``R_q`` and position
``p_q`` (``x = p_q + R_q v``, ``n = R_q n_0``): one batched NumPy transform of the whole body, no
mesh rebuilt. Radii come from the bone's parent joint's name (thigh, shin, upper arm, torso, ...:
the CMU and DAZ names both), else from its length.
"""
from __future__ import annotations

import numpy as np
import pyvista as pv

from ..skeleton import JointFrames, Skeleton

__all__ = ["BodyMesh", "StickMesh", "bone_radius"]

#: (words in the bone's parent joint name, lower case; radius in m), first match wins
_RADII = (
    (("finger", "thumb", "index", "mid", "ring", "pinky", "eye", "toe_end"), None),  # left out: the hand covers them
    (("forearm",), 0.036),
    (("upleg", "thigh"), 0.07),
    (("shin", "leg"), 0.05),  # (CMU "LeftLeg" is the shin; "LeftUpLeg" matched above)
    (("foot",), 0.04),
    (("toe",), 0.03),
    (("shldr", "arm"), 0.045),
    (("collar", "shoulder"), 0.05),
    (("hand",), 0.03),
    (("neck",), 0.05),
    (("head",), None),  # the head sphere
    (("hipjoint",), 0.075),
    (("hips", "hip", "back", "spine", "abdomen", "chest", "buttock", "pelvis", "torso"), 0.095),
)
_MIN_BONE = 0.01  # m: shorter bones (CMU's zero-length helpers) get no capsule


def bone_radius(parent_name: str, length: float) -> float | None:
    """The capsule radius (m) of a bone whose parent joint is ``parent_name`` (None: no capsule)."""
    name = parent_name.lower()
    for words, radius in _RADII:
        if any(w in name for w in words):
            return radius
    return float(np.clip(0.12 * length, 0.02, 0.06))


class BodyMesh:
    """The body of ``skeleton`` (see the module docstring). ``mesh`` is the PolyData to add to a
    plotter; :meth:`pose` moves it to joint ``positions (J, 3)`` and ``rotations (J, 3, 3)``."""

    def __init__(self, skeleton: Skeleton, *, resolution: int = 10) -> None:
        offsets = skeleton.offsets.detach().cpu().numpy()
        names = [n.lower() for n in skeleton.joint_names]
        pieces: list[tuple[pv.PolyData, int]] = []  # (mesh in the owner's frame, owner joint)
        children: dict[int, list[np.ndarray]] = {j: [] for j in range(skeleton.n_joints)}
        for j, q in enumerate(skeleton.parents.tolist()):
            if q >= 0:
                children[q].append(offsets[j])
        for s, q in enumerate(skeleton.end_site_parents.tolist()):
            children[q].append(skeleton.end_site_offsets[s].detach().cpu().numpy())
        for q, ends in children.items():
            for end in ends:
                length = float(np.linalg.norm(end))
                radius = bone_radius(names[q], length)
                if length < _MIN_BONE or radius is None:
                    continue
                pieces.append((pv.Capsule(center=end / 2, direction=end / length, radius=radius, cylinder_length=length,
                                          resolution=resolution), q))
        for q, name in enumerate(names):
            ends = children[q]
            if "head" in name and "end" not in name and ends:
                mean = np.mean(ends, axis=0)
                radius = max(0.09, 0.6 * float(np.linalg.norm(mean)))
                pieces.append((pv.Sphere(radius=radius, center=0.5 * mean, theta_resolution=2 * resolution,
                                         phi_resolution=resolution), q))
            elif "hand" in name and not any(w in name for w in ("finger", "thumb")):
                towards = np.mean(ends, axis=0) if ends else np.zeros(3)
                pieces.append((pv.Sphere(radius=0.042, center=0.35 * towards, theta_resolution=resolution,
                                         phi_resolution=resolution // 2 + 2), q))
        if not pieces:  # (a skeleton of points: one sphere per joint)
            pieces = [(pv.Sphere(radius=0.03, theta_resolution=8, phi_resolution=6), q) for q in range(skeleton.n_joints)]
        meshes, owners = [], []
        for mesh, q in pieces:
            mesh = mesh.triangulate().compute_normals(cell_normals=False, auto_orient_normals=True)
            meshes.append(mesh)
            owners.append(np.full(mesh.n_points, q))
        merged = pv.merge(meshes, merge_points=False)
        self.owner = np.concatenate(owners)
        self.local_points = np.asarray(merged.points, dtype=np.float64).copy()
        self.local_normals = np.asarray(merged.point_data["Normals"], dtype=np.float64).copy()
        self.mesh = pv.PolyData(self.local_points.copy(), faces=merged.faces)
        self.mesh.point_data["Normals"] = self.local_normals.copy()
        self.mesh.point_data.active_normals_name = "Normals"

    @property
    def n_points(self) -> int:
        """The mesh's vertex count."""
        return int(self.local_points.shape[0])

    def posed_points(self, positions: np.ndarray, rotations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Vertices and normals ``(V, 3)`` at joint ``positions (J, 3)``, ``rotations (J, 3, 3)``."""
        R = rotations[self.owner]
        points = positions[self.owner] + np.einsum("vij,vj->vi", R, self.local_points)
        return points, np.einsum("vij,vj->vi", R, self.local_normals)

    def pose_frames(self, frames: JointFrames) -> None:
        """:meth:`pose` at a :class:`~torchhoi.skeleton.JointFrames` of one pose."""
        self.pose(frames.positions.detach().numpy(), frames.rotations.detach().numpy())

    def pose(self, positions: np.ndarray, rotations: np.ndarray) -> None:
        """Move :attr:`mesh` (its points and normals, in place) to the pose."""
        points, normals = self.posed_points(np.asarray(positions, dtype=np.float64),
                                            np.asarray(rotations, dtype=np.float64))
        self.mesh.points[:] = points
        self.mesh.point_data["Normals"][:] = normals
        self.mesh.point_data.active_normals_name = "Normals"


class StickMesh:
    """The skeleton as lines, joints and end sites joined to their parents (a prop rig's figure,
    or ``Viewer(body="sticks")``). ``mesh``'s points are the joints then the end sites."""

    def __init__(self, skeleton: Skeleton) -> None:
        parents = skeleton.parents.tolist()
        lines = [x for j, q in enumerate(parents) if q >= 0 for x in (2, q, j)]
        sites = [x for s, q in enumerate(skeleton.end_site_parents.tolist()) for x in (2, q, skeleton.n_joints + s)]
        self.mesh = pv.PolyData(np.zeros((skeleton.n_joints + skeleton.n_end_sites, 3)),
                                lines=np.array(lines + sites, dtype=np.int64))

    def pose_frames(self, frames: JointFrames) -> None:
        """Move the lines to a :class:`~torchhoi.skeleton.JointFrames` of one pose."""
        self.mesh.points[:] = np.concatenate([frames.positions.detach().numpy(),
                                              frames.end_site_positions.detach().numpy()])
