"""Edits that stay human: :class:`WithinData` keeps a character's joints inside the shipped
motion capture's ranges while the other constraints are satisfied.

:func:`~torchhoi.motion.naturalness` scores a motion by each joint's angle from the rest pose,
angular speed and angular acceleration (:func:`~torchhoi.motion.naturalness.rotation_statistics`
of its rotation relative to its parent), the 99th percentile of each over the frames over the
data's range for that joint (:data:`~torchhoi.motion.JOINT_RANGES`). This constraint is that
ratio, per (joint, quantity)::

    C_jq(u) = Q_0.99( q_j(t_1), ..., q_j(t_T) ) / range_jq - limit  <=  0

on the same samples (the motion's time range at ``fps``). The percentile is linear
interpolation between two order statistics, ``(1 - f) q(t_a) + f q(t_b)`` with ``t_a``, ``t_b``
the samples of rank ``floor(p)`` and ``floor(p) + 1``, ``p = 0.99 (T - 1)``, ``f = p - floor(p)``
(:func:`torch.quantile`'s ``linear``), so its derivative (where no two samples swap rank) is that
of two samples: each a function of the joint's own rotation DOFs at one, two or three
consecutive samples. The rows are that derivative by :func:`torch.func.jacfwd` of the one
definition, chained to the controls by the motion's DOF Jacobians
(:func:`~torchhoi.motion.jets.dof_rows`); the replay path differentiates the same residual.

The percentile is not smooth where another sample ties with a ranked one: a step that holds
the row on its boundary by the two ranked samples can raise a third, which then takes the rank,
and the row ends past its boundary by an amount linear in the step (seen in the juggling
session: at every step length). So each (joint, quantity) has ``band`` rows, the percentile as
it would read were the sample of rank ``floor(p) - k`` to take the lower rank::

    C_jq,k(u) = ( (1 - f) q(t_(a - k)) + f q(t_b) ) / range_jq - limit  <=  0,   k = 0 .. band - 1

(``k = 0`` is the percentile itself; each further row is at most it, so the constraint's value
is still naturalness' ratio): a sample that would overtake the ranked one is held by its own row.
Samples that tie from above only lower the percentile.

A row is held by the editor's active set like any inequality: inactive while the joint moves
as the data does, pulled onto its boundary when an edit (or the input itself) would leave it. An
edit that cannot keep every contact and stay within the data is refused by name.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar, Sequence

import torch
from torch import Tensor

from ..motion.jets import dof_rows
from ..motion.naturalness import JOINT_RANGES, QUANTITIES, rotation_statistics
from ..skeleton import rotation_from_slots
from .constraints import _TYPES, D, Constraint

if TYPE_CHECKING:
    from ..sim import Scene, Trajectory
    from .editor import Editor
    from ..sim.linear import LinearTrajectory

__all__ = ["WithinData", "stay_natural"]

PERCENTILE = 0.99  # naturalness' percentile over the frames


@dataclass
class WithinData(Constraint):
    """Every (joint, quantity) of ``character`` at most ``limit`` times the data's range:
    ``naturalness(motion).ratio[q][j] <= limit`` (see the module docstring). ``joints``: joint
    names (default: every joint with a parent, a data range and an editable rotation DOF);
    ``quantities``: any of ``"angle"``, ``"speed"``, ``"acceleration"``; ``fps``: the sampling
    (naturalness' default 120); ``band``: rows per (joint, quantity), the percentile and the
    samples ranked just below it (the module docstring).

    >>> WithinData("natural", character="juggler").quantities
    ['angle', 'speed', 'acceleration']
    """

    reads_orientations: ClassVar[bool] = False

    character: str = ""
    joints: list[str] = field(default_factory=list)
    quantities: list[str] = field(default_factory=lambda: list(QUANTITIES))
    limit: float = 1.0
    fps: float = 120.0
    band: int = 8
    inequality: ClassVar[bool] = True

    def __post_init__(self) -> None:
        if not self.character:
            raise ValueError("WithinData needs a character")
        self.joints = [str(j) for j in self.joints]
        self.quantities = [str(q) for q in self.quantities]
        bad = [q for q in self.quantities if q not in QUANTITIES]
        if bad or not self.quantities:
            raise ValueError(f"quantities must be some of {', '.join(QUANTITIES)}, got {self.quantities}")
        self.limit, self.fps = float(self.limit), float(self.fps)
        if not (math.isfinite(self.limit) and self.limit > 0):
            raise ValueError(f"limit must be a positive number, got {self.limit!r}")
        if not (math.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"fps must be a positive number, got {self.fps!r}")
        if isinstance(self.band, bool) or not isinstance(self.band, int) or self.band < 1:
            raise ValueError(f"band must be a whole number of rows >= 1, got {self.band!r}")

    def times_read(self) -> list[float]:
        """None: it reads the character's motion over its own time range, not the simulation."""
        return []

    # ------------------------------------------------------------------ what is constrained
    def pairs(self, scene: Scene) -> list[tuple[int, str, float]]:
        """The ``(joint index, quantity, data range)`` constrained, in order (each has
        :attr:`band` consecutive rows)."""
        if self.character not in scene.characters:
            raise KeyError(f"no character {self.character!r}; characters: {', '.join(scene.characters)}")
        skeleton = scene.characters[self.character].skeleton
        names = skeleton.joint_names
        parents = skeleton.parents.tolist()
        index, _ = skeleton.rotation_slots()
        editable = torch.cat([skeleton.editable, torch.zeros(1, dtype=torch.bool)])
        if self.joints:
            unknown = [j for j in self.joints if j not in names]
            if unknown:
                raise KeyError(f"{self.character!r} has no joints {unknown}")
            chosen = [names.index(j) for j in self.joints]
            rootless = [names[j] for j in chosen if parents[j] < 0]
            if rootless:
                raise ValueError(f"joints {rootless} have no parent: the data ranges are relative rotations")
        else:
            chosen = [j for j in range(len(names)) if parents[j] >= 0 and names[j] in JOINT_RANGES
                      and bool(editable[index[j]].any())]
        out = []
        for j in chosen:
            ranges = JOINT_RANGES.get(names[j], {})
            for q in self.quantities:
                r = ranges.get(q, 0.0)
                if r > 1e-6:
                    out.append((j, q, r))
                elif self.joints:
                    raise ValueError(f"the data has no {q} range for joint {names[j]!r}")
        return out

    def _percentiles(self, motion, pairs) -> tuple[Tensor, Tensor, Tensor, list[tuple[Tensor, Tensor, float]]]:
        """The sample times, the motion's DOFs there, the rows' values over their ranges
        ``(pairs * band,)`` (differentiable in the motion; each pair's first is its percentile)
        and each row's two samples ``(a, b, f)``."""
        joints = sorted({j for j, _, _ in pairs})
        times = motion.times(self.fps)
        h = motion(times)
        stats = rotation_statistics(motion.skeleton.local_rotations(h, joints), 1.0 / self.fps)
        values, ranked = [], []
        for j, q, r in pairs:
            v = stats[q][:, joints.index(j)]
            below, b, f = _ranked(v.detach(), self.band)
            values.append(((1 - f) * v[below] + f * v[b]) / r)
            ranked += [(below[k], b, f) for k in range(self.band)]
        return times, h, (torch.cat(values) if values else times[:0]), ranked

    # ------------------------------------------------------------------ residual (replay path)
    def residual(self, traj: Trajectory, scene: Scene) -> Tensor:
        """``C (pairs * band,)``: each (joint, quantity)'s percentile over its range, minus
        ``limit``, and its band's rows (the module docstring)."""
        return self._percentiles(scene.characters[self.character], self.pairs(scene))[2] - self.limit

    # ------------------------------------------------------------------ rows (closed-form path)
    def linearize(self, lin: LinearTrajectory) -> tuple[Tensor, Tensor]:
        """``(C, dC/du)`` on the fast path (the motion alone: the story is not read)."""
        scene = lin.scene
        pairs = self.pairs(scene)
        k = len(pairs) * self.band
        if lin.recording:  # (the pass that collects kinematics requests: none here)
            return torch.zeros(k, dtype=D), torch.zeros(k, lin.n_u, dtype=D)
        motion = scene.characters[self.character]
        skeleton = motion.skeleton
        dt = 1.0 / self.fps
        times, h, values, ranked = self._percentiles(motion, pairs)
        C = values.to(D) - self.limit
        if not k:
            return C, torch.zeros(0, lin.n_u, dtype=D)
        h = h.to(D)
        T = times.numel()
        # the samples the rows read, each once: per pair its band's lower samples and the upper one
        # they share, (sample, quantity, joint); a row is (1 - f) d(lower) + f d(upper)
        n_pairs, width = len(pairs), self.band + 1
        sample, kind, joint, weights = [], [], [], []
        for p, (j, q, r) in enumerate(pairs):
            rows_of_pair = ranked[p * self.band:(p + 1) * self.band]
            upper, f = rows_of_pair[0][1], rows_of_pair[0][2]
            sample += [int(a) for a, _, _ in rows_of_pair] + [int(upper)]
            kind += [QUANTITIES.index(q)] * width
            joint += [j] * width
            weights.append(((1 - f) / r, f / r))
        row = torch.arange(k)
        pair, rank = row // self.band, row % self.band
        combine = torch.zeros(k, n_pairs * width, dtype=D)
        w_lower, w_upper = torch.tensor(weights, dtype=D).unbind(-1)
        combine[row, pair * width + rank] = w_lower[pair]
        combine[row, pair * width + self.band] = w_upper[pair]
        # the quantity at each sample as a function of the joint's slot angles at three
        # consecutive samples (clamped at the end: a quantity that needs fewer ignores the rest)
        index, entries = skeleton.rotation_slots(joint)  # (M, S), (M, S, 9)
        steps = torch.tensor(sample)[:, None] + torch.arange(3)
        window = steps.clamp(max=T - 1)  # (M, 3)
        hp = torch.cat([h, torch.zeros(T, 1, dtype=D)], -1)
        angles = hp[window[:, :, None], index[:, None, :]]  # (M, 3, S)

        def quantities(a: Tensor, e: Tensor) -> Tensor:
            R = rotation_from_slots(a, e)[0][:, None]  # (3, 1, 3, 3)
            s = rotation_statistics(R, dt)
            return torch.stack([s[name][0, 0] for name in QUANTITIES])

        grad = torch.func.vmap(torch.func.jacfwd(quantities))(angles, entries)  # (M, 3 quantities, 3, S)
        M = len(sample)
        g = torch.nan_to_num(grad[torch.arange(M), torch.tensor(kind)])  # (M, 3 samples, S) (a joint at rest: no direction)
        n_dofs = h.shape[-1]
        w = torch.zeros(M, 3, n_dofs + 1, dtype=D)
        w.scatter_add_(2, index[:, None, :].expand(M, 3, -1), g)  # slot -> DOF (the pad slot last)
        per_sample = dof_rows(motion, times[window.reshape(-1)], w[..., :n_dofs].reshape(M * 3, n_dofs),
                              torch.arange(M).repeat_interleave(3), M, lin.columns, lin.n_u,
                              prefix=f"characters.{self.character}.")
        rows = combine @ per_sample
        return C, rows


def stay_natural(editor: Editor, *, limit: float = 0.999, quantities: Sequence[str] = QUANTITIES) -> list[str]:
    """Add a :class:`WithinData` (named ``natural_<character>``) for every character of the
    editor's scene that has joints with data ranges; returns the names added. The edits that
    follow keep every such joint's angle, speed and acceleration within ``limit`` times the data's
    (an input already outside is pulled in by the next step); the default holds them 0.1% inside,
    so that a row held on its boundary to the editor's tolerances reads at most 1 in
    :func:`~torchhoi.motion.naturalness`.

    >>> import torchhoi
    >>> from torchhoi.edit import Editor
    >>> editor = Editor(torchhoi.scenes.SCENES["baseball"].build())
    >>> stay_natural(editor)          # (the batter's joints are locked in this scene)
    ['natural_pitcher']
    """
    added = []
    for name in editor.scene.characters:
        c = WithinData(f"natural_{name}", character=name, quantities=list(quantities), limit=limit)
        if c.pairs(editor.scene):
            added.append(editor.add(c))
    return added


def _ranked(v: Tensor, band: int = 1) -> tuple[Tensor, Tensor, float]:
    """The samples of ranks ``floor(p) - k`` (``k = 0 .. band - 1``, clamped at rank 0), the
    sample of rank ``floor(p) + 1`` (``p = 0.99 (T - 1)``) of ``v`` and its weight ``f``:
    ``(1 - f) v[a_0] + f v[b]`` is ``torch.quantile(v, 0.99)``."""
    T = v.shape[0]
    p = PERCENTILE * (T - 1)
    lo = int(math.floor(p))
    order = torch.argsort(v)
    below = order[(lo - torch.arange(band, device=order.device)).clamp(min=0)]
    return below, order[min(lo + 1, T - 1)], p - lo


_TYPES["WithinData"] = WithinData  # sessions store it by name (constraints.from_spec)
