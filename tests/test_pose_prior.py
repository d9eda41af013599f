"""The shipped pose prior and motions through it: loading and decoding deterministically,
training deterministically with held-out windows kept out, ``fit_latent`` (pure and residual),
``LatentMotion``'s rates and local Jacobians against autograd and central differences, an edit
through it whose closed-form rows match ``jacrev``, and refusals."""
import pytest
import torch

import torchhoi
from torchhoi._functional import call_with
from torchhoi.motion import (LatentMotion, PosePrior, SplineMotion, fit_latent, heldout_error, load_prior, pose_data,
                             train_pose_prior)

D = torch.float64


@pytest.fixture(scope="module")
def prior():
    return load_prior()


@pytest.fixture(scope="module")
def walk():
    return torchhoi.read_bvh(torchhoi.data.path("cmu_02_02_walk.bvh"), scale=torchhoi.CMU_UNIT, drop_first_frame=True)


@pytest.fixture(scope="module")
def walk_fit(prior, walk):
    skeleton, clip = walk
    return fit_latent(prior, (skeleton, clip.trimmed(0, 121)), iterations=5)


def test_the_shipped_prior_loads_and_decodes_deterministically(prior):
    again = load_prior()
    z = torch.linspace(-1.5, 1.5, 3 * prior.latent_size, dtype=D).reshape(3, -1)
    assert torch.equal(prior.decode(z), again.decode(z))
    assert not any(p.requires_grad for p in prior.parameters())
    report = prior.report
    assert report["clips"] and not report["interrupted"] and report["heldout_frames"] > 0
    assert 0 < report["train_recon_mm"] < report["heldout_recon_mm"] < 60  # held-out windows: larger, still cm
    # the decoded mean code is a plausible pose: inside the data's per-DOF extent (+-3 std)
    y = prior.decode(torch.zeros(prior.latent_size, dtype=D))
    assert bool(((y - prior.mean).abs() <= 3 * prior.std).all())


def test_save_and_load_round_trip_and_refuse_other_files(prior, tmp_path):
    path = prior.save(tmp_path / "p.pt")
    back = PosePrior.load(path)
    z = torch.ones(prior.latent_size, dtype=D)
    assert torch.equal(back.decode(z), prior.decode(z)) and back.report == prior.report
    torch.save({"something": 1}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a torchhoi PosePrior"):
        PosePrior.load(tmp_path / "other.pt")
    with pytest.raises(FileNotFoundError, match="train_prior"):
        load_prior(tmp_path / "missing.pt")


def test_training_is_deterministic_and_keeps_heldout_windows_out(walk):
    data = pose_data([torchhoi.data.path("cmu_02_02_walk.bvh")], torchhoi.CMU_UNIT)
    assert not bool((data.train & data.heldout).any())
    # no training frame within the guard (12 frames) of a held-out one
    held = torch.nonzero(data.heldout).flatten()
    train = torch.nonzero(data.train).flatten()
    assert int((train[:, None] - held[None]).abs().min()) > 12
    a = train_pose_prior(data, latent=4, width=16, steps=25, batch=32, progress=False)
    b = train_pose_prior(data, latent=4, width=16, steps=25, batch=32, progress=False)
    for (name, pa), pb in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.equal(pa, pb), name
    assert a.report["steps"] == 25 and a.report["heldout_recon_mm"] == heldout_error(a, data)


@pytest.mark.filterwarnings("ignore::torchhoi.units.UnitsWarning")  # the DAZ file read at the CMU unit
def test_a_clip_of_another_rig_is_refused(prior):
    with pytest.raises(ValueError, match="another rig"):
        pose_data([torchhoi.data.path("cmu_02_02_walk.bvh"), torchhoi.data.path("cmu_10_03_soccer_kick_daz.bvh")],
                  torchhoi.CMU_UNIT)
    skeleton, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_10_03_soccer_kick_daz.bvh"), scale=torchhoi.CENTIMETRE,
                                       drop_first_frame=True)
    with pytest.raises(ValueError, match="trained on another rig"):
        fit_latent(prior, (skeleton, clip.trimmed(0, 40)), iterations=0)


