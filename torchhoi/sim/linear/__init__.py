"""The fast edit path: a detected story's trajectory with its Jacobian ``dS/du`` in closed form.

:func:`~torchhoi.sim.simulate.replay` builds the differentiable trajectory as a tensor program
and the editor takes its rows with ``torch.func.jacrev``; every op then runs again, vmapped, in
the backward pass (6-13 us each, DESIGN.md section 2 item 4), and forward kinematics goes through
autograd. :class:`LinearTrajectory` follows the same story with every quantity a pair
``(value, d/du)``: each event kind is one map from the state before it to the state after it,
built from the interactions' definitions only (:mod:`.event_maps`: the implicit-function event
time ``t_c = t* - g / g_dot`` on the interaction's own gap, its impulse, catch or release), its
local Jacobians taken for all events of the kind at once by one evaluation on forward-mode dual
numbers (:mod:`torchhoi.sim.contact.duals`), and chained
along the story::

    d(state after) = J_local @ d(state before, the parameters and parts it meets)

level by level (:mod:`.passes`): the events whose balls' earlier events are all done are
evaluated and chained together, one map call and one ``bmm`` per kind and level.

Two primitives keep hand-derived Jacobians because the queries ask for them many times a step
(each tested against ``torch.func`` on its definition, ``tests/test_event_maps.py``)::

    flight:   x(t) = x0 + v0 tau + a tau^2 / 2,   dx = dx0 + tau dv0 + v(t) (dt - dt0)
    held:     x = p + R o,                        dx = dp + dtheta x (R o) + R do

Body-part states and their Jacobians at every event and query time come from one call of
:func:`~torchhoi.motion.jets.point_jets` per motion (analytic forward kinematics). Constraints
ask for ball states, part states and event times (:meth:`ball_state`, :meth:`part_state`,
:meth:`event_time`; :meth:`ball_positions` for rows along given directions, a gap's); they are
first run in a recording pass that only collects the times, so that
all kinematics is evaluated in one batch.

Supported: closed-form flights (no drag, lift or ODE), frictionless impacts, colliders of any
shape (their own ``core_point``),
planes (editable normals and offsets; rests only on fixed ones), grasps, ball-ball impacts,
characters whose motions
provide :meth:`~torchhoi.motion.MotionModel.dof_blocks` or forward-mode Jacobians.
:class:`Unsupported` says what is not, and the editor then takes the ``jacrev`` path. The two
paths agree to ~1e-9 relative, the roundoff of their independent differenced part accelerations
(tests/test_linear.py).
"""
from __future__ import annotations

import math

import torch
from torch import Tensor

from .records import D, StateJet, Unsupported, control_columns
from .story import LinearTrajectory, check_balls

__all__ = ["LinearTrajectory", "Unsupported", "check_balls", "StateJet", "control_columns", "linearize", "rows_on"]


def linearize(scene, detected, t_end: float, constraints, *, tolerance: float = 1e-8, max_passes: int = 3,
              missing_ok: bool = False) -> tuple[LinearTrajectory, list[tuple[Tensor, Tensor]]]:
    """Values and rows ``(C_i, J_i)`` of every constraint along ``detected`` (raises
    :class:`Unsupported` if the scene or a constraint is outside the closed-form path).

    The rows are exact derivatives at the detected event times and the values are taken after
    each event's Newton step (its time ``t_c``, the states after it); when the detection was
    approximate (``detect_events(..., exact=False)``) and a Newton step moved an event by more
    than ``tolerance`` seconds, the story is evaluated again at the corrected times (each pass
    squares the error), so the rows are those within ``tolerance`` of the roots. 1e-8 s: rows
    evaluated that far from the roots are off by their first-order offset, ~5e-8 of a row per
    1e-9 s (measured on the juggling story; a drag step's own second-order terms are ~1e-6 of
    it), the values by ~1e-11; the chaotic cascade's tracked catch sits 3-4e-9 s off after a
    drag, and its second pass cost a fifth of the edit step. With ``missing_ok``, a constraint
    whose event is not in the story gets a NaN value (and zero rows) instead of raising."""
    for c in constraints:
        if not hasattr(c, "linearize"):
            raise Unsupported(f"constraint {c.name!r} ({type(c).__name__}) has no closed-form rows")
    previous = math.inf
    for _ in range(max_passes):
        lin = LinearTrajectory(scene, detected, t_end)
        missing = set()
        for c in constraints:
            try:
                c.linearize(lin)
            except LookupError:
                if not missing_ok:
                    raise
                missing.add(c.name)
        lin.evaluate()
        error = lin.time_error()
        # done at the tolerance, or when a pass no longer helps: over many chaotic bounces
        # (x3 sensitivity per bounce) rounding alone leaves late events ~1e-8 s from their roots
        if error <= tolerance or error > 0.1 * previous:
            break
        previous = error
        detected = lin.refined()
    return lin, rows_on(lin, constraints, missing)


def rows_on(lin: LinearTrajectory, constraints, missing=()) -> list[tuple[Tensor, Tensor]]:
    """The constraints' values and rows on an evaluated :class:`LinearTrajectory` (again: e.g.
    after a drag changed their targets, the trajectory being the same); ``missing`` names get a
    NaN value and zero rows."""
    lin.rewind_constraints()
    nan = (torch.full((1,), math.nan, dtype=D), torch.zeros(1, lin.n_u, dtype=D))
    return [nan if c.name in missing else c.linearize(lin) for c in constraints]
