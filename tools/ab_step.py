"""``python tools/ab_step.py REF [--scene juggling_cascade]``: the edit step of a committed
version against the working tree, side by side in one process.

This machine's speed drifts by up to 2x over minutes, so two benchmark runs cannot be compared;
a ratio measured with both versions interleaved in one process can. The scene is built and
scripted once with the working tree, pickled, and loaded into both versions (``REF``'s
``torchhoi`` is extracted with ``git archive`` and imported as ``torchhoi_ref``); each then
drags the same ball by 1 mm a step (``perf_bench._drag_steps``), in alternating rounds. Prints
one JSON object: each version's median and 10th-percentile step (ms), how many steps it
refused, the ratio of the medians and the median of the rounds' ratios (``ratio_paired``; with
many one-step rounds the steady one when the machine's speed swings by 1.4x every second).
"""
from __future__ import annotations

import argparse
import importlib
import io
import json
import pickle
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent


class _Renamed(pickle.Unpickler):
    """Unpickles objects of ``torchhoi`` as those of another package name."""

    def __init__(self, data: bytes, package: str) -> None:
        super().__init__(io.BytesIO(data))
        self.package = package

    def find_class(self, module: str, name: str):
        if module == "torchhoi" or module.startswith("torchhoi."):
            module = self.package + module[len("torchhoi"):]
        return super().find_class(module, name)


def _scene_bytes(name: str) -> bytes:
    from perf_bench import _add_drag, _cascade  # tools/ is the script's folder
    from torchhoi.edit import Editor
    from torchhoi.scenes import SCENES
    if name == "juggling_cascade":
        build, horizon, script = _cascade()
    else:
        entry = SCENES[name]
        build, horizon, script = entry.build, entry.horizon, entry.script
    scene = build()
    editor = Editor(scene, horizon)
    script(editor)
    drag = _add_drag(editor)
    return pickle.dumps((scene, editor.t_end, [c.spec() for c in editor.constraints.values()], drag))


def _older_spec(spec: dict) -> dict:
    """A constraint spec in the names of versions before the constraint vocabulary (BallState,
    PartState, ``offset`` for the part point, ``event_kind``, ``"character:joint"``)."""
    spec = dict(spec)
    kind = spec["type"] = {"BallTarget": "BallState", "PartTarget": "PartState"}.get(spec["type"], spec["type"])
    if kind in ("PartState", "FootPlant"):
        spec["offset"] = spec.pop("part_offset")
    elif kind == "BallOnPart":
        spec["offset"] = spec.pop("separation")
    elif kind == "Collision":
        spec["event_kind"] = spec.pop("kind")
    elif kind == "Clearance":
        character, joint, _ = spec.pop("character"), spec.pop("joint"), spec.pop("part_offset")
        if character:
            spec["other"] = f"{character}:{joint}"
    return spec


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("ref", help="a commit, branch or tag")
    parser.add_argument("--scene", default="juggling_cascade")
    parser.add_argument("--rounds", type=int, default=12)
    parser.add_argument("--steps", type=int, default=4, help="steps per version and round")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    sys.path.insert(0, str(ROOT / "tools"))
    with tempfile.TemporaryDirectory() as tmp:
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.ref, "torchhoi"], check=True,
                                 capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
        (Path(tmp) / "torchhoi").rename(Path(tmp) / "torchhoi_ref")
        sys.path.insert(0, tmp)
        for stale in [m for m in sys.modules if m == "torchhoi_ref" or m.startswith("torchhoi_ref.")]:
            del sys.modules[stale]  # an earlier call's extraction (gone with its folder)
        import torchhoi
        import torchhoi_ref
        from perf_bench import _drag_steps
        data = _scene_bytes(args.scene)
        editors = {}
        for label, package, module in (("ref", "torchhoi_ref", torchhoi_ref), ("tree", "torchhoi", torchhoi)):
            scene, t_end, specs, drag = _Renamed(data, package).load()
            importlib.import_module(f"{package}.edit")  # (older versions' package did not import it)
            editor = module.edit.Editor(scene, t_end, corrections=0)
            older = not hasattr(module.edit, "BallTarget")
            for spec in specs:
                c = module.edit.from_spec(_older_spec(spec) if older else spec)
                editor.constraints[c.name] = c
            _drag_steps(editor, drag, 3, error=module.edit.EditError)  # warm: caches, the first tracking
            editors[label] = (editor, drag, module.edit.EditError)
        steps: dict[str, list[float]] = {"ref": [], "tree": []}
        refused = {"ref": 0, "tree": 0}
        paired = []  # per round: the tree's median over the ref's, measured moments apart
        for k in range(args.rounds):
            medians = {}
            for label in (("ref", "tree") if k % 2 else ("tree", "ref")):
                editor, drag, error = editors[label]
                reports = _drag_steps(editor, drag, args.steps, error=error)
                refused[label] += sum(not r.accepted for r in reports)  # (a drag into a story change)
                steps[label] += [r.milliseconds for r in reports]
                medians[label] = statistics.median(r.milliseconds for r in reports)
            paired.append(medians["tree"] / medians["ref"])
    out = {"scene": args.scene, "ref": args.ref}
    for label, values in steps.items():
        values.sort()
        out[label] = {"median_ms": round(statistics.median(values), 2), "p10_ms": round(values[len(values) // 10], 2),
                      "steps": len(values), "refused": refused[label]}
    out["ratio_tree_over_ref"] = round(out["tree"]["median_ms"] / out["ref"]["median_ms"], 3)
    # the median of the rounds' ratios: robust to the machine's speed changing between rounds
    # (use many short rounds: --steps 1)
    out["ratio_paired"] = round(statistics.median(paired), 3)
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
