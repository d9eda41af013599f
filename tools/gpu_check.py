"""``python tools/gpu_check.py``: what torchhoi does on a CUDA device, where one is present.

It runs ``tests/test_cuda.py`` (scenes simulated and differentiated on the GPU against the CPU,
float64 and float32; batched worlds on the GPU) and the batched benchmark on the GPU
(``tools/bench.py worlds --device cuda``: the throw at B = 256 and 4096 in float32 and float64),
and prints one JSON object: ``cuda`` (whether a device was found), ``device`` (its name),
``tests`` (pytest's exit status and summary line), ``worlds`` (the benchmark's objects). Without
a CUDA device it prints ``{"cuda": false, ...}`` with the reason and exits 0: the project never
needs a GPU, and this check is run where one is lent.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))


def check(batches: list[int] | None = None) -> dict:
    """The JSON object described in the module docstring."""
    if not torch.cuda.is_available():
        return {"cuda": False, "skipped": "no CUDA device (torch.cuda.is_available() is False)",
                "torch": torch.__version__}
    from worlds_bench import bench_worlds
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(ROOT / "tests" / "test_cuda.py")],
                         capture_output=True, text=True, cwd=ROOT)
    lines = run.stdout.strip().splitlines()
    result = {"cuda": True, "device": torch.cuda.get_device_name(0), "torch": torch.__version__,
              "tests": {"exit_status": run.returncode, "summary": lines[-1] if lines else run.stderr[-2000:]}}
    result["worlds"] = [bench_worlds("throw", batches or [256, 4096], dtype=dtype, device="cuda")
                        for dtype in ("float32", "float64")]
    return result


if __name__ == "__main__":
    torch.set_num_threads(1)
    print(json.dumps(check()))
