"""An independent, slow BVH reader and forward kinematics used only as a test oracle.

Written differently from torchhoi on purpose: recursive descent over a flat token list, NumPy
and SciPy's ``Rotation`` (intrinsic Euler, degrees), a Python loop over joints. No torchhoi code.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation


@dataclass
class RefJoint:
    name: str
    parent: int
    offset: np.ndarray
    channels: list[str]
    end_sites: list[np.ndarray] = field(default_factory=list)


def read(path) -> tuple[list[RefJoint], np.ndarray, float]:
    with open(path, "rb") as f:
        text = f.read().decode()
    head, motion = text.split("MOTION", 1)
    tok = " ".join(l for l in head.splitlines() if not l.lstrip().startswith("#")).split()  # (comment lines)
    joints: list[RefJoint] = []
    pos = 1  # skip HIERARCHY

    def joint(parent: int) -> None:
        nonlocal pos
        name = tok[pos + 1]
        pos += 3  # keyword, name, "{"
        assert tok[pos] == "OFFSET"
        off = np.array([float(v) for v in tok[pos + 1 : pos + 4]])
        pos += 4
        assert tok[pos] == "CHANNELS"
        n = int(tok[pos + 1])
        ch = tok[pos + 2 : pos + 2 + n]
        pos += 2 + n
        me = len(joints)
        joints.append(RefJoint(name, parent, off, ch))
        while tok[pos] != "}":
            if tok[pos] == "JOINT":
                joint(me)
            else:  # End Site { OFFSET x y z }
                joints[me].end_sites.append(np.array([float(v) for v in tok[pos + 4 : pos + 7]]))
                pos += 8
        pos += 1

    while pos < len(tok) and tok[pos] == "ROOT":
        joint(-1)
    lines = [l for l in motion.splitlines() if l.strip()]
    n_frames = int(lines[0].split(":")[1])
    frame_time = float(lines[1].split(":")[1])
    data = np.array([[float(v) for v in l.split()] for l in lines[2 : 2 + n_frames]])
    return joints, data, frame_time


def forward_kinematics(joints: list[RefJoint], data: np.ndarray):
    """World joint positions ``(F, J, 3)``, rotations ``(F, J, 3, 3)`` and end sites ``(F, E, 3)``
    in file units, one joint at a time."""
    F = data.shape[0]
    col = 0
    positions, rotations, sites = [], [], []
    for j in joints:
        values = data[:, col : col + len(j.channels)]
        col += len(j.channels)
        t = np.tile(j.offset, (F, 1))
        axes, angles = "", []
        for k, c in enumerate(j.channels):
            if c.endswith("position"):
                t[:, "XYZ".index(c[0])] += values[:, k]
            else:
                axes += c[0]
                angles.append(values[:, k])
        local = Rotation.from_euler(axes, np.stack(angles, 1), degrees=True) if axes else Rotation.identity(F)
        if j.parent < 0:
            R, p = local, t
        else:
            R_par = rotations[j.parent]
            R, p = R_par * local, positions[j.parent] + R_par.apply(t)
        positions.append(p)
        rotations.append(R)
        for s in j.end_sites:
            sites.append(p + R.apply(np.tile(s, (F, 1))))
    pos = np.stack(positions, 1)
    rot = np.stack([r.as_matrix() for r in rotations], 1)
    return pos, rot, (np.stack(sites, 1) if sites else np.zeros((F, 0, 3)))


def read_with_bvh_package(path) -> tuple[list[RefJoint], np.ndarray, float]:
    """The same records from another project's reader (the ``bvh`` package on PyPI: a tokenizer
    and node tree of its own), for the reference forward kinematics."""
    from bvh import Bvh

    with open(path) as f:
        mocap = Bvh(f.read())
    names = mocap.get_joints_names()
    index = {n: i for i, n in enumerate(names)}
    joints = []
    for name in names:
        parent = mocap.joint_parent(name)
        node = mocap.get_joint(name)
        sites = [np.array([float(v) for v in child["OFFSET"]]) for child in node.filter("End")]
        joints.append(RefJoint(name, -1 if parent is None else index[parent.name],
                               np.array(mocap.joint_offset(name), dtype=float), list(mocap.joint_channels(name)),
                               sites))
    data = np.array([[float(v) for v in frame] for frame in mocap.frames])
    return joints, data, mocap.frame_time
