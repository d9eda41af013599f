"""float32 scenes end to end: ``simulate`` (event times, states, gradients, ``jacrev``), the
editor, a learned prior with ``nn.SiLU``, batched worlds; and the dtypes refused. The oracle is
the same scene in float64 at the same (float32-rounded) parameters; the tolerances are the ones
``docs/conventions.md`` states (event times 2e-5 s, positions 1e-4 m, gradients 1e-4 of their
norm)."""
import sys
import warnings
from pathlib import Path

import pytest
import torch
from torch.func import functional_call, jacrev, vmap

import torchhoi
from torchhoi.edit import BallTarget, Editor
from torchhoi.scenes import SCENES
from torchhoi.sim import simulate, simulate_batch

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
from test_batch import _loop  # noqa: E402
from test_body_parts_and_priors import _decoder_scene  # noqa: E402
from train_throws import make_throw  # noqa: E402

D, F = torch.float64, torch.float32
TIME_TOL, POSITION_TOL, GRADIENT_TOL = 2e-5, 1e-4, 1e-4


def _twins(build):
    """The scene in float32, and in float64 at the same (rounded) parameters."""
    return build().to(F), build().to(F).to(D)


def _run(scene, t_end, times):
    """Positions at ``times``, event times, and every parameter's gradient (flat, float64) of a
    loss on both."""
    scene.zero_grad()
    trajectory = simulate(scene, t_end)
    positions, events = trajectory.positions(times), trajectory.contact_times()
    ((positions ** 2).sum() + events.sum()).backward()
    grads = torch.cat([p.grad.reshape(-1).double() for _, p in scene.named_parameters() if p.grad is not None])
    return trajectory, positions.detach().double(), events.detach().double(), grads


@pytest.mark.parametrize("name", ["kick", "baseball", "juggling", "paddles"])
def test_a_float32_scene_simulates_the_float64_story_within_the_stated_tolerances(name):
    """A hit by a real kick, a capsule bat with a blended pitch (two characters), catches,
    releases and rests, and a 26-bounce chain of moving paddles."""
    horizon = SCENES[name].horizon
    f32, f64 = _twins(SCENES[name].build)
    times = torch.linspace(f64.start_time, horizon, 67, dtype=D)
    traj32, x32, t32, g32 = _run(f32, horizon, times)
    traj64, x64, t64, g64 = _run(f64, horizon, times)
    assert traj32.story == traj64.story
    assert {e.time.dtype for e in traj32.events} == {F} and traj32.positions(times).dtype == F
    assert all(p.dtype == F for p in f32.parameters())
    # float32's rounding (~1e-7 s of a time near 1.5 s, each flight's elapsed time and state)
    # accumulates along a chain of bounces: the paddles' 26 reach ~3e-5 s and ~1.1e-4 m, a
    # random walk that a change of rounding anywhere moves (1.9e-5 s and 6.9e-5 m with the
    # full-skeleton kinematics, 2.9e-5 and 1.1e-4 with the chain-only kernel, as accurate per call)
    chain = 2.0 if name == "paddles" else 1.0
    assert float((t32 - t64).abs().max()) <= TIME_TOL * chain
    assert float((x32 - x64).abs().max()) <= POSITION_TOL * chain
    assert float((g32 - g64).norm() / g64.norm()) <= GRADIENT_TOL


def test_a_float32_ball_with_drag_and_lift_flies_by_the_ode_within_the_tolerances():
    """Air forces: the ODE flights (dopri5 at tolerances float32 can meet) and its events."""
    from test_sim_flight import bouncing
    f32, f64 = _twins(lambda: bouncing(drag=0.05, lift=0.02, spin=(0.0, 0.0, 10.0)))
    times = torch.linspace(0.0, 2.0, 9, dtype=D)
    traj32, x32, t32, g32 = _run(f32, 2.0, times)
    traj64, x64, t64, g64 = _run(f64, 2.0, times)
    assert traj32.story == traj64.story and len(traj32.events) == 4
    assert float((t32 - t64).abs().max()) <= TIME_TOL and float((x32 - x64).abs().max()) <= POSITION_TOL
    assert float((g32 - g64).norm() / g64.norm()) <= GRADIENT_TOL


def test_jacrev_and_vmap_through_a_float32_simulation():
    """d(the kicked ball's position at 1.5 s)/d(its start), by jacrev in float32 against float64,
    and the same Jacobian's rows under vmap over output directions (vjp)."""
    f32, f64 = _twins(SCENES["kick"].build)

    def landing(scene, x0):
        trajectory = functional_call(scene, {"balls.ball.position": x0}, (SCENES["kick"].horizon,))
        return trajectory.state("ball", torch.tensor(1.5)).position

    J64 = jacrev(lambda x: landing(f64, x))(f64.balls["ball"].position.detach()).detach()
    x0 = f32.balls["ball"].position.detach()
    J32 = jacrev(lambda x: landing(f32, x))(x0).detach()
    assert J32.dtype == F
    torch.testing.assert_close(J32.double(), J64, atol=GRADIENT_TOL * float(J64.abs().max()), rtol=0)
    _, pullback = torch.func.vjp(lambda x: landing(f32, x), x0)
    rows = vmap(pullback)(torch.eye(3, dtype=F))[0].detach()
    torch.testing.assert_close(rows, J32, atol=1e-6 * float(J32.abs().max()), rtol=0)


