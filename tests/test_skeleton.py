"""Skeleton layout and forward kinematics: closed forms, velocities, torch.func."""
import math

import pytest
import torch
from torch.func import jacfwd, jacrev, jvp, vmap

import torchhoi
from torchhoi import rotations as rot

D = torch.float64


def test_tiny_file_layout(tiny_bvh):
    skel, clip = torchhoi.read_bvh(tiny_bvh)
    assert skel.joint_names == ["root", "a", "b", "c"]
    assert skel.parents.tolist() == [-1, 0, 1, 0]
    assert skel.n_dofs == 6 + 3 + 1 + 6
    assert skel.dof_names[6:10] == ["a.Zrotation", "a.Xrotation", "a.Yrotation", "b.Xrotation"]
    assert skel.dof_slices["c"] == slice(10, 16)
    assert skel.dof_index("c", "yrotation") == 13
    assert [skel.rotation_order(j) for j in range(4)] == ["ZYX", "ZXY", "X", "YXZ"]
    assert skel.end_site_names == ["b_end", "c_end"]
    assert skel.end_site_parents.tolist() == [2, 3]
    assert clip.n_frames == 3 and clip.frame_time == 0.5 and clip.fps == 2.0 and clip.duration == 1.0
    torch.testing.assert_close(clip.times, torch.tensor([0.0, 0.5, 1.0], dtype=D))


def test_tiny_file_forward_kinematics_closed_form(tiny_bvh):
    skel, clip = torchhoi.read_bvh(tiny_bvh)
    f = skel.forward_kinematics(clip.dofs)
    assert f.positions.shape == (3, 4, 3) and f.rotations.shape == (3, 4, 3, 3)
    assert f.end_site_positions.shape == (3, 2, 3)
    expected = torch.tensor([
        # rest pose
        [[0, 0, 0], [0, 1, 0], [0, 3, 0], [1, 0, 0]],
        # root at (1, 2, 3) turned 90 deg about Z; b bent 90 deg about X; c moved (0, .5, 0)
        [[1, 2, 3], [0, 2, 3], [-2, 2, 3], [0.5, 3, 3]],
        # a: Z 90 then X 90 (ZXY), which sends its child's (0, 2, 0) offset to (0, 0, 2)
        [[0, 0, 0], [0, 1, 0], [0, 1, 2], [1, 0, 0]],
    ], dtype=D)
    torch.testing.assert_close(f.positions, expected, atol=1e-12, rtol=0)
    sites = torch.tensor([[[0, 3, 3], [1.5, 0, 0]], [[1, 2, 3], [0.5, 3, 2.5]], [[3, 1, 2], [1.5, 0, 0]]], dtype=D)
    torch.testing.assert_close(f.end_site_positions, sites, atol=1e-12, rtol=0)
    # rotations are proper
    eye = torch.eye(3, dtype=D).expand(3, 4, 3, 3)
    torch.testing.assert_close(f.rotations @ f.rotations.transpose(-1, -2), eye)


def test_batch_dims_and_vmap_agree(tiny_bvh):
    skel, clip = torchhoi.read_bvh(tiny_bvh)
    h = clip.dofs + 0.1 * torch.randn(2, 5, 3, skel.n_dofs, dtype=D)
    batched = skel.forward_kinematics(h)
    assert batched.positions.shape == (2, 5, 3, 4, 3)
    mapped = vmap(vmap(lambda x: skel.forward_kinematics(x).positions))(h)
    torch.testing.assert_close(mapped, batched.positions)
    single = skel.forward_kinematics(h[1, 2, 0])
    torch.testing.assert_close(single.rotations, batched.rotations[1, 2, 0])


def test_velocities_match_forward_mode_and_finite_differences():
    skel, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_10_03_soccer_kick_daz.bvh"), scale=torchhoi.CENTIMETRE)
    h, h_dot = clip.dofs[100:104], (clip.dofs[101:105] - clip.dofs[99:103]) / (2 * clip.frame_time)
    f = skel.forward_kinematics(h, h_dot)

    def fk(x):
        out = skel.forward_kinematics(x)
        return out.positions, out.rotations, out.end_site_positions

    _, (p_dot, R_dot, s_dot) = jvp(fk, (h,), (h_dot,))
    torch.testing.assert_close(f.linear_velocities, p_dot, atol=1e-10, rtol=0)
    torch.testing.assert_close(f.end_site_velocities, s_dot, atol=1e-10, rtol=0)
    torch.testing.assert_close(f.angular_velocities, rot.angular_velocity_from_matrices(f.rotations, R_dot),
                               atol=1e-10, rtol=0)
    # and against central differences along the path h + s h_dot
    eps = 1e-6
    fd = (skel.forward_kinematics(h + eps * h_dot).positions - skel.forward_kinematics(h - eps * h_dot).positions) / (2 * eps)
    torch.testing.assert_close(f.linear_velocities, fd, atol=1e-6, rtol=0)


