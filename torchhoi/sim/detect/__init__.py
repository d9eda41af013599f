"""Pass 1 of a simulation: find the event sequence on detached values (no gradients).

Each ball is in one segment at a time: ``free`` (ballistic, ``x = x0 + v0 tau + g tau^2 / 2``),
``rest`` (on a plane, sliding with gravity's tangential part, so it stops generating bounces: no
Zeno loop) or ``held`` (riding on a grasping body part until its release time). The next event of
a free or resting ball is the earliest approaching root of a gap:

* against a plane: the closed-form root of a quadratic;
* against a moving collider or another ball: a scan of the gap on the part paths' time grid
  (:class:`~torchhoi.sim.paths.PartPaths`), where an interval is also searched when the gap could
  dip below zero inside it (``(g_i + g_{i+1} - S dt) / 2 <= 0`` with ``S`` a bound on the relative
  speed), so fast balls do not tunnel through thin parts; brackets are solved by the Illinois
  method and polished by exact Newton steps.

Only crossings from positive to non-positive gap count (approaching only; a pair that just
touched separates first), positions are never nudged, and ties are broken by (time, kind, ball,
other) and reported as ``simultaneous``.

Detection always runs in float64 on the CPU: a scene in float32, or on another device, is read
through float64 CPU copies of its parameters and buffers (:func:`in_float64`; the story is plain
floats), and only the differentiable replay runs in the scene's own dtype and device.
"""
from __future__ import annotations

import functools
from typing import TYPE_CHECKING, Callable

import torch

from ..._functional import call_with, float64_copies, floats_in_float64, unique_tensors
from .detector import _Detector
from .events import DetectedEvent, EventKind, SegmentKind, SimulationError

if TYPE_CHECKING:
    from ..scene import Scene

__all__ = ["DetectedEvent", "EventKind", "SegmentKind", "SimulationError", "detect_events", "track_events"]


def check_dtypes(tensors: dict) -> None:
    """Refuse a scene whose floating tensors (``tensors``: its :func:`unique_tensors`) are not all
    float64 or all float32 (a float32 decoder in a float64 scene, a float16 part), naming one
    tensor of each dtype."""
    first: dict = {}
    for name, t in tensors.items():
        if t.is_floating_point():
            first.setdefault(t.dtype, name)
    if len(first) > 1 or not set(first) <= {torch.float64, torch.float32}:
        found = ", ".join(f"{name} is {str(dtype).replace('torch.', '')}" for dtype, name in first.items())
        raise ValueError(f"a scene simulates in float64 or float32, all of its tensors in one of them ({found}): "
                         "call scene.double() or scene.float() (the whole scene, its motions and decoders too)")


def in_float64(detect: Callable) -> Callable:
    """``detect(scene, ...)`` on float64 CPU copies of the scene's parameters and buffers where
    any is not float64 on the CPU (a float32 scene, a float32 decoder in a float64 scene, a
    scene on CUDA): the search's tolerances are float64 ones, and its NumPy is on the CPU."""

    @functools.wraps(detect)
    def on_float64(scene, *args, **kwargs):
        if floats_in_float64(scene):  # (all float64 on the CPU: no mix to refuse, nothing to copy)
            return detect(scene, *args, **kwargs)
        tensors = unique_tensors(scene)
        check_dtypes(tensors)
        shadow = float64_copies(scene, tensors)
        if shadow is None:
            return detect(scene, *args, **kwargs)
        return call_with(scene, shadow, lambda: detect(scene, *args, **kwargs))

    return on_float64


