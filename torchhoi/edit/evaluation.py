"""The editor's evaluations: the trajectory, constraints' values and rows at a point ``u``, by the
closed-form path (:mod:`torchhoi.sim.linear`, story tracking) or ``jacrev`` through the replay,
and the caches that let a step's trial point serve the next step (and a viewer) without
evaluating again; ``check_rows`` compares the two paths at run time."""
from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from .._functional import call_with, float64_copies, floats_in_float64
from ..motion.linearized import linearized_kinematics
from ..sim import detect_events, replay, simulate
from ..sim.detect import track_events
from ..sim.trajectory import Story, Trajectory
from .constraints import Constraint
from .report import EditError


class _FastEntry(NamedTuple):
    """A closed-form evaluation kept for reuse: at ``u`` in ``key`` (context, structure and
    horizon, constraint names) with ``targets``; ``result`` = ``(J, C, sizes, story)``; the
    evaluated ``lin`` (to re-run the constraints on it, and its events' first-order time shifts
    to predict the story at a nearby point)."""

    u: Tensor
    key: tuple
    targets: tuple
    result: tuple
    lin: object


class Rows(NamedTuple):
    """The constraints' residuals ``C`` ``(m,)`` and rows ``J = dC/du`` ``(m, n_u)`` at a point, the
    number of rows of each constraint (``sizes``, in the editor's order), the ``story`` they were
    taken on, and whether the closed-form path took them (``closed_form``; else ``jacrev``
    through the replay, and ``story`` is the replay's trajectory: its balls' orientations are
    integrated only where a constraint reads them, :attr:`Constraint.reads_orientations`)."""

    J: Tensor
    C: Tensor
    sizes: list
    story: Story
    closed_form: bool


