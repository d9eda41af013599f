"""The oriented box collider, added as one class (torchhoi.sim.bodies) and one definition
(torchhoi.sim.contact.collider.box_point): closed-form bounces off a tilted box's face and edge,
the event time's gradient against the implicit-function formula, the editor's rows against
jacrev through the replay and central differences, an edit, and the viewer's drawing."""
import math

import pytest
import torch
from torch.func import jacrev

from sim_scenes import rig
from torchhoi._functional import call_with
from torchhoi.edit import BallTarget, Editor
from torchhoi.motion import BodyPart
from torchhoi.sim import Ball, BoxCollider, Scene, replay, simulate
from torchhoi.sim.linear import linearize

D = torch.float64
TILT = 0.3  # rad about z
CENTRE = torch.tensor([0.0, 0.5, 0.0], dtype=D)
HALF = (0.4, 0.05, 0.3)


def box_scene(x0=(0.0, 1.0, 0.0), v0=(0.0, 0.0, 0.0), bob: float = 0.0):
    """A box tilted by TILT about z at CENTRE (bobbing up and down by ``bob`` m at 2 Hz), and a
    ball released above it."""
    motion = rig(lambda t: torch.stack([0 * t, 0.5 + bob * torch.sin(4 * math.pi * t), 0 * t,
                                        TILT + 0 * t], -1), duration=1.5)
    scene = Scene()
    scene.add_character("table", motion)
    scene.add_collider("box", BoxCollider(BodyPart.on(motion, "arm"), HALF, restitution=1.0))
    scene.add_ball("ball", Ball(list(x0), list(v0), radius=0.05, restitution=0.8))
    return scene


def face_normal():
    return torch.tensor([-math.sin(TILT), math.cos(TILT), 0.0], dtype=D)


def test_a_ball_dropped_on_a_tilted_box_bounces_along_the_face_normal():
    scene = box_scene()
    with torch.no_grad():
        first = simulate(scene, 0.6).events[0]
    assert (first.kind, first.other) == ("collider", "box")
    n = face_normal()
    # the centre drops straight down: n . (x(t) - c) = h_y + r, x(t) = x0 + g t^2 / 2
    height = float(n @ (torch.tensor([0.0, 1.0, 0.0], dtype=D) - CENTRE))
    t_c = math.sqrt((height - HALF[1] - 0.05) / (0.5 * 9.81 * math.cos(TILT)))
    assert float(first.time) == pytest.approx(t_c, abs=1e-12)
    v = torch.tensor([0.0, -9.81 * t_c, 0.0], dtype=D)
    torch.testing.assert_close(first.after[1], v - 1.8 * (v @ n) * n, atol=1e-10, rtol=0)
    # the gradient of the event time: dt_c/dx0 = -g_x0 / g_dot = -n / (n . v) (implicit function)
    u = scene.flatten()
    sl = scene.control_slices()["balls.ball.position"]

    def contact_time(u):
        return torch.func.functional_call(scene, scene.unflatten(u), (0.6,)).events[0].time

    grad = jacrev(contact_time)(u)[sl]
    torch.testing.assert_close(grad, -n / (n @ v), atol=1e-12, rtol=0)


def test_a_ball_on_the_boxs_edge_leaves_along_the_edge_normal():
    # dropped just past the upper (+x) edge of the top face: it meets the edge, not the face
    edge = CENTRE + torch.tensor([math.cos(TILT), math.sin(TILT), 0.0], dtype=D) * HALF[0] + face_normal() * HALF[1]
    x0 = edge + torch.tensor([0.03, 0.4, 0.0], dtype=D)
    scene = box_scene(tuple(x0.tolist()))
    with torch.no_grad():
        first = simulate(scene, 0.6).events[0]
    x, v = first.before
    n = (x - edge) / (x - edge).norm()
    assert float((x - edge).norm()) == pytest.approx(0.05, abs=1e-10)  # touching the edge line
    assert float(n @ face_normal()) < 0.99  # not the face's normal
    torch.testing.assert_close(first.after[1], v - 1.8 * (v @ n) * n, atol=1e-10, rtol=0)


def test_rows_on_a_moving_box_match_jacrev_and_central_differences():
    scene = box_scene((0.1, 1.0, 0.05), (0.2, 0.0, 0.0), bob=0.05)
    t_end = 1.2
    traj = simulate(scene, t_end)
    assert sum(e.kind == "collider" for e in traj.detected) >= 2
    t_after = traj.detected[1].time + 0.02
    constraint = BallTarget("after", ball="ball", time=t_after, target=[0.0, 0.0, 0.0])
    _, rows = linearize(scene, traj.detected, t_end, [constraint])
    u = scene.flatten()
    J_fast = rows[0][1].reshape(3, -1)

    def position(u):
        return call_with(scene, scene.unflatten(u), lambda: replay(scene, traj.detected, t_end).state(
            "ball", torch.tensor(t_after, dtype=D)).position)

    J = jacrev(position)(u)
    assert (J_fast - J).abs().max() <= 1e-9 * J.abs().max()
    # central differences of simulate (detection included) on the ball's and the motion's columns
    eps = 1e-6
    for c in [0, 1, 2, 3, u.numel() // 2, u.numel() - 2]:
        e = torch.zeros_like(u)
        e[c] = eps
        with torch.no_grad():
            plus = torch.func.functional_call(scene, scene.unflatten(u + e), (t_end,))
            minus = torch.func.functional_call(scene, scene.unflatten(u - e), (t_end,))
            assert plus.signature == minus.signature == traj.signature
            t = torch.tensor(t_after, dtype=D)
            fd = (plus.state("ball", t).position - minus.state("ball", t).position) / (2 * eps)
        assert (fd - J[:, c]).abs().max() <= 1e-6 * max(1.0, float(J[:, c].abs().max()))


def test_an_edit_moves_the_ball_after_the_bounce_and_the_viewer_draws_the_box():
    scene = box_scene((0.1, 1.0, 0.05), (0.2, 0.0, 0.0))
    editor = Editor(scene, 1.0)
    x = editor.ball_paths([0.7])["ball"][0]
    editor.add(BallTarget("drag", ball="ball", time=0.7, target=x.tolist()))
    report = editor.step({"drag": (x + torch.tensor([0.0, 0.0, 0.01], dtype=D)).tolist()})
    assert report.accepted and report.eps == 1.0
    assert float(editor.ball_paths([0.7])["ball"][0][2] - x[2]) == pytest.approx(0.01, abs=1e-4)
    assert editor.story().signature[0] == ("collider", "ball", "box")
    import torchhoi.viz as viz
    viewer = viz.Viewer(editor, off_screen=True)
    try:
        viewer.set_time(0.3)
        corners = viewer.bone_meshes["shaft:box"].points
        assert corners.shape == (8, 3)
        R = torch.tensor([[math.cos(TILT), -math.sin(TILT), 0.0], [math.sin(TILT), math.cos(TILT), 0.0], [0, 0, 1.0]],
                         dtype=D)
        local = (torch.as_tensor(corners, dtype=D) - CENTRE) @ R  # the corners in the box's frame
        torch.testing.assert_close(local.abs(), torch.tensor(HALF, dtype=D).expand(8, 3), atol=1e-6, rtol=0)
        assert viewer.render().std() > 10
    finally:
        viewer.close()
    with pytest.raises(ValueError, match="half_extents"):
        BoxCollider(BodyPart.on(scene.characters["table"], "arm"), (0.1, -0.1, 0.1))
