"""torchhoi: interactive, physically coupled editing of human motion and the objects it touches.

A differentiable PyTorch re-implementation and extension of Jain & Liu, "Interactive Synthesis of
Human-Object Interaction" (SCA 2009). Conventions (see ``docs/conventions.md``): SI units, +Y up,
quaternions (w, x, y, z), BVH Euler channels per joint in file order, float64 on the solver path.

``import torchhoi`` gives the subpackages :mod:`torchhoi.motion` (motion models, body parts),
:mod:`torchhoi.sim` (balls, planes, colliders, ``simulate``), :mod:`torchhoi.edit` (constraints,
the ``Editor``, sessions, exports), :mod:`torchhoi.scenes` (the built-in scenes), and
:mod:`torchhoi.viz` (the pyvista viewer) on first use, so pyvista stays optional; the names a first
script needs are here at the top::

    skeleton, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_02_02_walk.bvh"), scale=torchhoi.CMU_UNIT)
    scene = torchhoi.Scene()
    scene.add_character("walker", torchhoi.SplineMotion.fit(skeleton, clip))
    scene.add_ball("ball", torchhoi.Ball([0.0, 1.5, 0.0], [0.5, 2.0, 0.0]))
    scene.add_plane("ground", torchhoi.Plane())
    trajectory = torchhoi.simulate(scene, 2.0)
    editor = torchhoi.Editor(scene, 2.0)
"""
from __future__ import annotations

import importlib

from . import data, edit, motion, rotations, scenes, sim
from .bvh import CENTIMETRE, CMU_UNIT, INCH, BVHError, Clip, UnitsWarning, format_bvh, parse_bvh, read_bvh, write_bvh
from .edit import (BallOnPart, BallTarget, Clearance, Collision, EditError, Editor, EventPlace, FootPlant, PartTarget,
                   SessionError, export_balls_csv, export_bvh, export_events_csv, export_npz, load_session, save_session)
from .motion import BlendMotion, BodyPart, DecoderMotion, MotionModel, SplineMotion, TimeWarp
from .scenes import SCENES
from .sim import (Ball, BallState, BoxCollider, CapsuleCollider, Event, Grasp, Plane, Scene, SimulationError,
                  SphereCollider, Trajectory, replay, simulate, simulate_batch)
from .skeleton import JointFrames, Skeleton

__version__ = "0.1.0"

__all__ = [
    # files and skeletons
    "BVHError", "CENTIMETRE", "CMU_UNIT", "INCH", "Clip", "JointFrames", "Skeleton", "UnitsWarning", "data",
    "format_bvh", "parse_bvh", "read_bvh", "rotations", "write_bvh",
    # motion
    "BlendMotion", "BodyPart", "DecoderMotion", "MotionModel", "SplineMotion", "TimeWarp",
    # simulation
    "Ball", "BallState", "BoxCollider", "CapsuleCollider", "Event", "Grasp", "Plane", "Scene", "SimulationError",
    "SphereCollider", "Trajectory", "replay", "simulate", "simulate_batch",
    # editing
    "BallOnPart", "BallTarget", "Clearance", "Collision", "EditError", "Editor", "EventPlace", "FootPlant", "PartTarget",
    "SessionError", "export_balls_csv", "export_bvh", "export_events_csv", "export_npz", "load_session",
    "save_session",
    # scenes and subpackages
    "SCENES", "edit", "motion", "scenes", "sim", "viz",
]


def __getattr__(name: str):
    """:mod:`torchhoi.viz` on first use (it imports pyvista, the ``viewer`` extra)."""
    if name == "viz":
        return importlib.import_module(".viz", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
