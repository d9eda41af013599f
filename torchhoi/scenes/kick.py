"""A character kicking a ball: the real CMU 10_03 soccer kick and a ball waiting at the kick.

The kick clip (DAZ skeleton, re-expressed away from gimbal lock, frame 0 dropped) is fitted by a
spline; the right foot's toe carries a sphere collider; the ball sits just above the ground where
the toe will be at its fastest (found by forward kinematics), a little ahead along the toe's
velocity, so the foot strikes it. The small built-in scene of the viewer and the CLI.
"""
from __future__ import annotations

import torch

from .. import data
from ..bvh import CENTIMETRE, read_bvh
from ..motion import BodyPart, SplineMotion, reorder_rotations
from ..sim import Ball, Plane, Scene, SphereCollider

__all__ = ["soccer_kick"]


def soccer_kick(*, knot_spacing: int = 12, ball_radius: float = 0.11) -> Scene:
    skeleton, clip = read_bvh(data.path("cmu_10_03_soccer_kick_daz.bvh"), scale=CENTIMETRE, drop_first_frame=True)
    skeleton, clip = reorder_rotations(skeleton, clip)
    motion = SplineMotion.fit(skeleton, clip, knot_spacing)
    site = skeleton.end_site_names.index("rFoot_end")
    toe = BodyPart.on(motion, skeleton.end_site_parents[site].item(), skeleton.end_site_offsets[site])
    t = clip.times
    with torch.no_grad():
        state = toe.state(t)
    speed = state.linear_velocity.norm(dim=-1)
    k = int(speed.argmax())
    x, v = state.position[k], state.linear_velocity[k]
    foot_radius = 0.05
    ahead = v / v.norm() * (ball_radius + foot_radius) * 0.6
    centre = torch.stack([x[0] + ahead[0], torch.tensor(ball_radius + 0.002, dtype=torch.float64), x[2] + ahead[2]])
    scene = Scene()
    scene.add_character("kicker", motion)
    scene.add_collider("right_toe", SphereCollider(toe, foot_radius, restitution=0.8))
    scene.add_ball("ball", Ball(centre, [0.0, 0.0, 0.0], radius=ball_radius, mass=0.43, restitution=0.8))
    scene.add_plane("ground", Plane(restitution=0.7))
    return scene
