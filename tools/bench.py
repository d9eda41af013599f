"""Benchmarks measured side by side in one run (medians, one thread); prints JSON.

    .venv/bin/python tools/bench.py sim [--json] [--repeats 5] [--duration 3.0]

``sim``: the three-paddle scene (3 balls, moving spherical paddles, >= 20 ball-part contacts,
>= 200 controls). Rows are the 3 balls' positions at 4 times. It reports the forward simulation,
the Jacobian by ``torch.func.jacrev`` through detect-then-differentiate, the same Jacobian by
central differences of ``simulate`` (the same code; step 1e-7: over 40 bounces the truncation
error of a 1e-6 step is already ~4e-6 relative, and it falls as the step squared), their ratio
and largest relative difference, and the Jacobian through the torchdiffeq ODE flight (autograd) on the same scene.
"""
from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from torchhoi.scenes import three_paddles
from torchhoi.sim import simulate


def _median_ms(fn, repeats: int) -> tuple[float, object]:
    out = fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times), out


def bench_sim(repeats: int, duration: float, fd_eps: float = 1e-7) -> dict:
    scene = three_paddles(duration)
    u = scene.flatten()
    times = torch.linspace(0.5, duration - 0.1, 4, dtype=torch.float64)
    balls = list(scene.balls)

    def run(u: torch.Tensor, **options):
        return torch.func.functional_call(scene, scene.unflatten(u), (duration,), options)

    def rows(u: torch.Tensor, **options) -> torch.Tensor:
        traj = run(u, **options)
        return torch.stack([traj.state(b, times).position for b in balls]).reshape(-1)

    forward_ms, traj = _median_ms(lambda: simulate(scene, duration), repeats)
    signature = traj.signature
    n_contacts = sum(kind == "collider" for kind, _, _ in signature)
    jacobian_ms, J = _median_ms(lambda: torch.func.jacrev(rows)(u), repeats)

    def central_differences() -> torch.Tensor:
        cols = []
        for e in torch.eye(u.numel(), dtype=torch.float64):
            cols.append((rows(u + fd_eps * e) - rows(u - fd_eps * e)) / (2 * fd_eps))
        return torch.stack(cols, -1)

    t0 = time.perf_counter()
    with torch.no_grad():
        fd = central_differences()
    fd_ms = (time.perf_counter() - t0) * 1e3
    ode_ms, J_ode = _median_ms(lambda: torch.autograd.functional.jacobian(lambda x: rows(x, flight="ode"), u),
                               max(1, repeats // 5))
    return {
        "scene": "three_paddles",
        "n_controls": u.numel(),
        "n_contacts": n_contacts,
        "n_events": len(signature),
        "n_rows": J.shape[0],
        "forward_ms": round(forward_ms, 2),
        "jacobian_ms": round(jacobian_ms, 2),
        "fd_jacobian_ms": round(fd_ms, 1),
        "speedup_vs_fd": round(fd_ms / jacobian_ms, 1),
        "max_rel_err_vs_fd": float((J - fd).abs().max() / fd.abs().max()),
        "fd_eps": fd_eps,
        "ode_jacobian_ms": round(ode_ms, 1),
        "ode_max_rel_err_vs_jacrev": float((J_ode - J).abs().max() / J.abs().max()),
        "threads": torch.get_num_threads(),
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=["sim"])
    parser.add_argument("--json", action="store_true", help="print one JSON object (the default output too)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--duration", type=float, default=3.0)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    result = bench_sim(args.repeats, args.duration)
    print(json.dumps(result, indent=None if args.json else 2))
    return result


if __name__ == "__main__":
    main()
