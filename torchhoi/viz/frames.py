"""The viewer's frames: the display's time grid, and the poses at its times from one batched pass.

The viewer draws the scene at the frame times ``t_k = start + k / fps`` (``fps``: the viewer's
``trajectory_fps``, 60 by default) and at the horizon's end: the trails' samples, the time
slider's steps, a movie's frames at any rate dividing ``fps``. What a frame shows at ``t_k`` is
read from :class:`Frames`, which evaluates a chunk of frame times at once the first time one of
them is asked for after an edit: one forward-kinematics pass per character over the chunk (the
juggler's 198 frames in one pass: ~8 ms, against ~1.7 ms for one time alone), the balls' positions
from the evaluation that drew the trails, each collider's points off its character's frames.
Scrubbing then costs a lookup a frame instead of ~9 ms of single-time torch calls (``set_time`` at a time off the
grid still evaluates that time exactly, as before). The values are the same functions' (the
motions' ``kinematics``, the editor's ``ball_paths``), batched: equal to the single-time ones to
rounding.

Symbols: ``T`` frame times, ``J`` joints, ``E`` end sites, ``k`` points of a collider.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from ..rotations import quat_to_matrix
from .body import BodyMesh, StickMesh

__all__ = ["CHUNK", "Frames", "Poses", "frame_times", "pose_figure", "poses_at"]

#: s: a time this close to a frame time is that frame
_SAME_TIME = 1e-9
#: frames evaluated together (2 s at 60 fps: the juggler's 120 poses ~6 ms in one pass)
CHUNK = 120


def frame_times(start: float, end: float, fps: float) -> np.ndarray:
    """``start + k / fps`` for ``k = 0, 1, ...`` up to ``end``, and ``end`` itself (at least two
    times: a trail is a polyline)."""
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps!r}")
    n = int(np.floor((end - start) * fps + 1e-6))
    times = start + np.arange(n + 1) / fps
    if end - times[-1] > _SAME_TIME or times.size < 2:
        times = np.append(times, end)
    return times


class Poses(NamedTuple):
    """One character's pose at ``T`` times (NumPy): joint ``positions (T, J, 3)``, ``rotations
    (T, J, 3, 3)``, and ``bones (T, J + E, 3)`` (joints then end sites: a stick figure's points)."""

    positions: np.ndarray
    rotations: np.ndarray
    bones: np.ndarray


def _one(poses: Poses, k: int) -> Poses:
    """The ``k``-th of ``T`` poses."""
    return Poses(poses.positions[k], poses.rotations[k], poses.bones[k])


def poses_at(characters: dict, colliders: dict, times: torch.Tensor) -> tuple[dict[str, Poses], dict[str, np.ndarray]]:
    """Every character's :class:`Poses` at ``times (T,)`` (one kinematics pass each) and the
    points ``(T, k, 3)`` of every collider riding on one of them, read off its frames."""
    poses, points = {}, {}
    with torch.no_grad():
        for name, motion in characters.items():
            frames = motion.kinematics(times, with_velocity=False)
            poses[name] = Poses(frames.positions.numpy(), frames.rotations.numpy(),
                                torch.cat([frames.positions, frames.end_site_positions], -2).numpy())
            for cname, collider in colliders.items():
                if collider.points[0].motion is motion:  # a collider's points ride on one motion
                    joints = [p.joint for p in collider.points]
                    offsets = torch.stack([p.offset for p in collider.points]).to(frames.positions.dtype)
                    points[cname] = frames.points(joints, offsets)[0].numpy()
    return poses, points


class Frames:
    """What the viewer draws at each of its frame ``times (T,)`` since the last edit: the balls'
    positions (given: the trails' samples), and, made on first use for a chunk of
    :data:`CHUNK` frames around the one asked for, every character's :class:`Poses` and collider
    points (:func:`poses_at`) and the balls' rotations (where the exact trajectory is at hand: the
    spin markers); a long clip costs the chunks scrubbed through, not the whole horizon at once.
    ``parameters``: the scene's parameters they were made at; :meth:`index` finds no frame once
    they changed (an edit not yet refreshed)."""

    def __init__(self, times: np.ndarray, balls: dict[str, np.ndarray], parameters: torch.Tensor | None) -> None:
        self.times = np.asarray(times, dtype=np.float64)
        self.balls = balls
        self.parameters = None if parameters is None else parameters.detach().clone()
        self._poses: dict[int, tuple[dict[str, Poses], dict[str, np.ndarray]]] = {}
        self._spins: dict[int, dict[str, np.ndarray]] = {}

    def index(self, t: float, parameters: torch.Tensor | None = None) -> int | None:
        """The frame at time ``t`` (None: ``t`` is not a frame time, or the scene's ``parameters``
        are no longer the frames')."""
        k = int(np.clip(np.searchsorted(self.times, t), 1, self.times.size - 1))
        k = k - 1 if abs(self.times[k - 1] - t) <= abs(self.times[k] - t) else k
        if abs(self.times[k] - t) > _SAME_TIME:
            return None
        if parameters is not None and self.parameters is not None and not torch.equal(parameters, self.parameters):
            return None
        return k

    def _chunk(self, k: int) -> tuple[int, torch.Tensor]:
        c = k // CHUNK
        return c, torch.as_tensor(self.times[c * CHUNK: (c + 1) * CHUNK], dtype=torch.float64)

    def poses(self, k: int, characters: dict, colliders: dict) -> tuple[dict[str, Poses], dict[str, np.ndarray]]:
        """Every character's :class:`Poses` (of one pose) and collider's points ``(k, 3)`` at
        frame ``k`` (its chunk's evaluated once)."""
        c, times = self._chunk(k)
        if c not in self._poses:
            self._poses[c] = poses_at(characters, colliders, times)
        poses, points = self._poses[c]
        j = k - c * CHUNK
        return {n: _one(p, j) for n, p in poses.items()}, {n: x[j] for n, x in points.items()}

    def spins(self, k: int, trajectory) -> dict[str, np.ndarray]:
        """Each ball's rotation matrix ``(3, 3)`` at frame ``k`` along ``trajectory`` (its
        chunk's evaluated once)."""
        c, times = self._chunk(k)
        if c not in self._spins:
            with torch.no_grad():
                states = trajectory.states(times, detached=True)
            self._spins[c] = {b: quat_to_matrix(s.orientation).numpy() for b, s in states.items()}
        return {b: R[k - c * CHUNK] for b, R in self._spins[c].items()}


def pose_figure(figure: BodyMesh | StickMesh, pose: Poses) -> None:
    """Move a shaded body or a stick figure to one pose."""
    if isinstance(figure, BodyMesh):
        figure.pose(pose.positions, pose.rotations)
    else:
        figure.mesh.points[:] = pose.bones


class _FrameLookup:
    """The scene at a time for :class:`~torchhoi.viz.Viewer` (a mixin): read from its
    :class:`Frames` at a frame time, evaluated alone elsewhere."""

    def scrub(self, t: float) -> None:
        """Show the frame nearest ``t`` (the time slider and playback step through the frames)."""
        self.set_time(float(self.frame_times[int(np.argmin(np.abs(self.frame_times - t)))]))

    def _scene_at(self, t: float, balls: dict[str, np.ndarray] | None):
        """Set the viewer's time to ``t`` (within the horizon; a frame time within 1e-9 s is that
        frame) and return ``(k, balls, poses, centres)``: the frame (None off the frames, or when
        the caller gives the ``balls``' positions: an edit's refresh, evaluated alone), the balls'
        positions, each character's :class:`Poses` of one pose and each collider's points."""
        self.time = float(min(max(t, self.scene.start_time), self.editor.t_end))
        frames = self._frames
        k = frames.index(self.time, self.scene.flatten()) if balls is None and frames is not None else None
        if k is not None:
            self.time = float(frames.times[k])
            return (k, {name: x[k] for name, x in frames.balls.items()},
                    *frames.poses(k, self.scene.characters, self.scene.colliders))
        tt = torch.tensor(self.time, dtype=torch.float64)
        if balls is None:
            with torch.no_grad():
                balls = {name: x[0].numpy() for name, x in self.editor.ball_paths(tt).items()}
        poses, points = poses_at(self.scene.characters, self.scene.colliders, tt.reshape(1))
        return None, balls, {n: _one(p, 0) for n, p in poses.items()}, {n: x[0] for n, x in points.items()}

    def _ghost_poses(self, k: int | None, t: torch.Tensor) -> dict[str, Poses]:
        """The ghosts' poses (the motions as the viewer found them) at frame ``k`` or, off the
        frames, at ``t``."""
        before = {name: motion for name, (_, motion) in self.ghosts.items()}
        if k is None:
            return {name: _one(pose, 0) for name, pose in poses_at(before, {}, t.reshape(1))[0].items()}
        if self._ghost_frames is None or not np.array_equal(self._ghost_frames.times, self.frame_times):
            self._ghost_frames = Frames(self.frame_times, {}, None)  # (kept across edits: the ghosts stay)
        return self._ghost_frames.poses(k, before, {})[0]

    def _orientations(self, k: int | None, t: torch.Tensor) -> dict[str, np.ndarray]:
        """The balls' rotation matrices at frame ``k`` (or, off the frames, at ``t``) where the
        exact trajectory is at hand (made for a movie, a pin or a contact since the last edit; a
        drag does not wait for one): the spin markers show them, and hide otherwise."""
        if not self.spin_markers or self._trajectory is None:
            return {}
        if k is not None:
            return self._frames.spins(k, self._trajectory)
        with torch.no_grad():
            states = self._trajectory.states(t.reshape(1), detached=True)
        return {b: quat_to_matrix(s.orientation[0]).numpy() for b, s in states.items()}
