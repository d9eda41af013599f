"""Camera framing: every point of the action inside the picture, the characters as large as that allows.

For a view direction ``d`` (unit, from the action's centre ``c`` towards the eye) a pinhole camera at
``c + r d`` shows a point ``x`` inside the picture when ``|(x - c) . e| / tan(h) + (x - c) . d <= r``
for the picture's horizontal and vertical half angles ``h`` and axes ``e``: the smallest such ``r``
(times a margin) is the distance. Of 16 directions around the action (at a fixed elevation), the
one whose eye sees the characters largest (their size over their distance, summed) wins; ties go
to the first, the front-left. ``reserved_bottom``: the share of the picture's height kept free at
the bottom (an interactive window's time slider): the action is fitted into the rest and lifted
above it. :class:`_CameraControl` (a mixin of :class:`~torchhoi.viz.Viewer`) gathers the viewer's
action points, frames them, and can follow a character instead.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import pyvista as pv
import torch

from .geometry import plane_patch

__all__ = ["fit_distance", "frame_points"]

_UP = np.array([0.0, 1.0, 0.0])


def _axes(view: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    right = np.cross(_UP, view)
    right /= np.linalg.norm(right)
    return right, np.cross(view, right)


def fit_distance(pts: np.ndarray, centre: np.ndarray, view: np.ndarray, *, view_angle: float, aspect: float,
                 margin: float = 1.0) -> float:
    """The camera distance from ``centre`` along the unit ``view`` at which every point ``(N, 3)``
    is inside a picture of vertical ``view_angle`` (degrees) and ``aspect`` (width over height)."""
    half_v = np.radians(view_angle) / 2
    half_h = np.arctan(np.tan(half_v) * aspect)
    right, up = _axes(view)
    rel = pts - centre
    need = np.maximum(np.abs(rel @ right) / np.tan(half_h), np.abs(rel @ up) / np.tan(half_v)) + rel @ view
    return margin * float(max(need.max(), 1.0))


def _look(eye: np.ndarray, forward: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points' tangent coordinates ``(x, y)`` (offset over depth along the camera's right and up)
    seen from ``eye`` looking along the unit ``forward``."""
    right = np.cross(forward, _UP)
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    rel = pts - eye
    depth = np.maximum(rel @ forward, 1e-9)
    return (rel @ right) / depth, (rel @ up) / depth


def _aim(eye: np.ndarray, forward: np.ndarray, pts: np.ndarray, aspect: float, reserved_bottom: float, margin: float):
    """Turn the camera at ``eye`` so the points' picture is centred (above the reserved strip),
    and the vertical half-angle tangent that just fits them: ``(forward, tan_half_v)``."""
    for _ in range(3):
        x, y = _look(eye, forward, pts)
        right = np.cross(forward, _UP)
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        forward = forward + 0.5 * (x.min() + x.max()) * right + 0.5 * (y.min() + y.max()) * up
        forward /= np.linalg.norm(forward)
    x, y = _look(eye, forward, pts)
    tan_v = margin * max(np.abs(y).max(), np.abs(x).max() / aspect) / (1.0 - reserved_bottom)
    if reserved_bottom:  # the picture's centre sits reserved_bottom (of the half height) below the action's
        right = np.cross(forward, _UP)
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        forward = forward - reserved_bottom * tan_v * up
        forward /= np.linalg.norm(forward)
    return forward, tan_v


def frame_points(plotter: pv.Plotter, pts: np.ndarray, bodies: list[np.ndarray], *,
                 direction: Sequence[float] | None = None, margin: float = 1.08, elevation: float = 0.42,
                 reserved_bottom: float = 0.0, view_angle: float = 30.0) -> None:
    """Point ``plotter``'s camera at the points ``pts (N, 3)`` (see the module docstring);
    ``bodies``: each character's points, whose share of the picture picks the direction. From
    each candidate direction the eye is placed at :func:`fit_distance` for ``view_angle``, then
    turned to centre the picture and its view angle narrowed until the points just fit (within
    10-60 degrees)."""
    lo, hi = pts.min(0), pts.max(0)
    centre = (lo + hi) / 2
    width, height = plotter.window_size
    aspect = width / max(height, 1)
    if direction is not None:
        views = [np.asarray(direction, dtype=float)]
    else:
        angles = np.radians(35.0) + np.arange(16) * (2 * np.pi / 16)
        views = [np.array([np.sin(a), elevation, np.cos(a)]) for a in angles]
    best = None
    for view in views:
        view = view / np.linalg.norm(view)
        eye = centre + fit_distance(pts, centre, view, view_angle=view_angle, aspect=aspect, margin=1.0) * view
        forward, tan_v = _aim(eye, -view, pts, aspect, reserved_bottom, margin)
        tan_v = float(np.clip(tan_v, np.tan(np.radians(5.0)), np.tan(np.radians(30.0))))
        score = 0.0
        for b in bodies:  # the characters' share of the picture (their tangent boxes over the picture's)
            x, y = _look(eye, forward, b)
            score += (x.max() - x.min()) * (y.max() - y.min()) / (4 * tan_v * tan_v * aspect)
        if best is None or score > best[0] + 1e-9:
            best = (score, eye, forward, tan_v)
    _, eye, forward, tan_v = best
    camera = plotter.camera
    camera.view_angle = float(np.degrees(2 * np.arctan(tan_v)))
    camera.position = eye.tolist()
    camera.focal_point = (eye + forward * float(np.linalg.norm(centre - eye))).tolist()
    camera.up = tuple(_UP)


