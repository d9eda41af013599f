"""Many worlds: sample perturbed scenes, simulate them in batches, write them to disk, sharded.

    torchrun --standalone --nproc_per_node=2 tools/many_worlds.py --out worlds --worlds 1000 --batch 16
    .venv/bin/python tools/many_worlds.py --out worlds --worlds 100      # one process, no torchrun

World ``i`` is :func:`torchhoi.scenes.worlds.paddle_world` with ``seed=i`` (its balls' drop
points jittered by ``--jitter`` m); it is simulated to ``--duration`` s and stored with its
event story (kind, ball, other, time) and every ball's position and velocity at ``--fps``.
``torch.distributed`` (gloo on CPU, nccl with ``--backend nccl`` on GPUs) gives each process
the worlds ``i`` with ``i % world_size == rank``, in batches of ``--batch``; each batch is one
file ``OUT/rank{r}-of-{n}/batch-{k:06d}.pt``, written to a temporary name and renamed, so a
file on disk is always complete. A restarted run (same arguments) skips the batches already
written: no world is simulated twice or lost. When every process is done, rank 0 checks that
each world is on disk exactly once and writes ``OUT/index.json`` (world -> file). Progress
shows with tqdm; Ctrl-C stops after the current batch's file.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import torch
import torch.distributed as dist

from torchhoi.scenes.worlds import paddle_world
from torchhoi.sim import simulate


def simulate_world(index: int, *, balls: int, duration: float, jitter: float, fps: float) -> dict:
    """One world: its parameters, story and sampled ball states (plain tensors and lists)."""
    scene = paddle_world(balls, duration=duration, seed=index, jitter=jitter)
    with torch.no_grad():
        traj = simulate(scene, duration)
        t = torch.arange(0, int(duration * fps) + 1, dtype=torch.float64) / fps
        states = [traj.state(b, t) for b in scene.balls]
    return {"world": index, "seed": index, "balls": list(scene.balls), "times": t,
            "initial_positions": torch.stack([b.position.detach() for b in scene.balls.values()]),
            "events": [(e.kind, e.ball, e.other, e.time) for e in traj.detected],
            "positions": torch.stack([s.position for s in states], 1),
            "velocities": torch.stack([s.velocity for s in states], 1)}


def _write_atomic(path: Path, payload) -> None:
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    torch.save(payload, tmp)
    os.replace(tmp, path)  # atomic on POSIX: a batch file is either absent or complete


def run_shard(out: Path, rank: int, size: int, args) -> list[Path]:
    """Simulate and write this rank's batches that are not on disk yet; returns all its files."""
    mine = list(range(rank, args.worlds, size))
    batches = [mine[k: k + args.batch] for k in range(0, len(mine), args.batch)]
    folder = out / f"rank{rank}-of-{size}"
    folder.mkdir(parents=True, exist_ok=True)
    files = [folder / f"batch-{k:06d}.pt" for k in range(len(batches))]
    todo = [k for k, f in enumerate(files) if not f.exists()]
    try:
        from tqdm import tqdm
        progress = tqdm(total=len(mine), initial=len(mine) - sum(len(batches[k]) for k in todo),
                        desc=f"rank {rank}", unit="world", disable=args.quiet, position=rank)
    except ImportError:  # the viewer extra brings tqdm; without it, no progress bar
        progress = None
    written = 0
    try:
        for k in todo:
            worlds = [simulate_world(i, balls=args.balls, duration=args.duration, jitter=args.jitter, fps=args.fps)
                      for i in batches[k]]
            _write_atomic(files[k], {"rank": rank, "world_size": size, "batch": k, "worlds": worlds,
                                     "config": vars(args)})
            written += 1
            if progress is not None:
                progress.update(len(batches[k]))
            if args.stop_after and written >= args.stop_after:
                raise SystemExit(3)  # a crash, for the restart test
    finally:
        if progress is not None:
            progress.close()
    return files


def check_and_index(out: Path, worlds: int) -> dict:
    """Every world on disk exactly once (raises otherwise); writes and returns the index."""
    seen: dict[int, str] = {}
    for f in sorted(out.glob("rank*-of-*/batch-*.pt")):
        for w in torch.load(f, weights_only=False)["worlds"]:
            if w["world"] in seen:
                raise RuntimeError(f"world {w['world']} is in {seen[w['world']]} and {f}")
            seen[w["world"]] = str(f.relative_to(out))
    missing = sorted(set(range(worlds)) - set(seen))
    if missing:
        raise RuntimeError(f"{len(missing)} worlds missing, e.g. {missing[:10]}")
    index = {"worlds": worlds, "files": {str(k): v for k, v in sorted(seen.items())}}
    (out / "index.json").write_text(json.dumps(index))
    return index


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--worlds", type=int, default=64)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--balls", type=int, default=3)
    parser.add_argument("--duration", type=float, default=2.0)
    parser.add_argument("--jitter", type=float, default=0.05, help="m of drop-point perturbation")
    parser.add_argument("--fps", type=float, default=60.0)
    parser.add_argument("--backend", default="auto", help="gloo, nccl, or auto (nccl with CUDA, else gloo)")
    parser.add_argument("--quiet", action="store_true")
    parser.add_argument("--stop-after", type=int, default=0, help=argparse.SUPPRESS)  # tests: crash after N batches
    args = parser.parse_args(argv)
    if args.worlds < 1 or args.batch < 1:
        parser.error("--worlds and --batch must be positive")
    torch.set_num_threads(1)
    distributed = "RANK" in os.environ and "WORLD_SIZE" in os.environ
    if distributed:
        backend = args.backend if args.backend != "auto" else ("nccl" if torch.cuda.is_available() else "gloo")
        dist.init_process_group(backend)
        rank, size = dist.get_rank(), dist.get_world_size()
    else:
        rank, size = 0, 1
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    try:
        files = run_shard(args.out, rank, size, args)
        if distributed:
            counts = [None] * size
            dist.all_gather_object(counts, len(files))
            dist.barrier()
        if rank == 0:
            index = check_and_index(args.out, args.worlds)
            seconds = time.perf_counter() - t0
            print(json.dumps({"worlds": index["worlds"], "processes": size, "seconds": round(seconds, 2),
                              "worlds_per_s": round(args.worlds / seconds, 2)}))
    finally:
        if distributed:
            dist.destroy_process_group()
    return 0


if __name__ == "__main__":
    sys.exit(main())
