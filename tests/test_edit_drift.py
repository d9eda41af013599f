"""Edits never drift: after every accepted step the preserved constraints hold to 1e-10 (Newton
corrections with fresh rows, or a shorter step), and every step honours ``max_drag``, a bare
``step()`` after a far drag included (issue 18 item 5: the pin was 7e-5 m off after a drag of the
part the ball hit, 1.9e-3 m after the bare step, which moved the far target all the way)."""
import pytest
import torch

from sim_scenes import paddle_scene
from torchhoi.edit import BallTarget, Editor, PartTarget

D = torch.float64


@pytest.fixture
def pinned():
    """The paddle scene with the ball pinned after three paddle hits and the paddle's root held."""
    scene = paddle_scene()
    editor = Editor(scene, 2.0)
    traj = editor.trajectory()
    assert sum(e.kind == "collider" for e in traj.detected) == 3
    x = traj.state("ball", torch.tensor(1.6, dtype=D)).position.detach()
    editor.add(BallTarget("pin", ball="ball", time=1.6, target=x.tolist()))
    editor.add(PartTarget("root", character="hand", joint="base", time=1.0, target=[0.0, 0.0, 0.0]))
    editor.constraints["root"].target = editor.values()[-3:].tolist()  # held where it is
    return editor


def _root(editor):
    return torch.tensor(editor.constraints["root"].target, dtype=D)


def test_dragging_the_part_the_ball_hit_keeps_the_pin(pinned):
    for _ in range(6):
        report = pinned.step({"root": (_root(pinned) + torch.tensor([0.0, 0.02, 0.0], dtype=D)).tolist()})
        assert report.accepted
        assert report.residuals["pin"] <= 1e-10 and report.residuals["root"] <= 1e-10
    assert max(pinned.residuals().values()) <= 1e-10


def test_a_bare_step_after_a_far_drag_honours_max_drag_and_keeps_the_pin(pinned):
    far = _root(pinned) + torch.tensor([0.0, 0.0, 1.8], dtype=D)
    report = pinned.step({"root": far.tolist()})
    assert report.accepted and report.residuals["pin"] <= 1e-10
    for _ in range(2):
        before = pinned.values()[-3:].clone()
        report = pinned.step()  # no new targets: it goes on towards the far one
        assert report.accepted and report.residuals["pin"] <= 1e-10
        moved = (pinned.values()[-3:] - before).norm().item()
        assert moved == pytest.approx(pinned.max_drag, rel=1e-6)


def test_a_reach_solves_for_far_targets_and_keeps_the_rest(pinned):
    pinned.constraints["root"].target = (_root(pinned) + torch.tensor([0.0, 0.1, 0.05], dtype=D)).tolist()
    reports = [pinned.step(reach=True) for _ in range(3)]
    assert all(r.accepted for r in reports)
    assert max(pinned.residuals().values()) <= 1e-10  # 0.11 m in up to 3 steps of max_drag 0.05


def test_a_step_whose_corrections_cannot_hold_the_pin_is_shortened(pinned, monkeypatch):
    calls = []
    real = Editor._correct

    def weak(self, u0, u1, values, J, C, keep, goal, *args, **kwargs):
        calls.append(float(torch.linalg.vector_norm(u1 - u0)))
        out = real(self, u0, u1, values, J, C, keep, goal, *args, **kwargs)
        return (*out[:2], 1.0) if len(calls) == 1 else out  # the first length: pretend it stays 1 m off

    monkeypatch.setattr(Editor, "_correct", weak)
    report = pinned.step({"root": (_root(pinned) + torch.tensor([0.0, 0.02, 0.0], dtype=D)).tolist()})
    assert report.accepted and report.eps == 0.5 and len(calls) == 2
    assert calls[1] == pytest.approx(calls[0] / 2, rel=1e-9)
    assert report.residuals["pin"] <= 1e-10


def test_a_step_that_only_drags_takes_no_corrections(monkeypatch):
    """(A viewer's drag: one constraint, dragged; the next drag aims afresh.) Its step evaluates the
    scene once past its start; adding a preserved pin brings the corrections back."""
    scene = paddle_scene()
    editor = Editor(scene, 2.0)
    x = editor.trajectory().state("ball", torch.tensor(0.3, dtype=D)).position.detach()
    editor.add(BallTarget("drag", ball="ball", time=0.3, target=x.tolist()))
    calls = []
    real = Editor._fast_rows

    def counted(self, u, *args, **kwargs):
        calls.append(u.clone())
        return real(self, u, *args, **kwargs)

    monkeypatch.setattr(Editor, "_fast_rows", counted)
    report = editor.step({"drag": (x + torch.tensor([0.0, 0.01, 0.0], dtype=D)).tolist()})
    assert report.accepted and len({tuple(u.tolist()) for u in calls}) == 2  # its start and its trial
    editor.add(BallTarget("pin", ball="ball", time=1.6, target=editor.trajectory().state(
        "ball", torch.tensor(1.6, dtype=D)).position.detach().tolist()))
    calls.clear()
    report = editor.step({"drag": (x + torch.tensor([0.0, 0.02, 0.0], dtype=D)).tolist()})
    assert report.accepted and report.residuals["pin"] <= 1e-10
    assert len({tuple(u.tolist()) for u in calls}) >= 3  # and at least one correction