class _Evaluation:
    """The evaluation half of :class:`~torchhoi.edit.Editor` (a mixin: it reads the editor's
    ``scene``, ``t_end``, options and caches)."""

    def rows(self, u: Tensor | None = None) -> Rows:
        """Every constraint's residuals and rows at ``u`` (default: the scene's parameters now): the
        linearisation a step solves with, for a script that wants it (a learned prior's
        training loss on constraint residuals, a custom solver)."""
        u = self.scene.flatten() if u is None else torch.as_tensor(u, dtype=torch.float64)
        J, C, sizes, story = self._rows(u, list(self.constraints.values()))
        return Rows(J, C, list(sizes), story, not isinstance(story, Trajectory))

    def values(self, u: Tensor | None = None, *, missing_ok: bool = False) -> Tensor:
        """Every constraint's residuals at ``u`` (default: now), flat, in the editor's order; with
        ``missing_ok`` a constraint whose event left the story reads NaN instead of raising."""
        u = self.scene.flatten() if u is None else torch.as_tensor(u, dtype=torch.float64)
        return self._evaluate(u, list(self.constraints.values()), missing_ok=missing_ok)[1]

    def trajectory(self):
        """The scene's trajectory now (:class:`~torchhoi.sim.Trajectory`). The story that the last
        step found at the current parameters is replayed (no detection: a viewer's refresh after
        a drag costs one replay); otherwise the scene is simulated."""
        u = self.scene.flatten()
        detected = self._story_now(u)
        if detected is None:
            traj = simulate(self.scene, self.t_end, **self.simulate_options)
            self._remember(u, traj.detected)
            return traj
        return replay(self.scene, detected, self.t_end, flight=self.simulate_options.get("flight", "auto"))

    def _here(self) -> tuple:
        """What a kept evaluation is keyed by besides ``u``: the values detection depends on
        (:meth:`_context`) and the scene's structure with the horizon."""
        return self._context(), (self.scene.structure(), self.t_end)

    @staticmethod
    def _same_here(key: tuple, here: tuple) -> bool:
        """Whether ``key`` (its first two entries) was made :meth:`_here` as it is now."""
        return key[1] == here[1] and torch.equal(key[0], here[0])

    def _remember(self, u: Tensor, detected) -> None:
        """Keep the events detected at ``u`` (the last few), for the replays that follow."""
        self._recent = ([((u.detach().clone(), *self._here()), detected)] + getattr(self, "_recent", []))[:4]

    def story(self) -> Story:
        """The contact story now (:class:`~torchhoi.sim.Story`: the detected events in time order),
        as the last step found it at the current parameters, else simulated."""
        detected = self._story_now(self.scene.flatten())
        return Story(self.scene.balls, detected, self.t_end) if detected is not None else self.trajectory()

    def ball_paths(self, times) -> dict[str, Tensor]:
        """Every ball's positions ``(T, 3)`` now at ``times`` ``(T,)``, detached (a display's samples):
        from the closed-form evaluation that the last step made at the current parameters where
        there is one (no replay, no detection), else from :meth:`trajectory`."""
        times = torch.as_tensor(times, dtype=torch.float64).reshape(-1)
        u, here = self.scene.flatten(), self._here()
        entry = self._entry_now(u, here)
        with torch.no_grad():
            if entry is not None:  # (a scene not in float64: the closed form was made on float64 copies)
                return self._on_view(u, lambda: entry.lin.positions(times))
            shown = getattr(self, "_shown", None)  # (here, u, trajectory): the last one made for a display
            if shown is None or not torch.equal(shown[1], u) or not self._same_here(shown[0], here):
                shown = self._shown = (here, u, self.trajectory())
            return {b: s.position for b, s in shown[2].states(times, detached=True).items()}

    def _entry_now(self, u: Tensor, here: tuple | None = None):
        """The closed-form evaluation kept at ``u`` in the current context, if any."""
        here = self._here() if here is None else here
        return next((e for e in self._fast_cache if torch.equal(e.u, u) and self._same_here(e.key, here)), None)

    def _story_now(self, u: Tensor):
        """The events detected at ``u`` in the current context by either path, if kept, in time
        order (a tracked story keeps each ball's order; independent balls' events may have
        passed each other)."""
        entry = self._entry_now(u)
        if entry is not None:
            return sorted(entry.result[3].detected, key=lambda e: e.time)
        return self._cached_events(u)

    def _evaluate(self, u: Tensor, constraints: list[Constraint], split: bool = False, missing_ok: bool = False,
                  same_as: tuple | None = None, detached: bool = False):
        """Simulate at ``u`` and evaluate ``constraints`` (with ``missing_ok``, a constraint whose
        event is gone from the story evaluates to NaN instead of raising: that trial is refused).
        ``same_as=(story, tail)``: on the closed-form path, a story that differs from it is
        returned without values (``None``): a refused trial needs no rows. ``detached``: the
        replay builds no graph (a step's trial needs values only: ~5% of a ``jacrev`` step)."""
        fast = self._fast_rows(u, constraints, missing_ok, same_as=same_as)
        if fast is not None:
            J, flat, sizes, story = fast
            if flat is None:
                return story, None
            return story, (self._split(flat, constraints, sizes) if split else flat)
        params = self._at(u)

        def value(c: Constraint, traj) -> Tensor:
            try:
                return c.residual(traj, self.scene).reshape(-1)
            except LookupError:
                if not missing_ok:
                    raise
                return torch.full((1,), math.nan, dtype=torch.float64)

        def run():
            traj = simulate(self.scene, self.t_end, **self.simulate_options,
                            orientations=self._orientations_read(constraints))
            with traj.reading(self._reads(constraints, traj, missing_ok)):
                return traj, [value(c, traj) for c in constraints]

        with torch.set_grad_enabled(torch.is_grad_enabled() and not detached):
            traj, values = call_with(self.scene, params, run)
        self._remember(u, traj.detected)
        flat = torch.cat(values) if values else torch.zeros(0, dtype=torch.float64)
        if split:
            return traj, self._split(flat, constraints, [v.numel() for v in values])
        return traj, flat

    def _rows(self, u: Tensor, constraints: list[Constraint]):
        """Residuals ``C``, rows ``J = dC/du`` (one jacrev; by autograd, a backward per row, where
        a ball flies by the ODE), sizes per constraint, the trajectory."""
        fast = self._fast_rows(u, constraints)
        if fast is not None:
            if self.check_rows:
                self._check_rows(u, constraints, fast)
            return fast
        box = {}

        # The events at u were usually just detected (the previous step's trial ends where this
        # step starts): then only the differentiable replay runs under jacrev, no detection.
        detected = self._cached_events(u)

        def f(x: Tensor):
            traj, values = call_with(self.scene, self._at(x), lambda: self._run(constraints, detected))
            box["signature"] = traj
            box["sizes"] = [v.numel() for v in values]
            flat = torch.cat(values) if values else x[:0]
            return flat, flat.detach()

        if self.simulate_options.get("flight", "auto") == "ode" or any(b.has_air_forces for b in self.scene.balls.values()):
            J, C = self._autograd_rows(f, u)  # (torchdiffeq's solvers: not for torch.func)
            return J, C, box["sizes"], box["signature"]
        # no graph outside jacrev (nothing differentiates the rows), and the kinematics as their
        # first-order expansion by the jets inside it (motion.linearized: one product in the
        # graph instead of the chain kernel, whose backward ran once per row)
        with torch.no_grad(), linearized_kinematics():
            J, C = torch.func.jacrev(f, has_aux=True)(u)
        return J, C, box["sizes"], box["signature"]

    @staticmethod
    def _autograd_rows(f, u: Tensor) -> tuple[Tensor, Tensor]:
        """``(df/du, f(u))`` by autograd, one backward per row: for flights by the ODE, whose
        solver (torchdiffeq's old-style autograd Functions) ``torch.func`` cannot transform."""
        x = u.detach().clone().requires_grad_(True)
        with torch.enable_grad():
            flat, C = f(x)
        rows = [torch.autograd.grad(flat[i], x, retain_graph=i + 1 < flat.numel(), allow_unused=True)[0]
                for i in range(flat.numel())]
        J = torch.stack([torch.zeros_like(u) if r is None else r for r in rows]) if rows else u.new_zeros(0, u.numel())
        return J.detach(), C

    def _check_rows(self, u: Tensor, constraints: list[Constraint], fast, rtol: float = 1e-6) -> None:
        """Raise :class:`EditError` where the closed-form rows ``fast`` differ from ``jacrev``
        through the replay of their story by more than ``rtol`` of the rows' largest entry."""
        J, C, sizes, story = fast
        detected = list(story.detected)

        def f(x: Tensor):
            _, values = call_with(self.scene, self._at(x), lambda: self._run(constraints, detected))
            flat = torch.cat(values) if values else x[:0]
            return flat, flat.detach()

        J_ref, C_ref = torch.func.jacrev(f, has_aux=True)(u)
        J_ref = J_ref.detach()  # (a scene's non-control parameters that require grad leave it attached)
        scale = max(float(J_ref.abs().max()), 1e-300) if J_ref.numel() else 1.0
        bad, offset = [], 0
        for c, k in zip(constraints, sizes):
            rows = slice(offset, offset + k)
            offset += k
            diff = float((J[rows] - J_ref[rows]).abs().max()) / scale if k else 0.0
            miss = float((C[rows] - C_ref[rows]).abs().max()) if k else 0.0
            if not (diff <= rtol and miss <= 1e-9):
                bad.append(f"{c.name} (rows {diff:.2e} of the largest, values {miss:.2e})")
        if bad:
            raise EditError("closed-form rows differ from jacrev through the replay: " + ", ".join(bad)
                            + "; nothing was changed")

    def _fast_rows(self, u: Tensor, constraints: list[Constraint], missing_ok: bool = False,
                   same_as: tuple | None = None):
        """``(J, C, sizes, story)`` by the closed-form path, or None where it does not apply
        (``fast=False``, or an unsupported scene or constraint with ``fast=None``). Results are
        kept for the last few ``u`` (a step's trial point is the next step's start). With
        ``same_as=(story, tail)``, a detected story that is not that one (``Story.same_story``)
        comes back alone, ``(None, None, None, story)``, before any rows are taken."""
        if self.fast is False or self.simulate_options.get("flight", "auto") != "auto":
            return None
        from ..sim.linear import Unsupported, check_balls, linearize, rows_on
        try:  # (before any detection: an ODE flight's exact search would be thrown away)
            check_balls(self.scene)
        except Unsupported:
            if self.fast:
                raise
            return None
        targets = tuple(tuple(getattr(c, "target", ())) for c in constraints)
        key = (*self._here(), tuple(c.name for c in constraints))
        for entry in self._fast_cache:
            if torch.equal(entry.u, u) and entry.key[2] == key[2] and self._same_here(entry.key, key):
                if entry.targets == targets:
                    return entry.result
                if not torch.isnan(entry.result[1]).any():  # a drag moved targets: same trajectory, new C
                    J, C, sizes, story = entry.result
                    shifted = self._shifted(C, sizes, constraints, entry.targets, targets)
                    if shifted is None:
                        with torch.inference_mode():
                            values = [r[0] for r in self._on_view(u, lambda: rows_on(entry.lin, constraints))]
                        shifted = torch.cat(values)
                    moved = entry._replace(targets=targets, result=(J, shifted, sizes, story))
                    self._fast_cache = [moved] + [e for e in self._fast_cache if e is not entry]
                    return moved.result
        options = {k: v for k, v in self.simulate_options.items() if k in ("rest_speed",)}
        # The story at u is usually the one at the last point evaluated (the step's start):
        # predicted by that point's event-time Jacobian, refined and verified (track_events);
        # detected afresh when it may have changed.
        previous = next((e for e in self._fast_cache if self._same_here(e.key, key)), None)

        def run():
            detected = None
            if previous is not None and previous.result[3].detected:
                shift = previous.lin.time_shifts(u - previous.u)
                predicted = [e.at(e.time + d) for e, d in zip(previous.result[3].detected, shift)]
                # one refinement: linearize() below moves every event to its root by a Newton step
                # on exact kinematics (and passes again if that step was not negligible)
                detected = track_events(self.scene, self.t_end, predicted, grid_dt=self.track_grid_dt,
                                        refinements=1, **options)
            if detected is None:
                detected = detect_events(self.scene, self.t_end, grid_dt=self.fast_grid_dt, exact=False,
                                         max_events=self.simulate_options.get("max_events", 10_000), **options)
            if same_as is not None:
                found = Story(self.scene.balls, detected, self.t_end)
                if not same_as[0].same_story(found, tail=same_as[1]):
                    return found, None, None  # a refused trial: no kinematics, no rows
            lin, rows = linearize(self.scene, detected, self.t_end, constraints, missing_ok=missing_ok)
            return Story(self.scene.balls, lin.refined(), self.t_end), rows, lin

        # The closed-form path reads the scene's parameters themselves (it takes no autograd
        # transform): put u in place for the evaluation and always restore what was there. A
        # scene not in float64 is read through float64 copies with u's values instead (the
        # editor's arithmetic is float64 whatever the scene stores).
        saved = self.scene.flatten()
        shadowed = not floats_in_float64(self.scene)
        swap = not shadowed and not torch.equal(saved, u)  # a step's start point is the scene itself
        try:
            if swap:
                self._apply(u)
            # inference mode: no autograd bookkeeping (view tracking, version counters) on the
            # ~2500 small ops of this path (0.92-0.96x the step, side by side); J and C are
            # concatenated below, outside it, as ordinary tensors
            with torch.inference_mode():
                story, rows, lin = call_with(self.scene, self._at(u), run) if shadowed else run()
        except Unsupported:
            if self.fast:
                raise
            return None
        finally:
            if swap:
                self._apply(saved)
        if rows is None:
            return None, None, None, story
        n = u.numel()
        C = torch.cat([r[0] for r in rows]) if rows else torch.zeros(0, dtype=torch.float64)
        J = torch.cat([r[1].reshape(-1, n) for r in rows]) if rows else torch.zeros(0, n, dtype=torch.float64)
        result = (J, C, [r[0].numel() for r in rows], story)
        self._fast_cache = ([_FastEntry(u.detach().clone(), key, targets, result, lin)] + self._fast_cache)[:4]
        return result

    @staticmethod
    def _shifted(C: Tensor, sizes: list[int], constraints, old: tuple, new: tuple) -> Tensor | None:
        """``C`` after the targets went from ``old`` to ``new``, where every changed constraint's
        residual is its value minus its target (else None: evaluate them again)."""
        parts, offset = [], 0
        for c, k, a, b in zip(constraints, sizes, old, new):
            value = C[offset: offset + k]
            offset += k
            if a != b:
                if not c.residual_is_value_minus_target or len(a) != k or len(b) != k:
                    return None
                value = value + torch.tensor(a, dtype=C.dtype) - torch.tensor(b, dtype=C.dtype)
            parts.append(value)
        return torch.cat(parts) if parts else C

    def _cached_events(self, u: Tensor):
        """The event sequence detected at ``u`` in the same context, if one of the last few is."""
        here = self._here()
        return next((d for (v, *kept), d in getattr(self, "_recent", [])
                     if torch.equal(v, u) and self._same_here(kept, here)), None)

    def _context(self) -> Tensor:
        """The values besides u that detection depends on: frozen parameters and float buffers
        (a cached event sequence is reused only if these, the scene's structure and the horizon
        are unchanged too)."""
        names = self.scene.control_names()  # also refreshes the scene's layout cache
        cached = getattr(self, "_context_tensors", None)
        if cached is None or cached[0] is not self.scene.__dict__.get("_layout"):
            controls = set(names)
            tensors = [p for n, p in self.scene.named_parameters() if n not in controls]
            tensors += [b for _, b in self.scene.named_buffers() if b.is_floating_point()]
            cached = (self.scene.__dict__.get("_layout"), tensors)
            self._context_tensors = cached
        # tensors change in place (a parameter's copy_, a buffer's fill): their version counters
        # say whether the concatenation from last time still holds
        versions = tuple(t._version for t in cached[1])
        last = getattr(self, "_context_value", None)
        if last is not None and last[0] is cached[1] and last[1] == versions:
            return last[2]
        parts = [t.detach().reshape(-1).to(torch.float64) for t in cached[1]]
        value = torch.cat(parts) if parts else torch.zeros(0, dtype=torch.float64)
        self._context_value = (cached[1], versions, value)
        return value

    def _at(self, u: Tensor) -> dict[str, Tensor]:
        """The tensors an evaluation at ``u`` swaps into the scene: ``u``'s controls; for a scene
        not in float64 on the CPU, every other parameter and buffer too, as float64 CPU copies
        (the editor computes in float64 and writes its steps back in the scene's dtype)."""
        params = self.scene.unflatten(u)
        shadow = float64_copies(self.scene)
        return params if shadow is None else {**shadow, **params}

    def _on_view(self, u: Tensor, fn):
        """``fn()`` on the closed-form path's view of the scene at ``u``: the scene itself (u in
        place, float64), else its float64 copies with u's values (:meth:`_at`)."""
        return fn() if floats_in_float64(self.scene) else call_with(self.scene, self._at(u), fn)

    def _run(self, constraints, detected=None):
        """The constraints' residuals on the trajectory (``detected``: replayed, else simulated),
        with the balls' orientations only where a constraint reads them."""
        orientations = self._orientations_read(constraints)
        if detected is None:
            traj = simulate(self.scene, self.t_end, **self.simulate_options, orientations=orientations)
        else:
            traj = replay(self.scene, detected, self.t_end, flight=self.simulate_options.get("flight", "auto"),
                          orientations=orientations)
        with traj.reading(self._reads(constraints, traj)):
            return traj, [c.residual(traj, self.scene).reshape(-1) for c in constraints]

    @staticmethod
    def _orientations_read(constraints) -> bool:
        """Whether any constraint reads the balls' orientations (else the replays skip them)."""
        return any(c.reads_orientations for c in constraints)

    def _reads(self, constraints, traj, missing_ok: bool = False) -> list:
        """Every state the constraints read, to evaluate in one pass (:meth:`Trajectory.reading`);
        with ``missing_ok``, a constraint whose reads fail (a ball gone) is left to its residual."""
        out = []
        for c in constraints:
            try:
                out += c.reads(self.scene)
            except LookupError:
                if not missing_ok:
                    raise
        balls = set(traj.segments)
        return [r for r in out if r.ball is None or r.ball in balls] if missing_ok else out

    @staticmethod
    def _split(values: Tensor, constraints: list[Constraint], sizes: list[int]) -> dict[str, float]:
        out, offset = {}, 0
        plain = values.tolist()
        for c, k in zip(constraints, sizes):
            v = plain[offset: offset + k]
            offset += k
            # NaN (an event gone from the story) stays NaN, as the tensor max gave it
            if any(x != x for x in v):
                out[c.name] = math.nan
            elif not k:
                out[c.name] = 0.0
            else:
                out[c.name] = max(max(v), 0.0) if c.inequality else max(abs(x) for x in v)
        return out
