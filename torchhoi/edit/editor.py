"""``Editor``: constraints in, drift-free minimum-change steps out, with undo, redo and history.

One step (Jain & Liu section 4, eq. 6-8, plus what the paper lacks):

1. Evaluate every active constraint ``C_i(u)`` on the simulated trajectory and its rows
   ``J = dC/du`` with one ``torch.func.jacrev`` over the flat ``u`` (scene parameters).
2. Targets: preserved constraints ask for ``J du = -C(u)`` (a Gauss-Newton projection: they are
   re-satisfied every step, so nothing drifts); drags ask for ``J du = target - current``,
   limited to ``max_drag`` per step; violated inequality rows join as equalities (active set).
3. ``du = argmin du^T D du  s.t.  J du = b`` (:func:`~torchhoi.edit.kkt.solve_kkt`); rows that
   cannot all hold are refused by name.
4. ``u <- u + eps du`` with ``eps = 1, 1/2, ...`` until every ball's own contact sequence
   (``Trajectory.story``: the signature up to the interleaving of independent balls) is
   unchanged; if no step keeps the story, the step is refused and reported.

A refused step, a NaN target or an error of any kind leaves the scene's parameters exactly as
they were. Accepted steps go on a history that :meth:`undo` / :meth:`redo` walk bit for bit.
"""
from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any, Sequence

import torch

from .._collector import collector_paused
from ..sim.detect import SimulationError
from ..sim.trajectory import Trajectory
from .constraints import Constraint
from .evaluation import _Evaluation
from .corrections import _Corrections
from .history import _History, _Record
from .kkt import Metric, solve_kkt
from .report import EditError, StepReport

_FLOAT32_HOLD = 1e-5  # the residual a step on controls stored in float32 is held to (their rounding: up to ~5e-6)

if TYPE_CHECKING:
    from torch import Tensor

    from ..sim import Scene

__all__ = ["Editor", "EditError", "StepReport"]


