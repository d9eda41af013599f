"""A character kicking a ball: the real CMU 10_03 soccer kick volleying a tossed ball.

The kick clip (DAZ skeleton, re-expressed away from gimbal lock, frame 0 dropped) is fitted by a
spline; the right foot's toe carries a sphere collider; the ball is tossed so that it meets the
toe (found by forward kinematics) just after its fastest instant. The small built-in scene of the
viewer, the CLI and the demo.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import torch

from .. import data
from ..bvh import CENTIMETRE, read_bvh
from ..motion import BodyPart, SplineMotion, reorder_rotations
from ..sim import Ball, Plane, Scene, SphereCollider

if TYPE_CHECKING:
    from ..edit import Editor

__all__ = ["soccer_kick"]


def soccer_kick(*, knot_spacing: int = 12, ball_radius: float = 0.11, toss_time: float = 0.55) -> Scene:
    """The kick as a volley: the ball is tossed in front of the kicker ``toss_time`` seconds
    before the strike and arrives above and ahead of the toe just after the toe's fastest
    instant, so the kick sends it up and forward. The scene starts at the toss."""
    skeleton, clip = read_bvh(data.path("cmu_10_03_soccer_kick_daz.bvh"), scale=CENTIMETRE, drop_first_frame=True)
    skeleton, clip = reorder_rotations(skeleton, clip)
    motion = SplineMotion.fit(skeleton, clip, knot_spacing)
    site = skeleton.end_site_names.index("rFoot_end")
    toe = BodyPart.on(motion, skeleton.end_site_parents[site].item(), skeleton.end_site_offsets[site])
    with torch.no_grad():
        state = toe.state(clip.times)
    k = int(state.velocity.norm(dim=-1).argmax()) + 4  # the foot has begun to rise
    t_contact = float(clip.times[k])
    foot_radius = 0.05
    forward = state.velocity[k] / state.velocity[k].norm()
    normal = forward + torch.tensor([0.0, 0.8, 0.0], dtype=torch.float64)
    normal = normal / normal.norm()
    centre = state.position[k] + normal * (ball_radius + foot_radius)
    gravity = torch.tensor([0.0, -9.81, 0.0], dtype=torch.float64)
    arriving = torch.tensor([0.0, -2.5, 0.0], dtype=torch.float64) - 1.5 * forward  # dropping toward the kicker
    v0 = arriving - gravity * toss_time
    x0 = centre - v0 * toss_time - 0.5 * gravity * toss_time ** 2
    scene = Scene(start_time=t_contact - toss_time)
    scene.add_character("kicker", motion)
    scene.add_collider("right_toe", SphereCollider(toe, foot_radius, restitution=0.8))
    scene.add_ball("ball", Ball(x0, v0, radius=ball_radius, mass=0.43, restitution=0.8))
    scene.add_plane("ground", Plane(restitution=0.7))
    return scene


def kick_higher(editor: Editor, *, lift: Sequence[float] = (0.0, 0.3, 0.2), steps: int = 15) -> list:
    """The paper's soccer edit: drag the ball 0.3 s after the kick up and forward while the kick
    is kept (floating contact) and the ball's own parameters are frozen, so only the kicker's
    motion can change: the kick re-aims."""
    import torch

    from ..edit import BallTarget, Collision

    scene = editor.scene
    for group in ("balls.ball.state", "balls.ball.restitution", "planes.ground.geometry",
                  "planes.ground.restitution", "colliders.right_toe.restitution"):
        scene.freeze(group)
    traj = editor.trajectory()
    kick = next(e for e in traj.events if e.kind == "collider")
    t = float(kick.time.detach()) + 0.3
    x = traj.state("ball", torch.tensor(t, dtype=torch.float64)).position.detach()
    editor.add(Collision("keep_kick", ball="ball", other="right_toe", occurrence=0))
    editor.add(BallTarget("aim", ball="ball", time=t, target=x.tolist()))
    return editor.drag("aim", (x + torch.tensor(lift, dtype=torch.float64)).tolist(), max_steps=steps)