def test_attached_points_and_their_velocities(tiny_bvh):
    skel, clip = torchhoi.read_bvh(tiny_bvh)
    h = clip.dofs[1]
    h_dot = torch.linspace(-1, 1, skel.n_dofs, dtype=D)
    f = skel.forward_kinematics(h, h_dot)
    joints = [2, 3]
    # an attached point at an end site's offset is that end site
    pos, vel = f.points(joints, skel.end_site_offsets)
    torch.testing.assert_close(pos, f.end_site_positions)
    torch.testing.assert_close(vel, f.end_site_velocities)
    offsets = torch.tensor([[0.1, 0.2, 0.3], [0.0, -1.0, 0.5]], dtype=D)

    def point(x):
        return skel.forward_kinematics(x).points(joints, offsets)[0]

    _, expected = jvp(point, (h,), (h_dot,))
    torch.testing.assert_close(f.points(joints, offsets)[1], expected, atol=1e-12, rtol=0)
    assert skel.forward_kinematics(h).points(joints, offsets)[1] is None


def test_jacrev_of_a_joint_position_matches_central_differences():
    skel, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_02_02_walk.bvh"), scale=torchhoi.CMU_UNIT)
    h = clip.dofs[150]
    hand = skel.joint_index("RightHand")

    def hand_position(x):
        return skel.forward_kinematics(x).positions[hand]

    J = jacrev(hand_position)(h)
    assert J.shape == (3, skel.n_dofs)
    eps = 1e-6
    eye = torch.eye(skel.n_dofs, dtype=D)
    fd = torch.stack([(hand_position(h + eps * e) - hand_position(h - eps * e)) / (2 * eps) for e in eye], -1)
    torch.testing.assert_close(J, fd, atol=1e-8, rtol=0)
    torch.testing.assert_close(jacfwd(hand_position)(h), J)
    # DOFs outside the hand's chain have no influence
    left_leg = skel.dof_slices["LeftLeg"]
    assert J[:, left_leg].abs().max() == 0
    # batched Jacobians over frames
    Jb = vmap(jacrev(hand_position))(clip.dofs[140:145])
    torch.testing.assert_close(Jb[0], jacrev(hand_position)(clip.dofs[140]))


def test_editable_mask_lock_and_unlock(tiny_bvh):
    skel, _ = torchhoi.read_bvh(tiny_bvh)
    skel.editable.fill_(True)
    skel.lock(["c"])
    assert not skel.editable[skel.dof_slices["c"]].any()
    skel.unlock(["c"], channels=["Yrotation"])
    assert skel.editable_dof_names[-1] == "c.Yrotation"
    skel.lock(channels=["Xposition"])
    assert "root.Xposition" not in skel.editable_dof_names
    with pytest.raises(KeyError, match="no joint named 'knee'"):
        skel.lock(["knee"])
    with pytest.raises(KeyError, match="has no channel"):
        skel.dof_index("b", "Yrotation")


def test_module_buffers_move_with_dtype(tiny_bvh):
    skel, clip = torchhoi.read_bvh(tiny_bvh)
    assert list(skel.parameters()) == []
    f32 = skel.float()
    out = f32.forward_kinematics(clip.dofs.float())
    assert out.positions.dtype == torch.float32
    torch.testing.assert_close(out.positions.double(), skel.double().forward_kinematics(clip.dofs).positions,
                               atol=1e-5, rtol=0)


def test_invalid_skeletons_are_refused():
    off = torch.zeros(2, 3)
    with pytest.raises(ValueError, match="parent"):
        torchhoi.Skeleton(["a", "b"], [1, -1], off, [(), ()])
    with pytest.raises(ValueError, match="unique"):
        torchhoi.Skeleton(["a", "a"], [-1, 0], off, [(), ()])
    with pytest.raises(ValueError, match="unknown channel"):
        torchhoi.Skeleton(["a", "b"], [-1, 0], off, [("Wrotation",), ()])
    with pytest.raises(ValueError, match="shape"):
        torchhoi.Skeleton(["a", "b"], [-1, 0], torch.zeros(3, 3), [(), ()])
    skel = torchhoi.Skeleton(["a", "b"], [-1, 0], off, [("Xrotation",), ()])
    with pytest.raises(ValueError, match="last dimension 1"):
        skel.forward_kinematics(torch.zeros(5, 2))


def test_a_skeleton_built_in_code_with_a_hinge():
    # a two-link planar arm: closed-form end point (cos a + cos(a + b), sin a + sin(a + b))
    skel = torchhoi.Skeleton(["shoulder", "elbow"], [-1, 0], torch.tensor([[0.0, 0, 0], [1.0, 0, 0]]),
                             [("Zrotation",), ("Zrotation",)], end_site_parents=[1],
                             end_site_offsets=torch.tensor([[1.0, 0, 0]]))
    a, b = 0.3, 1.1
    tip = skel.forward_kinematics(torch.tensor([a, b], dtype=D)).end_site_positions[0]
    torch.testing.assert_close(tip, torch.tensor([math.cos(a) + math.cos(a + b), math.sin(a) + math.sin(a + b), 0],
                                                 dtype=D))


def test_state_dict_holds_the_skeleton_data_not_derived_indices(tiny_bvh):
    skel, _ = torchhoi.read_bvh(tiny_bvh)
    assert set(skel.state_dict()) == {"offsets", "parents", "is_rotation_dof", "end_site_parents",
                                      "end_site_offsets", "editable"}
    other, _ = torchhoi.read_bvh(tiny_bvh)
    other.lock(["a"])
    skel.load_state_dict(other.state_dict())
    assert torch.equal(skel.editable, other.editable)
