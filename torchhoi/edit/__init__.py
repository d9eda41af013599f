"""Editing: constraints, the KKT step, drags, drift-free updates, undo/redo, sessions, export."""
from .constraints import BallOnPart, BallTarget, Collision, Constraint, FootPlant, PartTarget
from .clearance import Clearance
from .specs import from_spec
from .editor import EditError, Editor, StepReport
from .event_place import EventPlace
from .evaluation import Rows
from .kkt import KKTSolution, Metric, solve_kkt
from .within_data import WithinData, stay_natural
from .session import (SessionError, export_balls_csv, export_bvh, export_events_csv, export_npz, load_session,
                      save_session, scene_times)

__all__ = [
    "BallOnPart",
    "BallTarget",
    "Clearance",
    "Collision",
    "Constraint",
    "EditError",
    "Editor",
    "EventPlace",
    "FootPlant",
    "KKTSolution",
    "Metric",
    "PartTarget",
    "Rows",
    "SessionError",
    "StepReport",
    "export_balls_csv",
    "export_bvh",
    "export_events_csv",
    "export_npz",
    "from_spec",
    "load_session",
    "save_session",
    "scene_times",
    "solve_kkt",
    "WithinData",
    "stay_natural",
]



def __getattr__(name: str):
    """``BallState`` and ``PartState``, the constraints' names before ``BallTarget`` and
    ``PartTarget``, for one release (with a DeprecationWarning)."""
    if name in ("BallState", "PartState"):
        from . import constraints
        return getattr(constraints, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
