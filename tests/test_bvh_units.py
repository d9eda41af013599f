"""The rest-pose rule (is frame 0 a converter's synthetic T-pose?) and the units check of read_bvh."""
import warnings

import pytest
import torch

import torchhoi
from torchhoi import CENTIMETRE, CMU_UNIT, UnitsWarning

WALK = torchhoi.data.path("cmu_02_02_walk.bvh")


def _without_rest_pose(tmp_path, nudge: float = 0.0):
    """The walk from frame 1 on (a file as 3ds Max writes it: no rest pose); with ``nudge``, a
    channel that is constant over the motion moves by ``nudge`` degrees in frame 0 only."""
    skeleton, clip = torchhoi.read_bvh(WALK)
    dofs = clip.dofs[1:].clone()
    locked = int(torch.nonzero(~skeleton.editable & skeleton.is_rotation_dof)[0])
    dofs[0, locked] += torch.deg2rad(torch.tensor(nudge, dtype=torch.float64))
    path = tmp_path / "no_rest_pose.bvh"
    torchhoi.write_bvh(path, skeleton, torchhoi.Clip(dofs, clip.frame_time))
    return path, locked


def test_the_converters_rest_pose_is_recognised_in_every_shipped_clip():
    for name in ("cmu_02_02_walk.bvh", "cmu_124_01_baseball_pitch.bvh", "cmu_10_03_soccer_kick_daz.bvh",
                 "cmu_11_01_soccer_kick_daz.bvh", "cmu_105_05_mummy_walk_trim.bvh"):
        _, clip = torchhoi.read_bvh(torchhoi.data.path(name))
        assert clip.synthetic_first_frame, name


def test_a_clip_without_a_rest_pose_keeps_frame_0_as_motion(tmp_path):
    path, locked = _without_rest_pose(tmp_path, nudge=5.0)
    skeleton, clip = torchhoi.read_bvh(path)
    assert not clip.synthetic_first_frame
    # the channel moves only between frames 0 and 1: it is motion, so it stays editable (the old
    # rule skipped frame 0 of every file and locked it)
    assert bool(skeleton.editable[locked])
    _, same = torchhoi.read_bvh(path, drop_first_frame="auto")
    assert same.n_frames == clip.n_frames
    _, with_rest = torchhoi.read_bvh(WALK, drop_first_frame="auto")
    _, dropped = torchhoi.read_bvh(WALK, drop_first_frame=True)
    assert with_rest.n_frames == dropped.n_frames and not with_rest.synthetic_first_frame
    torch.testing.assert_close(with_rest.dofs, dropped.dofs, rtol=0, atol=0)
    with pytest.raises(ValueError, match="drop_first_frame"):
        torchhoi.read_bvh(WALK, drop_first_frame="yes")


def test_the_rest_pose_is_left_out_of_the_locks():
    skeleton, _ = torchhoi.read_bvh(WALK)  # fingers, collars: 0 in the rest pose, constant after
    assert int(skeleton.editable.sum()) == 74  # SOURCES.md: 3 root translations + 71 rotations vary


def test_a_wrong_scale_warns_and_names_the_unit_that_fits():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        torchhoi.read_bvh(WALK, scale=CMU_UNIT)  # 1.5 m: no warning
        torchhoi.read_bvh(torchhoi.data.path("cmu_10_03_soccer_kick_daz.bvh"), scale=CENTIMETRE)
        torchhoi.read_bvh(WALK)  # file units asked for: unchecked
    with pytest.warns(UnitsWarning, match=r"148 m tall after scale=5\.64.*scale=CMU_UNIT \(= 0\.0564444\): 1\.48 m"):
        torchhoi.read_bvh(WALK, scale=100 * CMU_UNIT)
    with pytest.warns(UnitsWarning, match=r"scale=CENTIMETRE \(= 0\.01\)"):
        torchhoi.read_bvh(torchhoi.data.path("cmu_10_03_soccer_kick_daz.bvh"), scale=1.0)


def test_the_info_command_says_whether_frame_0_is_a_rest_pose(tmp_path):
    from torchhoi.cli import describe_clip as bvh_info
    assert "frame 0 is a synthetic rest pose" in bvh_info(WALK, CMU_UNIT)
    path, _ = _without_rest_pose(tmp_path)
    assert "no synthetic rest pose" in bvh_info(path, CMU_UNIT)