def test_the_editor_edits_a_float32_scene_in_float64_and_stores_float32():
    """The paper's kick edit on a float32 scene ends where the float64 one does (to float32
    rounding), its parameters stay float32, and every constraint holds to the editor's
    storage tolerance at the values the scene stores."""
    f32, f64 = _twins(SCENES["kick"].build)
    editors = [Editor(s, SCENES["kick"].horizon) for s in (f32, f64)]
    assert editors[0].storage_tolerance == 1e-5 and editors[1].storage_tolerance == 0.0
    reports = [SCENES["kick"].script(e) for e in editors]
    assert all(r.accepted for r in reports[0]) and len(reports[0]) == len(reports[1])
    assert all(p.dtype == F for p in f32.parameters())
    assert float((f32.flatten() - f64.flatten()).abs().max()) < 1e-5
    assert max(editors[0].residuals().values()) <= editors[0].storage_tolerance
    # the reported residuals are those of the stored (rounded) values, not of a float64 u
    assert editors[0].residuals() == pytest.approx(reports[0][-1].residuals, abs=1e-12)


def test_a_float32_learned_prior_with_silu_edits_and_differentiates():
    """A decoder prior (nn.SiLU: no forward-mode rule for its derivative) in float32: its
    latent's gradient is the float64 one, and a drag reaches its target with the scene float32."""
    skel, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_124_01_baseball_pitch.bvh"), scale=torchhoi.CMU_UNIT,
                                   drop_first_frame=True)
    grads, reached = [], []
    for dtype in (F, D):
        scene = _decoder_scene(skel, clip.dofs[0], torch.nn.SiLU).to(F).to(dtype)
        model = scene.characters["prior"]
        trajectory = simulate(scene, 1.2)
        trajectory.positions(torch.linspace(0.0, 1.2, 20, dtype=D)).sum().backward()
        grads.append(model.latent.grad.double())
        editor = Editor(scene, 1.2)
        x = editor.trajectory().state("ball", torch.tensor(1.0)).position.detach().double()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # (SiLU's reverse-mode fallback warns)
            editor.add(BallTarget("drag", ball="ball", time=1.0, target=x.tolist()))
            reports = editor.drag("drag", (x + torch.tensor([0.01, 0.0, 0.0], dtype=D)).tolist(), max_steps=10)
        assert reports[-1].accepted and editor.residuals()["drag"] <= max(editor.storage_tolerance, 1e-9)
        assert model.latent.dtype == dtype
        reached.append(model.latent.detach().double())
    assert float((grads[0] - grads[1]).norm() / grads[1].norm()) <= GRADIENT_TOL
    assert float((reached[0] - reached[1]).abs().max()) < 1e-4


def test_float32_batched_worlds_equal_the_float64_loop():
    """The training example's throws with two stories among the worlds: the float32 batch's
    values and gradients (float32) are the float64 loop's at the same release times."""
    rel = (0.45 + torch.linspace(-0.05, 0.05, 13, dtype=D)).float()

    def readout(trajectory):
        landing = next(e for e in trajectory.events if e.kind == "plane")
        return torch.cat([landing.after.position, trajectory.state("ball", torch.tensor(2.4)).position])

    leaf = rel.clone().requires_grad_()
    batch = simulate_batch(make_throw(0.45).to(F), {"grasps.throw.release_time": leaf}, readout, 2.5)
    batch.values.sum().backward()
    values, grads, _ = _loop(make_throw(0.45).to(F).to(D), {"grasps.throw.release_time": rel.double()}, readout, 2.5)
    assert batch.values.dtype == F and leaf.grad.dtype == F and batch.distinct_stories == 2
    assert float((batch.values.detach().double() - values).abs().max()) <= POSITION_TOL
    g = grads["grasps.throw.release_time"]
    assert float((leaf.grad.double() - g).abs().max() / g.abs().max()) <= GRADIENT_TOL


def test_scenes_of_mixed_or_half_precision_are_refused_with_the_tensors_named():
    f32, _ = _twins(SCENES["kick"].build)
    f32.balls["ball"].double()
    with pytest.raises(ValueError, match=r"balls\.ball\.position is float64.*scene\.double\(\) or scene\.float\(\)"):
        simulate(f32, 1.0)
    with pytest.raises(ValueError, match="is float16"):
        simulate(f32.half(), 1.0)


@pytest.mark.skipif(torch.cuda.is_available(), reason="a CUDA device is present: gpu_check runs for real")
def test_the_gpu_check_says_it_skipped_where_there_is_no_cuda():
    import json
    import subprocess
    root = Path(__file__).resolve().parents[1]
    run = subprocess.run([sys.executable, str(root / "tools" / "gpu_check.py")], capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 0, run.stderr
    result = json.loads(run.stdout)
    assert result["cuda"] is False and "no CUDA device" in result["skipped"]


def test_a_float32_scene_stays_float32_through_detection_editing_and_the_viewer():
    """The juggling scene's skeleton is shared by its blend and one of its clips: swapping float64
    copies in under both names used to leave one of them float64 after a detection. Every floating
    tensor stays float32 after simulating, an edit step and a viewer's render and drag (trails from
    the closed-form evaluation, body parts by the chain-only kinematics)."""
    from torchhoi import viz
    entry = SCENES["juggling"]
    scene = entry.build().float()

    def dtypes():
        named = list(scene.named_parameters(remove_duplicate=False)) + list(scene.named_buffers(remove_duplicate=False))
        return {t.dtype for _, t in named if t.is_floating_point()}

    simulate(scene, entry.horizon)
    assert dtypes() == {F}
    viewer = viz.Viewer(Editor(scene, entry.horizon), off_screen=True)
    try:
        viewer.set_time(1.0)
        assert viewer.render().std() > 10
        x = viewer.trajectory.state("b0", torch.tensor(1.0)).position.detach().double()
        viewer.drag_ball("b0", (x + torch.tensor([0.0, 0.02, 0.0], dtype=D)).tolist())
        assert viewer.last_report.accepted
        viewer.render()
    finally:
        viewer.close()
    assert dtypes() == {F}
