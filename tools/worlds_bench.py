"""Batched worlds against the per-world loop, side by side in one run (``tools/bench.py worlds``).

Two workloads: ``throw``, the arm of ``examples/train_throws.py`` with each world's release time
moved uniformly within +-50 ms (some worlds bounce three times before 2.5 s, others twice), the
readout the first landing's x (the example's loss); ``juggling``, the finished juggling scene
with each of its three throws' release times moved within +-10 ms, the readout the three balls'
positions at seven times. For each batch size ``B``:

Each time is the median of three calls (one call can carry a garbage collection of the previous
batch's objects, 40-80 ms at B = 256, and which call took it moved between runs).

* ``worlds_per_s_value``: ``B`` / the time of :func:`~torchhoi.sim.simulate_batch` without
  gradients; ``worlds_per_s_grad``: with the readouts' sum's ``backward()`` into the world
  tensors (and the scene's shared parameters); both as a training loop's next step calls it (the
  scene's last batch's stories tried first); ``worlds_per_s_grad_cold``: the same with no
  stories remembered (every story detected afresh: the first step);
* ``distinct_stories``; ``max_abs_err_vs_loop`` and ``max_rel_grad_err_vs_loop``: the largest
  difference of the batch's readouts and world-tensor gradients from ``simulate`` + ``backward()``
  per world (on the first ``--check`` worlds; relative to the largest gradient);
* ``peak_mib``: the process's peak resident memory so far (``ru_maxrss``: it only grows, so a
  row's figure bounds that row's use from above).

``loop_worlds_per_s_grad``: the per-world loop (``simulate`` + ``backward()`` per world, the
scene's parameters written in place), measured in the same run.

``--dtype float32`` (``--device cuda``): the scene and the world tensors in that dtype on that
device, the loop too; each row adds ``max_abs_err_vs_float64`` and ``max_rel_grad_err_vs_float64``,
the batch's differences from the float64 loop at the same (rounded) values.
"""
from __future__ import annotations

import resource
import statistics
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples"))

from torchhoi.scenes import SCENES  # noqa: E402
from torchhoi.sim import simulate, simulate_batch  # noqa: E402
from torchhoi.sim.batch import _LAST_STORIES  # noqa: E402

D = torch.float64


def _throw():
    from train_throws import make_throw
    scene = make_throw(0.45)

    def readout(trajectory):
        return next(e for e in trajectory.events if e.kind == "plane").after.position[0]

    def worlds(B: int, generator: torch.Generator) -> dict:
        return {"grasps.throw.release_time": 0.45 + 0.05 * (2 * torch.rand(B, generator=generator, dtype=D) - 1)}

    return scene, 2.5, readout, worlds


def _juggling():
    scene = SCENES["juggling"].build()
    names = [f"grasps.throw_b{i}.release_time" for i in range(3)]
    base = {n: p.detach().clone() for n, p in scene.named_parameters() if n in names}
    t = torch.linspace(0.5, 3.5, 7, dtype=D)

    def readout(trajectory):
        return trajectory.positions(t)

    def worlds(B: int, generator: torch.Generator) -> dict:
        return {n: base[n] + 0.01 * (2 * torch.rand(B, generator=generator, dtype=D) - 1) for n in names}

    return scene, 3.6, readout, worlds


WORKLOADS = {"throw": _throw, "juggling": _juggling}
DEFAULT_BATCHES = {"throw": [1, 16, 256, 4096], "juggling": [1, 16, 256]}


def _loop(scene, worlds: dict, readout, t_end: float):
    """``simulate`` + ``backward()`` per world: readouts, world-tensor gradients, seconds."""
    params = dict(scene.named_parameters())
    saved = {k: params[k].detach().clone() for k in worlds}
    B = next(iter(worlds.values())).shape[0]
    values, grads = [], {k: [] for k in worlds}
    start = time.perf_counter()
    for w in range(B):
        with torch.no_grad():
            for k, v in worlds.items():
                params[k].copy_(v[w])
        scene.zero_grad()
        out = readout(simulate(scene, t_end))
        out.sum().backward()
        values.append(out.detach())
        for k in worlds:
            grads[k].append(params[k].grad.clone())
    seconds = time.perf_counter() - start
    with torch.no_grad():
        for k, v in saved.items():
            params[k].copy_(v)
    scene.zero_grad()
    return torch.stack(values), {k: torch.stack(g) for k, g in grads.items()}, seconds


