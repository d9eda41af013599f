"""Decoders that emit quaternions or 6-D rotations: RotationLayout against the skeleton's own
Euler DOFs (forward kinematics equal), 6-D Gram-Schmidt against the exact matrix, derivatives by
jacrev against central differences, and the errors."""
import pytest
import torch
from torch import nn
from torch.func import jacrev

import torchhoi
from torchhoi.motion import DecoderMotion, RotationLayout, six_d_to_matrix
from torchhoi.rotations import euler_to_matrix, matrix_to_quat

D = torch.float64


@pytest.fixture(scope="module")
def walk():
    return torchhoi.read_bvh(torchhoi.data.path("cmu_02_02_walk.bvh"), scale=torchhoi.CMU_UNIT, drop_first_frame=True)


def encode(skeleton, dofs, kind):
    """The network output that stands for ``dofs`` ``(n_dofs,)``: positions, then each rotating
    joint's rotation as a quaternion or its first two columns."""
    out = []
    for j, name in enumerate(skeleton.joint_names):
        sl = skeleton.dof_slices[name]
        channels = skeleton.channels[j]
        out += [dofs[sl.start + k][None] for k, c in enumerate(channels) if c.endswith("position")]
        rot = [sl.start + k for k, c in enumerate(channels) if c.endswith("rotation")]
        if rot:
            R = euler_to_matrix(dofs[rot], skeleton.rotation_order(j))
            out.append(matrix_to_quat(R) if kind == "quaternion" else torch.cat([R[:, 0], R[:, 1]]))
    return torch.cat(out)


@pytest.mark.parametrize("kind", ["quaternion", "6d"])
def test_a_pose_given_as_rotations_has_the_captured_poses_kinematics(walk, kind):
    skeleton, clip = walk
    layout = RotationLayout(skeleton, kind)
    poses = clip.dofs[[10, 80, 150]]
    outs = torch.stack([encode(skeleton, p, kind) for p in poses])
    assert outs.shape == (3, layout.size)
    dofs = layout(outs)
    mine, theirs = skeleton.forward_kinematics(dofs), skeleton.forward_kinematics(poses)
    torch.testing.assert_close(mine.positions, theirs.positions, rtol=0, atol=1e-10)
    torch.testing.assert_close(mine.rotations, theirs.rotations, rtol=0, atol=1e-10)


def test_six_d_is_gram_schmidt_of_two_columns():
    R = euler_to_matrix(torch.tensor([0.3, -0.7, 1.1], dtype=D), "ZXY")
    torch.testing.assert_close(six_d_to_matrix(torch.cat([2.0 * R[:, 0], R[:, 1] + 0.4 * R[:, 0]])), R, rtol=0,
                               atol=1e-14)


class SixDDecoder(nn.Module):
    def __init__(self, base, latent_size):
        super().__init__()
        self.register_buffer("base", base)
        self.mix = nn.Linear(latent_size + 1, base.numel()).double()
        with torch.no_grad():
            self.mix.weight.mul_(0.05)
            self.mix.bias.zero_()

    def forward(self, z, t):
        return self.base + self.mix(torch.cat([z, t[..., None]], -1))


def test_a_6d_decoder_prior_moves_smoothly_and_jacrev_agrees_with_central_differences(walk):
    skeleton, clip = walk
    base = encode(skeleton, clip.dofs[40], "6d")
    model = DecoderMotion(skeleton, SixDDecoder(base, 3), torch.tensor([0.1, -0.2, 0.05], dtype=D),
                          time_range=(0.0, 1.0), rotations="6d")
    t = torch.tensor([0.2, 0.6], dtype=D)
    h = model(t)
    assert h.shape == (2, skeleton.n_dofs) and bool(torch.isfinite(h).all())

    def hand(z):
        return torch.func.functional_call(model, {"latent": z}, (t,))

    z = model.latent.detach()
    J = jacrev(hand)(z)
    eps = 1e-6
    fd = torch.stack([(hand(z + eps * e) - hand(z - eps * e)) / (2 * eps) for e in torch.eye(3, dtype=D)], -1)
    torch.testing.assert_close(J, fd, rtol=0, atol=1e-7)


def test_wrong_sizes_and_hinges_are_refused(walk):
    skeleton, _ = walk
    with pytest.raises(ValueError, match="rotations must be"):
        RotationLayout(skeleton, "axis-angle")
    model = DecoderMotion(skeleton, SixDDecoder(torch.zeros(10, dtype=D), 2), torch.zeros(2, dtype=D),
                          time_range=(0.0, 1.0), rotations="6d")
    with pytest.raises(ValueError, match=r"expected \(1, 189\) \(6d rotations\)"):
        model(torch.tensor([0.5], dtype=D))
    hinge = torchhoi.Skeleton(["root", "arm"], [-1, 0], torch.zeros(2, 3), [(), ("Zrotation",)])
    with pytest.raises(ValueError, match="joint 'arm' has 1 rotation channels"):
        RotationLayout(hinge, "quaternion")


def test_an_edit_through_a_6d_decoder_prior_takes_rows_that_match_jacrev(walk):
    from sim_scenes import ball_dropped_on_hand
    from torchhoi.edit import BallTarget, Editor
    skeleton, clip = walk
    scene = ball_dropped_on_hand(DecoderMotion(skeleton, SixDDecoder(encode(skeleton, clip.dofs[40], "6d"), 3),
                                               torch.tensor([0.1, -0.2, 0.05], dtype=D), time_range=(0.0, 1.5),
                                               rotations="6d"))
    editor = Editor(scene, 1.2, check_rows=True)  # every step's closed-form rows against jacrev
    assert [str(e.kind) for e in editor.trajectory().detected][:1] == ["collider"]
    y = editor.trajectory().state("ball", torch.tensor(1.0, dtype=D)).position.detach()
    editor.add(BallTarget("drag", ball="ball", time=1.0, target=y.tolist()))
    report = editor.step({"drag": (y + torch.tensor([0.005, 0.0, 0.0], dtype=D)).tolist()})
    assert report.accepted
