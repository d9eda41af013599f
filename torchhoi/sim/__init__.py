"""Simulation: balls, planes and body-part colliders as one differentiable function S(t, u)."""
from . import bodies
from .bodies import *  # noqa: F401,F403  (Ball, Plane and the colliders: bodies.__all__)
from .detect import DetectedEvent, EventKind, SimulationError, detect_events
from .fit import FlightFit, fit_flights, flight_windows
from .scene import Grasp, Scene
from .simulate import BallState, Event, Story, Trajectory, detect_story, replay, simulate
from .batch import WorldBatch, simulate_batch
from .story_safe import WorldStep, story_safe_step
from .trajectory import EventState, Read

__all__ = [*bodies.__all__,
    "BallState",
    "DetectedEvent",
    "Event",
    "EventKind",
    "EventState",
    "FlightFit",
    "Grasp",
    "Read",
    "Scene",
    "SimulationError",
    "Story",
    "Trajectory",
    "WorldBatch",
    "WorldStep",
    "detect_events",
    "detect_story",
    "fit_flights",
    "flight_windows",
    "replay",
    "simulate",
    "simulate_batch",
    "story_safe_step",
]
