"""What the viewer draws, as plain pyvista meshes built once and moved in place.

* a character: a shaded :class:`~torchhoi.viz.body.BodyMesh` (its vertices moved by the joints'
  frames), and a stick skeleton (joints and end sites joined by lines);
* a collider as what it is: a sphere (moved by a translation), a capsule (its shaft a unit cylinder
  stretched between its two points, ends as spheres), a box (a unit cube mapped onto the box's
  centre and face centres: ``x = c + sum_i s_i (f_i - c)``, ``s in [-1, 1]^3``);
* a plane of the scene as a square patch of it around the action (``n . x = offset``);
* a ball as a sphere (moved by a translation), its path as a polyline.

:func:`transform` is the 4x4 matrix an actor's ``user_matrix`` takes; :func:`placed` applies one to
a mesh copy (what :meth:`~torchhoi.viz.Viewer.meshes` hands to users' own scenes).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import pyvista as pv

__all__ = ["capsule_shaft", "plane_patch", "placed", "transform", "unit_cube", "unit_cylinder"]


def transform(origin: np.ndarray, axes: np.ndarray | None = None) -> np.ndarray:
    """The 4x4 matrix ``[axes | origin]`` (axes: the images of x, y, z as columns; identity if None)."""
    m = np.eye(4)
    if axes is not None:
        m[:3, :3] = axes
    m[:3, 3] = np.asarray(origin, dtype=float)
    return m


def placed(mesh: pv.PolyData, matrix: np.ndarray) -> pv.PolyData:
    """A copy of ``mesh`` moved by the 4x4 ``matrix``."""
    return mesh.transform(matrix, inplace=False)


def unit_cylinder(resolution: int = 16) -> pv.PolyData:
    """A cylinder of radius 1 from z = 0 to z = 1 (a capsule's shaft before :func:`capsule_shaft`)."""
    return pv.Cylinder(center=(0.0, 0.0, 0.5), direction=(0.0, 0.0, 1.0), radius=1.0, height=1.0,
                       resolution=resolution, capping=False)


def unit_cube() -> pv.PolyData:
    """The cube ``[-1, 1]^3`` (a box collider before its matrix)."""
    return pv.Box(bounds=(-1.0, 1.0, -1.0, 1.0, -1.0, 1.0)).triangulate()


def capsule_shaft(a: np.ndarray, b: np.ndarray, radius: float) -> np.ndarray:
    """The matrix that maps :func:`unit_cylinder` onto the shaft from ``a`` to ``b``."""
    axis = np.asarray(b, dtype=float) - np.asarray(a, dtype=float)
    length = float(np.linalg.norm(axis))
    z = axis / length if length > 1e-12 else np.array([0.0, 0.0, 1.0])
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return transform(a, np.stack([x * radius, y * radius, z * length], axis=1))


def box_matrix(centre: np.ndarray, faces: Sequence[np.ndarray]) -> np.ndarray:
    """The matrix that maps :func:`unit_cube` onto a box from its centre and three face centres."""
    return transform(centre, np.stack([np.asarray(f, dtype=float) - centre for f in faces], axis=1))


def plane_patch(normal: np.ndarray, offset: float, around: np.ndarray, size: float) -> pv.PolyData:
    """A ``size`` x ``size`` square of the plane ``n . x = offset`` centred on the point of it
    nearest ``around``."""
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    centre = np.asarray(around, dtype=float) - (n @ around - offset) * n
    return pv.Plane(center=centre, direction=n, i_size=size, j_size=size, i_resolution=1, j_resolution=1)