def test_fit_latent_follows_a_captured_clip_and_the_residual_form_keeps_it_exactly(prior, walk, walk_fit):
    skeleton, clip = walk
    t = walk_fit.times(120.0)
    base = walk_fit.base
    with torch.no_grad():
        fitted = skeleton.forward_kinematics(walk_fit(t)).positions
        truth = skeleton.forward_kinematics(base(t)).positions
    rms_mm = float((fitted - truth).norm(dim=-1).pow(2).mean().sqrt()) * 1000
    assert rms_mm < 40  # a walk the prior saw (mostly): within a few cm
    assert walk_fit.get_parameter("codes").shape == (13, prior.latent_size)
    assert base.control.requires_grad  # the spline still gives the root's path (the walk's root is editable)
    residual = fit_latent(prior, base, iterations=2, residual=True)
    with torch.no_grad():
        torch.testing.assert_close(residual(t), base(t), rtol=0, atol=1e-12)
        torch.testing.assert_close(residual.velocity(t), base.velocity(t), rtol=0, atol=1e-10)


def test_rates_and_local_jacobians_match_autograd_and_central_differences(walk_fit):
    model = walk_fit
    t = torch.tensor([-0.05, 0.0, 0.13, 0.5, 0.731, 1.0], dtype=D)  # one before the range: clamped
    with torch.no_grad():
        h, hd = model.dofs_and_rates(t)
        step = 1e-6
        central = (model(t + step) - model(t - step)) / (2 * step)
    inside = (t > 0.001) & (t < 0.999)
    torch.testing.assert_close(hd[inside], central[inside], rtol=1e-6, atol=1e-7)
    assert float(hd[0].abs().max()) == 0.0  # held before the range
    codes = model.codes.detach()

    def values(c):
        return torch.func.functional_call(model, {"codes": c}, (t,))

    def model_velocity(c):
        return call_with(model, {"codes": c}, model.velocity, t)

    d_h, d_hd = model.parameter_jacobians("codes", t)
    torch.testing.assert_close(d_h, torch.func.jacrev(values)(codes).reshape(len(t), model.n_dofs, -1),
                               rtol=1e-9, atol=1e-11)
    torch.testing.assert_close(d_hd, torch.func.jacrev(model_velocity)(codes).reshape(len(t), model.n_dofs, -1),
                               rtol=1e-8, atol=1e-9)
    assert model.parameter_jacobians("base.control", t) is None and model.local_jacobians("base.control", t) is None
    local = model.local_jacobians("codes", t)  # the same numbers on each time's 4 knots
    assert local.columns.shape == (len(t), 4 * model.codes.shape[1])
    spread_h = torch.zeros(len(t), len(local.dofs), model.codes.numel(), dtype=D)
    spread_h.scatter_add_(2, local.columns[:, None, :].expand_as(local.d_h), local.d_h)
    torch.testing.assert_close(spread_h, d_h[:, local.dofs], rtol=0, atol=0)
    assert float(d_h[:, [i for i in range(model.n_dofs) if i not in set(local.dofs.tolist())]].abs().max()) == 0.0
    # vmap over worlds of codes and jacrev through a loss: the gradient path works
    batch = codes + 0.01 * torch.arange(3, dtype=D)[:, None, None]
    out = torch.func.vmap(values)(batch)
    torch.testing.assert_close(out[1], values(batch[1]))


def test_the_rows_on_the_codes_local_support_are_the_dense_rows(walk_fit, monkeypatch):
    from torchhoi.motion import BodyPart
    from torchhoi.motion.jets import dof_rows, point_jets
    from torchhoi.motion.latent_motion import LatentMotion
    model = walk_fit
    columns = {"characters.w.codes": slice(3, 3 + model.codes.numel())}  # the codes at an offset in u
    n_u = 3 + model.codes.numel() + 2
    times = torch.tensor([0.05, 0.3, 0.3, 0.71, 0.95], dtype=D)
    weights = torch.randn(5, model.n_dofs, dtype=D, generator=torch.Generator().manual_seed(0))
    owner = torch.tensor([0, 1, 1, 2, 0])
    parts = [BodyPart.on(model, j) for j in ("RightHand", "LeftFoot", "Head")]
    which = torch.tensor([0, 1, 2, 0, 1])

    def both():
        rows = dof_rows(model, times, weights, owner, 3, columns, n_u, prefix="characters.w.")
        jets = point_jets(parts, which, times, columns, n_u, prefix="characters.w.")
        return rows, jets

    local_rows, local_jets = both()
    monkeypatch.setattr(LatentMotion, "local_jacobians", lambda self, name, t: None)  # the dense path
    dense_rows, dense_jets = both()
    assert float(local_rows[:, columns["characters.w.codes"]].abs().max()) > 0
    torch.testing.assert_close(local_rows, dense_rows, rtol=1e-12, atol=1e-14)
    for a, b in zip(local_jets, dense_jets):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-14)


