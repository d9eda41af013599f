"""The Newton corrections after an editor step (:class:`~torchhoi.edit.Editor` inherits them):
every kept row brought to the value the linear step meant for it, inequality rows that a trial
carries past their boundary held there, so that an accepted step leaves preserved constraints at
``hold_tol`` and no inequality broken."""
from __future__ import annotations

import math

import torch
from torch import Tensor

from ..sim.detect import SimulationError
from .kkt import solve_kkt


class _Corrections:
    """The corrections' part of the editor (reads ``corrections``, ``inequality_tol``,
    ``story_guard`` and the evaluation methods of :class:`~torchhoi.edit.Editor`)."""

    def _correct_within(self, u0, u1, values, J, C, keep, goal, held_rows, constraints, signature, D, ineq_rows,
                        fallback):
        """:meth:`_correct` from the trial point ``u1``, then again while it leaves inequality rows
        past their boundary (:meth:`_crossed`) that it did not hold: those join the held rows, on
        their boundary (twice at most). Rows it held and still breaks, with a ``fallback`` goal
        (a reach: its Newton solve towards far targets breaks inequalities the rows at ``u0``
        cannot hold), are corrected once more towards that goal (the step length's own).
        Returns ``u``, the values there, the largest held miss, the crossing (None if none) and the
        rows that cross."""
        start = (u1, values)
        for attempt in range(4):
            u1, values, held = self._correct(u0, *start, J, C, keep, goal, held_rows, constraints, signature, D,
                                             one_sided=ineq_rows)
            crossed, rows = self._crossed(values, C, ineq_rows)
            if crossed is None:
                break
            if bool(keep[rows].all()) or attempt == 2:
                if fallback is None or goal is fallback:
                    break
                goal = fallback
                continue
            keep, goal = keep.clone(), goal.clone()
            keep[rows] = True
            goal[rows] = 0.0
        return u1, values, held, crossed, rows

    def _crossed(self, values: Tensor, C: Tensor, ineq_rows: list[bool]) -> tuple[float | None, Tensor]:
        """The largest amount by which an inequality row at a trial point lies past both its
        boundary and where it was at the step's start (``C``), if more than
        :attr:`inequality_tol` (else None), and the rows that do. A step's curvature can carry a
        row that the linear step kept inside past it (a joint's acceleration through a prior's
        decoder): such rows join the corrections, and a step they still break is shortened, so
        that an accepted step never leaves a held inequality broken."""
        n = values.numel()
        mask = torch.tensor(ineq_rows[:n], dtype=torch.bool)
        if not bool(mask.any()):
            return None, torch.zeros(0, dtype=torch.long)
        over = torch.where(mask, values - torch.clamp(C[:n], min=0.0), torch.full_like(values, -math.inf))
        rows = torch.nonzero(over > self.inequality_tol).flatten()
        return (float(over.max()) if rows.numel() else None), rows

    def _correct(self, u0, u1, values, J, C, keep, goal, held_rows, constraints, signature, D, *,
                 tol: float | None = None, one_sided: list[bool] | None = None):
        """Newton corrections after a step: every kept row is brought to the value the linear step
        meant for it, ``goal = C(u0) + eps b`` (a preserved constraint: ~0; a drag: its bounded
        progress; an active inequality or a held restitution bound: its boundary), so that each
        accepted step leaves the ``held_rows`` (all but the dragged constraints') within ``hold_tol / 2`` instead
        of the O(|du|^2) one Gauss-Newton step leaves; a step that drags alone needs none (the
        next drag step aims afresh: a viewer's drag costs one evaluation).
        The rows are taken afresh at each corrected point where the closed-form path serves
        (quadratic convergence; the next step starts from rows already made), else the step's are
        reused (chords). Each try costs one evaluation; a try that changes the story, makes a scene
        the simulator refuses or does not get closer is dropped. Returns ``u``, the constraints'
        values and the largest miss of a held row. Rows ``one_sided`` (inequalities) are aimed at or
        inside their goal: one that ends further inside than the step meant is not pushed back out,
        and their misses do not count towards the held miss (they only have to end inside their
        boundary: :meth:`_crossed`). Held exactly, a percentile's row, whose ranked sample changes
        within the step, pulled the corrections of every other row off with its own (the natural
        juggling session: the corrections stalled at 1e-4 at every step length)."""
        tol = 0.5 * self._hold_tol() if tol is None else tol  # (a margin below the acceptance bound, no more:
        n_c = values.numel()  # each correction is one evaluation, and rows re-aim at 0 every step)
        idx = torch.nonzero(keep).flatten()
        inside_ok = torch.tensor(one_sided, dtype=torch.bool)[idx] if one_sided is not None else None
        # the miss that counts: the held equalities' (an inequality only has to end inside its
        # boundary, which _crossed checks)
        measured = held_rows[idx] if inside_ok is None else held_rows[idx] & ~inside_ok

        def miss(u, values):  # rows past the constraints' are the bounds: linear in u
            now = torch.cat([values, C[n_c:] + J[n_c:] @ (u - u0)])
            off = (goal - now)[idx]
            return off if inside_ok is None else torch.where(inside_ok, off.clamp(max=0.0), off)

        def worst(off) -> float:
            return float(off[measured].abs().max().detach()) if bool(measured.any()) else 0.0  # (a measure: no graph)

        off = miss(u1, values)
        for _ in range(self.corrections):
            if worst(off) <= tol:
                break
            u2 = self._stored(u1 + solve_kkt(J[idx], off, D).du)
            try:
                fast = self._fast_rows(u2, constraints, True)
                if fast is not None and fast[1] is not None:
                    J_new, new_values, _, traj = fast
                    J_new = torch.cat([J_new, J[J_new.shape[0]:]])  # (and the bound rows, constant)
                else:
                    (traj, new_values), J_new = self._evaluate(u2, constraints, missing_ok=True, detached=True), J
            except (ValueError, SimulationError):  # the correction leaves a scene the simulator refuses
                break
            if not torch.isfinite(new_values).all() or not signature.same_story(traj, tail=self.story_guard):
                break
            new_off = miss(u2, new_values)
            if worst(new_off) >= worst(off):
                break
            u1, values, off, J = u2, new_values, new_off, J_new
        return u1, values, worst(off)
