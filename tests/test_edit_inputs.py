"""The editor refuses bad input with an EditError naming the reason, and changes nothing: drag
targets that are not numbers, constraint times outside the horizon, undo/redo counts, and trial
steps into scenes the simulator refuses (issue 18 item 6; each failed before)."""
import math

import pytest
import torch

from torchhoi.edit import BallTarget, EditError, Editor
from sim_scenes import bouncing_ball

D = torch.float64


@pytest.mark.parametrize("target", [None, "up", [0.1, "x", 0.0], object()])
def test_a_drag_target_that_is_not_numbers_is_refused(target):
    ed = Editor(bouncing_ball(), 2.0)
    ed.add(BallTarget("pin", ball="b", time=0.4, target=[0.4, 1.0, 0.1]))
    u = ed.scene.flatten().clone()
    with pytest.raises(EditError, match="drag target for 'pin' must be numbers"):
        ed.step({"pin": target})
    assert torch.equal(ed.scene.flatten(), u) and ed.constraints["pin"].target == [0.4, 1.0, 0.1]


def test_constraint_times_outside_the_horizon_are_refused():
    ed = Editor(bouncing_ball(), 2.0)
    with pytest.raises(EditError, match=r"t = 2.5 s, outside the editor's horizon \[0, 2\] s"):
        ed.add(BallTarget("late", ball="b", time=2.5, target=[0.0, 0.0, 0.0]))
    with pytest.raises(EditError, match="t = -0.1 s"):
        ed.add(BallTarget("early", ball="b", time=-0.1, target=[0.0, 0.0, 0.0]))
    assert ed.names() == []
    ed.add(BallTarget("end", ball="b", time=2.0, target=[0.0, 0.0, 0.0]))  # the horizon itself is in


@pytest.mark.parametrize("steps", [-1, 1.5, "1", True])
def test_undo_and_redo_take_whole_non_negative_counts(steps):
    ed = Editor(bouncing_ball(), 2.0, max_drag=math.inf)
    ed.add(BallTarget("pin", ball="b", time=0.4, target=[0.45, 1.0, 0.1]))
    assert ed.step().accepted
    u = ed.scene.flatten().clone()
    for call in (ed.undo, ed.redo):
        with pytest.raises(EditError, match="steps must be a whole number >= 0"):
            call(steps)
        assert torch.equal(ed.scene.flatten(), u)
    ed.undo(0)
    assert torch.equal(ed.scene.flatten(), u)
    ed.undo(1)
    assert not torch.equal(ed.scene.flatten(), u)


def test_a_step_into_a_scene_the_simulator_refuses_is_shortened_or_refused():
    s = bouncing_ball()
    ed = Editor(s, 1.0, max_drag=math.inf)
    # pin the ball's start below the ground's reach (centre 0.05 m up, radius 0.1): the full step
    # starts it inside the ground, half of it does not
    ed.add(BallTarget("start", ball="b", time=0.0, target=[0.0, 0.05, 0.0]))
    report = ed.step()
    assert report.accepted and report.eps == 0.5
    assert s.balls["b"].position[1].item() == pytest.approx(0.525)
    # from (almost) touching the ground, every step length starts it inside: refused, unchanged
    with torch.no_grad():
        s.balls["b"].position[1] = 0.1 + 1e-12
    u = s.flatten().clone()
    report = ed.step()
    assert not report.accepted and "simulator refuses" in report.reason and "inside plane 'ground'" in report.reason
    assert torch.equal(s.flatten(), u)


def test_edits_keep_every_restitution_within_its_bounds():
    s = bouncing_ball()  # the ground's restitution is 1: an edit that wants livelier bounces must not raise it
    ed = Editor(s, 1.5, max_drag=math.inf)
    t_bounce = next(e.time for e in ed.trajectory().detected if e.kind == "plane")
    late = t_bounce + 0.3
    height = ed.trajectory().state("b", torch.tensor(late, dtype=D)).position[1].item()
    ed.add(BallTarget("higher", ball="b", time=late, target=[height + 0.05], axes="y"))
    unbounded = torch.linalg.pinv(ed.rows().J) @ -ed.rows().C  # the unbounded minimum-norm step
    columns = dict((name, i) for i, name in s.restitution_columns())
    assert unbounded[columns["planes.ground.restitution"]] > 0  # would push it past 1
    for _ in range(3):
        assert ed.step().accepted
    assert max(ed.residuals().values()) < 1e-9
    for name, i in columns.items():
        assert -1e-10 <= s.flatten()[i].item() <= 1 + 1e-10, name  # (held to the editor's hold_tol)
    assert s.planes["ground"].restitution.item() == pytest.approx(1.0, abs=1e-10)
