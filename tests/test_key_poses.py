"""Authoring crude motions from key poses."""
import math

import pytest
import torch

import torchhoi
from torchhoi.motion import key_pose_clip, key_pose_motion

D = torch.float64


@pytest.fixture(scope="module")
def walker():
    skel, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_02_02_walk.bvh"), scale=torchhoi.CMU_UNIT,
                                   drop_first_frame=True)
    return skel, clip.dofs[0]


KEYS = [(0.0, {"RightArm.Zrotation": -60.0, "RightForeArm.Xrotation": 20.0}),
        (0.25, {"RightArm.Zrotation": -30.0, "RightForeArm.Xrotation": 70.0}),
        (0.5, {"RightArm.Zrotation": -60.0, "RightForeArm.Xrotation": 20.0})]


def test_key_poses_are_hit_and_the_rest_keeps_the_base_pose(walker):
    skel, base = walker
    clip = key_pose_clip(skel, KEYS, base=base, fps=100)
    arm = skel.dof_index("RightArm", "Zrotation")
    torch.testing.assert_close(clip.dofs[[0, 25, 50], arm], torch.deg2rad(torch.tensor([-60.0, -30.0, -60.0], dtype=D)))
    others = [i for i in range(skel.n_dofs) if skel.dof_names[i] not in KEYS[0][1]]
    torch.testing.assert_close(clip.dofs[:, others], base[others].expand(51, -1))
    # monotone between keys: no overshoot past the key values
    assert clip.dofs[:, arm].max() <= math.radians(-30.0) + 1e-12
    assert clip.dofs[:, arm].min() >= math.radians(-60.0) - 1e-12


def test_periodic_repeats_are_smooth_and_the_spline_follows(walker):
    skel, base = walker
    motion = key_pose_motion(skel, KEYS, base=base, periodic=True, repeat=3)
    assert motion.time_range == pytest.approx((0.0, 1.5))
    arm = skel.dof_index("RightArm", "Zrotation")
    with torch.no_grad():
        t = torch.tensor([0.25, 0.75, 1.25, 0.5 - 1e-4, 0.5 + 1e-4], dtype=D)
        h = motion(t)[:, arm]
        v = motion.velocity(t)[:, arm]
    # the spline (a knot every 0.1 s) rounds the 0.5 s cycle's peaks by well under a degree
    torch.testing.assert_close(h[:3], torch.full((3,), math.radians(-30.0), dtype=D), atol=1e-2, rtol=0)
    with torch.no_grad():
        peak = motion.velocity(torch.linspace(0, 1.5, 301, dtype=D))[:, arm].abs().max()
    assert peak > 1.0 and abs(v[3] - v[4]) < 0.01 * peak  # no kink where the cycle closes


def test_bad_keys_are_refused(walker):
    skel, base = walker
    with pytest.raises(KeyError, match="no DOF 'RightArm.Wrotation'"):
        key_pose_clip(skel, [(0.0, {"RightArm.Wrotation": 1.0}), (1.0, {})])
    with pytest.raises(ValueError, match="increase strictly"):
        key_pose_clip(skel, [(0.0, {}), (0.0, {})])
    with pytest.raises(ValueError, match="not finite"):
        key_pose_clip(skel, [(0.0, {"RightArm.Zrotation": float("nan")}), (1.0, {})])
    with pytest.raises(ValueError, match="periodic"):
        key_pose_motion(skel, KEYS, repeat=2)
