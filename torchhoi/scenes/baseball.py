"""Baseball: a pitcher (CMU 124_01) and a batter (124_07, first swing) as two characters.

The pitcher holds the ball in the right hand (a grasp) and releases it at the throwing hand's
fastest instant; the batter, placed 6 m away along the throw and shifted in time so the bat's
sweet spot is fastest 0.6 s after the release, swings a bat (a capsule prop along the right
forearm's line, attached to the hand). As captured, the pitch drops into the ground long before
the batter. The scripted session (:func:`pitch_to_the_bat`) edits the pitcher's throwing arm
(everything else is locked) until the ball is at the bat's sweet spot at that instant
(:class:`~torchhoi.edit.BallOnPart`); with bat and ground back on, the bat then hits the ball.
"""
from __future__ import annotations

import torch

from .. import data
from ..bvh import CMU_UNIT, Clip, read_bvh
from ..motion import BodyPart, SplineMotion
from ..sim import Ball, CapsuleCollider, Grasp, Plane, Scene, SphereCollider

__all__ = ["baseball", "pitch_to_the_bat", "DISTANCE", "FLIGHT"]

DISTANCE = 6.0  # m from the release point to the bat's sweet spot
FLIGHT = 0.6  # s from the release to the swing's fastest instant
_SWEET = 0.65  # of the bat's length from the hand


def _bat_axis(skeleton) -> torch.Tensor:
    d = skeleton.offsets[skeleton.joint_index("RightHand")]
    return d / d.norm()  # the forearm's line, continued past the hand


def baseball(*, knot_spacing: int = 12) -> Scene:
    pitch_skel, pitch = read_bvh(data.path("cmu_124_01_baseball_pitch.bvh"), scale=CMU_UNIT, drop_first_frame=True)
    pitch_skel.lock()
    pitch_skel.unlock(["RightArm", "RightForeArm", "RightHand"])
    pitcher = SplineMotion.fit(pitch_skel, pitch, knot_spacing)
    with torch.no_grad():
        hand = BodyPart.on(pitcher, "RightHand").state(pitch.times)
    k = 300 + int(hand.linear_velocity[300:500].norm(dim=-1).argmax())  # the throw (rows 300-500)
    t_release, x_release, v_release = float(pitch.times[k]), hand.position[k], hand.linear_velocity[k]

    swing_skel, swing = read_bvh(data.path("cmu_124_07_baseball_swing_trim.bvh"), scale=CMU_UNIT,
                                 drop_first_frame=True)
    axis = _bat_axis(swing_skel)
    with torch.no_grad():
        sweet = BodyPart.on(SplineMotion.fit(swing_skel, swing, knot_spacing), "RightHand").attach(_SWEET * axis)
        s = sweet.state(swing.times)
    kb = int(s.linear_velocity.norm(dim=-1).argmax())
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
        if not group.startswith("characters.pitcher"):
            scene.freeze(group)
    scene.contact_time = t_release + FLIGHT  # where the session aims the pitch
    return scene


def pitch_to_the_bat(editor, *, max_steps: int = 15) -> list:
    """The scripted session (see the module docstring); returns the step reports."""
    from ..edit import BallOnPart

    scene = editor.scene
    for other in ("pitch_hand", "bat", "ground"):
        scene.exclude_pair("ball", other)  # while the pitch is reshaped
    axis = _bat_axis(scene.characters["batter"].skeleton)
    editor.add(BallOnPart("meet_bat", ball="ball", character="batter", joint="RightHand",
                          part_offset=(_SWEET * axis).tolist(), time=scene.contact_time))
    reports = []
    for _ in range(max_steps):
        reports.append(editor.step(label="pitch to the bat"))
        if not reports[-1].accepted or max(reports[-1].residuals.values()) < 1e-10:
            break
    editor.remove("meet_bat")  # met; from here on the bat's impulse decides where the ball goes
    scene.allow_pair("ball", "bat")
    scene.allow_pair("ball", "ground")
    from ..edit import Collision

    editor.add(Collision("keep_hit", ball="ball", other="bat", occurrence=0))  # later edits keep the hit
    return reports
