"""story_safe_step: an optimiser step that keeps each world's contact story (halving that
world's part of the update where the story changed), or reports which changed."""
import pytest
import torch

from sim_scenes import paddle_scene
from torchhoi.sim import Ball, Plane, Scene, detect_story, simulate, story_safe_step

D = torch.float64


def _story(scene, t_end=1.0):
    return [(str(e.kind), e.ball, e.other) for e in detect_story(scene, t_end)]


def _step_towards(scene, t_end, push):
    """A loss whose gradient pushes the ball's start velocity by ``push`` (SGD with lr 1)."""
    v = scene.balls["ball"].velocity
    loss = -(v * torch.as_tensor(push, dtype=D)).sum() + 0.0 * simulate(scene, t_end).events[0].time
    loss.backward()


def test_a_step_that_would_miss_the_paddle_is_halved_until_the_story_holds():
    scene = paddle_scene()
    story = _story(scene)
    assert story[0][0] == "collider"
    for name, p in scene.named_parameters():
        p.requires_grad_(name == "balls.ball.velocity")
    opt = torch.optim.SGD([scene.balls["ball"].velocity], lr=1.0)
    v0 = scene.balls["ball"].velocity.detach().clone()
    push = torch.tensor([0.5, 0.0, 0.0], dtype=D)  # 0.5 m/s sideways: the third bounce misses the paddle
    _step_towards(scene, 1.0, push)
    [world] = story_safe_step(opt, scene, 1.0)
    assert world.story_kept and 0.0 < world.scale < 1.0
    torch.testing.assert_close(scene.balls["ball"].velocity.detach(), v0 + world.scale * push, rtol=0, atol=1e-15)
    assert _story(scene) == story
    # the whole step would have changed it (what the halving avoided)
    with torch.no_grad():
        scene.balls["ball"].velocity.copy_(v0 + push)
    assert _story(scene) != story


def test_report_only_applies_the_whole_step_and_says_which_world_changed():
    near, far = paddle_scene(), paddle_scene()
    params = []
    for scene in (near, far):
        for name, p in scene.named_parameters():
            p.requires_grad_(name == "balls.ball.velocity")
        params.append(scene.balls["ball"].velocity)
    opt = torch.optim.SGD(params, lr=1.0)
    before = [p.detach().clone() for p in params]
    _step_towards(near, 1.0, [1e-4, 0.0, 0.0])  # a tiny step: the same story
    _step_towards(far, 1.0, [3.0, 0.0, 0.0])
    kept, changed = story_safe_step(opt, [near, far], 1.0, on_change="report")
    assert (kept.scale, kept.story_kept) == (1.0, True)
    assert (changed.scale, changed.story_kept) == (1.0, False) and changed.before != changed.after
    torch.testing.assert_close(params[1].detach(), before[1] + torch.tensor([3.0, 0.0, 0.0], dtype=D), rtol=0,
                               atol=1e-15)


def test_a_story_no_halving_keeps_is_left_unstepped_and_bad_input_is_refused():
    scene = Scene()
    scene.add_plane("floor", Plane())
    scene.add_ball("ball", Ball([0.0, 0.5, 0.0], [0.0, 0.0, 0.0], radius=0.1))
    opt = torch.optim.SGD([scene.balls["ball"].position], lr=1.0)
    x0 = scene.balls["ball"].position.detach().clone()
    scene.balls["ball"].position.grad = torch.tensor([0.0, -10.0, 0.0], dtype=D)  # up 10 m: no landing in 0.5 s
    [world] = story_safe_step(opt, scene, 0.5, max_halvings=1)  # 5 m up does not land either
    assert (world.scale, world.story_kept) == (0.0, True)
    assert torch.equal(scene.balls["ball"].position.detach(), x0)
    with pytest.raises(ValueError, match="on_change"):
        story_safe_step(opt, scene, 0.5, on_change="ignore")
    with pytest.raises(ValueError, match="2 worlds but 3 horizons"):
        story_safe_step(opt, [scene, scene], [0.5, 0.5, 0.5])
    other = Scene()
    other.add_ball("ball", scene.balls["ball"])  # the same ball (and parameter) in two worlds
    with pytest.raises(ValueError, match="shared by worlds 0 and 1"):
        story_safe_step(opt, [scene, other], 0.5)
    assert torch.equal(scene.balls["ball"].position.detach(), x0)  # refused before the step


def test_a_held_graph_survives_in_place_steps_and_gives_the_gradient_at_its_own_parameters():
    """A loss built on a trajectory, then an optimiser's step and an editor's step write the
    scene's parameters in place: the trajectory is a snapshot (its states and its backward are
    those of the parameters it was made with), where before backward() raised 'modified by an
    inplace operation'."""
    from sim_scenes import catching_scene
    from torchhoi.edit import BallTarget, Editor
    scene = catching_scene(hold=0.2)  # a held segment: its states are read lazily, from the snapshot
    trajectory = simulate(scene, 1.2)
    assert [str(e.kind) for e in trajectory.events][:2] == ["catch", "release"]
    t = torch.tensor([0.3, 0.6, 1.1], dtype=D)
    before = trajectory.positions(t).detach()
    loss = trajectory.positions(t).square().sum() + trajectory.contact_times().sum()
    params = [p for p in scene.parameters() if p.requires_grad]
    expected = torch.autograd.grad(loss, params, retain_graph=True, allow_unused=True)
    optimiser = torch.optim.SGD(params, lr=1e-4)
    loss.backward(retain_graph=True)
    optimiser.step()
    editor = Editor(scene, 1.2)
    x = editor.trajectory().state("ball", torch.tensor(1.1, dtype=D)).position.detach()
    editor.add(BallTarget("drag", ball="ball", time=1.1, target=(x + torch.tensor([0.0, 0.01, 0.0], dtype=D)).tolist()))
    assert editor.step().accepted
    assert not torch.equal(simulate(scene, 1.2).positions(t).detach(), before)  # the scene did move
    torch.testing.assert_close(trajectory.positions(t).detach(), before, atol=0, rtol=0)
    scene.zero_grad()
    loss.backward()
    for p, g in zip(params, expected):
        if g is None:
            assert p.grad is None
        else:
            torch.testing.assert_close(p.grad, g, atol=0, rtol=0)
