"""Soccer-ball juggling ("keepie-uppie") with the feet, a knee and the head (Jain & Liu, section 7).

Input: a real skeleton (CMU 02_02) standing, with a crude key-posed motion that pretends to
juggle: the right foot kicks up at 0.4 s, the left thigh rises at 1.0 s, the head nods at 1.6 s and
the right foot kicks again at 2.2 s (:func:`~torchhoi.motion.key_pose_motion`); the ball is dropped
in front of the right foot. Left alone, the ball meets the foot and flies off wherever the crude
kick sends it. Only the legs, neck and head are editable (the body is locked).

The scripted session (:func:`keep_it_up`) authors the story one touch at a time, as an animator
would: for touch ``k`` the horizon is moved to just after its planned time ``t_k``, the ball is
pinned just above the touching part at ``t_k`` (:class:`~torchhoi.edit.BallOnPart`, 2 mm short of
contact while still approaching, so the contact follows within a millisecond), and the editor
reshapes the previous touch (the kick, knee or header that sends the ball) until the pin holds.
Then the pin is replaced by a timed :class:`~torchhoi.edit.Collision` that keeps that touch, its
time fixed and its place free, and the next touch is authored. The ground is off while
authoring and on at the end. Story per ball: right_foot, left_knee, head, right_foot.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import torch

from .. import data
from ..bvh import CMU_UNIT, read_bvh
from ..motion import BodyPart, key_pose_motion
from ..sim import Ball, Plane, Scene, SphereCollider
from .authoring import GAP, contacts, reach

__all__ = ["soccer_juggling", "keep_it_up", "keepie_uppie_motion", "TOUCHES", "BALL_RADIUS"]

#: (collider, planned time in s, forward tilt of the contact normal) of every touch, in order; a
#: header hits the ball above and in front of the forehead, so it goes forward, down to the foot
TOUCHES = (("right_foot", 0.4, 0.0), ("left_knee", 1.0, 0.0), ("head", 1.6, 0.6), ("right_foot", 2.2, 0.0))
BALL_RADIUS = 0.11
#: collider -> (joint, offset in the joint's frame as a fraction of its child bone, radius)
_PARTS = {"right_foot": ("RightFoot", "RightToeBase", 0.6, 0.05), "left_knee": ("LeftUpLeg", "LeftLeg", 0.85, 0.07),
          "head": ("Head", None, 0.0, 0.1)}
_EDITABLE = ["LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot", "Neck", "Neck1", "Head"]
_KEYED = ("RightUpLeg.Xrotation", "RightLeg.Xrotation", "LeftUpLeg.Xrotation", "LeftLeg.Xrotation",
          "Neck.Xrotation")

if TYPE_CHECKING:
    from ..edit import Editor


def _standing(skeleton, pose: torch.Tensor) -> torch.Tensor:
    """``pose`` with straight vertical legs (hip abduction chosen by FK so each foot is under its
    hip), a straight spine and neck, and the feet on the floor."""
    pose = pose.clone()
    for joint in ("LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot", "LowerBack", "Spine",
                  "Spine1", "Neck", "Neck1", "Head"):
        for channel in ("Xrotation", "Yrotation", "Zrotation"):
            pose[skeleton.dof_index(joint, channel)] = 0.0
    for side in ("Left", "Right"):
        i = skeleton.dof_index(f"{side}UpLeg", "Zrotation")
        candidates = torch.linspace(-0.7, 0.7, 141, dtype=torch.float64)
        poses = pose.expand(len(candidates), -1).clone()
        poses[:, i] = candidates
        frames = skeleton(poses)
        toe = frames.positions[:, skeleton.joint_index(f"{side}ToeBase")]
        hip = frames.positions[:, skeleton.joint_index(f"{side}UpLeg")]
        pose[i] = candidates[(toe[:, 0] - hip[:, 0]).abs().argmin()]
    lowest = skeleton(pose[None]).positions[0, :, 1].min()
    pose[skeleton.dof_index("Hips", "Yposition")] += 0.02 - lowest
    return pose


def keepie_uppie_motion(*, knot_spacing: int = 12):
    """The crude input motion (see the module docstring) on the CMU 02_02 skeleton."""
    skeleton, clip = read_bvh(data.path("cmu_02_02_walk.bvh"), scale=CMU_UNIT, drop_first_frame=True)
    skeleton.lock()
    skeleton.unlock(_EDITABLE)
    base = _standing(skeleton, clip.dofs[0])
    stand = dict.fromkeys(_KEYED, 0.0)
    kick = {**stand, "RightUpLeg.Xrotation": -50.0, "RightLeg.Xrotation": 40.0}
    knee = {**stand, "LeftUpLeg.Xrotation": -80.0, "LeftLeg.Xrotation": 80.0}
    keys = [(0.0, stand), (0.2, stand), (0.4, kick), (0.6, stand), (0.8, stand), (1.0, knee), (1.2, stand),
            (1.45, {**stand, "Neck.Xrotation": -15.0}), (1.6, {**stand, "Neck.Xrotation": 5.0}), (1.8, stand),
            (2.0, stand), (2.2, kick), (2.4, stand), (2.8, stand)]
    return key_pose_motion(skeleton, keys, base=base, knot_spacing=knot_spacing)


def _facing(motion) -> torch.Tensor:
    """The horizontal unit vector the character faces (its root's local +Z) at its start."""
    with torch.no_grad():
        frames = motion.kinematics(torch.tensor(motion.time_range[0], dtype=torch.float64))
    forward = frames.rotations[..., 0, :, 2].reshape(3).clone()
    forward[1] = 0.0
    return forward / forward.norm()


def _part(motion, collider: str) -> tuple[str, list[float], float]:
    """``(joint, offset in the joint's frame, radius)`` of a touching part."""
    joint, child, fraction, radius = _PARTS[collider]
    skeleton = motion.skeleton
    if child is None:
        offset = [0.0, 0.08, 0.02]  # the forehead, above the head joint
    else:
        offset = (fraction * skeleton.offsets[skeleton.joint_index(child)]).tolist()
    return joint, offset, radius


def soccer_juggling(*, knot_spacing: int = 12) -> Scene:
    """The crude input scene (see the module docstring)."""
    motion = keepie_uppie_motion(knot_spacing=knot_spacing)
    scene = Scene()
    scene.add_character("player", motion)
    for name in _PARTS:
        joint, offset, radius = _part(motion, name)
        scene.add_collider(name, SphereCollider(BodyPart.on(motion, joint, offset), radius, restitution=0.75))
    with torch.no_grad():
        foot = scene.colliders["right_foot"].points[0].state(torch.tensor(TOUCHES[0][1], dtype=torch.float64))
    x0 = foot.position + torch.tensor([0.0, 0.75 + BALL_RADIUS, 0.0], dtype=torch.float64)  # dropped onto the foot
    scene.add_ball("ball", Ball(x0, [0.0, 0.0, 0.0], radius=BALL_RADIUS, mass=0.43, restitution=0.75))
    scene.add_plane("ground", Plane(restitution=0.7))
    for group in list(scene.groups()):
        if not (group.startswith("characters.") or group == "balls.ball.state"):
            scene.freeze(group)
    return scene


def keep_it_up(editor: Editor, *, touches: Sequence[tuple[str, float, float]] = TOUCHES, max_steps: int = 12) -> list:
    """The scripted session (see the module docstring); returns the step reports."""
    from ..edit import BallOnPart, Collision, EditError

    scene = editor.scene
    horizon = editor.t_end
    editor.max_drag = max(editor.max_drag, 0.3)
    scene.exclude_pair("ball", "ground")
    reports = []
    seen: dict[str, int] = {}
    forward = _facing(scene.characters["player"])
    up = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
    for k, (collider, t_k, tilt) in enumerate(touches):
        joint, offset, radius = _part(scene.characters["player"], collider)
        normal = (up + tilt * forward) / (up + tilt * forward).norm()
        pin = BallOnPart(f"reach_{k}_{collider}", ball="ball", character="player", joint=joint, part_offset=offset,
                         time=t_k, separation=((BALL_RADIUS + radius + GAP) * normal).tolist())
        reports += reach(editor, pin, label=f"touch {k}: the ball reaches the {collider.replace('_', ' ')}",
                         max_steps=max_steps)
        if k == 0:
            scene.freeze("balls.ball.state")  # the drop is placed; from here on the player moves it
        occurrence = seen.get(collider, 0)
        touch = contacts(editor, "ball", collider)
        if len(touch) <= occurrence:
            raise EditError(f"touch {k}: the ball did not reach the {collider} at {t_k} s")
        editor.add(Collision(f"touch_{k}_{collider}", ball="ball", other=collider, occurrence=occurrence,
                             time=float(touch[occurrence].time.detach())))
        seen[collider] = occurrence + 1
    scene.allow_pair("ball", "ground")
    editor.t_end = horizon
    return reports
