"""SplineMotion and the B-spline core: closed forms, continuity, Jacobian structure, real fits."""
import math

import pytest
import torch
from torch.func import jacfwd, jacrev, jvp, vmap

import torchhoi
from torchhoi.motion import SplineMotion, bspline, euler_filter, reorder_rotations, unwrap_angles

D = torch.float64


def hinge_skeleton(n=2):
    names = [f"j{i}" for i in range(n)]
    return torchhoi.Skeleton(names, list(range(-1, n - 1)), torch.tensor([[0.0, 0, 0]] + [[1.0, 0, 0]] * (n - 1)),
                             [("Zrotation",)] * n, end_site_parents=[n - 1], end_site_offsets=torch.tensor([[1.0, 0, 0]]))


@pytest.mark.parametrize("coeffs", [(1.0, 0, 0, 0), (0.3, -2.0, 0, 0), (0.5, 1.0, -0.7, 0.2), (-1, 0.1, 3.0, -1.5)])
def test_spline_reproduces_any_cubic_exactly(coeffs):
    skel = hinge_skeleton(1)
    t = torch.linspace(0, 2.0, 241, dtype=D)
    poly = sum(c * t ** k for k, c in enumerate(coeffs))
    clip = torchhoi.Clip(poly[:, None], frame_time=2.0 / 240)
    m = SplineMotion.fit(skel, clip, knot_spacing=12, unwrap=False)
    dense = torch.linspace(0, 2.0, 1001, dtype=D)
    exact = sum(c * dense ** k for k, c in enumerate(coeffs))
    exact_dot = sum(k * c * dense ** (k - 1) for k, c in enumerate(coeffs) if k > 0)
    exact_ddot = sum(k * (k - 1) * c * dense ** (k - 2) for k, c in enumerate(coeffs) if k > 1)
    with torch.no_grad():
        torch.testing.assert_close(m(dense)[:, 0], exact, atol=1e-10, rtol=0)
        torch.testing.assert_close(m.velocity(dense)[:, 0], torch.as_tensor(exact_dot, dtype=D).expand(1001),
                                   atol=1e-8, rtol=0)
        torch.testing.assert_close(m.acceleration(dense)[:, 0], torch.as_tensor(exact_ddot, dtype=D).expand(1001),
                                   atol=1e-6, rtol=0)


def test_c2_continuity_at_knots():
    control = torch.randn(9, 3, dtype=D)
    knots = torch.arange(1, 6, dtype=D)
    eps = 1e-9
    for derivative in (0, 1, 2):
        left = bspline.evaluate(control, knots - eps, derivative)
        right = bspline.evaluate(control, knots + eps, derivative)
        torch.testing.assert_close(left, right, atol=1e-7, rtol=0)
    # and the third derivative does jump (it is a cubic, not a polynomial of higher degree)
    third = lambda u: jacfwd(lambda x: bspline.evaluate(control, x, 2))(u)  # noqa: E731
    assert (third(knots[0] - 1e-3) - third(knots[0] + 1e-3)).abs().max() > 1e-3


def test_analytic_velocity_equals_jvp_in_time_and_linear_extrapolation():
    skel, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_02_02_walk.bvh"), scale=torchhoi.CMU_UNIT,
                                   drop_first_frame=True)
    for extrapolation in ("clamp", "linear"):
        m = SplineMotion.fit(skel, clip, extrapolation=extrapolation)
        t = torch.tensor([-0.3, 0.0, 0.013, 0.5, 1.234, 2.0, 2.475, 3.0], dtype=D)
        _, by_jvp = jvp(m.forward, (t,), (torch.ones_like(t),))
        torch.testing.assert_close(m.velocity(t), by_jvp, atol=1e-10, rtol=0)
    start, end = m.time_range
    assert start == 0.0 and end == pytest.approx(clip.duration)
    clamp = SplineMotion.fit(skel, clip)
    outside = torch.tensor([-1.0, end + 1.0], dtype=D)
    with torch.no_grad():
        torch.testing.assert_close(clamp(outside), clamp(torch.tensor([0.0, end], dtype=D)))
        assert clamp.velocity(outside).abs().max() == 0
        lin_v = m.velocity(torch.tensor([end], dtype=D))
        torch.testing.assert_close(m(outside[1:]) - m(torch.tensor([end], dtype=D)), lin_v)


