"""Built-in scenes with the user's motion models: SCENES[name].build(motions=..., motion=...) and
Scene.replace_motion (colliders move to the same joints on the new model)."""
import copy

import pytest
import torch

import torchhoi
from torchhoi.motion import SplineMotion
from torchhoi.motion.rotation_orders import reorder_rotations
from torchhoi.scenes import SCENES
from torchhoi.sim import simulate

D = torch.float64


@pytest.mark.parametrize("name", sorted(SCENES))
def test_every_scene_takes_a_model_for_each_character_and_rides_its_colliders_on_it(name):
    entry = SCENES[name]
    plain = entry.build()
    models = {c: copy.deepcopy(m) for c, m in plain.characters.items()}  # the same motions, other objects
    scene = entry.build(motions=models)
    for c, m in models.items():
        assert scene.characters[c] is m
    for collider in scene.colliders.values():
        for point in collider.points:
            assert any(point.motion is m for m in models.values()) or not any(
                point.motion is m for m in plain.characters.values())
    t = min(entry.horizon, plain.start_time + 1.5)
    assert simulate(scene, t).story == simulate(plain, t).story


def test_the_kick_with_a_coarser_motion_of_the_same_clip_still_kicks():
    skeleton, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_10_03_soccer_kick_daz.bvh"), scale=torchhoi.CENTIMETRE,
                                       drop_first_frame=True)
    skeleton, clip = reorder_rotations(skeleton, clip)
    mine = SplineMotion.fit(skeleton, clip, 8)  # a knot every 8 frames where the builder uses 12
    scene = SCENES["kick"].build(motion=mine)
    assert scene.characters["kicker"] is mine and scene.colliders["right_toe"].points[0].motion is mine
    story = simulate(scene, SCENES["kick"].horizon).detected
    assert [str(e.kind) for e in story][:1] == ["collider"]


def test_a_model_without_the_colliders_joint_is_refused_and_nothing_changes():
    scene = SCENES["kick"].build()
    before = scene.characters["kicker"]
    rig = torchhoi.Skeleton(["root"], [-1], torch.zeros(1, 3), [("Xposition", "Yposition", "Zposition")])
    stranger = SplineMotion.fit(rig, torchhoi.Clip(torch.zeros(30, 3, dtype=D), 1 / 30))
    with pytest.raises(ValueError, match="rides on joint 'rFoot' of 'kicker'"):
        scene.replace_motion("kicker", stranger)
    assert scene.characters["kicker"] is before and scene.colliders["right_toe"].points[0].motion is before
    with pytest.raises(ValueError, match="one character"):
        SCENES["baseball"].build(motion=stranger)
    with pytest.raises(KeyError, match="no character 'goalie'"):
        SCENES["kick"].build(motions={"goalie": stranger})
    with pytest.raises(TypeError, match="MotionModel"):
        scene.replace_motion("kicker", "a motion")
