"""Three paddles keeping three balls in the air: a compact many-contact scene for tests and benchmarks.

One articulated "character" whose three arms (joints ``p0 p1 p2``, 3 m apart) each carry a
spherical paddle and bob up and down with slightly different periods, a ball above each paddle,
and the ground. Every ball bounces on its paddle several times a second, so a 3-second run has
over 20 ball-part contacts, and the spline control points (about 300 of them) are all in u.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch

from ..bvh import Clip
from ..motion import BodyPart, SplineMotion
from ..skeleton import Skeleton
from ..sim import Ball, Grasp, Plane, Scene, SphereCollider

if TYPE_CHECKING:
    from ..edit import Editor

__all__ = ["three_paddles"]


def three_paddles(duration: float = 3.0, *, knot_spacing: int = 12, fps: int = 120, with_grasp: bool = False) -> Scene:
    """The scene; ``duration`` seconds of paddle motion, splines with a knot every ``knot_spacing``
    frames. ``with_grasp`` adds a small "hand" sphere riding beside the middle paddle that holds a
    fourth ball until 0.3 s and then drops it onto that paddle."""
    names = ["base", "p0", "p1", "p2"]
    offsets = torch.tensor([[0.0, 0.0, 0.0], [-3.0, 0.0, 0.0], [0.0, 0.0, 0.0], [3.0, 0.0, 0.0]], dtype=torch.float64)
    channels = [("Xposition", "Yposition", "Zposition")] + [("Yposition", "Zrotation")] * 3
    skeleton = Skeleton(names, [-1, 0, 0, 0], offsets, channels)
    t = torch.arange(0, int(round(duration * fps)) + 1, dtype=torch.float64) / fps
    columns = [0 * t, 0.9 + 0 * t, 0 * t]
    for k, period in enumerate((0.50, 0.53, 0.56)):
        columns += [0.05 * torch.sin(2 * math.pi * t / period + k), 0.02 * torch.sin(2 * math.pi * t / 1.7 + k)]
    motion = SplineMotion.fit(skeleton, Clip(torch.stack(columns, -1), 1 / fps), knot_spacing)
    scene = Scene()
    scene.add_character("paddler", motion)
    for k in range(3):
        # a wide, gently curved paddle (a 2.5 m sphere whose top is 0.3 m above the joint; 3 m
        # apart they do not overlap): a small convex paddle amplifies any lateral error bounce
        # after bounce (chaos: |dx_T/du| grows ~3x per bounce on a 0.3 m sphere), and so would
        # the finite differences the benchmark compares with
        scene.add_collider(f"paddle{k}", SphereCollider(BodyPart.on(motion, f"p{k}", [0.0, -2.2, 0.0]), 2.5,
                                                        restitution=1.0))
        scene.add_ball(f"ball{k}", Ball([offsets[k + 1, 0].item() + 0.002 * (k - 1), 1.3 + 0.03 * k, 0.0],
                                        [0.0, 0.0, 0.0], radius=0.05, restitution=0.97))
    scene.add_plane("ground", Plane())
    if with_grasp:
        hand = BodyPart.on(motion, "p1", [0.6, 0.7, 0.0])
        scene.add_collider("hand", SphereCollider(hand, 0.03))
        scene.add_ball("ball3", Ball([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], radius=0.04, restitution=0.97))
        scene.add_grasp("drop", Grasp("ball3", "hand", release_time=0.3, offset=[0.0, -0.08, 0.0]))
        scene.exclude_pair("ball3", "hand")
    return scene


def keep_juggling(editor: Editor, *, steps: int = 12) -> list:
    """Pin two balls at chosen times, keep each ball's second paddle contact, and drag the middle
    ball a few centimetres around a circle: every other contact stays consistent."""
    import math

    import torch

    from ..edit import BallTarget, Collision

    traj = editor.trajectory()

    def at(ball: str, t: float) -> list[float]:
        return traj.state(ball, torch.tensor(t, dtype=torch.float64)).position.detach().tolist()

    editor.add(BallTarget("pin_ball0", ball="ball0", time=1.0, target=at("ball0", 1.0)))
    editor.add(BallTarget("pin_ball2", ball="ball2", time=1.5, target=at("ball2", 1.5)))
    for k in range(3):
        editor.add(Collision(f"keep_ball{k}", ball=f"ball{k}", other=f"paddle{k}", occurrence=1))
    centre = torch.tensor(at("ball1", 1.2), dtype=torch.float64)
    editor.add(BallTarget("drag_ball1", ball="ball1", time=1.2, target=centre.tolist()))
    reports = []
    for k in range(steps):
        angle = 2 * math.pi * (k + 1) / steps
        target = centre + 0.03 * torch.tensor([math.cos(angle) - 1.0, math.sin(angle), 0.0], dtype=torch.float64)
        reports.append(editor.step({"drag_ball1": target.tolist()}, label="drag ball1"))
    reports += editor.drag("drag_ball1", centre.tolist(), max_steps=5)  # back home, all satisfied
    return reports