def test_jacobian_has_four_control_rows_per_dof():
    skel, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_02_02_walk.bvh"), scale=torchhoi.CMU_UNIT,
                                   drop_first_frame=True)
    m = SplineMotion.fit(skel, clip)
    params = {"control": m.control.detach()}
    t = torch.tensor(1.2345, dtype=D)
    J = jacrev(lambda p: torch.func.functional_call(m, p, (t,)))(params)["control"]  # (n_dofs, K, n_edit)
    assert J.shape == (skel.n_dofs, m.n_control, m.control.shape[1])
    for col, dof in enumerate(m.editable_dofs.tolist()):
        nonzero = torch.nonzero(J[dof]).tolist()
        assert len(nonzero) == 4 and {c for _, c in nonzero} == {col}
        rows = sorted(r for r, _ in nonzero)
        assert rows == list(range(rows[0], rows[0] + 4))
        torch.testing.assert_close(J[dof, rows, col].sum(), torch.tensor(1.0, dtype=D))  # partition of unity
    locked = (~skel.editable).nonzero().flatten()
    assert J[locked].abs().max() == 0


def test_locked_dofs_are_buffers_and_hold_their_values():
    skel, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_124_01_baseball_pitch.bvh"), scale=torchhoi.CMU_UNIT,
                                   drop_first_frame=True)
    m = SplineMotion.fit(skel, clip)
    assert [n for n, _ in m.named_parameters()] == ["control"]
    assert m.control.shape[1] == int(skel.editable.sum()) == 74
    locked = ~skel.editable
    with torch.no_grad():
        h = m(clip.times)
    torch.testing.assert_close(h[:, locked], clip.dofs[:, locked], atol=1e-9, rtol=0)


def test_jacrev_and_vmap_over_times():
    skel, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_10_03_soccer_kick_daz.bvh"), scale=torchhoi.CENTIMETRE,
                                   drop_first_frame=True)
    m = SplineMotion.fit(skel, clip)
    t = torch.linspace(0.1, 2.9, 7, dtype=D)
    with torch.no_grad():
        torch.testing.assert_close(vmap(m)(t), m(t))
        torch.testing.assert_close(vmap(m.velocity)(t), m.velocity(t))
    # d h / d t by jacrev on a scalar time equals the analytic velocity
    for ti in t[:3]:
        torch.testing.assert_close(jacrev(m)(ti), m.velocity(ti), atol=1e-10, rtol=0)
    # batched times of any shape
    assert m(t.reshape(7, 1, 1)).shape == (7, 1, 1, skel.n_dofs)


def test_fit_to_real_clips_in_millimetres():
    for name, rms_mm in [("cmu_02_02_walk.bvh", 4.0), ("cmu_124_01_baseball_pitch.bvh", 10.0)]:
        skel, clip = torchhoi.read_bvh(torchhoi.data.path(name), scale=torchhoi.data.CLIPS[name], drop_first_frame=True)
        m = SplineMotion.fit(skel, clip, knot_spacing=12)
        with torch.no_grad():
            err = torch.linalg.vector_norm(skel.forward_kinematics(m(clip.times)).positions -
                                           skel.forward_kinematics(clip.dofs).positions, dim=-1)
        assert err.pow(2).mean().sqrt() * 1000 < rms_mm, name
        assert m.n_control == math.ceil((clip.n_frames - 1) / 12) + 3


