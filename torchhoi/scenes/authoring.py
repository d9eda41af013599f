"""Helpers the scripted sessions share: solve until the constraints hold, and author one contact.

Authoring a story one contact at a time (the paper's workflow) needs the horizon to grow with
it: :func:`reach` moves the editor's horizon to just after the planned contact time, pins the
ball just short of the contact while it still approaches (so the contact follows within a
millisecond, inside the editor's ``story_guard`` tail where a new event is allowed), solves, and
removes the pin. Earlier contacts are kept by the story check and by whatever constraints the
session added for them.
"""
from __future__ import annotations

__all__ = ["solve", "reach", "contacts", "GAP"]

#: m short of contact where :func:`reach` pins a ball
GAP = 0.002


def solve(editor, label: str, *, max_steps: int = 15, tolerance: float = 1e-10, reach: bool = True) -> list:
    """Editor steps until every residual is below ``tolerance`` (at least the editor's
    :attr:`~torchhoi.edit.Editor.storage_tolerance`) or a step is refused, each a
    ``reach`` (:meth:`~torchhoi.edit.Editor.step`; ``reach=False``: plain steps): authoring
    solves for constraints placed metres away rather than dragging towards them."""
    reports = []
    tolerance = max(tolerance, editor.storage_tolerance)
    for _ in range(max_steps):
        reports.append(editor.step(label=label, reach=reach))
        if not reports[-1].accepted or max(reports[-1].residuals.values(), default=0.0) < tolerance:
            break
    return reports


def reach(editor, pin, *, label: str, after: float = 0.05, max_steps: int = 15) -> list:
    """Grow the horizon to ``pin.time + after``, add the constraint ``pin`` (a ball placed just
    short of its contact), :func:`solve`, then remove it; returns the step reports."""
    editor.t_end = pin.time + after
    editor.add(pin)
    try:
        return solve(editor, label, max_steps=max_steps)
    finally:
        editor.remove(pin.name)


def contacts(editor, ball: str, collider: str) -> list:
    """The impacts (``collider`` events, not catches) of ``ball`` with ``collider`` in the
    editor's current trajectory, in time order."""
    return [e for e in editor.trajectory().events if (e.kind, e.ball, e.other) == ("collider", ball, collider)]