class Editor(_Corrections, _History, _Evaluation):
    """Edit a :class:`~torchhoi.sim.Scene` through constraints.

    Args:
        scene: the scene (its parameters are changed in place by accepted steps).
        t_end: simulation horizon (default ``scene.end_time``).
        max_drag: largest change a drag asks of its target per step (m, or m/s).
        story_guard: events in the last ``story_guard`` seconds of the horizon may come and go
            (an edit pushes them across it) without counting as a change of story.
        drift_free: ``False`` gives the paper's plain linearised update (preserved rows ask for
            ``J du = 0``), which drifts; for comparison only.
        fast: take rows in closed form (:mod:`torchhoi.sim.linear`: analytic kinematics, explicit
            event algebra, detection on sampled paths refined by Newton steps) instead of
            ``torch.func.jacrev`` through the replay. ``None`` (default): whenever the scene and
            every constraint are supported, else the jacrev path. Both give the same rows (to
            ~1e-9 relative) and the same story.
        corrections: the most Newton corrections after each step (each costs one evaluation; they
            stop once the preserved constraints hold to ~1e-11); 0 leaves preserved constraints at
            the ``O(|du|^2)`` a Gauss-Newton step leaves (re-satisfied by the next step).
        hold_tol: with corrections, an accepted step leaves every preserved constraint within this
            (max ``|C|``); a step length the corrections cannot bring there is halved, and a step
            no length of which can is refused. A scene whose controls are stored in float32 holds
            them to at least :attr:`storage_tolerance` (the editor computes in float64 and
            evaluates each trial at the values it stores).
        inequality_tol: an accepted step leaves no inequality row (:class:`~torchhoi.edit.Clearance`,
            :class:`~torchhoi.edit.WithinData`) more than this past its boundary, unless it was
            past it before the step, and then no further (in the row's units); a step length
            that would is halved.
        fast_grid_dt: spacing of the sampled body-part paths on which the closed-form path
            detects a story afresh (its times are then refined on exact kinematics; a coarser grid
            meets more near misses that send detection to the exact search: soccer's at 1/60 s).
        track_grid_dt: the same for the story check of an edit step (the previous story, moved
            to first order, refined and verified; intervals where a gap could dip between samples
            are sampled again, so the grid sets the cost, not the accuracy: 1/60 s steps take
            0.82-1.0x the 1/120 s ones, with the same stories).
        check_rows: compare every closed-form set of rows with ``torch.func.jacrev`` through the
            differentiable replay of the same story (slow: for users who add their own
            interactions or constraints); a mismatch is an :class:`EditError` naming the
            constraints, and the step changes nothing.
        simulate_options: passed to :func:`~torchhoi.sim.simulate` (grid_dt, flight, ...).

    >>> import torchhoi
    >>> scene = torchhoi.Scene()
    >>> _ = scene.add_ball("ball", torchhoi.Ball([0.0, 1.0, 0.0], [0.3, 0.0, 0.0]))
    >>> _ = scene.add_plane("ground", torchhoi.Plane())
    >>> editor = Editor(scene, 1.0)
    >>> x = editor.trajectory().state("ball", 0.9).position.tolist()
    >>> editor.add(torchhoi.BallTarget("late", ball="ball", time=0.9, target=[x[0]], axes="x"))
    'late'
    >>> reports = editor.drag("late", [x[0] + 0.1])          # steps until the ball is 0.1 m further at 0.9 s
    >>> reports[-1].accepted, editor.residuals()["late"] < 1e-9, len(editor.history) > 1
    (True, True, True)
    """
    def __init__(self, scene: Scene, t_end: float | None = None, *, max_drag: float = 0.05, drift_free: bool = True,
                 max_halvings: int = 6, story_guard: float = 0.1, fast: bool | None = None, corrections: int = 4,
                 fast_grid_dt: float = 1 / 120, track_grid_dt: float = 1 / 60, check_rows: bool = False,
                 hold_tol: float = 1e-10, inequality_tol: float = 1e-6, **simulate_options: Any) -> None:
        self.scene = scene
        self.t_end = scene.end_time if t_end is None else float(t_end)
        self.max_drag = float(max_drag)
        self.drift_free = drift_free
        self.max_halvings = int(max_halvings)
        self.story_guard = float(story_guard)
        self.simulate_options = simulate_options
        self.fast = fast
        self.corrections = int(corrections)
        self.hold_tol = float(hold_tol)
        self.inequality_tol = float(inequality_tol)
        self.fast_grid_dt = float(fast_grid_dt)
        self.track_grid_dt = float(track_grid_dt)
        self.check_rows = bool(check_rows)
        self._fast_cache: list = []
        self.constraints: dict[str, Constraint] = {}
        self._history = _Record([self._snapshot()], ["start"], 0)
        self.signature_changes_rejected = 0

    # ------------------------------------------------------------------ constraints
    def add(self, constraint: Constraint) -> str:
        """Add a constraint (its name must be new); it must be evaluable on the current story."""
        if constraint.name in self.constraints:
            raise EditError(f"a constraint named {constraint.name!r} already exists")
        start = self.scene.start_time
        outside = [t for t in constraint.times_read() if not start <= t <= self.t_end]
        if outside:
            raise EditError(f"constraint {constraint.name!r} reads the scene at t = "
                            f"{', '.join(f'{t:g}' for t in outside)} s, outside the editor's horizon "
                            f"[{start:g}, {self.t_end:g}] s")
        try:
            _, values = self._evaluate(self.scene.flatten(), [constraint])
        except (LookupError, KeyError, ValueError) as exc:
            raise EditError(f"constraint {constraint.name!r} cannot be evaluated: {exc}") from None
        if not torch.isfinite(values).all():
            raise EditError(f"constraint {constraint.name!r} evaluates to non-finite values")
        self.constraints[constraint.name] = constraint
        return constraint.name

    def remove(self, name: str) -> Constraint:
        """Take constraint ``name`` out of the session and return it (``KeyError`` if there is none)."""
        if name not in self.constraints:
            raise KeyError(f"no constraint {name!r}; constraints: {', '.join(self.constraints) or 'none'}")
        return self.constraints.pop(name)

    def names(self) -> list[str]:
        """The constraints' names, in the order they were added."""
        return list(self.constraints)

    def residuals(self) -> dict[str, float]:
        """Max ``|C|`` of every constraint now (for inequalities, the worst violation, 0 if satisfied)."""
        _, values = self._evaluate(self.scene.flatten(), list(self.constraints.values()), split=True)
        return values

    @staticmethod
    def _required(story: tuple, constraints) -> list[str]:
        """Names of constraints whose required event is missing from ``story`` (Trajectory.story)."""
        per_ball = dict(story)
        missing = []
        for c in constraints:
            need = c.required_event()
            if need is None:
                continue
            kind, ball, other, occurrence = need
            if sum(e == (kind, other) for e in per_ball.get(ball, ())) <= occurrence:
                missing.append(c.name)
        return missing

    # ------------------------------------------------------------------ steps
    def step(self, drags: dict[str, object] | None = None, *, label: str = "step", reach: bool = False) -> StepReport:
        """One edit step. ``drags`` gives constraints new targets (a drag: the constraint then
        moves toward it by at most ``max_drag`` per step); every other constraint is re-satisfied
        (its residual is the step's target, so nothing drifts). A refused step changes nothing.

        ``reach=True`` (authoring: constraints placed metres from where the scene is): the linear
        step still approaches each target by at most ``max_drag``, and its corrections then go
        on towards the targets themselves (a Newton solve from there, every point checked against
        the story), instead of holding each constraint where the linear step meant it."""
        began = time.perf_counter()
        new_targets = {}
        for name, target in (drags or {}).items():
            if name not in self.constraints:
                raise EditError(f"no constraint {name!r} to drag; constraints: {', '.join(self.constraints) or 'none'}")
            try:
                t = torch.as_tensor(target, dtype=torch.float64).reshape(-1)
            except (TypeError, ValueError, RuntimeError):
                raise EditError(f"drag target for {name!r} must be numbers, got {target!r}") from None
            if not torch.isfinite(t).all():
                raise EditError(f"drag target for {name!r} is not finite: {t.tolist()}")
            c = self.constraints[name]
            if not hasattr(c, "target") or len(c.target) != t.numel():
                raise EditError(f"constraint {name!r} takes a target of {len(getattr(c, 'target', []))} values, "
                                f"got {t.numel()}")
            new_targets[name] = t.tolist()
        old_targets = {n: list(self.constraints[n].target) for n in new_targets}
        try:
            for n, t in new_targets.items():
                self.constraints[n].target = t
            with collector_paused():
                report = self._step(label, began, set(new_targets), reach)
        except BaseException:
            for n, t in old_targets.items():
                self.constraints[n].target = t
            raise
        if not report.accepted:
            for n, t in old_targets.items():
                self.constraints[n].target = t
        return report

    def _step(self, label: str, began: float, dragged: set[str], reach: bool = False) -> StepReport:
        constraints = list(self.constraints.values())
        u0 = self.scene.flatten()
        if constraints:
            J, C, sizes, signature = self._rows(u0, constraints)
        else:
            J, C, sizes = torch.zeros(0, u0.numel(), dtype=torch.float64), torch.zeros(0, dtype=torch.float64), []
            signature = self.trajectory()
        missing = self._required(signature.story, constraints)
        if missing:
            raise EditError(f"constraints {missing} refer to events missing from the current story")
        D = self.scene.metric()
        blocks = self.scene.metric_blocks()
        if blocks:  # dense blocks (a prior's pull-back metric): the step in their whitened coordinates
            D = Metric.of(D, blocks)
        # the targets row by row in plain floats (a few tensor ops per constraint cost more)
        b_rows, keep_rows, owners, ineq_rows, bounded = [], [], [], [], []
        offset = 0
        values = C.tolist()
        for c, k in zip(constraints, sizes):
            value = values[offset: offset + k]
            if c.inequality:
                want = [-x for x in value]  # an active row is held on its boundary, g + J du = 0
            else:
                # the paper's plain update asks only the dragged constraints to move (drifts)
                want = [-x for x in value] if self.drift_free or c.name in dragged else [0.0] * k
                norm = math.hypot(*want)
                if norm > self.max_drag:  # a drag: approach the target a bounded amount per step
                    want = [x * (self.max_drag / norm) for x in want]
                    bounded += range(len(b_rows), len(b_rows) + k)
            b_rows += want
            keep_rows += [not c.inequality] * k  # inequality rows join the active set below
            ineq_rows += [c.inequality] * k
            owners += [c.name] * k
            offset += k
        # the restitutions' bounds 0 <= e <= 1 as inequality rows (+-e_i . u <= bound) that join
        # the active set like any other when a step would cross them
        bounds = self.scene.restitution_columns()
        if bounds:
            rows = torch.zeros(2 * len(bounds), u0.numel(), dtype=torch.float64)
            for k, (i, name) in enumerate(bounds):
                rows[2 * k, i], rows[2 * k + 1, i] = 1.0, -1.0
                owners += [f"{name} <= 1", f"{name} >= 0"]
            C_bounds = rows @ u0 - torch.tensor([1.0, 0.0] * len(bounds), dtype=torch.float64)
            J, C = torch.cat([J, rows]), torch.cat([C, C_bounds])
            b_rows += (-C_bounds).tolist()
            keep_rows += [False] * (2 * len(bounds))
            ineq_rows += [True] * (2 * len(bounds))
        b = torch.tensor(b_rows, dtype=torch.float64)
        keep = torch.tensor(keep_rows, dtype=torch.bool)
        inequality = torch.tensor(ineq_rows, dtype=torch.bool)
        # Primal active set for the inequality rows: solve, then add the most violated predicted
        # row (held on its boundary) and solve again, until no row is predicted to be violated.
        last_added, previous = None, None
        for _ in range(4 * int(inequality.sum()) + 1):
            idx = torch.nonzero(keep).flatten()
            sol = solve_kkt(J[idx], b[idx], D)
            if sol.conflicting and last_added is not None and \
                    all(bool(inequality[int(idx[i])]) for i in sol.conflicting):
                # nearly parallel boundary rows (neighbouring samples) that cannot all be held
                # exactly: keep the previous solution; the next Gauss-Newton step refines it
                keep[last_added] = False
                sol = previous
                break
            if sol.conflicting:
                names = sorted({owners[int(idx[i])] for i in sol.conflicting})
                raise EditError(f"the constraints cannot all hold: {', '.join(names)} conflict "
                                f"(largest row miss {float(sol.residual.abs().max()):.3g}); nothing was changed")
            violation = torch.where(~keep & inequality, C + J @ sol.du, torch.full_like(C, -math.inf))
            if not bool((violation > 1e-9).any()):
                break
            last_added, previous = int(violation.argmax()), sol
            keep[last_added] = True
        if not torch.isfinite(sol.du).all():
            raise EditError("the step is not finite; nothing was changed")
        # why each length failed: the shortest's reason is the refusal's (a longer one that changed
        # the story is said beside it)
        eps, changed, refusal, drifting, difference, shortest = 1.0, False, None, None, None, None
        held_rows = torch.tensor([o not in dragged for o in owners], dtype=torch.bool)  # what corrections hold
        # u0's rows came from the closed-form path (its story is a plain Story, not a Trajectory):
        # a trial whose detected story differs is refused before its rows are taken
        same_as = None if isinstance(signature, Trajectory) else (signature, self.story_guard)
        for tries in range(1, self.max_halvings + 2):
            u1 = self._stored(u0 + eps * sol.du)
            try:
                traj, values = self._evaluate(u1, constraints, missing_ok=True, same_as=same_as, detached=True)
            except (ValueError, SimulationError) as exc:  # the simulator refuses the trial's scene (a
                refusal, shortest = str(exc), "refused"  # ball starts inside a plane, settles on another): shorter
                eps *= 0.5
                continue
            if values is not None:
                residuals = self._split(values, constraints, sizes)
                if signature.same_story(traj, tail=self.story_guard):
                    if not (self.drift_free and self.corrections):
                        break
                    goal = C + eps * b
                    if reach and bounded:  # (authoring) the bounded rows' corrections aim at their targets
                        goal[bounded] = 0.0
                    u1, values, held, crossed, crossing = self._correct_within(
                        u0, u1, values, J, C, keep, goal, held_rows, constraints, signature, D, ineq_rows,
                        C + eps * b if reach and bounded else None)
                    residuals = self._split(values, constraints, sizes)
                    if crossed is None and (reach or held <= self._hold_tol()):  # (a reach is accepted
                        break  # wherever its corrections stopped)
                    # the corrections cannot hold the rows at this length, or the step takes an
                    # inequality past its boundary that the linear step predicted inside: shorter
                    if crossed is None:
                        drifting = (f"the constraints stay {held:.2g} off where the step means them (more than "
                                    f"{self._hold_tol():g})")
                    else:
                        which = sorted({owners[int(i)] for i in crossing})
                        drifting = (f"an inequality ({', '.join(which)}) ends {crossed:.2g} past its boundary "
                                    f"(more than {self.inequality_tol:g})")
                    shortest = "drifting"
                    eps *= 0.5
                    continue
            changed, shortest = True, "story"
            difference = signature.difference(traj, tail=self.story_guard)
            eps *= 0.5
        else:
            return self._refused(tries, keep, began, shortest, changed, refusal, drifting, difference)
        self._push(u1, label)
        return StepReport(True, eps, tries, residuals, (time.perf_counter() - began) * 1e3, int(keep.sum()),
                          signature_changed=changed)

    def _refused(self, tries, keep, began, shortest, changed, refusal, drifting, difference) -> StepReport:
        """The report of a step no length of which was accepted: the reason of the shortest
        length tried, and that longer ones changed the story where they did."""
        story = "the edit needs a different story" + (f" ({difference})" if difference else "")
        if shortest == "story":
            self.signature_changes_rejected += 1
            reason = f"every step length changes the contact sequence: {story}"
        elif shortest == "drifting":
            reason = f"at every step length {drifting}" if not changed and refusal is None else \
                f"at the shortest step length {drifting}"
        else:
            reason = "every step length makes a scene the simulator refuses" if not changed else \
                "at the shortest step length the simulator refuses the scene"
            reason += f": {refusal}"
        if changed and shortest != "story":
            reason += f"; longer steps change the contact sequence ({difference})"
        return StepReport(False, 0.0, tries, self.residuals(), (time.perf_counter() - began) * 1e3,
                          int(keep.sum()), reason + "; nothing was changed", changed)

    def drag(self, name: str, target: Tensor | Sequence[float], *, max_steps: int = 50, tol: float = 1e-9) -> list[StepReport]:
        """Step until constraint ``name`` reaches ``target`` and every other constraint holds again
        (max ``|C|`` within ``tol``, at least :attr:`storage_tolerance`)
        or ``max_steps`` pass; stops at the first refused step."""
        reports = [self.step({name: target}, label=f"drag {name}")]
        tol = max(tol, self.storage_tolerance)
        while reports[-1].accepted and max(reports[-1].residuals.values()) > tol and len(reports) < max_steps:
            reports.append(self.step(label=f"drag {name}"))
        return reports

    @property
    def storage_tolerance(self) -> float:
        """The smallest residual the scene's stored controls can keep (m, s, ... as each
        constraint reads): 0.0 where every control is float64, else 1e-5 (rounding controls to
        float32 alone moves constraints by up to ~5e-6). Steps hold preserved constraints to at
        least this, and :meth:`drag` (and a script's own convergence test) stops there."""
        dtypes = {p.dtype for p in self.scene.control_parameters().values()}
        return 0.0 if dtypes <= {torch.float64} else _FLOAT32_HOLD

    def _hold_tol(self) -> float:
        return max(self.hold_tol, self.storage_tolerance)

    def _stored(self, u: Tensor) -> Tensor:
        """``u`` as the scene will store it: each control rounded to its parameter's dtype (a
        float32 scene's trial is evaluated at the values a step leaves in it)."""
        if not self.storage_tolerance:
            return u
        params = self.scene.control_parameters()
        return torch.cat([v.to(params[n].dtype).to(u.dtype).reshape(-1) for n, v in self.scene.unflatten(u).items()])

    def add_grasp_at(self, name: str, ball: str, collider: str, *, hold: float, occurrence: int = 0) -> None:
        """Turn the ``occurrence``-th contact of ``ball`` with ``collider`` into a catch, held
        for ``hold`` seconds and then released (the paper's grasp). This changes the story on
        purpose; the new ``grasps.<name>.hold`` joins u. Undo does not remove the grasp (it
        restores the other parameters)."""
        if not hold > 0 or not math.isfinite(hold):
            raise EditError(f"hold must be a positive number of seconds, got {hold!r}")
        traj = self.trajectory()
        contacts = [e for e in traj.events if (e.kind, e.ball, e.other) == ("collider", ball, collider)]
        if occurrence >= len(contacts):
            raise EditError(f"the story has {len(contacts)} contacts of {ball!r} with {collider!r}, "
                            f"no #{occurrence}")
        from ..sim import Grasp
        t_c = float(contacts[occurrence].time.detach())
        previous = contacts[occurrence - 1].time.item() if occurrence else self.scene.start_time
        self.scene.add_grasp(name, Grasp(ball, collider, hold=hold, catch_after=0.5 * (previous + t_c)))
        self._push(None, f"grasp {name}")
