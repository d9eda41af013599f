"""Simulation: balls, planes and body-part colliders as one differentiable function S(t, u)."""
from .bodies import Ball, CapsuleCollider, Plane, SphereCollider
from .detect import DetectedEvent, detect_events
from .fit import FlightFit, fit_flights, flight_windows
from .scene import Grasp, Scene
from .simulate import BallState, Event, Story, Trajectory, replay, simulate

__all__ = [
    "Ball",
    "BallState",
    "CapsuleCollider",
    "DetectedEvent",
    "Event",
    "FlightFit",
    "Grasp",
    "Plane",
    "Scene",
    "SphereCollider",
    "Story",
    "Trajectory",
    "detect_events",
    "fit_flights",
    "flight_windows",
    "replay",
    "simulate",
]
