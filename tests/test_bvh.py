"""BVH reading and writing: real clips against an independent reader + FK, round trips, quirks."""
from pathlib import Path

import numpy as np
import pytest
import torch

import torchhoi
from conftest import extra_mocap_files
from reference_bvh import forward_kinematics as reference_fk
from reference_bvh import read as reference_read

SHIPPED = [torchhoi.data.path(n) for n in torchhoi.data.names()]


@pytest.mark.parametrize("path", SHIPPED + extra_mocap_files(), ids=lambda p: p.name)
def test_clip_matches_independent_reader_and_forward_kinematics(path: Path):
    skel, clip = torchhoi.read_bvh(path)  # file units
    joints, data, frame_time = reference_read(path)
    assert skel.joint_names == [j.name for j in joints]
    assert clip.frame_time == frame_time and clip.n_frames == data.shape[0]
    assert skel.n_dofs == data.shape[1]
    is_rot = skel.is_rotation_dof.numpy()
    file_values = np.where(is_rot, np.rad2deg(clip.dofs.numpy()), clip.dofs.numpy())
    np.testing.assert_allclose(file_values, data, rtol=1e-12, atol=1e-12)

    f = skel.forward_kinematics(clip.dofs)
    ref_pos, ref_rot, ref_sites = reference_fk(joints, data)
    np.testing.assert_allclose(f.positions.numpy(), ref_pos, atol=1e-9, rtol=0)
    np.testing.assert_allclose(f.rotations.numpy(), ref_rot, atol=1e-9, rtol=0)
    np.testing.assert_allclose(f.end_site_positions.numpy(), ref_sites, atol=1e-9, rtol=0)


@pytest.mark.parametrize("path", SHIPPED + [Path(__file__).parent / "data" / "tiny.bvh"], ids=lambda p: p.name)
def test_round_trip_reproduces_every_channel(path, tmp_path):
    scale = torchhoi.data.CLIPS.get(path.name)  # (tiny.bvh: file units, no person's size to check)
    skel, clip = torchhoi.read_bvh(path, scale=scale)
    out = tmp_path / "copy.bvh"
    torchhoi.write_bvh(out, skel, clip)
    skel2, clip2 = torchhoi.read_bvh(out, scale=scale)
    assert skel2.joint_names == skel.joint_names and skel2.channels == skel.channels
    assert skel2.end_site_names == skel.end_site_names
    assert clip2.frame_time == clip.frame_time
    torch.testing.assert_close(skel2.offsets, skel.offsets, atol=1e-9, rtol=0)
    torch.testing.assert_close(skel2.end_site_offsets, skel.end_site_offsets, atol=1e-9, rtol=0)
    torch.testing.assert_close(clip2.dofs, clip.dofs, atol=1e-9, rtol=0)
    # and in file units, against the original text, via the independent reader
    _, data, _ = reference_read(path)
    _, data2, _ = reference_read(out)
    np.testing.assert_allclose(data2, data, atol=1e-9, rtol=0)
    assert torch.equal(skel2.editable, skel.editable)


def test_write_can_change_units(tmp_path):
    skel, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_02_02_walk.bvh"), scale=torchhoi.CMU_UNIT)
    torchhoi.write_bvh(tmp_path / "m.bvh", skel, clip, scale=1.0)  # write metres
    skel_m, clip_m = torchhoi.read_bvh(tmp_path / "m.bvh")
    torch.testing.assert_close(skel_m.offsets, skel.offsets)
    torch.testing.assert_close(skel_m.forward_kinematics(clip_m.dofs).positions,
                               skel.forward_kinematics(clip.dofs).positions)


def test_failed_write_leaves_the_old_file(tmp_path):
    skel, clip = torchhoi.read_bvh(Path(__file__).parent / "data" / "tiny.bvh")
    target = tmp_path / "keep.bvh"
    target.write_text("old")
    bad = torchhoi.Clip(clip.dofs[:, :3], clip.frame_time)
    with pytest.raises(ValueError, match="shape"):
        torchhoi.write_bvh(target, skel, bad)
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.bvh"]


@pytest.mark.parametrize("name", ["cmu_02_02_walk.bvh", "cmu_124_01_baseball_pitch.bvh",
                                  "cmu_10_03_soccer_kick_daz.bvh"])
