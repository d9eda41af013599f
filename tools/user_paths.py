"""``python tools/user_paths.py [--ref COMMIT] [--rounds 2]``: the paths users walk, timed, for
the working tree and (with ``--ref``) a committed version, in alternating rounds.

Each round runs one fresh process per version (``REF``'s ``torchhoi`` extracted with ``git
archive`` into a temporary folder and put first on ``sys.path``) that measures, on the juggling
scene as ``SCENES["juggling"].build()`` makes it (what the README opens the viewer on):

* ``drag_to_frame_ms``, ``step_ms``, ``refresh_ms``, ``render_ms``: :mod:`viewer_bench` (a ball
  handle dragged ten times, from release to the next rendered frame, 640x480 off-screen);
* ``simulate_ms`` and ``simulate_backward_ms``: ``simulate`` alone and with ``backward()`` of a
  loss on every ball's positions at 67 times (a training script's step);
  ``simulate_backward_nudged_ms`` the same with every release time moved by up to 1 ms before
  each call (a training loop's next step: its parameters changed a little);
* ``prior_step_ms``: an editor step on a scene whose character is a ``DecoderMotion`` with an
  ``nn.SiLU`` decoder (a learned prior), or the error it raised.

Prints one JSON object: per version the median over rounds of each figure, and the tree's
ratio to the reference. The machine's speed drifts over minutes: alternating rounds share it.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

_PROBE = r'''
import json, statistics, sys, time
import torch
from torch import nn
torch.set_num_threads(1)
sys.path.insert(0, TOOLS)
from viewer_bench import bench_viewer
import torchhoi
from torchhoi.edit import Editor
try:
    from torchhoi.edit import BallTarget
except ImportError:  # (a version before the constraint vocabulary)
    from torchhoi.edit import BallState as BallTarget
from torchhoi.motion import BodyPart, DecoderMotion
from torchhoi.scenes import SCENES
from torchhoi.sim import Ball, Scene, SphereCollider, simulate

D = torch.float64

def median_ms(f, n):
    times = []
    for _ in range(n):
        t0 = time.perf_counter(); f(); times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)

out = {}
v = bench_viewer("juggling", drags=10)
out.update({k: v[k] for k in ("drag_to_frame_ms", "step_ms", "refresh_ms", "render_ms")})
entry = SCENES["juggling"]
scene = entry.build()
t = torch.linspace(0.0, entry.horizon, 67, dtype=D)
out["simulate_ms"] = median_ms(lambda: simulate(scene, entry.horizon), 3)

def train_step():
    traj = simulate(scene, entry.horizon)
    torch.stack([traj.state(b, t).position for b in scene.balls]).square().sum().backward()

out["simulate_backward_ms"] = median_ms(train_step, 3)
nudges = torch.Generator().manual_seed(0)

def nudged_step():  # a training loop's next step: the parameters moved a little since the last call
    with torch.no_grad():
        for g in scene.grasps.values():
            if g.release_time is not None:
                g.release_time.add_(2e-3 * (torch.rand((), generator=nudges, dtype=D) - 0.5))
    train_step()

out["simulate_backward_nudged_ms"] = median_ms(nudged_step, 5)

class Decoder(nn.Module):
    def __init__(self, n, pose):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(5, 32), nn.SiLU(), nn.Linear(32, n)).double()
        self.register_buffer("pose", pose)
    def forward(self, z, t):
        return self.pose + 0.05 * self.net(torch.cat([z, t[..., None]], -1))

skeleton, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_02_02_walk.bvh"), scale=torchhoi.CMU_UNIT,
                                   drop_first_frame=True)
torch.manual_seed(0)
prior = DecoderMotion(skeleton, Decoder(skeleton.n_dofs, clip.dofs[0]), torch.zeros(4, dtype=D), time_range=(0, 1.5))
world = Scene()
world.add_character("walker", prior)
hand = BodyPart.on(prior, "RightHand")
world.add_collider("hand", SphereCollider(hand, 0.05))
p = hand.state(torch.tensor(0.4, dtype=D)).position.detach()
world.add_ball("ball", Ball((p + torch.tensor([0.0, 0.1 + 0.5 * 9.81 * 0.16, 0.0], dtype=D)).tolist(), [0.0, 0.0, 0.0],
                            radius=0.05))
editor = Editor(world, 1.2)
x = editor.trajectory().state("ball", torch.tensor(1.0, dtype=D)).position.detach()
try:
    import warnings
    warnings.simplefilter("ignore")
    editor.add(BallTarget("drag", ball="ball", time=1.0, target=x.tolist()))
    out["prior_step_ms"] = median_ms(lambda: editor.step({"drag": (x + torch.rand(3, dtype=D) * 0.01).tolist()}), 5)
except Exception as exc:
    out["prior_step_ms"] = f"{type(exc).__name__}: {str(exc)[:120]}"
print("RESULT " + json.dumps(out))
'''


def _run(path: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(path), OMP_NUM_THREADS="1")
    code = _PROBE.replace("TOOLS", repr(str(ROOT / "tools")))
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=str(path))
    line = next((ln for ln in done.stdout.splitlines() if ln.startswith("RESULT ")), None)
    if line is None:
        raise RuntimeError(f"the probe failed under {path}:\n{done.stderr[-2000:]}")
    return json.loads(line[len("RESULT "):])


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ref", help="a commit, branch or tag to compare with")
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args(argv)
    runs: dict[str, list[dict]] = {"tree": []}
    with tempfile.TemporaryDirectory() as tmp:
        paths = {"tree": ROOT}
        if args.ref:
            archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.ref, "torchhoi"], check=True,
                                     capture_output=True).stdout
            subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
            paths = {"ref": Path(tmp), "tree": ROOT}
            runs["ref"] = []
        for _ in range(args.rounds):
            for name, path in paths.items():
                runs[name].append(_run(path))
    result: dict = {"ref": args.ref, "rounds": args.rounds}
    for name, rows in runs.items():
        summary = {}
        for key in rows[0]:
            values = [r[key] for r in rows]
            summary[key] = round(statistics.median(values), 1) if all(isinstance(x, float) for x in values) \
                else values[0]
        result[name] = summary
    if args.ref:
        result["tree_over_ref"] = {k: round(v / result["ref"][k], 3) for k, v in result["tree"].items()
                                   if isinstance(v, float) and isinstance(result["ref"].get(k), float)}
    print(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