def _median_s(fn, repeats: int):
    """The median seconds of ``repeats`` calls of ``fn`` (one call can take a garbage collection of
    the previous batch's objects: 40-80 ms at B = 256, which moved from call to call between
    runs), and the last call's result."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), out


def bench_worlds(workload: str = "throw", batches: list[int] | None = None, *, dtype: str = "float64",
                 device: str = "cpu", loop_worlds: int = 16, check: int = 16, seed: int = 0, repeats: int = 3) -> dict:
    """The rows described in the module docstring for one workload."""
    if dtype not in ("float64", "float32"):
        raise SystemExit(f"dtype must be float64 or float32, got {dtype!r}")
    kind = getattr(torch, dtype)
    scene, t_end, readout, make = WORKLOADS[workload]()
    reference = scene if kind == D and device == "cpu" else None
    if reference is None:  # the float64 loop on the CPU at the same (rounded) values: the oracle
        reference = scene.to(kind).to(D)
        scene = WORKLOADS[workload]()[0].to(device=device, dtype=kind)
    generator = torch.Generator().manual_seed(seed)
    rows = []
    loop_worlds_data = {k: v.to(device=device, dtype=kind) for k, v in make(loop_worlds, generator).items()}
    _, _, loop_s = _loop(scene, loop_worlds_data, readout, t_end)
    for B in batches or DEFAULT_BATCHES[workload]:
        worlds = {k: v.to(device=device, dtype=kind) for k, v in make(B, generator).items()}

        def cold():
            _LAST_STORIES.clear()  # cold: no stories from an earlier call to try first
            leaves = {k: v.clone().requires_grad_() for k, v in worlds.items()}
            simulate_batch(scene, leaves, readout, t_end).values.sum().backward()

        def value():
            with torch.no_grad():
                simulate_batch(scene, worlds, readout, t_end)

        def grad():
            leaves = {k: v.clone().requires_grad_() for k, v in worlds.items()}
            batch = simulate_batch(scene, leaves, readout, t_end)
            batch.values.sum().backward()
            return batch, leaves

        cold_s, _ = _median_s(cold, repeats)
        value_s, _ = _median_s(value, repeats)
        grad_s, (batch, leaves) = _median_s(grad, repeats)
        n = min(B, check)
        values, grads, _ = _loop(scene, {k: v[:n] for k, v in worlds.items()}, readout, t_end)
        err = float((batch.values.detach()[:n] - values).abs().max())
        rel = max(float((leaves[k].grad[:n] - grads[k]).abs().max() / grads[k].abs().max().clamp(min=1e-30))
                  for k in worlds)
        row = {"B": B, "worlds_per_s_value": round(B / value_s, 1), "worlds_per_s_grad": round(B / grad_s, 1),
               "worlds_per_s_grad_cold": round(B / cold_s, 1),
               "distinct_stories": batch.distinct_stories, "detections": batch.detections,
               "max_abs_err_vs_loop": err, "max_rel_grad_err_vs_loop": rel}
        if reference is not scene:
            values, grads, _ = _loop(reference, {k: v[:n].to("cpu", D) for k, v in worlds.items()}, readout, t_end)
            row["max_abs_err_vs_float64"] = float((batch.values.detach()[:n].to("cpu", D) - values).abs().max())
            row["max_rel_grad_err_vs_float64"] = max(
                float((leaves[k].grad[:n].to("cpu", D) - grads[k]).abs().max() / grads[k].abs().max().clamp(min=1e-300))
                for k in worlds)
        row["peak_mib"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
        rows.append(row)
    return {"scene": workload, "dtype": dtype, "device": device, "batch": rows,
            "loop_worlds_per_s_grad": round(loop_worlds / loop_s, 2)}
