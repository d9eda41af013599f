"""``python tools/memory_contention.py [--scene juggling_cascade] [--mib 64]``: the edit step alone
and while another core streams memory, side by side.

This machine's speed drifts: the cascade's step reads 7.3-7.8 ms in quiet stretches and ~10 ms in
slow ones, where every part of the step slows alike (the pure-Python refinement as much as the
tensor code). A process on the *other* core that only streams a buffer larger than the shared
L3 cache through memory reproduces such a stretch: it evicts the step's code and data from L3
and competes for memory bandwidth, as a neighbour on the same host would. The step runs pinned
to one core and the streaming process to another, in alternating rounds; prints one JSON object
with both medians and their ratio. Needs two cores.
"""
from __future__ import annotations

import argparse
import json
import os
import pickle
import statistics
import subprocess
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
_STREAM = "import numpy, sys\na = numpy.ones({n})\nwhile True:\n    a += 1.0\n"


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="juggling_cascade")
    parser.add_argument("--mib", type=int, default=64, help="the streamed buffer (MiB; above the L3 cache's size)")
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--steps", type=int, default=20, help="steps per round and condition")
    args = parser.parse_args(argv)
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        raise SystemExit("needs two cores: the step on one, the streaming process on another")
    torch.set_num_threads(1)
    os.sched_setaffinity(0, {cpus[0]})
    sys.path.insert(0, str(ROOT / "tools"))
    from ab_step import _scene_bytes
    from perf_bench import _drag_steps
    from torchhoi.edit import Editor
    scene, t_end, constraints, drag = pickle.loads(_scene_bytes(args.scene))
    editor = Editor(scene, t_end, corrections=0)
    for c in constraints:
        editor.constraints[c.name] = c
    _drag_steps(editor, drag, 5)  # warm: caches, the first tracking
    steps: dict[str, list[float]] = {"alone": [], "contended": []}
    for k in range(args.rounds):
        for label in (("alone", "contended") if k % 2 == 0 else ("contended", "alone")):
            stream = None
            if label == "contended":
                code = _STREAM.format(n=args.mib * 1024 * 1024 // 8)
                stream = subprocess.Popen([sys.executable, "-c", code],
                                          preexec_fn=lambda: os.sched_setaffinity(0, {cpus[1]}))
                _drag_steps(editor, drag, 3)  # the stream running
            try:
                steps[label] += [r.milliseconds for r in _drag_steps(editor, drag, args.steps)]
            finally:
                if stream is not None:
                    stream.kill()
                    stream.wait()
    out = {"scene": args.scene, "streamed_mib": args.mib, "cpus": cpus[:2]}
    for label, values in steps.items():
        out[f"{label}_ms_median"] = round(statistics.median(values), 2)
    out["ratio"] = round(out["contended_ms_median"] / out["alone_ms_median"], 3)
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
