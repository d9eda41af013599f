"""Planar shadows: what the viewer draws, drawn again flattened onto the scene's ground planes.

A sun far away shines along the unit direction ``l`` (downwards). A point ``x`` above the plane
``n . x = d`` casts its shadow where the ray ``x + s l`` meets the plane lifted by ``eps``:

    x' = x - (n . x - d - eps) / (n . l) l,

a fixed 4x4 matrix ``S = [I - l n^T / (n . l) | (d + eps) l / (n . l)]`` (rank 3: everything lands
on the plane). A shadow actor shares its source's mesh and draws it through ``S`` times the
source's ``user_matrix``: a body's posed vertices cost nothing again, a ball's or a collider's
shadow one 4x4 product a frame. Shadows are opaque, one colour (a translucent flattened mesh
blends once per overlapping layer: blotches), unlit, ``eps`` = 4 mm above the plane (in front of
it in the depth buffer at the framing's distances). Planes whose normal points up
(``n_y >= 0.5``) receive them; walls do not (the sun is overhead). VTK's shadow-map pass was not
used: it needs scene lights (the viewer's key light moves with the camera) and renders the scene
once more per light.
"""
from __future__ import annotations

import numpy as np
import pyvista as pv

__all__ = ["PlanarShadows", "shadow_matrix", "SUN"]

#: the sun's direction: high (75 degrees up), from behind the default view's right
SUN = np.array([0.22, -1.0, 0.16]) / np.linalg.norm([0.22, -1.0, 0.16])
_LIFT = 0.004  # m above the plane
_COLOUR = "#a9a9a3"  # the ground's #d8d8d0, darker


def shadow_matrix(normal: np.ndarray, offset: float, sun: np.ndarray = SUN, lift: float = _LIFT) -> np.ndarray:
    """``S`` of the module docstring: the 4x4 matrix that flattens points onto the plane
    ``normal . x = offset + lift`` along ``sun``."""
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    sun = np.asarray(sun, dtype=float)
    sun = sun / np.linalg.norm(sun)
    along = float(n @ sun)
    if along > -1e-6:
        raise ValueError(f"the sun {sun.tolist()} does not shine onto the plane of normal {n.tolist()}")
    m = np.eye(4)
    m[:3, :3] -= np.outer(sun, n) / along
    m[:3, 3] = (offset + lift) * sun / along
    return m


def _upward(normal: np.ndarray) -> bool:
    n = np.asarray(normal, dtype=float)
    return bool(n[1] / np.linalg.norm(n) >= 0.5)


class PlanarShadows:
    """The shadows of a plotter's actors on ground planes (the module docstring).
    :meth:`cast` adds one source, :meth:`update` follows the sources' ``user_matrix`` (call it
    after moving them), :meth:`place` takes the planes anew (``{name: (normal, offset)}``)."""

    def __init__(self, plotter: pv.Plotter, planes: dict[str, tuple[np.ndarray, float]], *, sun: np.ndarray = SUN) -> None:
        self.plotter = plotter
        self.sun = np.asarray(sun, dtype=float)
        self.matrices: dict[str, np.ndarray] = {}
        self.pairs: list[tuple[object, object, str]] = []  # (source actor, shadow actor, plane)
        self.visible = True
        self.place(planes)

    def place(self, planes: dict[str, tuple[np.ndarray, float]]) -> None:
        """The ground planes (those of them facing up) the shadows lie on."""
        self.matrices = {name: shadow_matrix(n, d, self.sun) for name, (n, d) in planes.items() if _upward(n)}
        self.update()

    def cast(self, key: str, source, mesh: pv.PolyData) -> None:
        """Give the actor ``source`` (drawing ``mesh``) a shadow on every ground plane, named
        ``shadow:<key>:<plane>``."""
        for plane in self.matrices:
            actor = self.plotter.add_mesh(mesh, color=_COLOUR, lighting=False, culling=False,
                                          name=f"shadow:{key}:{plane}", reset_camera=False)
            actor.SetPickable(False)
            self.pairs.append((source, actor, plane))
        self.update()

    def update(self) -> None:
        """Each shadow through its plane's matrix times its source's placement; hidden with its
        source."""
        for source, actor, plane in self.pairs:
            shown = self.visible and bool(source.GetVisibility()) and plane in self.matrices
            actor.SetVisibility(shown)
            if shown:
                actor.user_matrix = self.matrices[plane] @ np.asarray(source.user_matrix)

    def show(self, visible: bool = True) -> None:
        """Show or hide every shadow."""
        self.visible = bool(visible)
        self.update()
