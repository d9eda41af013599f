"""TimeWarp and BlendMotion: monotone warps, alpha = 0 / 1 reproduce clips, analytic velocities."""
import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch.func import jacrev, jvp, vmap

import torchhoi
from torchhoi.motion import BlendMotion, SplineMotion, TimeWarp, align_clip, euler_filter

D = torch.float64


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-3, 3), min_size=2, max_size=6), st.floats(-2, 2), st.booleans())
def test_warps_are_monotone_for_random_parameters(theta, start, smooth):
    warp = TimeWarp(torch.arange(len(theta) + 1, dtype=D), torch.arange(len(theta) + 1, dtype=D), smooth=smooth)
    with torch.no_grad():
        warp.log_increments.copy_(torch.tensor(theta, dtype=D))
        warp.target_start.fill_(start)
    t = torch.linspace(-1.5, len(theta) + 1.5, 2001, dtype=D)
    with torch.no_grad():
        w = warp(t)
        assert (torch.diff(w) > 0).all()
        assert (warp.derivative(t) > 0).all()
        keys = warp.target_keys()
        torch.testing.assert_close(warp(warp.source_keys), keys)  # interpolates the keys


@pytest.mark.parametrize("smooth", [False, True])
def test_warp_derivative_matches_jvp_and_is_continuous(smooth):
    warp = TimeWarp([0.0, 1.0, 2.5, 3.0], [0.2, 0.9, 2.9, 3.1], smooth=smooth)
    t = torch.linspace(-0.5, 3.5, 97, dtype=D)
    _, by_jvp = jvp(warp, (t,), (torch.ones_like(t),))
    torch.testing.assert_close(warp.derivative(t), by_jvp)
    knots = torch.tensor([1.0, 2.5], dtype=D)
    left, right = warp.derivative(knots - 1e-9), warp.derivative(knots + 1e-9)
    if smooth:
        torch.testing.assert_close(left, right, atol=1e-6, rtol=0)
    else:
        assert (left - right).abs().min() > 0.1  # piecewise linear: kinks at the keys


def test_warp_refuses_non_increasing_keys():
    with pytest.raises(ValueError, match="increase strictly"):
        TimeWarp([0.0, 1.0, 1.0], [0.0, 1.0, 2.0])
    with pytest.raises(ValueError, match="at least 2"):
        TimeWarp([0.0], [0.0])


@pytest.fixture(scope="module")
def walk_pair():
    skel, a = torchhoi.read_bvh(torchhoi.data.path("cmu_105_05_mummy_walk_trim.bvh"), scale=torchhoi.CMU_UNIT,
                                drop_first_frame=True)
    _, b = torchhoi.read_bvh(torchhoi.data.path("cmu_105_24_hurt_leg_walk_trim.bvh"), scale=torchhoi.CMU_UNIT,
                             drop_first_frame=True)
    return skel, a, b


def blend(skel, a, b, alpha):
    return BlendMotion.fit(skel, [a, b], [[0.2, 2.0, 3.8], [0.3, 2.4, 3.7]], window=(1.0, 3.0), transition=0.3,
                           alpha=alpha)


def test_alpha_zero_and_one_reproduce_the_clips(walk_pair):
    skel, a, b = walk_pair
    t = torch.linspace(0.0, 3.99, 200, dtype=D)
    inside = (t >= 1.0) & (t <= 3.0)
    with torch.no_grad():
        zero = blend(skel, a, b, 0.0)
        torch.testing.assert_close(zero(t), zero.motions[0](t))
        reference = SplineMotion.fit(skel, a)
        fk = lambda h: skel.forward_kinematics(h).positions  # noqa: E731
        torch.testing.assert_close(fk(zero(t)), fk(reference(t)), atol=1e-9, rtol=0)
        one = blend(skel, a, b, 1.0)
        warped = one.motions[1](one.warps[0](t))
        torch.testing.assert_close(one(t)[inside], warped[inside])
        torch.testing.assert_close(one(t)[t < 0.7], one.motions[0](t)[t < 0.7])  # before the window
        # clip 1's spline is clip 1 itself, turned and shifted: the same pose in the root's frame
        b_fit = SplineMotion.fit(skel, b)
        tb = torch.tensor([0.5, 1.7, 3.1], dtype=D)

        def in_root_frame(h):
            f = skel.forward_kinematics(h)
            rel = f.positions - f.positions[..., :1, :]
            return (f.rotations[..., :1, :, :].transpose(-1, -2) @ rel[..., None]).squeeze(-1)

        torch.testing.assert_close(in_root_frame(one.motions[1](tb)), in_root_frame(b_fit(tb)), atol=1e-9, rtol=0)


