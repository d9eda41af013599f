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
from ..rotations import euler_to_matrix, matrix_to_euler
from ..sim import Ball, Grasp, Plane, Scene, SphereCollider

__all__ = ["three_ball_juggling", "make_it_juggle", "juggler_motion", "author_catches", "PLAN", "FLIGHT"]

#: (ball, throwing hand, release time, catching hand)
PLAN = (("b0", "rhand", 0.3, "lhand"), ("b1", "lhand", 0.7, "rhand"), ("b2", "rhand", 1.1, "lhand"))
#: seconds from a release to the catch the session asks for
FLIGHT = 0.6
_ARMS = ["RightArm", "RightForeArm", "RightHand", "LeftArm", "LeftForeArm", "LeftHand"]
_HANDS = {"rhand": "RightHand", "lhand": "LeftHand"}
BALL_RADIUS, HAND_RADIUS = 0.035, 0.04


def juggler_motion(*, facing_back_at: float | None = None, knot_spacing: int = 12, cycles: int = 5):
    """A standing CMU 02_02 skeleton whose arms (only they are editable) move in small key-posed
    circles: the crude "pretend juggling" input. With ``facing_back_at = d`` the juggler stands
    ``d`` metres in front of the default one, turned to face it (for passing)."""
    skeleton, clip = read_bvh(data.path("cmu_02_02_walk.bvh"), scale=CMU_UNIT, drop_first_frame=True)
    skeleton.lock()
    skeleton.unlock(_ARMS)  # pretend juggling: the arms move, the body stands
    base = clip.dofs[0].clone()
    if facing_back_at is not None:
        rot = [skeleton.dof_index("Hips", c) for c in ("Zrotation", "Yrotation", "Xrotation")]
        pos = [skeleton.dof_index("Hips", c) for c in ("Xposition", "Yposition", "Zposition")]
        R = euler_to_matrix(base[rot], "ZYX")
        forward = R[:, 2].clone()
        forward[1] = 0.0
        half_turn = torch.tensor([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]], dtype=torch.float64)
        base[rot] = matrix_to_euler(half_turn @ R, "ZYX")
        base[pos] = base[pos] + facing_back_at * forward / forward.norm()
    keys = []
    for k, t in enumerate((0.0, 0.2, 0.4)):
        c, s = math.cos(k * math.pi), math.sin(k * math.pi)
        keys.append((t, {"RightArm.Xrotation": -40 + 8 * c, "RightForeArm.Xrotation": -70 + 8 * s,
                         "LeftArm.Xrotation": -40 - 8 * c, "LeftForeArm.Xrotation": -70 - 8 * s}))
    return key_pose_motion(skeleton, keys, base=base, periodic=True, repeat=cycles, knot_spacing=knot_spacing)


def author_catches(editor, plan, flight: float, *, max_steps: int = 30) -> list:
    """The authoring session shared by the juggling scenes: nothing touches while each ball of
    ``plan`` ``[(ball, thrower, release, (character, catching joint, catching collider))]`` is
    asked to sit on its catching palm ``flight`` s after release; then hands and ground come back
    and every landing contact becomes a catch."""
    from ..edit import BallOnPart

    scene = editor.scene
    editor.max_drag = max(editor.max_drag, 0.3)  # authoring asks for moves of metres, not millimetres
    names = list(scene.balls) + list(scene.colliders) + list(scene.planes)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            scene.exclude_pair(a, b)
    for ball, _, release, (character, joint, _) in plan:
        editor.add(BallOnPart(f"land_{ball}", ball=ball, character=character, joint=joint, time=release + flight,
                              offset=[0.0, BALL_RADIUS + HAND_RADIUS, 0.0]))
    reports = []
    for _ in range(max_steps):
        reports.append(editor.step(label="throw to the catching hand"))
        if not reports[-1].accepted or max(reports[-1].residuals.values()) < 1e-10:
            break
    for ball, _, _, (_, _, catcher) in plan:
        scene.allow_pair(ball, catcher)
        scene.allow_pair(ball, "ground")
    traj = editor.trajectory()
    for ball, _, _, (_, _, catcher) in plan:
        if any((e.kind, e.ball, e.other) == ("collider", ball, catcher) for e in traj.events):
            editor.add_grasp_at(f"catch_{ball}", ball, catcher, hold=editor.t_end)
    return reports


def three_ball_juggling(*, knot_spacing: int = 12) -> Scene:
    """The crude input scene (see the module docstring)."""
    motion = juggler_motion(knot_spacing=knot_spacing)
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
    plan = [(ball, thrower, release, ("juggler", _HANDS[catcher], catcher)) for ball, thrower, release, catcher in PLAN]
    return author_catches(editor, plan, FLIGHT, max_steps=max_steps)
