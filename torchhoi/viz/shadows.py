"""Planar shadows: what the viewer draws, drawn again flattened onto the scene's ground planes.

A sun far away shines along the unit direction ``l`` (downwards). A point ``x`` above the plane
``n . x = d`` casts its shadow where the ray ``x + s l`` meets the plane lifted by ``eps``:

    x' = x - (n . x - d - eps) / (n . l) l,

a fixed 4x4 matrix ``S = [I - l n^T / (n . l) | (d + eps) l / (n . l)]`` (rank 3: everything lands
on the plane). Every source (a body's coarse mesh, a ball, a collider part, a prop rig's sticks)
is flattened by ``S`` times its ``user_matrix`` into one mesh per plane and kind (surfaces,
lines), drawn by one actor: each actor costs a draw's setup on llvmpipe, and seven shadow actors
were ~3 ms of a 1280x720 frame; the flattening is one small matrix product a source a frame.
Shadows are opaque, one colour (a translucent flattened mesh blends once per overlapping layer:
blotches), unlit, ``eps`` = 4 mm above the plane. Planes whose normal points up (``n_y >= 0.5``)
receive them; walls do not (the sun is overhead). A hidden source's shadow collapses to a point.
VTK's shadow-map pass was not used: it needs scene lights (the viewer's key light moves with the
camera) and renders the scene once more per light.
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
    """The shadows of a plotter's actors on ground planes (the module docstring). :meth:`cast`
    adds a source, :meth:`update` flattens every source as it is placed now (call it after moving
    them), :meth:`place` takes the planes anew (``{name: (normal, offset)}``); :attr:`meshes`
    holds the flattened geometry by ``(plane, kind)``, each drawn by actor ``shadow:<plane>:<kind>``."""

    def __init__(self, plotter: pv.Plotter, planes: dict[str, tuple[np.ndarray, float]], *, sun: np.ndarray = SUN) -> None:
        self.plotter = plotter
        self.sun = np.asarray(sun, dtype=float)
        self.matrices: dict[str, np.ndarray] = {}
        self.sources: dict[str, list[tuple[object, pv.PolyData]]] = {"surfaces": [], "lines": []}
        self.meshes: dict[tuple[str, str], pv.PolyData] = {}
        self.actors: dict[tuple[str, str], object] = {}
        self.visible = True
        self._stale = True  # the merged meshes are made again on the next update
        self.place(planes)

    def place(self, planes: dict[str, tuple[np.ndarray, float]]) -> None:
        """The ground planes (those of them facing up) the shadows lie on."""
        matrices = {name: shadow_matrix(n, d, self.sun) for name, (n, d) in planes.items() if _upward(n)}
        self._stale |= matrices.keys() != self.matrices.keys()
        self.matrices = matrices
        self.update()

    def cast(self, source, mesh: pv.PolyData) -> None:
        """Give the actor ``source`` (drawing ``mesh``: triangles, or lines for sticks) a shadow
        on every ground plane."""
        kind = "surfaces" if mesh.faces.size else "lines"
        self.sources[kind].append((source, mesh))
        self._stale = True

    def _rebuild(self) -> None:
        """One merged mesh and actor per plane and kind, its connectivity the sources' in order."""
        for key in list(self.actors):
            self.plotter.remove_actor(self.actors.pop(key), render=False)
        self.meshes = {}
        for plane in self.matrices:
            for kind, sources in self.sources.items():
                if not sources:
                    continue
                merged = _concatenated([m for _, m in sources], kind)
                self.meshes[(plane, kind)] = merged
                self.actors[(plane, kind)] = self.plotter.add_mesh(
                    merged, color=_COLOUR, lighting=False, culling=False, line_width=3, name=f"shadow:{plane}:{kind}",
                    reset_camera=False, pickable=False)
        self._stale = False

    def update(self) -> None:
        """Every source flattened through its plane's matrix times its placement; a hidden
        source (or every one, shadows off) collapsed to a point on the plane."""
        if self._stale:
            self._rebuild()
        for (plane, kind), merged in self.meshes.items():
            S = self.matrices[plane]
            out, start = np.empty((merged.n_points, 3)), 0
            for source, mesh in self.sources[kind]:
                n = mesh.n_points
                if self.visible and source.GetVisibility():
                    M = S @ np.asarray(source.user_matrix)
                    out[start: start + n] = mesh.points @ M[:3, :3].T + M[:3, 3]
                else:
                    out[start: start + n] = S[:3, 3]
                start += n
            merged.points[:] = out
            self.actors[(plane, kind)].SetVisibility(self.visible)

    def of(self, source) -> dict[str, np.ndarray]:
        """``source``'s flattened points now, by plane."""
        if self._stale:
            self.update()
        out = {}
        for (plane, kind), merged in self.meshes.items():
            start = 0
            for s, mesh in self.sources[kind]:
                if s is source:
                    out[plane] = np.asarray(merged.points[start: start + mesh.n_points]).copy()
                start += mesh.n_points
        return out

    def show(self, visible: bool = True) -> None:
        """Show or hide every shadow."""
        self.visible = bool(visible)
        self.update()


def _concatenated(meshes: list[pv.PolyData], kind: str) -> pv.PolyData:
    """The meshes' points one after another and their cells (``kind``: ``"surfaces"`` or
    ``"lines"``) renumbered to match, in order (what :meth:`PlanarShadows.update` fills)."""
    points, cells, offset = [], [], 0
    for m in meshes:
        cell = np.array(m.faces if kind == "surfaces" else m.lines, dtype=np.int64)
        i = 0
        while i < len(cell):
            n = int(cell[i])
            cell[i + 1: i + 1 + n] += offset
            i += n + 1
        points.append(np.asarray(m.points, dtype=float))
        cells.append(cell)
        offset += m.n_points
    pts, conn = np.concatenate(points), np.concatenate(cells)
    return pv.PolyData(pts, faces=conn) if kind == "surfaces" else pv.PolyData(pts, lines=conn)
