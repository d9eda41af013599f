"""Camera framing: every point of the action inside the picture, the characters as large as that allows.

For a view direction ``d`` (unit, from the action's centre ``c`` towards the eye) a pinhole camera at
``c + r d`` shows a point ``x`` inside the picture when ``|(x - c) . e| / tan(h) + (x - c) . d <= r``
for the picture's horizontal and vertical half angles ``h`` and axes ``e``: the smallest such ``r``
(times a margin) is the distance. Candidate eyes: 16 directions around the action at each of a
few elevations, each at the distance for a 30 and a 45 degree view; each is then turned to
centre the picture and narrowed until the points just fit. The winner shows the characters
largest (each pose's tangent box over the picture's, averaged over the horizon), times the share
of the balls' samples near a character that no bone of it hides (a close view from behind a
player kicking a ball in front of them loses); views needing more than 50 degrees come last.
``reserved_bottom``: the share of the picture's height kept free at
the bottom (an interactive window's time slider), ``reserved_side`` of its width at one side (an
inset): the action is fitted into the rest and moved beside them. :class:`_CameraControl` (a mixin of :class:`~torchhoi.viz.Viewer`) gathers the viewer's
action points, frames them, and can follow a character instead.
"""
from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np
import pyvista as pv
import torch

from .geometry import plane_patch

__all__ = ["FramingSamples", "fit_distance", "frame_points"]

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


def _aim(eye: np.ndarray, forward: np.ndarray, pts: np.ndarray, aspect: float, reserved_bottom: float, margin: float,
         reserved_side: float = 0.0):
    """Turn the camera at ``eye`` so the points' picture is centred (above the reserved strip at
    the bottom, beside the one at the right, ``reserved_side > 0``, or the left, ``< 0``), and the
    vertical half-angle tangent that just fits them: ``(forward, tan_half_v)``."""
    for _ in range(3):
        x, y = _look(eye, forward, pts)
        right = np.cross(forward, _UP)
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        forward = forward + 0.5 * (x.min() + x.max()) * right + 0.5 * (y.min() + y.max()) * up
        forward /= np.linalg.norm(forward)
    x, y = _look(eye, forward, pts)
    side = abs(reserved_side)
    tan_v = margin * max(np.abs(y).max(), np.abs(x).max() / aspect / (1.0 - side)) / (1.0 - reserved_bottom)
    if reserved_side:  # the picture's centre sits reserved_side (of the half width) beside the action's
        right = np.cross(forward, _UP)
        right /= np.linalg.norm(right)
        forward = forward + reserved_side * tan_v * aspect * right
        forward /= np.linalg.norm(forward)
    if reserved_bottom:  # the picture's centre sits reserved_bottom (of the half height) below the action's
        right = np.cross(forward, _UP)
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        forward = forward - reserved_bottom * tan_v * up
        forward /= np.linalg.norm(forward)
    return forward, tan_v


class FramingSamples(NamedTuple):
    """What :func:`frame_points` weighs a view by: each character's poses ``(M, J, 3)`` at ``M``
    sample times with its bones (``(S, 2)`` joint pairs) and the balls' centres ``(M, B, 3)``
    then, with their radii ``(B,)``."""

    poses: list[np.ndarray]
    bones: list[np.ndarray]
    balls: np.ndarray
    radii: np.ndarray


_BONE_RADIUS = 0.07  # m: a limb's or the torso's half width, for what a bone hides


