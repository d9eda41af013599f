"""Batched worlds: one scene simulated for ``B`` worlds that differ in any of its parameters, each
world on its own detected story, values and gradients equal to simulating each world alone.

A *world* is the scene with some of its parameters (or buffers) replaced: ``worlds`` maps their
names (as :meth:`~torch.nn.Module.named_parameters` spells them, e.g.
``"grasps.throw.release_time"``, ``"balls.ball.velocity"``, ``"characters.arm.control"``) to
tensors of shape ``(B, *shape)``; the others are shared. :func:`simulate_batch`

1. finds every world's story without a Python loop over worlds: a story detected for one world
   is followed in all the others at once (:func:`~torchhoi.sim.detect.worlds.follow_story`: the
   replay's Newton steps to each world's roots, then the story check on every world's flights);
   the first world it does not hold for is detected on its own (the exact detection
   :func:`~torchhoi.sim.simulate` uses) and its story followed in the rest, until every world has
   its story. Detections per batch ~ the number of distinct stories.
2. replays each story's worlds in one ``torch.func.vmap`` over their parameter values and event
   times, calling ``readout(trajectory)`` per world, and returns the readouts in world order:
   differentiable (``backward()``, ``torch.autograd.grad``) in the ``worlds`` tensors and in the
   scene's shared parameters.

``readout`` must return a tensor (or a tuple, list or dict of them) of the same shape for every
world; it sees a :class:`~torchhoi.sim.Trajectory` whose events and states are that world's
(read ``trajectory.events``' tensors, not the detected records' float times, which are the
story's first world's).

Stories are found in float64 on the CPU whatever the scene's dtype and device (float64 copies of
its tensors and the worlds'); the replays, values and gradients are in the scene's dtype, on its
device (a float32 scene takes float32 world tensors).
"""
from __future__ import annotations

import difflib
import weakref
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numpy as np
import torch
from torch import Tensor
from torch.utils import _pytree
from tqdm import tqdm

from .._functional import call_with, current_tensors, float64_copies
from .detect import DetectedEvent, detect_events
from .detect.detector import _SLACK, check_scene
from .detect.worlds import follow_story
from .scene import Scene
from .simulate import _identities, replay
from .trajectory import Story, Trajectory

__all__ = ["WorldBatch", "simulate_batch"]

_KNOWN_TRIES = 4  # stories found so far that a new chunk of worlds tries before detecting its own

#: each scene's last batch's stories (with what they were found for), tried first by the next
#: call on the same scene
_LAST_STORIES: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


@dataclass(frozen=True)
class WorldBatch:
    """What :func:`simulate_batch` returns: ``values``, the readouts stacked over worlds (leading
    dimension ``B``, in world order); ``story_of`` ``(B,)``, each world's index into ``stories``
    (one :class:`~torchhoi.sim.Story` per distinct story, with its first world's times);
    ``times``, each world's event times (a ``(E,)`` array per world); ``detections``, how many
    worlds were detected on their own (the rest followed a story found for another)."""

    values: Any
    story_of: Tensor
    stories: list[Story]
    times: list[np.ndarray]
    detections: int

    def detected(self, world: int) -> list[DetectedEvent]:
        """World ``world``'s events, at its own times."""
        story = self.stories[int(self.story_of[world])].detected
        return sorted((e.at(float(t)) for e, t in zip(story, self.times[world])), key=lambda e: e.time)

    @property
    def distinct_stories(self) -> int:
        """How many different stories the worlds tell."""
        return len(self.stories)


