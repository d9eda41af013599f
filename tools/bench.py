"""Benchmarks measured side by side in one run (medians, one thread); prints JSON.

    .venv/bin/python tools/bench.py sim [--json] [--repeats 5] [--duration 3.0]
    .venv/bin/python tools/bench.py edit [--json] [--steps 30]
    .venv/bin/python tools/bench.py perf [--json] [--plot DIR] [--quick] [--no-compile]
    .venv/bin/python tools/bench.py viewer [--json] [--scene juggling] [--drags 12]
    .venv/bin/python tools/bench.py worlds [--json] [--scene throw|juggling] [--batches 1 16 256 4096]
    .venv/bin/python tools/bench.py train [--json] [--scene juggling] [--repeats 7]
    .venv/bin/python tools/bench.py prior [--json] [--repeats 5]

``prior``: the shipped pose prior against the spline (:mod:`prior_bench`): its training report, the
editor's step on the same scene and drag side by side, and the scripted sessions run both ways
(joint change from the input, naturalness, residuals).

``train``: a training script's ``simulate`` + ``backward()`` against the editor's step on the same
finished scene, in alternating rounds (:mod:`train_bench`).

``worlds``: ``simulate_batch`` against the per-world loop (:mod:`worlds_bench`: the throw of
``examples/train_throws.py`` with +-50 ms release perturbations, or the juggling scene with
perturbed throws; worlds per second with and without gradients, stories, errors against the loop).

``viewer``: a ball handle dragged in the off-screen viewer at 640x480, from release to the next
rendered frame (:mod:`viewer_bench`).

``perf``: the edit step on every paper scene, scaling laws and batched throughput
(:mod:`perf_bench`, whose docstring says what each number is).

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
import math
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


def _edit_session(drift_free: bool, steps: int) -> tuple[dict, object]:
    """A scripted session on the three-paddle scene with a grasp: pin two balls, keep contacts
    (floating, and one at a fixed time), drag a third ball around a small circle."""
    from torchhoi.edit import BallTarget, Collision, Editor

    duration = 2.0
    scene = three_paddles(duration, with_grasp=True)
    editor = Editor(scene, duration, max_drag=0.02, drift_free=drift_free)
    traj = editor.trajectory()

    def at(ball: str, t: float) -> list[float]:
        return traj.state(ball, torch.tensor(t, dtype=torch.float64)).position.tolist()

    editor.add(BallTarget("pin_ball0", ball="ball0", time=1.0, target=at("ball0", 1.0)))
    editor.add(BallTarget("pin_ball2", ball="ball2", time=1.5, target=at("ball2", 1.5)))
    first_ball3 = next(e for e in traj.events if e.ball == "ball3" and e.kind == "collider")
    editor.add(Collision("ball3_lands", ball="ball3", other="paddle1", occurrence=0,
                         time=float(first_ball3.time.detach())))
    for ball, paddle in (("ball0", "paddle0"), ("ball1", "paddle1"), ("ball2", "paddle2")):
        editor.add(Collision(f"keep_{ball}", ball=ball, other=paddle, occurrence=1))
    centre = torch.tensor(at("ball1", 1.2), dtype=torch.float64)
    editor.add(BallTarget("drag_ball1", ball="ball1", time=1.2, target=centre.tolist()))
    reports = []
    for k in range(steps):
        angle = 2 * math.pi * k / steps
        target = centre + 0.03 * torch.tensor([math.cos(angle) - 1.0, math.sin(angle), 0.0], dtype=torch.float64)
        reports.append(editor.step({"drag_ball1": target.tolist()}))
    preserved = {n: r for n, r in editor.residuals().items() if n != "drag_ball1"}
    return {"reports": reports, "preserved": preserved, "n_controls": scene.flatten().numel(),
            "rows": reports[-1].n_rows}, editor


def bench_edit(steps: int) -> dict:
    ours, editor = _edit_session(True, steps)
    paper, _ = _edit_session(False, steps)
    accepted = [r for r in ours["reports"] if r.accepted]
    return {
        "scene": "three_paddles(with_grasp=True)",
        "n_controls": ours["n_controls"],
        "n_balls": len(editor.scene.balls),
        "n_constraints": len(editor.constraints),
        "n_constraint_rows": ours["rows"],
        "n_steps": len(ours["reports"]),
        "n_accepted": len(accepted),
        "step_ms_median": round(statistics.median(r.milliseconds for r in ours["reports"]), 1),
        "max_residual_final": max(ours["preserved"].values()),
        "max_residual_drift_paper": max(paper["preserved"].values()),
        "signature_changes_rejected": editor.signature_changes_rejected,
        "steps_shortened_to_keep_the_story": sum(r.signature_changed and r.accepted for r in ours["reports"]),
        "threads": torch.get_num_threads(),
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=["sim", "edit", "perf", "viewer", "worlds", "train", "prior"])
    parser.add_argument("--scene", help="viewer: a built-in scene's name (juggling); worlds: throw or juggling (throw)")
    parser.add_argument("--batches", type=int, nargs="+", help="worlds: the batch sizes B")
    parser.add_argument("--dtype", default="float64", choices=["float64", "float32"], help="worlds")
    parser.add_argument("--device", default="cpu", help="worlds")
    parser.add_argument("--loop", type=int, default=16, help="worlds: worlds in the per-world loop")
    parser.add_argument("--drags", type=int, default=12, help="viewer: number of drags")
    parser.add_argument("--steps", type=int, default=30, help="edit: number of drag steps")
    parser.add_argument("--json", action="store_true", help="print one JSON object (the default output too)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--duration", type=float, default=3.0)
    parser.add_argument("--plot", metavar="DIR", help="perf: write PNG plots (matplotlib) into DIR")
    parser.add_argument("--quick", action="store_true", help="perf: the juggling scenes and smaller sweeps only")
    parser.add_argument("--no-compile", action="store_true", help="perf: skip the torch.compile figure")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    if args.what == "viewer":
        from viewer_bench import bench_viewer
        result = bench_viewer(args.scene or "juggling", drags=args.drags)
    elif args.what == "prior":
        from prior_bench import bench_prior
        result = bench_prior(rounds=args.repeats)
    elif args.what == "train":
        from train_bench import bench_train
        result = bench_train(args.scene or "juggling", rounds=args.repeats)
    elif args.what == "worlds":
        from worlds_bench import bench_worlds
        result = bench_worlds(args.scene or "throw", args.batches, dtype=args.dtype, device=args.device,
                              loop_worlds=args.loop)
    elif args.what == "perf":
        from perf_bench import bench_perf, plot
        result = bench_perf(repeats=args.repeats, quick=args.quick, compiled=not args.no_compile)
        if args.plot:
            result["plots"] = [str(p) for p in plot(result, args.plot)]
    else:
        result = bench_sim(args.repeats, args.duration) if args.what == "sim" else bench_edit(args.steps)
    print(json.dumps(result, indent=None if args.json else 2))
    return result


if __name__ == "__main__":
    main()