def test_real_clip_in_metres_stands_on_the_floor(name):
    skel, clip = torchhoi.read_bvh(torchhoi.data.path(name), scale=torchhoi.data.CLIPS[name],
                                   drop_first_frame=True)
    f = skel.forward_kinematics(clip.dofs)
    hips = f.positions[:, 0, 1]
    assert 0.75 < hips.median() < 1.05  # an adult's hips, in metres
    feet = f.end_site_positions[..., [i for i, n in enumerate(skel.end_site_names)
                                      if "Toe" in n or "Foot" in n], 1]
    lowest_foot = feet.min(dim=-1).values
    # some foot is near the floor (y = 0) for most of the clip, and never deep below it
    assert (lowest_foot.abs() < 0.12).float().mean() > 0.5
    assert lowest_foot.min() > -0.1
    # standing height: head end or eyes well above the hips
    assert f.end_site_positions[..., 1].max() > hips.median() + 0.5


def test_dialects_and_first_frame():
    daz, daz_clip = torchhoi.read_bvh(torchhoi.data.path("cmu_10_03_soccer_kick_daz.bvh"))
    assert daz.rotation_order("hip") == "ZYX" and daz.rotation_order("rShin") == "ZXY"
    assert (daz.n_joints, daz.n_end_sites, daz.n_dofs, int(daz.editable.sum())) == (43, 14, 132, 54)
    mb, mb_clip = torchhoi.read_bvh(torchhoi.data.path("cmu_124_01_baseball_pitch.bvh"))
    assert {mb.rotation_order(j) for j in range(mb.n_joints)} == {"ZYX"}
    assert (mb.n_joints, mb.n_end_sites, mb.n_dofs, int(mb.editable.sum())) == (31, 7, 96, 74)
    assert not mb.editable[mb.dof_slices["LHipJoint"]].any()
    assert mb.editable[mb.dof_index("RightHand", "Xrotation")]
    assert not mb.editable[mb.dof_index("RightHand", "Zrotation")]
    _, dropped = torchhoi.read_bvh(torchhoi.data.path("cmu_124_01_baseball_pitch.bvh"), drop_first_frame=True)
    assert dropped.n_frames == mb_clip.n_frames - 1 == 643
    torch.testing.assert_close(dropped.dofs, mb_clip.dofs[1:])


def test_text_quirks_are_accepted():
    base = (Path(__file__).parent / "data" / "tiny.bvh").read_bytes().decode()
    skel, clip = torchhoi.parse_bvh(base)
    for variant in [base.replace("\r\n", "\n").replace("\n", "\r"),  # classic Mac CR only
                    base.replace("\t", "    ").replace(" ", "\t"),  # tabs everywhere
                    base.replace("Frames:\t3", "Frames:3").replace("Frame Time: .5", "Frame Time:0.5"),
                    "\ufeff" + base + "\n\n   \n",  # a byte-order mark, blank lines at the end
                    base.replace("JOINT a\n\t{", "JOINT a {"),  # brace on the JOINT line
                    base.replace("CHANNELS 1 Xrotation", "CHANNELS 1 XROTATION")]:
        skel2, clip2 = torchhoi.parse_bvh(variant)
        assert skel2.joint_names == skel.joint_names
        torch.testing.assert_close(clip2.dofs, clip.dofs)
    assert clip.dofs[1, 4].item() == 0.0 and str(clip.dofs[1, 4].item()) == "-0.0"


def test_scale_is_applied_to_lengths_only():
    base = (Path(__file__).parent / "data" / "tiny.bvh").read_text()
    s1, c1 = torchhoi.parse_bvh(base)
    with pytest.warns(torchhoi.UnitsWarning, match="0.03 m tall"):  # (tiny.bvh is no person)
        s2, c2 = torchhoi.parse_bvh(base, scale=0.01)
    torch.testing.assert_close(s2.offsets, 0.01 * s1.offsets)
    rot = s1.is_rotation_dof
    torch.testing.assert_close(c2.dofs[:, rot], c1.dofs[:, rot])
    torch.testing.assert_close(c2.dofs[:, ~rot], 0.01 * c1.dofs[:, ~rot])
    assert s2.source_scale == 0.01
    with pytest.raises(ValueError, match="scale"):
        torchhoi.parse_bvh(base, scale=0)
