"""Two jugglers passing six balls (Jain & Liu, section 7): two crude pretend-juggling motions,
2.5 m apart, facing each other; each starts with three balls and throws on a shared beat (every
0.2 s, alternating jugglers and hands) to the other juggler's opposite hand. The scripted
session (:func:`make_them_pass`) is the juggling scene's authoring: only the four arms may
change; each ball must sit on its catching palm 0.8 s after its release; then the landings
become catches.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

from ..motion import BodyPart
from ..sim import Ball, Grasp, Plane, Scene, SphereCollider
from .juggling import BALL_RADIUS, HAND_RADIUS, author_catches, juggler_motion

if TYPE_CHECKING:
    from ..edit import Editor

__all__ = ["two_jugglers", "make_them_pass", "PASSES", "PASS_FLIGHT"]

#: (thrower, catcher) per ball, thrown 0.3 s + 0.2 s * k
PASSES = (("Ar", "Bl"), ("Br", "Al"), ("Al", "Br"), ("Bl", "Ar"), ("Ar", "Bl"), ("Br", "Al"))
PASS_FLIGHT = 0.8
DISTANCE = 2.5
_JOINTS = {"r": "RightHand", "l": "LeftHand"}


def two_jugglers(*, knot_spacing: int = 12) -> Scene:
    """Two jugglers ``A`` and ``B`` (crude pretend-juggling B-splines, a knot every
    ``knot_spacing`` frames) 2.5 m apart, six balls ``b0``..``b5`` in their hands (grasps
    ``throw_b<k>`` released 0.3 s + 0.2 s k), the ground.

    >>> scene = two_jugglers()
    >>> len(scene.balls), sorted(scene.characters)
    (6, ['A', 'B'])
    """
    scene = Scene()
    scene.add_character("A", juggler_motion(knot_spacing=knot_spacing, cycles=6))
    scene.add_character("B", juggler_motion(facing_back_at=DISTANCE, knot_spacing=knot_spacing, cycles=6))
    for who in ("A", "B"):
        for side, joint in _JOINTS.items():
            scene.add_collider(f"{who}{side}", SphereCollider(BodyPart.on(scene.characters[who], joint), HAND_RADIUS))
    for k, (thrower, _) in enumerate(PASSES):
        scene.add_ball(f"b{k}", Ball([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], radius=BALL_RADIUS, restitution=0.5))
        scene.add_grasp(f"throw_b{k}", Grasp(f"b{k}", thrower, release_time=0.3 + 0.2 * k,
                                              offset=[0.0, 0.0, 0.02 * (k // 2 - 1)]))
    scene.add_plane("ground", Plane())
    for group in list(scene.groups()):
        if not group.startswith("characters."):
            scene.freeze(group)
    return scene


def make_them_pass(editor: Editor, *, max_steps: int = 30) -> list:
    """The scripted session on :func:`two_jugglers`: every ball lands on its catcher's palm
    0.8 s after its release, then each landing becomes a catch. Returns the step reports.
    """
    plan = [(f"b{k}", thrower, 0.3 + 0.2 * k, (catcher[0], _JOINTS[catcher[1]], catcher))
            for k, (thrower, catcher) in enumerate(PASSES)]
    return author_catches(editor, plan, PASS_FLIGHT, max_steps=max_steps)
