"""A training script's step against the editor's, side by side in one process (``tools/bench.py train``).

On a finished paper scene (``juggling`` by default: the built-in scene after its scripted
session, as the editor leaves it; ``juggling_cascade``: ``perf_bench``'s ten-throw cascade), in
alternating rounds:

* ``edit_step_ms``: the editor's step dragging one flying ball by 1 mm (``perf_bench``'s drag,
  no corrections: what a viewer's mouse move costs);
* ``simulate_backward_ms``: ``simulate`` + ``backward()`` of a loss on every ball's positions at
  67 times, read ball by ball (a training script's step);
* ``simulate_backward_nudged_ms``: the same with every release time moved by up to 1 ms first (a
  training loop's next step: its parameters changed a little, the story is followed);
* ``simulate_ms``: ``simulate`` alone.

Prints one JSON object with each figure's median over the rounds and ``ratio`` =
``simulate_backward_ms / edit_step_ms`` (issue 19 asks for at most 3).
"""
from __future__ import annotations

import copy
import statistics
import time

import torch

from perf_bench import _add_drag, _cascade, _drag_steps
from torchhoi.edit import Editor
from torchhoi.scenes import SCENES
from torchhoi.sim import simulate

D = torch.float64


def bench_train(scene_name: str = "juggling", rounds: int = 7) -> dict:
    """The figures of the module docstring on the finished ``scene_name``."""
    if scene_name == "juggling_cascade":  # perf_bench's ten-throw cascade (10 catches, 10 releases)
        build, horizon, script = _cascade()
    else:
        build, horizon, script = SCENES[scene_name].build, SCENES[scene_name].horizon, SCENES[scene_name].script
    scene = build()
    editor = Editor(scene, horizon)
    script(editor)
    editor.corrections = 0
    drag = _add_drag(editor)
    editing, scene = scene, copy.deepcopy(scene)  # the training loop's own copy (the nudges move it)
    times = torch.linspace(scene.start_time, editor.t_end, 67, dtype=D)
    nudges = torch.Generator().manual_seed(0)

    def train_step() -> None:
        trajectory = simulate(scene, editor.t_end)
        torch.stack([trajectory.state(b, times).position for b in scene.balls]).square().sum().backward()
        scene.zero_grad()

    def nudged() -> None:
        with torch.no_grad():
            for g in scene.grasps.values():
                if getattr(g, "release_time", None) is not None and g.release_time.requires_grad:
                    g.release_time.add_(2e-3 * (torch.rand((), generator=nudges, dtype=D) - 0.5))
        train_step()

    def timed(fn) -> float:
        start = time.perf_counter()
        fn()
        return (time.perf_counter() - start) * 1e3

    figures: dict[str, list[float]] = {k: [] for k in ("edit_step_ms", "simulate_ms", "simulate_backward_ms",
                                                        "simulate_backward_nudged_ms")}
    _drag_steps(editor, drag, 2)  # warm-up
    train_step()
    for _ in range(rounds):
        figures["edit_step_ms"].append(_drag_steps(editor, drag, 1)[0].milliseconds)
        figures["simulate_ms"].append(timed(lambda: simulate(scene, editor.t_end)))
        figures["simulate_backward_ms"].append(timed(train_step))
        figures["simulate_backward_nudged_ms"].append(timed(nudged))
    out = {"scene": scene_name, "rounds": rounds, "events": len(simulate(editing, editor.t_end).events)}
    out.update({k: round(statistics.median(v), 1) for k, v in figures.items()})
    out["ratio"] = round(out["simulate_backward_ms"] / out["edit_step_ms"], 2)
    return out