def _check_worlds(scene, worlds: Mapping[str, Tensor]) -> int:
    if not isinstance(worlds, Mapping) or not worlds:
        raise ValueError("worlds must map parameter names to (B, ...) tensors, e.g. "
                         "{'grasps.throw.release_time': torch.tensor([0.4, 0.5])}")
    known = current_tensors(scene)
    sizes = set()
    for name, value in worlds.items():
        if name not in known:
            close = difflib.get_close_matches(name, list(known), n=3)
            raise KeyError(f"the scene has no parameter or buffer {name!r}" + (f"; did you mean {close}?" if close else ""))
        if not isinstance(value, Tensor) or value.shape[1:] != known[name].shape or value.dim() < 1:
            raise ValueError(f"worlds[{name!r}] must have shape (B, {', '.join(map(str, known[name].shape))}), "
                             f"got {tuple(getattr(value, 'shape', ()))}")
        if value.dtype != known[name].dtype:
            raise ValueError(f"worlds[{name!r}] is {value.dtype}, the scene's {name} {known[name].dtype}")
        finite = torch.isfinite(value.detach()).reshape(value.shape[0], -1).all(-1)
        if not bool(finite.all()):
            raise ValueError(f"worlds[{name!r}] is not finite in world {int(torch.nonzero(~finite)[0])}")
        if name.endswith(".restitution"):
            bad = (value.detach() < -_SLACK) | (value.detach() > 1 + _SLACK)
            if bool(bad.any()):
                w = int(torch.nonzero(bad)[0])
                raise ValueError(f"worlds[{name!r}] must be in [0, 1], got {float(value[w])} in world {w}")
        sizes.add(value.shape[0])
    if len(sizes) != 1 or 0 in sizes:
        raise ValueError(f"every worlds tensor needs the same number of worlds B >= 1, got {sorted(sizes)}")
    return sizes.pop()


