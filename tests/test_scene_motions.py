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


def test_control_parameters_and_the_float64_check_read_what_the_named_walks_read():
    """``Scene.control_parameters`` (each control read from its module's table by its path) and
    ``floats_in_float64`` (a walk over the modules' own tables) against ``named_parameters`` and
    ``stored_in_float64(unique_tensors(...))`` on every built-in scene, inside a functional call
    (swapped tensors), after a group is frozen and on a float32 scene."""
    from torchhoi._functional import call_with, floats_in_float64, stored_in_float64, unique_tensors
    from torchhoi.scenes import SCENES
    for name, entry in SCENES.items():
        scene = entry.build()
        every = dict(scene.named_parameters(remove_duplicate=False))
        controls = scene.control_parameters()
        assert list(controls) == scene.control_names() and all(controls[n] is every[n] for n in controls), name
        assert floats_in_float64(scene) == stored_in_float64(unique_tensors(scene)) is True, name
        u = scene.flatten()
        swapped = scene.unflatten(u + 1.0)
        inside = call_with(scene, swapped, scene.control_parameters)
        assert all(inside[n] is swapped[n] for n in swapped), name
        assert torch.equal(call_with(scene, swapped, scene.flatten), u + 1.0)
        group = scene.groups()
        first = next(iter(group))
        scene.freeze(first)
        assert list(scene.control_parameters()) == scene.control_names() and not set(group[first]) & set(scene.control_names())
    scene = SCENES["juggling"].build().float()
    assert floats_in_float64(scene) is stored_in_float64(unique_tensors(scene)) is False
    from torchhoi.sim import Ball, Scene
    scene = Scene()
    scene.add_ball("b", Ball([0.0, 1.0, 0.0], [1.0, 0.0, 0.0]))
    assert list(scene.control_parameters()) == scene.control_names()  # (the layout cached)
    del scene.balls["b"]  # taken out behind the layout's back
    with pytest.raises(KeyError, match="without its layout knowing"):
        scene.control_parameters()
