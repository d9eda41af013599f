"""Optimiser steps that keep each world's contact story, for ``torch.optim`` training loops.

A gradient through the simulator is the derivative of one story (the detected event sequence);
a plain ``optimizer.step()`` can leave it: the kick misses the ball, a bounce appears, and the
next loss is of another story, its gradient unrelated to the last. :func:`story_safe_step` takes
the optimiser's step and checks each world (a :class:`~torchhoi.sim.Scene`): where its story
(each ball's own event sequence, :attr:`~torchhoi.sim.Story.story`) changed, that world's part
of the update is halved, ``u = u_old + 2^-k (u_new - u_old)``, until the story is the one
before or ``max_halvings`` are spent (then its parameters go back: ``scale`` 0). The editor's
step halving, for an optimiser's update. ``on_change="report"`` applies the whole step and only
says which stories changed.

Each world's part of the update is the change of its own parameters; a parameter the optimiser
moves that two worlds share cannot be halved for one of them and is refused before the step.
Parameters outside every world (a network whose output is not a scene parameter) keep their
whole update.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch

from .scene import Scene
from .simulate import detect_story
from .trajectory import Story

__all__ = ["WorldStep", "story_safe_step"]


@dataclass(frozen=True)
class WorldStep:
    """One world's part of a :func:`story_safe_step`: the ``scale`` of the optimiser's update it
    kept (1: all; ``2^-k`` after ``k`` halvings; 0: none), whether its story is the one before
    the step (``story_kept``), and the two stories (each ball's event sequence)."""

    scale: float
    story_kept: bool
    before: tuple
    after: tuple


def _story(scene: Scene, t_end: float, detection: dict) -> tuple:
    return Story(scene.balls, detect_story(scene, t_end, **detection), t_end).story


def story_safe_step(optimizer: torch.optim.Optimizer, worlds: Scene | Sequence[Scene],
                    t_end: float | Sequence[float], *, max_halvings: int = 6, on_change: str = "halve",
                    **detection: float | int | str) -> list[WorldStep]:
    """``optimizer.step()`` that keeps every world's contact story (see the module docstring);
    call it where ``optimizer.step()`` would be, after ``backward()``. ``t_end``: each world's
    horizon (one for all, or one per world); ``detection``: :func:`~torchhoi.sim.detect_story`'s
    options. Returns one :class:`WorldStep` per world."""
    if on_change not in ("halve", "report"):
        raise ValueError(f"on_change must be 'halve' or 'report', got {on_change!r}")
    if int(max_halvings) != max_halvings or max_halvings < 0:
        raise ValueError(f"max_halvings must be an integer >= 0, got {max_halvings!r}")
    worlds = [worlds] if isinstance(worlds, Scene) else list(worlds)
    ends = [float(t_end)] * len(worlds) if isinstance(t_end, (int, float)) else [float(t) for t in t_end]
    if len(ends) != len(worlds):
        raise ValueError(f"{len(worlds)} worlds but {len(ends)} horizons")
    stepped = [p for group in optimizer.param_groups for p in group["params"] if p.grad is not None]
    owner: dict[int, int] = {}
    for w, scene in enumerate(worlds):
        for name, p in scene.named_parameters():
            if id(p) in owner and owner[id(p)] != w and p.grad is not None:
                raise ValueError(f"parameter {name!r} is shared by worlds {owner[id(p)]} and {w}: a story-safe "
                                 "step halves each world's own update (step shared parameters yourself)")
            owner.setdefault(id(p), w)
    before = [_story(scene, end, detection) for scene, end in zip(worlds, ends)]
    old = [p.detach().clone() for p in stepped]
    optimizer.step()
    new = [p.detach().clone() for p in stepped]
    out = []
    for w, (scene, end) in enumerate(zip(worlds, ends)):
        own = [(p, a, b) for p, a, b in zip(stepped, old, new) if owner.get(id(p)) == w]
        after = _story(scene, end, detection)
        scale = 1.0
        if after != before[w] and on_change == "halve":
            for k in range(1, max_halvings + 2):
                scale = 0.5 ** k if k <= max_halvings else 0.0  # the last try: no step at all
                with torch.no_grad():
                    for p, a, b in own:
                        p.copy_(a + scale * (b - a))
                after = _story(scene, end, detection) if scale else before[w]
                if after == before[w]:
                    break
        out.append(WorldStep(scale, after == before[w], before[w], after))
    return out