def test_blend_velocity_is_analytic_and_alpha_is_a_scaled_parameter(walk_pair):
    skel, a, b = walk_pair
    m = blend(skel, a, b, 0.4)
    t = torch.tensor([0.1, 0.8, 1.0, 1.4, 2.9, 3.2, 3.9], dtype=D)
    _, by_jvp = jvp(m.forward, (t,), (torch.ones_like(t),))
    torch.testing.assert_close(m.velocity(t), by_jvp, atol=1e-9, rtol=0)
    names = dict(m.named_parameters())
    assert {"alpha_param", "motions.0.control", "motions.1.control", "warps.0.log_increments"} <= set(names)
    scaled = BlendMotion(list(m.motions), list(m.warps), window=m.window, transition=m.transition, alpha=0.4,
                         alpha_scale=10.0)
    assert scaled.alpha_param.item() == pytest.approx(0.04) and scaled.alpha.item() == pytest.approx(0.4)
    # d h / d alpha_param = alpha_scale * d h / d alpha
    t1 = torch.tensor(2.0, dtype=D)
    g = lambda mod: jacrev(lambda p: torch.func.functional_call(mod, {"alpha_param": p}, (t1,)))(mod.alpha_param.detach())  # noqa: E731
    torch.testing.assert_close(g(scaled), 10.0 * g(m))
    with torch.no_grad():
        torch.testing.assert_close(vmap(m)(t), m(t))


def test_alignment_matches_heading_and_floor_position(walk_pair):
    skel, a, b = walk_pair
    ref = euler_filter(skel, a.dofs)[24]
    aligned = align_clip(skel, euler_filter(skel, b.dofs), 36, ref)
    f_ref = skel.forward_kinematics(ref)
    f_new = skel.forward_kinematics(aligned[36])
    heading = lambda R: math.atan2(R[0, 2], R[2, 2])  # noqa: E731
    assert heading(f_new.rotations[0]) == pytest.approx(heading(f_ref.rotations[0]), abs=1e-9)
    torch.testing.assert_close(f_new.positions[0, [0, 2]], f_ref.positions[0, [0, 2]])
    # a rigid motion of the whole clip: distances between frames are kept
    orig = skel.forward_kinematics(b.dofs).positions[:, 0]
    new = skel.forward_kinematics(aligned).positions[:, 0]
    dist = lambda x: torch.linalg.vector_norm(x[:, None] - x[None], dim=-1)  # noqa: E731
    torch.testing.assert_close(dist(new), dist(orig), atol=1e-9, rtol=0)


def test_blend_on_the_two_soccer_kicks():
    skel, k1 = torchhoi.read_bvh(torchhoi.data.path("cmu_10_03_soccer_kick_daz.bvh"), scale=torchhoi.CENTIMETRE,
                                 drop_first_frame=True)
    _, k2 = torchhoi.read_bvh(torchhoi.data.path("cmu_11_01_soccer_kick_daz.bvh"), scale=torchhoi.CENTIMETRE,
                              drop_first_frame=True)
    # kick times (right-foot speed peaks): 10_03 ~1.12 s, 11_01 ~3.37 s
    m = BlendMotion.fit(skel, [k1, k2], [[0.4, 1.12, 2.5], [2.6, 3.37, 4.6]], window=(0.8, 1.5), alpha=0.5)
    t = torch.linspace(0, k1.duration, 50, dtype=D)
    with torch.no_grad():
        f = skel.forward_kinematics(m(t))
    assert torch.isfinite(f.positions).all()
    hips = f.positions[:, 0, 1]
    assert 0.6 < hips.min() and hips.max() < 1.1  # still a person standing, not a tangle
    with pytest.raises(ValueError, match="outside the clip"):
        BlendMotion.fit(skel, [k1, k2], [[0.4, 9.0], [2.6, 3.4]], window=(0.8, 1.5))