@in_float64
def track_events(scene, t_end: float, predicted: list[DetectedEvent], *, grid_dt: float = 1 / 60,
                 rest_speed: float = 0.02, refinements: int = 4) -> list[DetectedEvent] | None:
    """The story ``predicted`` (an earlier story with its times moved to first order, e.g. by
    an edit step's time Jacobian) at the scene's current parameters, if it still is the story:
    its times refined to the exact roots (:meth:`_Detector.refine`) and no other event found by
    vectorised gap checks (:meth:`_Detector.verify`). None when the story may have changed:
    detect afresh. Much cheaper than :func:`detect_events` (no sequential search).

    Each refinement replays the story on the parts' exact frames at the times the previous one
    ended (Taylor-extended from there); up to ``refinements`` of them run until the times move
    by less than 2e-7 s. ``refinements=1`` returns the first (its times ~1e-10 s from the roots
    after a typical edit step, but not checked): for a caller that polishes the times itself,
    as :func:`~torchhoi.sim.linear.linearize` does with exact kinematics, at no extra cost."""
    if any(e.time > t_end for e in predicted) or any(b.has_air_forces for b in scene.balls.values()):
        return None  # ODE flights: not followed here (before any kinematics is sampled)
    part_times = [e.time for e in predicted if e.kind in (EventKind.COLLIDER, EventKind.CATCH, EventKind.RELEASE)]
    detector = _Detector(scene, t_end, grid_dt, rest_speed, "auto", exact=False, frame_times=part_times)
    events = list(predicted)
    for k in range(refinements):  # each pass evaluates the parts where the previous one ended
        refined = detector.refine(events, max_shift=5e-3)
        if refined is None:
            return None
        shift = max((abs(a.time - b.time) for a, b in zip(refined, events)), default=0.0)
        events = refined
        # Taylor moves of up to 2e-7 s leave ~1e-10 m/s (a release on a knot, where the jerk jumps)
        if shift < 2e-7 or k + 1 == refinements == 1:
            break
    else:
        return None
    if any(e.time > t_end for e in events):
        return None  # an event refined past the horizon has left the story (detect afresh)
    return events if detector.verify(events) else None


@in_float64
def detect_events(scene: Scene, t_end: float, *, grid_dt: float = 1 / 240, rest_speed: float = 0.02,
                  max_events: int = 10_000, flight: str = "auto", exact: bool = True) -> list[DetectedEvent]:
    """The ordered event sequence of ``scene`` up to ``t_end`` (detached values only).
    ``flight="ode"`` flies every ball by the ODE (else only balls with air forces).

    ``exact=False`` finds the story on sampled frames (one kinematics pass over the grid; held
    balls ride on interpolated frames, no exact kinematics per event), then refines all event
    times at once (:meth:`_Detector.refine`: one batched exact kinematics call at the detected
    times and Newton steps along the story), to ~1e-14 s where the sampled times were ~1e-7 s
    off; if an event does not converge (a near miss the interpolated paths turned into a
    contact), the story is detected again exactly. The fast edit path uses it.

    Over a long chain of catches and throws the interpolated hands' errors add up (the cascade's
    tenth catch is found 2.6e-4 s off, past one refinement's reach): such a story is first
    followed as an edit step's is (:func:`track_events`: refinements until the times settle, then
    the story check), and detected exactly only if that fails too."""
    if not exact and not all(c.point_core for c in scene.colliders.values()):
        # capsules take the exact search: on a fast bat's interpolated path the sampled search meets
        # near misses that the exact one does not, and then runs both (1.12x the baseball drag)
        exact = True
    detector = _Detector(scene, t_end, grid_dt, rest_speed, flight, exact)
    events = detector.run(max_events)
    if not exact:
        refined = detector.refine(events)
        if refined is not None and not detector.verify(refined):
            refined = None  # a contact the sampled paths missed: search exactly
        if refined is None and flight == "auto":  # times further off than one refinement follows
            refined = track_events(scene, t_end, events, grid_dt=grid_dt, rest_speed=rest_speed)
        if refined is None:  # a contact of the sampled paths that the exact ones do not make (a
            # near miss within the interpolation error): the sampled story cannot be trusted
            return _Detector(scene, t_end, grid_dt, rest_speed, flight, True).run(max_events)
        events = refined
    return events
