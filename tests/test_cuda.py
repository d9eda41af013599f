"""CUDA: a scene moved to the GPU simulates, differentiates and batches there, equal to the CPU
(float64) and within the float32 tolerances (float32). Skipped where no CUDA device is present
(this project's CI); ``python tools/gpu_check.py`` runs it, with the batched benchmark, where one is."""
import sys
from pathlib import Path

import pytest
import torch

from torchhoi.scenes import SCENES
from torchhoi.sim import simulate, simulate_batch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
from train_throws import make_throw  # noqa: E402

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")

D, F = torch.float64, torch.float32
TOLERANCES = {D: (1e-9, 1e-9), F: (1e-4, 1e-4)}  # (positions m, gradients of their norm) against the CPU in float64


def _run(scene, t_end, times):
    scene.zero_grad()
    trajectory = simulate(scene, t_end)
    positions = trajectory.positions(times)
    (positions ** 2).sum().backward()
    grads = torch.cat([p.grad.reshape(-1) for _, p in scene.named_parameters() if p.grad is not None])
    return trajectory, positions.detach().to("cpu", D), grads.to("cpu", D)


@pytest.mark.parametrize("dtype", [D, F])
@pytest.mark.parametrize("name", ["kick", "juggling"])
def test_a_scene_on_cuda_simulates_as_on_the_cpu(name, dtype):
    horizon = SCENES[name].horizon
    cpu = SCENES[name].build().to(dtype).to(D)
    gpu = SCENES[name].build().to(device="cuda", dtype=dtype)
    times = torch.linspace(cpu.start_time, horizon, 33, dtype=D)
    traj_cpu, x_cpu, g_cpu = _run(cpu, horizon, times)
    traj_gpu, x_gpu, g_gpu = _run(gpu, horizon, times.to("cuda"))
    assert traj_gpu.story == traj_cpu.story
    assert all(e.time.device.type == "cuda" and e.time.dtype == dtype for e in traj_gpu.events)
    position_tol, gradient_tol = TOLERANCES[dtype]
    assert float((x_gpu - x_cpu).abs().max()) <= position_tol
    assert float((g_gpu - g_cpu).norm() / g_cpu.norm()) <= gradient_tol


@pytest.mark.parametrize("dtype", [D, F])
def test_batched_worlds_on_cuda_equal_the_cpu(dtype):
    rel = 0.45 + torch.linspace(-0.05, 0.05, 64, dtype=D)

    def readout(trajectory):
        return next(e for e in trajectory.events if e.kind == "plane").after.position

    out = []
    for device in ("cpu", "cuda"):
        leaf = rel.to(device=device, dtype=dtype).requires_grad_()
        batch = simulate_batch(make_throw(0.45).to(device=device, dtype=dtype), {"grasps.throw.release_time": leaf},
                               readout, 2.5)
        batch.values.sum().backward()
        assert batch.values.device.type == device and batch.distinct_stories == 2
        out.append((batch.values.detach().to("cpu", D), leaf.grad.to("cpu", D)))
    position_tol, gradient_tol = TOLERANCES[dtype]
    assert float((out[0][0] - out[1][0]).abs().max()) <= position_tol
    assert float((out[0][1] - out[1][1]).abs().max() / out[0][1].abs().max()) <= gradient_tol
