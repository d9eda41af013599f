"""Baseball: a pitcher (CMU 124_01) and a batter (124_07, first swing) as two characters.

The pitcher holds the ball in the right hand (a grasp) and releases it at the throwing hand's
fastest instant. The pitch is a blend (eq. 10, weight 0 at first) of the captured pitch and a
variant with a different arm slot (:func:`arm_slot_variant`), so the blend weight can steer the
throw. The batter, placed 6 m away along the throw and shifted in time so the bat's sweet spot is
fastest 0.6 s after the release, swings a bat (a capsule prop along the right forearm's line,
attached to the hand). As captured, the pitch drops into the ground long before the batter.

The scripted session (:func:`pitch_to_the_bat`): the pitch blend weight, the release time and the
throwing arm change (everything else is locked; the arm costs more than the weight in the edit's
metric) until the ball is at the bat's sweet spot at that instant (:func:`meet_the_bat`); with bat
and ground back on, the bat hits the ball. Then the batter is moved (:func:`move_the_batter`: half
a metre further and 0.3 m to the side) and the weight, release and arm adapt again so the bat
still meets the ball.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from .. import data
from ..bvh import CMU_UNIT, Clip, read_bvh
from ..motion import BlendMotion, BodyPart, SplineMotion, TimeWarp
from ..sim import Ball, CapsuleCollider, Grasp, Plane, Scene, SphereCollider

__all__ = ["baseball", "pitch_to_the_bat", "meet_the_bat", "move_the_batter", "arm_slot_variant", "DISTANCE",
           "FLIGHT", "ARM_SLOT"]

if TYPE_CHECKING:
    from ..edit import Editor

DISTANCE = 6.0  # m from the release point to the bat's sweet spot
FLIGHT = 0.6  # s from the release to the swing's fastest instant
_SWEET = 0.65  # of the bat's length from the hand
#: degrees added to the throwing arm's channels in the blended variant of the pitch
ARM_SLOT = {"RightArm.Zrotation": 60.0, "RightArm.Yrotation": 60.0}


def arm_slot_variant(skeleton, clip: Clip, knot_spacing: int) -> SplineMotion:
    """The captured pitch with the throwing arm in another slot (:data:`ARM_SLOT`), on a locked
    copy of the skeleton: blended in, only its weight is edited."""
    import copy
    import math

    skeleton = copy.deepcopy(skeleton)
    skeleton.lock()
    dofs = clip.dofs.clone()
    for name, degrees in ARM_SLOT.items():
        dofs[:, skeleton.dof_names.index(name)] += math.radians(degrees)
    return SplineMotion.fit(skeleton, Clip(dofs, clip.frame_time), knot_spacing)


def _bat_axis(skeleton) -> torch.Tensor:
    d = skeleton.offsets[skeleton.joint_index("RightHand")]
    return d / d.norm()  # the forearm's line, continued past the hand


def baseball(*, knot_spacing: int = 12) -> Scene:
    """The pitcher and batter scene (see the module docstring): characters ``pitcher`` and
    ``batter`` (B-splines with a knot every ``knot_spacing`` frames), the ball held by the pitcher's
    hand, the bat, the ground. Horizon: ``SCENES["baseball"].horizon``.

    >>> scene = baseball()
    >>> sorted(scene.characters), sorted(scene.colliders)[:2]
    (['batter', 'pitcher'], ['bat', 'pitch_hand'])
    """
    pitch_skel, pitch = read_bvh(data.path("cmu_124_01_baseball_pitch.bvh"), scale=CMU_UNIT, drop_first_frame=True)
    pitch_skel.lock()
    pitch_skel.unlock(["RightArm", "RightForeArm", "RightHand"])
    captured = SplineMotion.fit(pitch_skel, pitch, knot_spacing)
    with torch.no_grad():
        hand = BodyPart.on(captured, "RightHand").state(pitch.times)
    k = 300 + int(hand.velocity[300:500].norm(dim=-1).argmax())  # the throw (rows 300-500)
    t_release, x_release, v_release = float(pitch.times[k]), hand.position[k], hand.velocity[k]
    pitcher = BlendMotion([captured, arm_slot_variant(pitch_skel, pitch, knot_spacing)],
                          [TimeWarp.identity(*captured.time_range)], window=(t_release - 0.15, t_release + 0.1),
                          transition=0.2, alpha=0.0, alpha_scale=10.0)

    swing_skel, swing = read_bvh(data.path("cmu_124_07_baseball_swing_trim.bvh"), scale=CMU_UNIT,
                                 drop_first_frame=True)
    axis = _bat_axis(swing_skel)
    with torch.no_grad():
        sweet = BodyPart.on(SplineMotion.fit(swing_skel, swing, knot_spacing), "RightHand").attach(_SWEET * axis)
        s = sweet.state(swing.times)
    kb = int(s.velocity.norm(dim=-1).argmax())
    along = torch.tensor([v_release[0], 0.0, v_release[2]], dtype=torch.float64)
    shift = x_release + DISTANCE * along / along.norm() - s.position[kb]
    dofs = swing.dofs.clone()
    for channel, a in (("Xposition", 0), ("Zposition", 2)):
        dofs[:, swing_skel.dof_index("Hips", channel)] += shift[a]
    swing_skel.lock()  # the batter is as captured, only placed
    batter = SplineMotion.fit(swing_skel, Clip(dofs, swing.frame_time), knot_spacing)
    batter.start_time = t_release + FLIGHT - float(swing.times[kb])

    scene = Scene(start_time=t_release - 0.3)
    scene.add_character("pitcher", pitcher)
    scene.add_character("batter", batter)
    scene.add_collider("pitch_hand", SphereCollider(BodyPart.on(pitcher, "RightHand"), 0.04))
    bat_hand = BodyPart.on(batter, "RightHand")
    scene.add_collider("bat", CapsuleCollider(bat_hand.attach(0.1 * axis, name="bat knob"),
                                              bat_hand.attach(0.85 * axis, name="bat tip"), 0.035, restitution=0.5))
    scene.add_ball("ball", Ball([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], radius=0.037, mass=0.145, restitution=0.6))
    scene.add_grasp("pitch", Grasp("ball", "pitch_hand", release_time=t_release))
    scene.add_plane("ground", Plane())
    for group in list(scene.groups()):
        if group not in ("characters.pitcher.motion", "characters.pitcher.blend", "grasps.pitch.timing"):
            scene.freeze(group)
    scene.set_weight("characters.pitcher.motion", 10.0)  # steer with the blend and the release first
    scene.contact_time = t_release + FLIGHT  # where the session aims the pitch
    scene.throw_direction = (along / along.norm()).tolist()
    return scene


def meet_the_bat(editor, *, label: str = "pitch to the bat", max_steps: int = 15) -> list:
    """Edit the pitch until the ball is at the bat's sweet spot at the swing's fastest instant
    (bat and ground are off meanwhile), then let the bat hit it and keep the hit
    (a floating :class:`~torchhoi.edit.Collision` named ``keep_hit``)."""
    from ..edit import BallOnPart, Collision, EditError
    from .authoring import contacts, solve

    scene = editor.scene
    editor.max_drag = max(editor.max_drag, 0.5)  # the pitch must move metres
    if "keep_hit" in editor.constraints:
        editor.remove("keep_hit")
    for other in ("pitch_hand", "bat", "ground"):
        scene.exclude_pair("ball", other)  # while the pitch is reshaped
    axis = _bat_axis(scene.characters["batter"].skeleton)
    editor.add(BallOnPart("meet_bat", ball="ball", character="batter", joint="RightHand",
                          part_offset=(_SWEET * axis).tolist(), time=scene.contact_time))
    try:
        reports = solve(editor, label, max_steps=max_steps)
    finally:
        editor.remove("meet_bat")  # met; from here on the bat's impulse decides where the ball goes
        scene.allow_pair("ball", "bat")
        scene.allow_pair("ball", "ground")
    if not contacts(editor, "ball", "bat"):
        raise EditError("the pitch did not reach the bat")
    editor.add(Collision("keep_hit", ball="ball", other="bat", occurrence=0))  # later edits keep the hit
    return reports


def move_the_batter(editor, *, further: float = 0.5, aside: float = 0.3, max_steps: int = 15) -> list:
    """Move the batter ``further`` m along the throw and ``aside`` m across it; the pitch (blend
    weight, release, arm) is edited again until the bat meets the ball."""
    scene = editor.scene
    along = torch.tensor(scene.throw_direction, dtype=torch.float64)
    across = torch.tensor([-along[2], 0.0, along[0]], dtype=torch.float64)
    if "keep_hit" in editor.constraints:
        editor.remove("keep_hit")  # the hit is lost when the batter moves; meet_the_bat makes a new one
    scene.characters["batter"].translate(further * along + aside * across)
    return meet_the_bat(editor, label="the batter moved: pitch to the bat again", max_steps=max_steps)


def pitch_to_the_bat(editor: Editor, *, move_batter: bool = True, max_steps: int = 15) -> list:
    """The scripted session (see the module docstring); returns the step reports."""
    reports = meet_the_bat(editor, max_steps=max_steps)
    if move_batter:
        reports += move_the_batter(editor, max_steps=max_steps)
    return reports