def test_an_edit_through_a_latent_motion_takes_rows_that_match_jacrev(prior, walk):
    from sim_scenes import ball_dropped_on_hand
    from torchhoi.edit import BallTarget, Editor

    skeleton, clip = walk
    model = fit_latent(prior, (skeleton, clip.trimmed(0, 200)), iterations=3)
    scene = ball_dropped_on_hand(model)
    assert "characters.prior.prior" in scene.groups()  # the codes are their own group
    editor = Editor(scene, 1.2, check_rows=True)  # every step's closed-form rows against jacrev
    assert [str(e.kind) for e in editor.trajectory().detected][:1] == ["collider"]
    y = editor.trajectory().state("ball", torch.tensor(1.0, dtype=D)).position.detach()
    editor.add(BallTarget("drag", ball="ball", time=1.0, target=y.tolist()))
    report = editor.step({"drag": (y + torch.tensor([0.01, 0.0, 0.0], dtype=D)).tolist()})
    assert report.accepted and max(report.residuals.values()) < 1e-4  # one Gauss-Newton step on 1 cm
    report = editor.step()
    assert report.accepted and max(report.residuals.values()) < 1e-9  # and the next converges
    assert float((model.codes.detach() - model.reference_codes).abs().max()) > 0  # the codes moved


def test_bad_codes_are_refused(prior, walk):
    skeleton, clip = walk
    base = SplineMotion.fit(skeleton, clip.trimmed(0, 61))
    with pytest.raises(ValueError, match="codes must be"):
        LatentMotion(prior, base, torch.zeros(3, prior.latent_size, dtype=D), 0.1)
    with pytest.raises(ValueError, match="codes must be"):
        LatentMotion(prior, base, torch.zeros(5, prior.latent_size + 1, dtype=D), 0.1)
    with pytest.raises(ValueError, match="knot_interval"):
        LatentMotion(prior, base, torch.zeros(5, prior.latent_size, dtype=D), 0.0)
    with pytest.raises(TypeError, match="MotionModel"):
        fit_latent(prior, "walk")


def test_naturalness_reports_the_priors_likelihood_of_captured_and_broken_poses(prior, walk):
    from torchhoi.motion import naturalness

    skeleton, clip = walk
    motion = SplineMotion.fit(skeleton, clip)
    captured = naturalness(motion, prior=prior)
    assert captured.prior_nll_ratio is not None and captured.prior_nll_ratio < 1.5  # a clip it trained on
    dofs = clip.dofs.clone()
    dofs[:, skeleton.dof_index("LeftArm", "Xrotation")] += 2.5  # an arm turned ~145 degrees
    broken = naturalness(SplineMotion.fit(skeleton, type(clip)(dofs, clip.frame_time)), prior=prior)
    assert broken.prior_nll_ratio > 3 * captured.prior_nll_ratio
    assert naturalness(motion).prior_nll is None


def test_through_prior_keeps_a_built_in_scenes_input_and_sets_an_spd_code_metric(prior):
    from torchhoi.motion import code_metric
    from torchhoi.scenes import SCENES, through_prior

    scene = SCENES["soccer"].build()
    before = scene.characters["player"]
    t = before.times(60.0)
    with torch.no_grad():
        h = before(t)
    assert through_prior(scene, prior) == ["player"]
    after = scene.characters["player"]
    assert isinstance(after, LatentMotion) and after.residual
    with torch.no_grad():
        torch.testing.assert_close(after(t), h, rtol=0, atol=1e-12)  # the crude input, exactly
    assert "characters.player.prior" in scene.groups()
    M = code_metric(after)
    assert M.shape == (after.codes.numel(),) * 2 and int(torch.linalg.cholesky_ex(M).info) == 0
    # the acceleration term makes a code change that jerks cost more than one that is smooth
    P = code_metric(after, acceleration=0.0)
    jerk = torch.zeros_like(after.codes)
    jerk[5::2] = 1.0
    jerk = jerk.reshape(-1)
    assert float(jerk @ M @ jerk) > 2 * float(jerk @ P @ jerk)
    kick = SCENES["kick"].build()
    assert through_prior(kick, prior) == []  # the DAZ rig: not the prior's


def test_the_hand_written_decoder_rate_is_torch_func_jvp(prior):
    z = torch.linspace(-2, 2, 5 * prior.latent_size, dtype=D).reshape(5, -1)
    z_dot = torch.cos(torch.arange(5 * prior.latent_size, dtype=D)).reshape(5, -1)
    y, y_dot = prior.decode_with_rate(z, z_dot)
    y_ref, y_dot_ref = torch.func.jvp(prior.decode, (z,), (z_dot,))
    torch.testing.assert_close(y, y_ref, rtol=0, atol=1e-13)
    torch.testing.assert_close(y_dot, y_dot_ref, rtol=1e-12, atol=1e-12)