class _CameraControl:
    """The viewer's camera: framing the action, or following a character."""

    def action_points(self) -> tuple[np.ndarray, list[np.ndarray]]:
        """What the camera frames: every point ``(N, 3)`` (the characters' joints over the whole
        horizon, every ball's whole path and the ghost's; paths beyond 60 m of the characters, a
        ball thrown off to nowhere, left out) and each character's joints ``(M, 3)``."""
        start, end = self.scene.start_time, self.editor.t_end
        bodies = []
        with torch.no_grad():
            for motion in self.scene.characters.values():
                frames = motion.kinematics(torch.linspace(start, end, 9, dtype=torch.float64), with_velocity=False)
                bodies.append(torch.cat([frames.positions, frames.end_site_positions], -2).reshape(-1, 3).numpy())
        meshes = list(self.trail_meshes.values()) + list(self.ghost_trails.values())
        trails = np.concatenate([m.points for m in meshes]) if meshes else np.zeros((0, 3))
        if bodies:
            b = np.concatenate(bodies)
            trails = trails[np.all((trails > b.min(0) - 60.0) & (trails < b.max(0) + 60.0), axis=1)]
        pts = np.concatenate(bodies + [trails]) if bodies or trails.size else np.zeros((1, 3))
        return pts, bodies

    def frame_camera(self, direction: Sequence[float] | None = None, *, margin: float = 1.08,
                     elevation: float = 0.42) -> None:
        """Frame the action (:meth:`action_points`): every ball's whole path and the characters
        inside the picture, from ``direction`` or, without it, from the direction that shows the
        characters largest (:func:`~torchhoi.viz.camera.frame_points`). The scene's planes are
        sized to the action."""
        pts, bodies = self.action_points()
        frame_points(self.plotter, pts, bodies, direction=direction, margin=margin, elevation=elevation,
                     reserved_bottom=self._reserved_bottom)
        lo, hi = pts.min(0), pts.max(0)
        centre = (lo + hi) / 2
        extent = float(max(hi[0] - lo[0], hi[2] - lo[2])) + 3.0
        for name, plane in self.scene.planes.items():
            patch = plane_patch(plane.unit_normal().detach().numpy(), float(plane.offset.detach()), centre, extent)
            self.bone_meshes[f"plane:{name}"].copy_from(patch)
        self.shadows.place(self._plane_equations())
        self.plotter.reset_camera_clipping_range()

    def follow(self, character: str | None, *, distance: float = 4.0) -> None:
        """Keep the camera on ``character`` (None: stop): looking at its root from the current
        view direction, ``distance`` m away, moving with it as time changes (the picture of a long
        flight then shows the character large, not the whole path; :meth:`frame_camera` frames
        everything again)."""
        if character is not None and character not in self.scene.characters:
            raise KeyError(f"no character {character!r}; characters: {', '.join(self.scene.characters)}")
        self._follow = (character, float(distance)) if character is not None else None
        if character is not None:
            camera = self.plotter.camera
            camera.view_angle = 30.0
            self.set_time(self.time)

    def _follow_camera(self, root: np.ndarray) -> None:
        camera = self.plotter.camera
        view = np.asarray(camera.position) - np.asarray(camera.focal_point)
        view /= np.linalg.norm(view)
        camera.focal_point = root.tolist()
        camera.position = (root + self._follow[1] * view).tolist()
        self.plotter.reset_camera_clipping_range()

