"""``simulate`` follows a scene's last story (the editor's tracking) before detecting afresh: a
training loop's next step. Same stories, times and gradients as a fresh detection; a changed
story or a changed scene is detected again."""
import copy
import importlib

import pytest
import torch

from sim_scenes import paddle_scene
from torchhoi.sim import Ball, Plane, Scene, simulate

D = torch.float64
simulate_module = importlib.import_module("torchhoi.sim.simulate")  # (the package's name is the function)


@pytest.fixture
def detections(monkeypatch):
    """Counts the fresh detections simulate makes."""
    calls = []
    real = simulate_module.detect_events

    def counted(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(simulate_module, "detect_events", counted)
    return calls


def _loss(scene, t_end):
    traj = simulate(scene, t_end)
    times = torch.linspace(0.1, t_end - 0.05, 17, dtype=D)
    return traj, torch.stack([traj.state(b, times).position for b in scene.balls]).square().sum()


def test_a_second_simulate_follows_the_story_and_agrees_with_a_fresh_detection(detections):
    scene = paddle_scene()
    _loss(scene, 1.0)
    assert len(detections) == 1
    with torch.no_grad():  # a training step's small change
        scene.balls["ball"].velocity.add_(torch.tensor([1e-4, -2e-4, 0.0], dtype=D))
    traj, loss = _loss(scene, 1.0)
    assert len(detections) == 1  # followed, not detected again
    fresh = copy.deepcopy(scene)  # another scene: detected afresh
    ref, ref_loss = _loss(fresh, 1.0)
    assert len(detections) == 2
    assert traj.story == ref.story
    torch.testing.assert_close(traj.contact_times().detach(), ref.contact_times().detach(), rtol=0, atol=1e-12)
    loss.backward()
    ref_loss.backward()
    for (name, p), q in zip(scene.named_parameters(), fresh.parameters()):
        if p.grad is not None:  # times 1e-16 s apart: the replay's differenced part accelerations
            # (a 1e-7 s step) carry that as ~1e-9 relative
            torch.testing.assert_close(p.grad, q.grad, rtol=0, atol=1e-8 * float(q.grad.abs().max()), msg=name)


def test_a_story_that_changed_is_detected_again(detections):
    scene = Scene(gravity=[0.0, 0.0, 0.0])
    scene.add_ball("a", Ball([0.0, 1.0, 0.0], [1.0, 0.0, 0.0], radius=0.1))
    scene.add_plane("wall", Plane([-1.0, 0.0, 0.0], -2.0))  # x = 2, facing -x
    first = simulate(scene, 1.0)
    assert [str(e.kind) for e in first.detected] == []  # at 1 m/s it would touch at x = 1.9 after 1.9 s
    with torch.no_grad():
        scene.balls["a"].velocity.copy_(torch.tensor([3.0, 0.0, 0.0], dtype=D))  # now it hits at ~0.63 s
    second = simulate(scene, 1.0)
    assert [str(e.kind) for e in second.detected] == ["plane"]
    assert float(second.events[0].time.detach()) == pytest.approx(1.9 / 3.0, abs=1e-12)
    assert len(detections) == 2  # tracking the empty story refused it: detected again


def test_a_changed_scene_or_horizon_is_detected_again(detections):
    scene = paddle_scene()
    simulate(scene, 1.0)
    simulate(scene, 1.2)  # another horizon
    scene.exclude_pair("ball", "paddle")  # another structure: the paddle no longer counts
    traj = simulate(scene, 1.2)
    assert len(detections) == 3
    assert all(e.other != "paddle" for e in traj.detected)


def test_events_of_two_balls_that_change_places_come_in_time_order(detections):
    scene = Scene()
    scene.add_plane("floor", Plane())
    scene.add_ball("a", Ball([0.0, 1.0, 0.0], [0.0, 0.0, 0.0], radius=0.1))
    scene.add_ball("b", Ball([1.0, 1.001, 0.0], [0.0, 0.0, 0.0], radius=0.1))  # lands 0.2 ms after a
    first = simulate(scene, 0.5)
    assert [e.ball for e in first.detected] == ["a", "b"]
    with torch.no_grad():
        scene.balls["a"].position[1] += 0.002  # now a lands 0.2 ms after b: the same story, reordered
    second = simulate(scene, 0.5)
    assert [e.ball for e in second.detected] == ["b", "a"]
    assert len(detections) == 2  # the followed story was out of order: detected again, in detection's order
