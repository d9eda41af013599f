"""The many-worlds scale-out tool under torchrun with 2 CPU processes (gloo): complete shards, and
a crashed run restarted with the same arguments neither loses nor repeats a world."""
import hashlib
import json
import subprocess
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
TOOL = ROOT / "tools" / "many_worlds.py"


def _torchrun(out: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
                           str(TOOL), "--out", str(out), "--worlds", "14", "--batch", "3", "--quiet", *extra],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_two_processes_write_every_world_once_and_a_restart_resumes(tmp_path):
    out = tmp_path / "worlds"
    crashed = _torchrun(out, "--stop-after", "1")  # every rank dies after its first batch file
    assert crashed.returncode != 0
    first = {p: _digest(p) for p in out.glob("rank*-of-2/batch-*.pt")}
    assert 1 <= len(first) <= 2 and not (out / "index.json").exists()
    assert not list(out.glob("**/*.tmp*"))  # no half-written file is left behind

    done = _torchrun(out)
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    assert summary["worlds"] == 14 and summary["processes"] == 2
    for path, digest in first.items():  # batches written before the crash were not redone
        assert _digest(path) == digest
    index = json.loads((out / "index.json").read_text())
    assert sorted(map(int, index["files"])) == list(range(14))
    seen = []
    for path in sorted(out.glob("rank*-of-2/batch-*.pt")):
        shard = torch.load(path, weights_only=False)
        rank = shard["rank"]
        for w in shard["worlds"]:
            assert w["world"] % 2 == rank  # each rank simulates its own worlds
            assert torch.isfinite(w["positions"]).all() and w["positions"].shape[1] == len(w["balls"])
            assert any(kind == "collider" for kind, *_ in w["events"])
            seen.append(w["world"])
    assert sorted(seen) == list(range(14))  # every world exactly once
    # different seeds are different worlds
    a = torch.load(out / index["files"]["0"], weights_only=False)["worlds"][0]
    b = torch.load(out / index["files"]["1"], weights_only=False)["worlds"][0]
    assert not torch.equal(a["initial_positions"], b["initial_positions"])


def test_one_process_without_torchrun(tmp_path):
    result = subprocess.run([sys.executable, str(TOOL), "--out", str(tmp_path), "--worlds", "4", "--batch", "4",
                             "--quiet"], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert result.returncode == 0, result.stderr[-2000:]
    assert json.loads(result.stdout.strip().splitlines()[-1])["processes"] == 1
    assert len(json.loads((tmp_path / "index.json").read_text())["files"]) == 4
