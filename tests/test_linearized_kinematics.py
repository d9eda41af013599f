"""motion.linearized: inside one reverse transform, body-part states are the kinematic jets'
first-order expansion. The oracle is the plain chain kinematics under the same transform: equal
values and first derivatives where the expansion is taken (and the kernel does not run), and the
plain program itself wherever a second derivative, a batch or a time derivative could be asked."""
import pytest
import torch
from torch.func import jacrev, vjp, vmap

import torchhoi.motion.linearized as linearized
from sim_scenes import juggler_points
from torchhoi._functional import call_with
from torchhoi.edit import BallOnPart, BallTarget, Editor
from torchhoi.motion import BodyPart
from torchhoi.motion.chains import part_states
from torchhoi.motion.linearized import linearized_kinematics
from torchhoi.scenes import three_ball_juggling
from torchhoi.sim import replay

D = torch.float64


@pytest.fixture
def counted(monkeypatch):
    """Calls of the plain chain kernel with a graph."""
    calls = []
    plain = linearized._point_states
    def counting(points, times):
        if torch.is_grad_enabled():
            calls.append(1)
        return plain(points, times)

    monkeypatch.setattr(linearized, "_point_states", counting)
    return calls


def _states(scene, points, times):
    """u -> every field of every point's state at ``times``, flat."""
    def f(x):
        def run():
            return torch.cat([torch.cat([s.position.reshape(-1), s.rotation.reshape(-1), s.velocity.reshape(-1),
                                         s.angular_velocity.reshape(-1)]) for s in part_states(points, times)])
        return call_with(scene, scene.unflatten(x), run)
    return f


@pytest.mark.parametrize("blend_is_control", [False, True])
def test_inside_jacrev_the_states_are_the_kinematics_values_and_first_derivatives(blend_is_control, counted):
    scene, points = juggler_points(blend_is_control)
    times = torch.tensor([0.0, 0.5, 1.0, 3.1, 3.25], dtype=D)
    f = _states(scene, points, times)
    u = scene.flatten()
    value, J = f(u).detach(), jacrev(f)(u).detach()
    assert counted and J.abs().max() > 1
    counted.clear()
    with torch.no_grad(), linearized_kinematics():
        got_J = jacrev(f)(u)
        got, _ = vjp(f, u)
    assert not counted  # the expansion, not the kernel
    torch.testing.assert_close(got, value, atol=1e-12, rtol=0)
    torch.testing.assert_close(got_J, J, atol=1e-11 * float(J.abs().max()), rtol=0)


def test_where_more_than_a_first_derivative_could_be_asked_the_plain_kinematics_run(counted):
    """A Hessian (nested transforms), a graph outside the transform (a backward through jacrev's
    result), a batch (vmap) and times that are differentiated: the plain program in each, with
    its results."""
    scene, points = juggler_points(True)
    times = torch.tensor([0.5, 1.0, 3.1], dtype=D)
    f = _states(scene, points, times)
    u = scene.flatten()
    weights = torch.linspace(-1, 1, f(u).numel(), dtype=D)

    def loss(x):
        return (weights * f(x)).sum() ** 2

    def cases():
        x = u.clone().requires_grad_(True)
        (jacrev(f)(x) ** 2).sum().backward()  # gradients on outside: second order through the rows
        return [torch.func.hessian(loss)(u), x.grad, vmap(jacrev(f))(torch.stack([u, u + 1e-3])),
                jacrev(lambda t: _states(scene, points, t)(u))(times)]

    want = cases()
    counted.clear()
    with linearized_kinematics():
        got = cases()
    assert len(counted) >= 4
    for a, b in zip(got, want):
        torch.testing.assert_close(a, b, atol=0, rtol=0)


def test_the_editors_jacrev_rows_take_the_expansion_and_equal_the_plain_replays(counted):
    """The jacrev path of an edit step (a held ball on the hand, a thrown ball's target: part
    states at the releases, at reads and under held balls) against jacrev through the same replay
    with the plain kinematics."""
    scene = three_ball_juggling()
    editor = Editor(scene, 1.6, fast=False)
    story = editor.trajectory()
    t_held, t_aim = torch.tensor(0.8, dtype=D), torch.tensor(0.5, dtype=D)
    hand = BodyPart.on(scene.characters["juggler"], "RightHand")
    separation = (story.state("b2", t_held).position - story.part_state(hand, t_held).position).detach()
    editor.add(BallOnPart("held", ball="b2", character="juggler", joint="RightHand", time=0.8,
                          separation=separation.tolist()))
    editor.add(BallTarget("aim", ball="b0", time=0.5,
                          target=(story.state("b0", t_aim).position.detach() + 0.02).tolist()))
    counted.clear()
    rows = editor.rows()
    assert not rows.closed_form and not counted
    constraints = list(editor.constraints.values())

    def plain(v):
        def run():
            traj = replay(scene, story.detected, 1.6)
            return torch.cat([c.residual(traj, scene).reshape(-1) for c in constraints])
        return call_with(scene, scene.unflatten(v), run)

    u = scene.flatten()
    J = jacrev(plain)(u).detach()
    assert J[:3].abs().max() > 1e-2 and J[3:].abs().max() > 0.1  # (both move with the motion: the grip turns with the hand)
    torch.testing.assert_close(rows.C, plain(u).detach(), atol=1e-12, rtol=0)
    torch.testing.assert_close(rows.J, J, atol=1e-10 * float(J.abs().max()), rtol=0)
    assert not rows.J.requires_grad