def _hidden_share(eye: np.ndarray, forward: np.ndarray, samples: FramingSamples, *, both_ways: bool = False) -> float:
    """The share of the balls' samples within 1.5 m of a character that a bone of it hides from
    ``eye``: the ball's centre behind the bone (farther by more than its radius) and, in the
    picture, within the bone's projected half width of the bone's projected segment.
    ``both_ways``: a ball in front that covers a bone counts too (a close-up of the person)."""
    if samples.balls.size == 0 or not samples.poses:
        return 0.0
    right = np.cross(forward, _UP)
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    basis = np.stack([right, up, forward])

    def camera(points: np.ndarray) -> np.ndarray:  # (..., 3) -> tangent x, y and depth
        rel = (points - eye) @ basis.T
        depth = np.maximum(rel[..., 2], 1e-6)
        return np.stack([rel[..., 0] / depth, rel[..., 1] / depth, depth], -1)

    ball = camera(samples.balls)  # (M, B, 3)
    near = np.zeros(samples.balls.shape[:2], dtype=bool)
    hidden = np.zeros_like(near)
    for pose, bones in zip(samples.poses, samples.bones):
        if bones.size == 0:
            continue
        gap = np.linalg.norm(samples.balls[:, :, None, :] - pose[:, None, :, :], axis=-1).min(-1)  # (M, B)
        near |= gap < 1.5
        a, b = camera(pose[:, bones[:, 0]]), camera(pose[:, bones[:, 1]])  # (M, S, 3)
        seg = b[..., :2] - a[..., :2]
        rel = ball[:, :, None, :2] - a[:, None, :, :2]  # (M, B, S, 2)
        s = np.clip((rel * seg[:, None]).sum(-1) / np.maximum((seg * seg).sum(-1), 1e-12)[:, None], 0.0, 1.0)
        off = np.linalg.norm(rel - s[..., None] * seg[:, None], axis=-1)
        depth = a[:, None, :, 2] + s * (b[:, None, :, 2] - a[:, None, :, 2])
        r = samples.radii[None, :, None]
        covers = (off < _BONE_RADIUS / depth) & (depth + r < ball[:, :, None, 2])
        if both_ways:
            covers |= (off < _BONE_RADIUS / depth + r / ball[:, :, None, 2]) & (ball[:, :, None, 2] + r < depth)
        hidden |= covers.any(-1)
    return float((hidden & near).sum() / max(near.sum(), 1))


def frame_points(plotter: pv.Plotter, pts: np.ndarray, bodies: list[np.ndarray], *,
                 direction: Sequence[float] | None = None, margin: float = 1.08,
                 elevations: Sequence[float] = (0.2, 0.42, 0.8), reserved_bottom: float = 0.0,
                 view_angles: Sequence[float] = (30.0, 45.0), max_view_angle: float = 50.0,
                 samples: FramingSamples | None = None, reserved_side: float = 0.0) -> None:
    """Point ``plotter``'s camera at the points ``pts (N, 3)`` (see the module docstring);
    ``bodies``: each character's points, ``(N, 3)`` or poses ``(M, J, 3)``, whose share of the
    picture (a pose's box, averaged over the poses) picks the view; ``samples``: the poses'
    bones and the balls, a view losing the share of the balls' samples near a character that the
    character hides (:func:`_hidden_share`). From each candidate direction (16 around the action
    at each of ``elevations``, or ``direction``) and each of ``view_angles`` the eye is placed at
    :func:`fit_distance`, then turned to centre the picture and its view angle narrowed until the
    points just fit (at least 10 degrees; views that need more than ``max_view_angle`` are
    left out unless none is left). ``reserved_bottom``, ``reserved_side``: shares of the
    picture's height (at the bottom) and width (at the right, ``> 0``, or the left, ``< 0``) the
    action is kept out of (a time slider, an inset)."""
    lo, hi = pts.min(0), pts.max(0)
    centre = (lo + hi) / 2
    width, height = plotter.window_size
    aspect = width / max(height, 1)
    if direction is not None:
        views = [np.asarray(direction, dtype=float)]
    else:
        angles = np.radians(35.0) + np.arange(16) * (2 * np.pi / 16)
        views = [np.array([np.sin(a), e, np.cos(a)]) for e in elevations for a in angles]
    poses = [b if b.ndim == 3 else b[None] for b in bodies]
    widest = np.tan(np.radians(max_view_angle) / 2)
    candidates = []  # (fits in max_view_angle, the characters' share, eye, forward, tan_v)
    for view in views:
        view = view / np.linalg.norm(view)
        for angle in view_angles:
            eye = centre + fit_distance(pts, centre, view, view_angle=angle, aspect=aspect, margin=1.0) * view
            forward, tan_v = _aim(eye, -view, pts, aspect, reserved_bottom, margin, reserved_side)
            tan_v = float(max(tan_v, np.tan(np.radians(5.0))))
            share = 0.0
            for b in poses:  # the characters' share of the picture (their poses' tangent boxes over the picture's)
                x, y = _look(eye, forward, b.reshape(-1, 3))
                x, y = x.reshape(b.shape[:2]), y.reshape(b.shape[:2])
                share += float(np.mean(np.ptp(x, axis=1) * np.ptp(y, axis=1))) / (4 * tan_v * tan_v * aspect)
            candidates.append((tan_v <= widest * (1 + 1e-9), share, eye, forward, tan_v))
    # the largest share wins once what the balls hide is taken off: candidates in order of share,
    # stopping where no later one's share can beat the best score (the hidden share is the dear part)
    candidates.sort(key=lambda c: (not c[0], -c[1]))
    best = None
    for fits, share, eye, forward, tan_v in candidates:
        if best is not None and (fits < best[0] or share <= best[1] + 1e-9):
            break
        score = share * (1.0 - _hidden_share(eye, forward, samples)) if samples is not None else share
        if best is None or score > best[1] + 1e-9:
            best = (fits, score, eye, forward, tan_v)
    _, _, eye, forward, tan_v = best
    camera = plotter.camera
    camera.view_angle = float(np.degrees(2 * np.arctan(tan_v)))
    camera.position = eye.tolist()
    camera.focal_point = (eye + forward * float(np.linalg.norm(centre - eye))).tolist()
    camera.up = tuple(_UP)