def simulate_batch(scene: Scene, worlds: Mapping[str, Tensor], readout: Callable[[Trajectory], Any], t_end: float | None = None,
                   *, grid_dt: float = 1 / 240, rest_speed: float = 0.02, max_events: int = 10_000,
                   chunk: int = 256, progress: bool = False) -> WorldBatch:
    """``readout`` of every world's trajectory (see the module docstring); options as
    :func:`~torchhoi.sim.simulate`'s (closed-form flights: balls with air forces are detected
    per world; every world's story is found for that world). Stories are found ``chunk`` worlds
    at a time (each chunk first tries the stories found so far), with a tqdm bar if ``progress``.

    >>> import torch, torchhoi
    >>> scene = torchhoi.Scene()
    >>> _ = scene.add_ball("ball", torchhoi.Ball([0.0, 1.0, 0.0], [0.5, 0.0, 0.0]))
    >>> _ = scene.add_plane("ground", torchhoi.Plane())
    >>> start = torch.tensor([[0.0, 2.0, 0.0], [0.0, 1.8, 0.0], [0.0, 1.0, 0.0]], dtype=torch.float64,
    ...                      requires_grad=True)                      # three worlds' starting positions
    >>> out = simulate_batch(scene, {"balls.ball.position": start},
    ...                      lambda trajectory: trajectory.state("ball", torch.tensor(0.5)).position[1], 0.5)
    >>> [round(v, 4) for v in out.values.tolist()], out.distinct_stories, out.story_of.tolist()
    ([0.7737, 0.5737, 0.2159], 2, [0, 0, 1])
    >>> out.values.sum().backward()        # the third world bounced at 0.44 s: its height after it
    >>> [round(v, 4) for v in start.grad[:, 1].tolist()]
    [1.0, 1.0, -0.5709]
    """
    B = _check_worlds(scene, worlds)
    if int(chunk) != chunk or chunk < 1:
        raise ValueError(f"chunk must be a positive integer, got {chunk!r}")
    t_end = scene.end_time if t_end is None else float(t_end)
    check_scene(scene, t_end)
    shadow = float64_copies(scene)  # stories are found in float64 on the CPU (as simulate's)
    detached = {k: v.detach() if shadow is None else v.detach().to("cpu", torch.float64) for k, v in worlds.items()}
    exact = any(b.has_air_forces for b in scene.balls.values())  # as simulate's detection
    story_of = np.full(B, -1)
    # the stories the scene's last batch told are tried first (a training loop's next step tells
    # them again): only candidates, each world is checked on its own
    key = (t_end, grid_dt, rest_speed, max_events, scene.start_time, scene.structure(), _identities(scene))
    remembered = _LAST_STORIES.get(scene)
    stories: list[list[DetectedEvent]] = list(remembered[1]) if remembered is not None and remembered[0] == key else []
    detections = 0
    world_times: list[np.ndarray | None] = [None] * B

    def follow(index: int, pending: np.ndarray) -> np.ndarray:
        """Give the worlds ``pending`` that tell story ``index`` its times; the others."""
        ok, times = follow_story(scene, stories[index], {k: v[pending] for k, v in detached.items()}, t_end,
                                 grid_dt=grid_dt, rest_speed=rest_speed)
        for w, T in zip(pending[ok].tolist(), times[ok]):
            world_times[w] = T
        story_of[pending[ok]] = index
        return pending[~ok]

    def find() -> None:
        bar = tqdm(total=B, unit="world", disable=not progress, desc="worlds")
        for start in range(0, B, chunk):
            pending = np.arange(start, min(start + chunk, B))
            counts = np.bincount(story_of[story_of >= 0], minlength=len(stories))
            for index in np.argsort(-counts, kind="stable")[:_KNOWN_TRIES]:  # the stories found so far, most told first
                if pending.size:
                    pending = follow(int(index), pending)
            while pending.size:  # the first world no story holds for: detected on its own, its story followed in the rest
                first = int(pending[0])
                own = {k: v[first] for k, v in detached.items()}
                story = call_with(scene, own, lambda: detect_events(scene, t_end, grid_dt=grid_dt, rest_speed=rest_speed,
                                                                    max_events=max_events, exact=exact))
                nonlocal detections
                detections += 1
                stories.append(story)
                world_times[first] = np.array([e.time for e in story])
                story_of[first] = len(stories) - 1
                pending = follow(len(stories) - 1, pending[1:]) if pending.size > 1 else pending[1:]
            bar.update(min(start + chunk, B) - start)
        bar.close()

    if shadow is None:
        find()
    else:
        call_with(scene, shadow, find)
    told = np.bincount(story_of, minlength=len(stories))
    used = np.flatnonzero(told)  # the stories some world tells (a remembered one may be told by none)
    remap = np.full(len(stories), -1)
    remap[used] = np.arange(used.size)
    stories, story_of = [stories[i] for i in used], remap[story_of]
    _LAST_STORIES[scene] = (key, [stories[i] for i in np.argsort(-told[used], kind="stable")[:_KNOWN_TRIES]])
    groups = [np.flatnonzero(story_of == s) for s in range(len(stories))]
    outputs, spec = [], None
    like = scene.gravity  # the replays run in the scene's dtype, on its device
    for story, members in zip(stories, groups):
        index = torch.as_tensor(members, device=like.device)
        values = tuple(worlds[k][index] for k in worlds)
        T = torch.tensor(np.stack([world_times[w] for w in members]), dtype=like.dtype, device=like.device)
        names = list(worlds)

        def one(vals: tuple, t: Tensor, story=story):
            return call_with(scene, dict(zip(names, vals)), lambda: readout(replay(scene, story, t_end, times=t)))

        leaves, tree = _pytree.tree_flatten(torch.func.vmap(one)(values, T))
        if spec is None:
            spec = (tree, [leaf.shape[1:] for leaf in leaves])
        elif tree != spec[0] or [leaf.shape[1:] for leaf in leaves] != spec[1]:
            raise ValueError("readout returned different structures or shapes for worlds with different stories "
                             f"({spec[1]} and {[leaf.shape[1:] for leaf in leaves]}): return one shape for every world")
        outputs.append(leaves)
    order = torch.as_tensor(np.argsort(np.concatenate(groups), kind="stable"), device=like.device)
    stacked = [torch.cat([o[i] for o in outputs])[order] for i in range(len(outputs[0]))]
    # detections that found the same story (a world that missed another's by a tie) are one story
    distinct: dict[tuple, int] = {}
    same = [distinct.setdefault(tuple((e.kind, e.ball, e.other, e.rest_on, e.other_rest_on) for e in s), len(distinct))
            for s in stories]
    records = [Story(scene.balls, stories[same.index(k)], t_end) for k in range(len(distinct))]
    return WorldBatch(_pytree.tree_unflatten(stacked, spec[0]), torch.as_tensor(np.array(same)[story_of]), records,
                      world_times, detections)