def test_unwrap_removes_360_degree_jumps_and_fit_follows_the_rotation():
    skel = hinge_skeleton(1)
    t = torch.linspace(0, 1, 121, dtype=D)
    angle = 4 * math.pi * t  # two full turns, written wrapped to (-pi, pi]
    wrapped = torch.atan2(torch.sin(angle), torch.cos(angle))
    clip = torchhoi.Clip(wrapped[:, None], 1 / 120)
    torch.testing.assert_close(unwrap_angles(clip.dofs, skel.is_rotation_dof)[:, 0], angle, atol=1e-12, rtol=0)
    m = SplineMotion.fit(skel, clip)
    with torch.no_grad():
        tip = skel.forward_kinematics(m(t)).end_site_positions[:, 0]
    torch.testing.assert_close(tip, torch.stack([torch.cos(angle), torch.sin(angle), 0 * t], -1), atol=1e-5, rtol=0)


def test_euler_filter_undoes_gimbal_flips_without_changing_poses():
    skel, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_10_03_soccer_kick_daz.bvh"), scale=torchhoi.CENTIMETRE,
                                   drop_first_frame=True)
    # flip every other frame of one joint to its equivalent triple (a + pi, pi - b, c + pi)
    sl = skel.dof_slices["rThigh"]
    flipped = clip.dofs.clone()
    flipped[::2, sl] = torch.tensor([math.pi, math.pi, math.pi], dtype=D) + torch.tensor([1.0, -1, 1], dtype=D) * \
        clip.dofs[::2, sl]
    fk = lambda h: skel.forward_kinematics(h).positions  # noqa: E731
    torch.testing.assert_close(fk(flipped), fk(clip.dofs))
    filtered = euler_filter(skel, flipped)
    torch.testing.assert_close(fk(filtered), fk(clip.dofs))
    steps = (filtered[1:, sl] - filtered[:-1, sl]).abs().max()
    assert steps < math.radians(20)  # continuous again, where flipped jumps by ~180 degrees
    assert (flipped[1:, sl] - flipped[:-1, sl]).abs().max() > math.radians(170)


def test_reordering_rotations_keeps_poses_and_improves_the_kick_fit(tmp_path):
    skel, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_10_03_soccer_kick_daz.bvh"), scale=torchhoi.CENTIMETRE,
                                   drop_first_frame=True)
    skel2, clip2 = reorder_rotations(skel, clip)
    changed = [n for n in skel.joint_names if skel.rotation_order(n) != skel2.rotation_order(n)]
    assert "rShin" in changed and "lShin" in changed  # the knees bend past 90 degrees in ZXY
    reference = skel.forward_kinematics(clip.dofs).positions
    torch.testing.assert_close(skel2.forward_kinematics(clip2.dofs).positions, reference, atol=1e-12, rtol=0)

    def rms(s, c):
        with torch.no_grad():
            h = SplineMotion.fit(s, c)(c.times)
        return torch.linalg.vector_norm(s.forward_kinematics(h).positions - reference, dim=-1).pow(2).mean().sqrt()

    before, after = rms(skel, clip), rms(skel2, clip2)
    assert after < 0.01 and after < 0.85 * before
    # the reordered pair is still a valid BVH
    torchhoi.write_bvh(tmp_path / "r.bvh", skel2, clip2)
    skel3, clip3 = torchhoi.read_bvh(tmp_path / "r.bvh", scale=torchhoi.CENTIMETRE)
    assert skel3.rotation_order("rShin") == skel2.rotation_order("rShin")
    torch.testing.assert_close(skel3.forward_kinematics(clip3.dofs).positions, reference, atol=1e-9, rtol=0)


def test_bad_arguments_are_refused():
    skel = hinge_skeleton(1)
    with pytest.raises(ValueError, match="control must be"):
        SplineMotion(skel, torch.zeros(3, 1, dtype=D), 0.1)
    with pytest.raises(ValueError, match="extrapolation"):
        SplineMotion(skel, torch.zeros(5, 1, dtype=D), 0.1, extrapolation="cubic")
    with pytest.raises(ValueError, match="knot_spacing"):
        SplineMotion.fit(skel, torchhoi.Clip(torch.zeros(10, 1, dtype=D), 0.1), knot_spacing=0)


