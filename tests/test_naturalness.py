"""The naturalness measure: joint angles, speeds and accelerations in closed form, the shipped
data ranges reproduced from the shipped clips, captured clips inside them, an edit that turns
an arm too far outside them."""
import importlib.util
import json
import math
from pathlib import Path

import pytest
import torch

import torchhoi
from torchhoi.motion import DATA_RANGE, JOINT_RANGES, SplineMotion, joint_motion, naturalness

D = torch.float64
ROOT = Path(__file__).resolve().parent.parent


def _hinge():
    return torchhoi.Skeleton(["root", "arm"], [-1, 0], torch.tensor([[0.0, 1.0, 0.0], [0.0, 0.5, 0.0]]),
                             [(), ("Zrotation",)], end_site_parents=[1], end_site_offsets=torch.tensor([[0.5, 0, 0]]))


def test_a_hinge_turning_at_constant_and_uniformly_growing_rates_has_the_closed_forms():
    skeleton = _hinge()
    dt = 1 / 100
    t = torch.arange(0, 51, dtype=D) * dt
    out = joint_motion(skeleton, (0.8 * t)[:, None], dt)  # (DOFs in radians)
    assert out["joints"] == ["arm"]
    torch.testing.assert_close(out["angle"][:, 0], 0.8 * t, rtol=0, atol=1e-12)
    torch.testing.assert_close(out["speed"][:, 0], torch.full((50,), 0.8, dtype=D), rtol=0, atol=1e-10)
    torch.testing.assert_close(out["acceleration"][:, 0], torch.zeros(49, dtype=D), rtol=0, atol=1e-8)
    grow = joint_motion(skeleton, (1.5 * t ** 2)[:, None], dt)  # theta = a t^2 / 2 with a = 3
    torch.testing.assert_close(grow["acceleration"][:, 0], torch.full((49,), 3.0, dtype=D), rtol=0, atol=1e-8)


def test_the_shipped_ranges_are_the_shipped_clips():
    spec = importlib.util.spec_from_file_location("joint_ranges", ROOT / "tools" / "joint_ranges.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    fresh = tool.compute()
    shipped = json.loads((ROOT / "torchhoi" / "data" / "joint_ranges.json").read_text())
    assert set(fresh["joints"]) == set(shipped["joints"]) == set(JOINT_RANGES)
    for joint, values in fresh["joints"].items():
        assert values == pytest.approx(shipped["joints"][joint], rel=1e-9, abs=1e-9), joint
    # the pitcher's throwing arm is the fastest thing in the data
    assert JOINT_RANGES["RightForeArm"]["speed"] > JOINT_RANGES["Head"]["speed"]


@pytest.mark.parametrize("name", ["cmu_02_02_walk.bvh", "cmu_124_01_baseball_pitch.bvh"])
def test_captured_clips_lie_inside_the_data(name):
    skeleton, clip = torchhoi.read_bvh(torchhoi.data.path(name), scale=torchhoi.data.CLIPS[name],
                                       drop_first_frame="auto")
    report = naturalness(SplineMotion.fit(skeleton, clip))
    assert report.within_data, report.outside
    assert report.worst[0] <= 1.0 + 1e-6 and report.score <= DATA_RANGE + 1e-6
    assert report.foot_skate is not None and report.foot_skate.shape[0] >= 2


def test_a_head_turned_too_far_is_outside_and_named():
    skeleton, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_02_02_walk.bvh"), scale=torchhoi.CMU_UNIT,
                                       drop_first_frame=True)
    motion = SplineMotion.fit(skeleton, clip)
    names = skeleton.dof_names
    k = motion.editable_dofs.tolist().index(names.index("Head.Yrotation"))
    with torch.no_grad():
        motion.control[:, k] += math.radians(80.0)  # the head turned far past any captured pose (~20 deg)
    report = naturalness(motion)
    assert not report.within_data
    assert ("Head", "angle") in {(j, q) for j, q, _ in report.outside}
    assert report.worst[0] > 1.0
    j = report.joints.index("Head")
    assert math.degrees(float(report.value["angle"][j])) > 60.0 > math.degrees(JOINT_RANGES["Head"]["angle"])


def test_another_rig_has_no_ranges_and_bad_times_are_refused():
    motion = SplineMotion.fit(_hinge(), torchhoi.Clip(torch.zeros(30, 1, dtype=D), 1 / 30))
    report = naturalness(motion)
    assert report.within_data and math.isnan(report.worst[0]) and report.foot_skate is None
    assert bool(torch.isnan(report.ratio["angle"]).all())
    with pytest.raises(ValueError, match="evenly spaced"):
        naturalness(motion, torch.tensor([0.0, 0.1, 0.3], dtype=D))
    with pytest.raises(ValueError, match="at least 3"):
        naturalness(motion, torch.tensor([0.0, 0.1], dtype=D))


def test_a_170_degree_arm_swing_scores_above_the_data():
    skeleton, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_02_02_walk.bvh"), scale=torchhoi.CMU_UNIT,
                                       drop_first_frame=True)
    motion = SplineMotion.fit(skeleton, clip)
    k = motion.editable_dofs.tolist().index(skeleton.dof_names.index("RightArm.Zrotation"))
    with torch.no_grad():  # the upper arm swings 170 degrees up and back over the clip
        swing = torch.sin(torch.linspace(0.0, math.pi, motion.control.shape[0], dtype=D)) * math.radians(170.0)
        motion.control[:, k] += swing
    report = naturalness(motion)
    assert report.score > DATA_RANGE
    assert {"RightArm"} <= {j for j, _, _ in report.outside}


def test_the_largest_joint_change_of_an_edit_in_closed_form():
    import torchhoi
    from torchhoi.motion import SplineMotion, max_joint_change_deg

    skeleton, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_02_02_walk.bvh"), scale=torchhoi.CMU_UNIT,
                                       drop_first_frame=True)
    clip = clip.trimmed(0, 61)
    before = SplineMotion.fit(skeleton, clip)
    dofs = clip.dofs.clone()
    dofs[:, skeleton.dof_index("LeftForeArm", "Zrotation")] += 0.5  # one more rotation about one axis
    after = SplineMotion.fit(skeleton, type(clip)(dofs, clip.frame_time))
    assert max_joint_change_deg(before, after) == pytest.approx(28.6479, abs=1e-3)
    assert max_joint_change_deg(before, before) < 1e-5
