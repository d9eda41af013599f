"""A family of paddle scenes sized at will: the benchmarks' scaling rows and the many-worlds sampler.

:func:`paddle_world` generalises :func:`~torchhoi.scenes.paddles.three_paddles`: ``characters``
articulated paddlers (3 m apart in z), each with enough arms (3 m apart in x) to carry one wide
spherical paddle per ball, every arm bobbing on its own period, one ball dropped above each
paddle, and the floor. Each ball bounces on its paddle about twice a second, so contacts grow
with balls and duration; control points (two DOFs per arm plus the root, one knot every
``knot_spacing`` frames) grow with balls, duration and knot density; every contact goes
through the paddler's forward kinematics. ``seed`` and ``jitter`` perturb the drop positions
and heights (the many-worlds sampler, :mod:`tools.many_worlds`).
"""
from __future__ import annotations

import math

import torch

from ..bvh import Clip
from ..motion import BodyPart, SplineMotion
from ..skeleton import Skeleton
from ..sim import Ball, Plane, Scene, SphereCollider

__all__ = ["ball_box", "paddle_world"]


def paddle_world(balls: int = 3, *, duration: float = 3.0, characters: int = 1, knot_spacing: int = 12,
                 fps: int = 120, seed: int = 0, jitter: float = 0.0) -> Scene:
    """The scene (see the module docstring). ``jitter`` (m) moves each ball's drop point by up to
    that much horizontally and a tenth of it vertically, drawn from ``seed``."""
    if balls < 1 or characters < 1 or characters > balls:
        raise ValueError(f"need 1 <= characters <= balls, got {characters} characters for {balls} balls")
    if not duration > 0 or knot_spacing < 1 or not jitter >= 0:
        raise ValueError("duration must be positive, knot_spacing >= 1 and jitter >= 0")
    g = torch.Generator().manual_seed(int(seed))
    scene = Scene()
    per = math.ceil(balls / characters)
    t = torch.arange(0, int(round(duration * fps)) + 1, dtype=torch.float64) / fps
    ball = 0
    for c in range(characters):
        arms = min(per, balls - ball)
        names = ["base"] + [f"p{k}" for k in range(arms)]
        offsets = torch.zeros(arms + 1, 3, dtype=torch.float64)
        offsets[0, 2] = 3.0 * c
        offsets[1:, 0] = 3.0 * torch.arange(arms, dtype=torch.float64)
        channels = [("Xposition", "Yposition", "Zposition")] + [("Yposition", "Zrotation")] * arms
        skeleton = Skeleton(names, [-1] + [0] * arms, offsets, channels)
        columns = [0 * t, 0.9 + 0 * t, 0 * t]
        for k in range(arms):
            period = 0.50 + 0.03 * ((ball + k) % 7)
            columns += [0.05 * torch.sin(2 * math.pi * t / period + k),
                        0.02 * torch.sin(2 * math.pi * t / 1.7 + k)]
        motion = SplineMotion.fit(skeleton, Clip(torch.stack(columns, -1), 1 / fps), knot_spacing)
        scene.add_character(f"paddler{c}", motion)
        for k in range(arms):
            scene.add_collider(f"paddle{ball}", SphereCollider(BodyPart.on(motion, f"p{k}", [0.0, -2.2, 0.0]), 2.5,
                                                               restitution=1.0))
            dx, dz, dy = ((torch.rand(3, generator=g, dtype=torch.float64) * 2 - 1) * jitter).tolist()
            # 0.1 m above the paddle's highest point (1.25 m: an arm's phase k puts it there at t = 0
            # for k = 33, where a drop from 1.3 m started on it)
            scene.add_ball(f"ball{ball}", Ball([3.0 * k + 0.002 * (ball % 3 - 1) + dx, 1.4 + 0.03 * (ball % 3) + 0.1 * dy,
                                                3.0 * c + dz], [0.0, 0.0, 0.0], radius=0.05, restitution=0.97))
            ball += 1
    scene.add_plane("ground", Plane())
    return scene


def ball_box(balls: int = 16, *, size: float = None, radius: float = 0.05, seed: int = 0) -> Scene:
    """``balls`` balls thrown about in an open box (a floor and four walls, restitution 0.9; balls
    0.7): the load scene of the detection-scaling rows. The box's side grows with the square
    root of ``balls`` (0.5 m per square root of a ball: 2 m at 16 balls), so the density and
    each ball's events per second stay about the same as the count grows; drop heights stack
    the balls apart, velocities up to 2 m/s in each axis, drawn from ``seed``."""
    if balls < 1 or not radius > 0:
        raise ValueError(f"need at least one ball and a positive radius, got {balls}, {radius}")
    half = (size if size is not None else 0.5 * math.sqrt(balls)) / 2
    g = torch.Generator().manual_seed(int(seed))
    scene = Scene()
    for name, normal in (("floor", (0.0, 1.0, 0.0)), ("x0", (1.0, 0.0, 0.0)), ("x1", (-1.0, 0.0, 0.0)),
                         ("z0", (0.0, 0.0, 1.0)), ("z1", (0.0, 0.0, -1.0))):
        scene.add_plane(name, Plane(normal, 0.0 if name == "floor" else -half, restitution=0.9))
    side = math.ceil(math.sqrt(balls))
    spacing = 2 * (half - radius) / side
    for i in range(balls):
        row, col = divmod(i, side)
        x = -half + radius + spacing * (col + 0.5)
        z = -half + radius + spacing * (row % side + 0.5)
        y = radius + 0.2 + 0.3 * (row // side) + 0.8 * float(torch.rand((), generator=g, dtype=torch.float64))
        v = (2 * torch.rand(3, generator=g, dtype=torch.float64) - 1) * 2.0
        scene.add_ball(f"b{i}", Ball([x, y, z], v.tolist(), radius=radius, restitution=0.7))
    return scene