class _CameraControl:
    """The viewer's camera: framing the action, or following a character."""

    def action_points(self, n_poses: int = 13) -> tuple[np.ndarray, list[np.ndarray], FramingSamples]:
        """What the camera frames: every point ``(N, 3)`` (the characters' joints over the whole
        horizon, every ball's whole path and the ghost's; paths beyond 60 m of the characters, a
        ball thrown off to nowhere, left out), each character's joints and end sites at
        ``n_poses`` times ``(n_poses, J, 3)``, and the :class:`FramingSamples` at those times."""
        n = self.frame_times.size  # (the trails' samples)
        index = np.unique(np.round(np.linspace(0, n - 1, n_poses)).astype(int))
        times = torch.as_tensor(self.frame_times[index], dtype=torch.float64)
        bodies, bones = [], []
        with torch.no_grad():
            for motion in self.scene.characters.values():
                frames = motion.kinematics(times, with_velocity=False)
                bodies.append(torch.cat([frames.positions, frames.end_site_positions], -2).numpy())
                skeleton = motion.skeleton
                J = skeleton.n_joints
                pairs = [(q, j) for j, q in enumerate(skeleton.parents.tolist()) if q >= 0]
                pairs += [(q, J + k) for k, q in enumerate(skeleton.end_site_parents.tolist())]
                bones.append(np.array(pairs, dtype=int).reshape(-1, 2))
        meshes = list(self.trail_meshes.values()) + list(self.ghost_trails.values())
        trails = np.concatenate([m.points for m in meshes]) if meshes else np.zeros((0, 3))
        if bodies:
            b = np.concatenate([x.reshape(-1, 3) for x in bodies])
            trails = trails[np.all((trails > b.min(0) - 60.0) & (trails < b.max(0) + 60.0), axis=1)]
        flat = [x.reshape(-1, 3) for x in bodies]
        pts = np.concatenate(flat + [trails]) if bodies or trails.size else np.zeros((1, 3))
        balls = [m.points[index] for m in self.trail_meshes.values() if m.n_points == n]
        radii = [float(b.radius) for name, b in self.scene.balls.items()
                 if name in self.trail_meshes and self.trail_meshes[name].n_points == n]
        samples = FramingSamples(bodies, bones, np.stack(balls, 1) if balls else np.zeros((len(index), 0, 3)),
                                 np.array(radii))
        return pts, bodies, samples

    def frame_camera(self, direction: Sequence[float] | None = None, *, margin: float = 1.08,
                     elevations: Sequence[float] = (0.2, 0.42, 0.8)) -> None:
        """Frame the action (:meth:`action_points`): every ball's whole path and the characters
        inside the picture (beside an inset's strip, :meth:`inset`), from ``direction`` or,
        without it, from the view that shows the characters largest without hiding the balls
        behind them (:func:`~torchhoi.viz.camera.frame_points`). The scene's planes are sized to
        the action."""
        pts, bodies, samples = self.action_points()
        frame_points(self.plotter, pts, bodies, direction=direction, margin=margin, elevations=elevations,
                     reserved_bottom=self._reserved_bottom, samples=samples,
                     reserved_side=self._reserved_side)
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

