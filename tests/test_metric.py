"""Dense metrics for the edit step: solve_kkt's minimum-M-norm solution against the closed form,
Scene.set_metric's checks, and an editor step through a decoder prior measured by its pull-back
metric (the smallest change of the motion, not of the code)."""
import warnings

import pytest
import torch

from test_body_parts_and_priors import _decoder_scene, pitch  # noqa: F401  (pitch: a fixture)
from torchhoi.edit import BallTarget, Editor
from torchhoi.edit.kkt import Metric, solve_kkt
from torchhoi.motion import pullback_metric

D = torch.float64
gen = torch.Generator().manual_seed(11)


def spd(k):
    A = torch.randn(k, k, generator=gen, dtype=D)
    return A @ A.T + 0.5 * torch.eye(k, dtype=D)


def closed_form(J, b, M):
    Mi = torch.linalg.inv(M)
    return Mi @ J.T @ torch.linalg.solve(J @ Mi @ J.T, b)


def test_solve_kkt_with_dense_blocks_is_the_minimum_norm_step_in_that_metric():
    n, m = 9, 4
    J, b = torch.randn(m, n, generator=gen, dtype=D), torch.randn(m, generator=gen, dtype=D)
    diagonal = torch.rand(n, generator=gen, dtype=D) + 0.5
    metric = Metric.of(diagonal, [(2, 5, spd(3)), (6, 9, spd(3))])
    M = metric.dense()
    torch.testing.assert_close(M, M.T, rtol=0, atol=1e-12)
    sol = solve_kkt(J, b, metric)
    torch.testing.assert_close(sol.du, closed_form(J, b, M), rtol=1e-10, atol=1e-12)
    assert sol.rank == m and sol.conflicting == []
    # no blocks: the diagonal path's numbers exactly
    assert torch.equal(solve_kkt(J, b, Metric.of(diagonal, [])).du, solve_kkt(J, b, diagonal).du)
    # redundant rows (the SVD path): still the minimum-M-norm solution of the consistent system
    J2, b2 = torch.cat([J, J[:1]]), torch.cat([b, b[:1]])
    torch.testing.assert_close(solve_kkt(J2, b2, metric).du, closed_form(J, b, M), rtol=1e-9, atol=1e-11)


def test_metric_blocks_that_are_not_spd_or_the_wrong_size_are_refused(pitch):  # noqa: F811
    skel, clip, _ = pitch
    scene = _decoder_scene(skel, clip.dofs[0], torch.nn.Tanh)
    group = "characters.prior.motion"
    with pytest.raises(KeyError, match="no group"):
        scene.set_metric("characters.nobody.motion", torch.eye(2, dtype=D))
    with pytest.raises(ValueError, match=r"must be \(2, 2\)"):
        scene.set_metric(group, torch.eye(3, dtype=D))
    with pytest.raises(ValueError, match="symmetric"):
        scene.set_metric(group, torch.tensor([[1.0, 0.5], [0.0, 1.0]], dtype=D))
    with pytest.raises(ValueError, match="positive definite"):
        scene.set_metric(group, torch.tensor([[1.0, 2.0], [2.0, 1.0]], dtype=D))
    with pytest.raises(ValueError, match="Cholesky|positive definite"):
        Metric.of(torch.ones(2, dtype=D), [(0, 2, -torch.eye(2, dtype=D))])
    assert scene.metric_blocks() == []


def test_an_edit_through_a_prior_takes_the_smallest_change_in_its_pullback_metric(pitch):  # noqa: F811
    skel, clip, _ = pitch
    scene = _decoder_scene(skel, clip.dofs[0], torch.nn.Tanh)
    model = scene.characters["prior"]
    G = pullback_metric(model, torch.linspace(0.0, 1.5, 31, dtype=D))
    scene.set_metric("characters.prior.motion", G)
    for group in scene.groups():
        if group != "characters.prior.motion":
            scene.freeze(group)  # the latent code alone
    editor = Editor(scene, 1.2, corrections=0)
    x = editor.trajectory().state("ball", torch.tensor(1.0, dtype=D)).position.detach()
    editor.add(BallTarget("drag", ball="ball", time=1.0, target=[float(x[0])], axes="x"))
    rows = editor.rows()
    J = rows.J
    u0 = scene.flatten()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        report = editor.step({"drag": [float(x[0]) + 1e-3]})
    assert report.accepted
    du = scene.flatten() - u0
    expected = closed_form(J, torch.tensor([1e-3], dtype=D), G)  # one linear step of 1 mm
    torch.testing.assert_close(du, expected, rtol=1e-6, atol=1e-12)
    # and not the identity metric's step (the code's smallest change points elsewhere)
    plain = closed_form(J, torch.tensor([1e-3], dtype=D), torch.eye(2, dtype=D))
    assert float(torch.nn.functional.cosine_similarity(plain, du, dim=0)) < 0.999
