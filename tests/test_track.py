"""Story tracking (``track_events``): an edit step's predicted story, refined and verified,
against fresh exact detection at the new parameters (the independent oracle)."""
from dataclasses import replace

import torch

from torchhoi.edit import BallOnPart, Editor
from torchhoi.scenes import three_ball_juggling
from torchhoi.scenes.authoring import reach
from torchhoi.scenes.juggling import BALL_RADIUS, HAND_RADIUS
from torchhoi.sim import detect_events
from torchhoi.sim.detect import track_events
from torchhoi.sim.linear import linearize

D = torch.float64
T_END = 1.35


def _caught_scene():
    """Juggling to 1.35 s: two releases from the start, a catch of b0 and its release."""
    scene = three_ball_juggling()
    editor = Editor(scene, t_end=1.0)
    pin = BallOnPart("pin", ball="b0", character="juggler", joint="LeftHand", time=scene.cascade[0][4],
                     offset=[0.0, BALL_RADIUS + HAND_RADIUS + 0.002, 0.0])
    for b in scene.balls:
        scene.exclude_pair(b, "ground")
    reach(editor, pin, label="throw")
    editor.add_grasp_at("catch", "b0", "lhand", hold=0.3)
    return scene


def _moved(scene, scale: float):
    """Predicted story after moving u by a fixed pseudo-random ``du`` of norm ``scale`` (the
    story's times moved by its time Jacobian), and the scene left at the new point."""
    detected = detect_events(scene, T_END)
    lin, _ = linearize(scene, detected, T_END, [])
    dT = torch.stack([dt for _, _, dt in lin.events])
    u = scene.flatten()
    du = torch.randn(u.shape, generator=torch.Generator().manual_seed(3), dtype=D)
    du = du / du.norm() * scale
    with torch.no_grad():
        for (name, sl) in scene.control_slices().items():
            dict(scene.named_parameters())[name].add_(du[sl].reshape(dict(scene.named_parameters())[name].shape))
    shift = (dT @ du).tolist()
    return [replace(e, time=e.time + d) for e, d in zip(detected, shift)]


def _signature(events):
    return [(e.kind, e.ball, e.other) for e in events]


def test_tracking_finds_the_roots_that_fresh_detection_finds():
    scene = _caught_scene()
    predicted = _moved(scene, 0.1)
    exact = detect_events(scene, T_END)
    off = max(abs(a.time - b.time) for a, b in zip(predicted, exact))
    assert 1e-4 < off < 1e-3  # the prediction is first order: ~5e-4 s to refine
    for refinements in (4, 1):
        tracked = track_events(scene, T_END, predicted, grid_dt=1 / 120, refinements=refinements)
        assert tracked is not None and _signature(tracked) == _signature(exact)
        err = max(abs(a.time - b.time) for a, b in zip(tracked, exact))
        assert err < (1e-13 if refinements == 4 else 1e-9)  # ~1e-11 after one
        # what the editor does after one refinement: the closed-form pass's Newton step
        lin, _ = linearize(scene, tracked, T_END, [])
        assert max(abs(a.time - b.time) for a, b in zip(lin.refined(), exact)) < 1e-13


def test_a_story_that_is_no_longer_the_story_is_not_tracked():
    scene = _caught_scene()
    predicted = _moved(scene, 2e-3)
    catch = next(i for i, e in enumerate(predicted) if e.kind == "catch")
    # the catch and the release after it forgotten: b0 would fly through the left hand
    dropped = [e for i, e in enumerate(predicted) if not (i == catch or (i > catch and e.kind == "release"
                                                                         and e.ball == "b0"))]
    assert track_events(scene, T_END, dropped, grid_dt=1 / 120, refinements=1) is None
    # events past the horizon cannot be followed either
    late = predicted + [replace(predicted[-1], time=T_END + 0.1)]
    assert track_events(scene, T_END, late, grid_dt=1 / 120) is None