@pytest.mark.parametrize("lock_root", [True, False])
def test_translate_moves_every_joint_rigidly(lock_root):
    skel, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_02_02_walk.bvh"), scale=torchhoi.CMU_UNIT,
                                   drop_first_frame=True)
    if lock_root:
        skel.lock(["Hips"])
    m = SplineMotion.fit(skel, clip)
    t = torch.linspace(0.1, 2.0, 17, dtype=D)
    with torch.no_grad():
        before = m.kinematics(t)
        m.translate([0.5, -0.1, 2.0])
        after = m.kinematics(t)
    assert torch.allclose(after.positions - before.positions, torch.tensor([0.5, -0.1, 2.0], dtype=D), atol=1e-12)
    assert torch.allclose(after.rotations, before.rotations, atol=1e-14)
    with pytest.raises(ValueError, match="3 finite"):
        m.translate([0.0, float("nan"), 0.0])


def test_basis_and_derivative_in_one_product_match_the_closed_forms():
    s = torch.cat([torch.tensor([0.0, 1.0, 0.5, 1e-12, 1 - 1e-12], dtype=torch.float64),
                   torch.rand(500, dtype=torch.float64, generator=torch.Generator().manual_seed(0))])
    w, dw = bspline.basis_and_derivative(s)
    torch.testing.assert_close(w, bspline.basis(s), atol=1e-15, rtol=0)
    torch.testing.assert_close(dw, bspline.basis_derivative(s), atol=1e-15, rtol=0)


@pytest.mark.parametrize("extrapolation", ["clamp", "linear"])
def test_dofs_and_rates_match_forward_and_velocity(extrapolation):
    """The fast path's one-pass evaluation (the 4 weighted control points of each time) against
    the differentiable forward() and velocity(), inside the domain and past both ends."""
    skel, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_02_02_walk.bvh"), scale=torchhoi.CMU_UNIT,
                                   drop_first_frame=True)
    m = SplineMotion.fit(skel, clip, extrapolation=extrapolation)
    start, end = m.time_range
    t = torch.cat([torch.linspace(start - 0.2, end + 0.2, 257, dtype=torch.float64),
                   torch.tensor([start, end], dtype=torch.float64)])
    with torch.no_grad():
        h, hd = m.dofs_and_rates(t)
        torch.testing.assert_close(h, m(t), atol=1e-12, rtol=0)
        torch.testing.assert_close(hd, m.velocity(t), atol=1e-12, rtol=0)
        h2, _ = m.dofs_and_rates(t.reshape(37, 7))
    assert h2.shape == (37, 7, m.n_dofs)


def test_dofs_and_rates_of_some_columns_are_those_columns():
    """``dofs_and_rates(t, dofs)`` (the grid's kinematics reads only its chains' DOFs): the same
    columns as the full evaluation, for a spline, a blend with an active clip and the base
    class's default."""
    from torchhoi.motion.base import MotionModel
    from torchhoi.scenes import three_ball_juggling
    from torchhoi.motion.blend import BlendMotion
    motion = three_ball_juggling().characters["juggler"]
    blended = BlendMotion(list(motion.motions), list(motion.warps), window=motion.window,
                          transition=motion.transition, alpha=0.4)
    assert blended._active() == [0]
    t = torch.linspace(motion.time_range[0] - 0.1, motion.time_range[1] + 0.1, 41, dtype=torch.float64)
    dofs = torch.tensor([0, 5, 3, 17, motion.n_dofs - 1])
    for m in [motion, blended, *motion.motions]:
        h, hd = m.dofs_and_rates(t)
        hs, hds = m.dofs_and_rates(t, dofs)
        torch.testing.assert_close(hs, h[:, dofs], rtol=0, atol=1e-15)
        torch.testing.assert_close(hds, hd[:, dofs], rtol=0, atol=1e-15)
        hb, hdb = MotionModel.dofs_and_rates(m, t, dofs)
        torch.testing.assert_close(hb, h[:, dofs], rtol=0, atol=1e-12)
        torch.testing.assert_close(hdb, hd[:, dofs], rtol=0, atol=1e-9)
