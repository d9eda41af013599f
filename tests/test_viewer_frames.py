"""The viewer's frames (torchhoi.viz.frames): a frame time shows exactly what the scene is then,
read from one batched evaluation per edit; other times are evaluated alone; an edit the viewer
was not told of is still shown."""
import numpy as np
import pytest
import torch

import torchhoi.viz as viz
import torchhoi.viz.frames as frames_module
from torchhoi.edit import Editor
from torchhoi.rotations import quat_to_matrix
from torchhoi.viz.frames import CHUNK, frame_times

D = torch.float64


@pytest.fixture(scope="module")
def kick():
    from torchhoi.scenes import SCENES
    entry = SCENES["kick"]
    v = viz.Viewer(Editor(entry.build(), entry.horizon), off_screen=True, interactive=False)
    yield v
    v.close()


def exact(viewer, t, motion=None):
    """What the viewer should show at ``t``, each piece evaluated at that time alone."""
    tt = torch.tensor(t, dtype=D)
    scene = viewer.scene
    with torch.no_grad():
        balls = {b: x[0].numpy() for b, x in viewer.editor.ball_paths(tt).items()}
        motion = scene.characters["kicker"] if motion is None else motion
        frames = motion.kinematics(tt, with_velocity=False)
        foot = next(iter(scene.colliders.values())).points[0].state(tt).position.numpy()
    body = viewer.bodies["kicker"]
    R, p = frames.rotations.numpy()[body.owner], frames.positions.numpy()[body.owner]
    return balls, p + np.einsum("vij,vj->vi", R, body.local_points), foot


def shown(viewer):
    balls = {b: np.asarray(a.user_matrix)[:3, 3].copy() for b, a in viewer.ball_actors.items()}
    foot = np.asarray(next(iter(viewer.collider_actors.values()))[0].user_matrix)[:3, 3].copy()
    return balls, np.asarray(viewer.bodies["kicker"].mesh.points).copy(), foot


def test_frame_times_step_by_one_over_fps_and_end_at_the_horizon():
    t = frame_times(0.0, 1.0, 60.0)
    assert t.size == 61 and t[0] == 0.0 and t[-1] == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(np.diff(t), 1 / 60, rtol=1e-9)
    t = frame_times(0.25, 1.005, 60.0)  # the end between frames is a frame too
    assert t[-1] == 1.005 and t[-2] == pytest.approx(0.25 + 45 / 60) and np.all(np.diff(t) > 0)
    assert frame_times(0.5, 0.5, 30.0).size == 2  # (a trail needs two points)
    with pytest.raises(ValueError, match="fps must be positive"):
        frame_times(0.0, 1.0, 0.0)


def test_a_frame_shows_what_the_scene_is_then_from_one_batched_pass(kick, monkeypatch):
    kick.refresh()  # (as after an edit: the frames made anew, nothing evaluated at them yet)
    calls = []
    real = frames_module.poses_at
    monkeypatch.setattr(frames_module, "poses_at", lambda *a: calls.append(a[2].numel()) or real(*a))
    times = kick.frame_times
    for k in (1, times.size // 3, times.size - 1):
        kick.set_time(float(times[k]))
        assert kick.time == times[k]
        want, got = exact(kick, float(times[k])), shown(kick)
        for b in want[0]:
            np.testing.assert_allclose(got[0][b], want[0][b], atol=1e-12)
        np.testing.assert_allclose(got[1], want[1], atol=1e-9)  # every vertex of the shaded body
        np.testing.assert_allclose(got[2], want[2], atol=1e-12)  # the kicking foot's collider
    # the character (and the ghost) evaluated a chunk of frames at a time, nothing one by one
    chunks = {min(CHUNK, times.size - c * CHUNK) for c in range(-(-times.size // CHUNK))}
    assert calls and all(n in chunks for n in calls)
    evaluated = len(calls)
    for k in (2, times.size // 3 + 1, times.size - 2):  # frames of the chunks evaluated
        kick.set_time(float(times[k]))
        np.testing.assert_allclose(shown(kick)[1], exact(kick, float(times[k]))[1], atol=1e-9)
    assert len(calls) == evaluated


def test_a_time_between_frames_is_evaluated_alone(kick):
    t = float(kick.frame_times[20] + 0.4 / kick.trajectory_fps)
    kick.set_time(t)
    assert kick.time == t
    want, got = exact(kick, t), shown(kick)
    for b in want[0]:
        np.testing.assert_allclose(got[0][b], want[0][b], atol=1e-12)
    np.testing.assert_allclose(got[1], want[1], atol=1e-9)
    ghost = kick.ghosts["kicker"]
    np.testing.assert_allclose(ghost[0].mesh.points, exact(kick, t, motion=ghost[1])[1], atol=1e-9)


def test_an_edit_the_viewer_was_not_told_of_is_shown_at_a_frame():
    from torchhoi.scenes import SCENES
    entry = SCENES["kick"]
    viewer = viz.Viewer(Editor(entry.build(), entry.horizon), off_screen=True, interactive=False)
    try:
        t = float(viewer.frame_times[30])
        viewer.set_time(t)
        before = shown(viewer)[1]
        with torch.no_grad():  # the motion changed behind the viewer's back (no refresh)
            for p in viewer.scene.characters["kicker"].parameters():
                p.add_(0.02)
        viewer.set_time(float(viewer.frame_times[31]))
        viewer.set_time(t)
        want, got = exact(viewer, t), shown(viewer)
        np.testing.assert_allclose(got[1], want[1], atol=1e-9)
        assert np.abs(got[1] - before).max() > 1e-3
    finally:
        viewer.close()


def test_the_spin_markers_turn_with_the_balls_at_frames(kick):
    trajectory = kick.trajectory  # (the exact trajectory at hand: the markers show)
    t = float(kick.frame_times[40])
    kick.set_time(t)
    with torch.no_grad():
        q = trajectory.state("ball", torch.tensor(t, dtype=D)).orientation
    marker = np.asarray(kick.spin_actors["ball"].user_matrix)
    assert kick.spin_actors["ball"].GetVisibility()
    np.testing.assert_allclose(marker[:3, :3], quat_to_matrix(q).numpy(), atol=1e-12)


def test_scrubbing_steps_to_the_nearest_frame(kick):
    times = kick.frame_times
    kick.scrub(float(times[12] + 0.3 / kick.trajectory_fps))
    assert kick.time == times[12]
    kick.scrub(1e6)
    assert kick.time == times[-1]
    assert kick.frames_per_second(4) > 0 and kick.frames_per_second(4, on_frames=False) > 0
