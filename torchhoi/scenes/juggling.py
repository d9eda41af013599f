"""Three-ball juggling authored from a crude "pretend juggling" motion (Jain & Liu, section 7).

Input: a real skeleton (CMU 02_02) standing, arms moving in small key-posed circles
(:func:`~torchhoi.motion.key_pose_motion`), three balls held in the hands and released on a
cascade beat (right 0.3 s, left 0.7 s, right 1.1 s). Thrown by that crude motion they fly
nowhere near the other hand (they bounce away on the floor). The scripted session
(:func:`make_it_juggle`) uses the editor as the paper does: only the arm DOFs are editable (the body is locked), each ball is asked to sit on
the other palm 0.6 s after its release (:class:`~torchhoi.edit.BallOnPart`), and the step
changes the arm motion until every throw lands there; then hands and balls may touch again and
each landing contact becomes a catch (a grasp). Ball-ball collisions stay off in this short
cycle (the session does not yet add the paper's clearance edits).
"""
from __future__ import annotations

import math

import torch

from .. import data
from ..bvh import CMU_UNIT, read_bvh
from ..motion import BodyPart, key_pose_motion
from ..sim import Ball, Grasp, Plane, Scene, SphereCollider

__all__ = ["three_ball_juggling", "make_it_juggle", "PLAN", "FLIGHT"]

#: (ball, throwing hand, release time, catching hand)
PLAN = (("b0", "rhand", 0.3, "lhand"), ("b1", "lhand", 0.7, "rhand"), ("b2", "rhand", 1.1, "lhand"))
#: seconds from a release to the catch the session asks for
FLIGHT = 0.6
_ARMS = ["RightArm", "RightForeArm", "RightHand", "LeftArm", "LeftForeArm", "LeftHand"]
_HANDS = {"rhand": "RightHand", "lhand": "LeftHand"}
BALL_RADIUS, HAND_RADIUS = 0.035, 0.04


def three_ball_juggling(*, knot_spacing: int = 12) -> Scene:
    """The crude input scene (see the module docstring)."""
    skeleton, clip = read_bvh(data.path("cmu_02_02_walk.bvh"), scale=CMU_UNIT, drop_first_frame=True)
    skeleton.lock()
    skeleton.unlock(_ARMS)  # pretend juggling: the arms move, the body stands
    keys = []
    for k, t in enumerate((0.0, 0.2, 0.4)):
        c, s = math.cos(k * math.pi), math.sin(k * math.pi)
        keys.append((t, {"RightArm.Xrotation": -40 + 8 * c, "RightForeArm.Xrotation": -70 + 8 * s,
                         "LeftArm.Xrotation": -40 - 8 * c, "LeftForeArm.Xrotation": -70 - 8 * s}))
    motion = key_pose_motion(skeleton, keys, base=clip.dofs[0], periodic=True, repeat=5, knot_spacing=knot_spacing)
    scene = Scene()
    scene.add_character("juggler", motion)
    for hand, joint in _HANDS.items():
        scene.add_collider(hand, SphereCollider(BodyPart.on(motion, joint), HAND_RADIUS))
    for k, (ball, hand, release, _) in enumerate(PLAN):
        scene.add_ball(ball, Ball([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], radius=BALL_RADIUS, restitution=0.5))
        scene.add_grasp(f"throw_{ball}", Grasp(ball, hand, release_time=release, offset=[0.0, 0.0, 0.03 * (k - 1)]))
    scene.add_plane("ground", Plane())
    for group in list(scene.groups()):
        if not group.startswith("characters."):
            scene.freeze(group)  # the balls ride in the hands; the release beat is the juggler's
    return scene


def make_it_juggle(editor, *, max_steps: int = 15) -> list:
    """The scripted session (see the module docstring); returns the step reports."""
    from ..edit import BallOnPart

    scene = editor.scene
    # Authoring: while the throws are reshaped nothing may touch (the crude story's bounces and
    # hand hits would otherwise have to be kept); afterwards the hands and the ground come back.
    names = list(scene.balls) + list(scene.colliders) + list(scene.planes)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            scene.exclude_pair(a, b)
    for ball, _, release, catcher in PLAN:
        editor.add(BallOnPart(f"land_{ball}", ball=ball, character="juggler", joint=_HANDS[catcher],
                              time=release + FLIGHT, offset=[0.0, BALL_RADIUS + HAND_RADIUS, 0.0]))
    reports = []
    for _ in range(max_steps):
        reports.append(editor.step(label="throw to the other hand"))
        if not reports[-1].accepted or max(reports[-1].residuals.values()) < 1e-10:
            break
    for ball, _, _, catcher in PLAN:
        scene.allow_pair(ball, catcher)
        scene.allow_pair(ball, "ground")
    traj = editor.trajectory()
    for ball, _, release, catcher in PLAN:
        if any((e.kind, e.ball, e.other) == ("collider", ball, catcher) for e in traj.events):
            editor.add_grasp_at(f"catch_{ball}", ball, catcher, hold=editor.t_end)
    return reports
