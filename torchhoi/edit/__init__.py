"""Editing: constraints, the KKT step, drags, drift-free updates, undo/redo, sessions, export."""
from .constraints import BallOnPart, BallState, Clearance, Collision, Constraint, FootPlant, PartState, from_spec
from .editor import EditError, Editor, StepReport
from .evaluation import Rows
from .kkt import KKTSolution, solve_kkt
from .session import (SessionError, export_balls_csv, export_bvh, export_events_csv, export_npz, load_session,
                      save_session, scene_times)

__all__ = [
    "BallOnPart",
    "BallState",
    "Clearance",
    "Collision",
    "Constraint",
    "EditError",
    "Editor",
    "FootPlant",
    "KKTSolution",
    "PartState",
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
]
