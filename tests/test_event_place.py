"""EventPlace: where an event happens, as a constraint (the ball lands at (x, z); hits a paddle
at a point). Rows on the closed-form path against jacrev through the replay, drags that move
the landing, specs, and the errors of bad input."""
import pytest
import torch

from sim_scenes import paddle_scene
from test_linear import _caught_juggling, _rows_agree
from torchhoi.edit import EditError, Editor, EventPlace, from_spec
from torchhoi.sim import Ball, Plane, Scene, detect_events, simulate

D = torch.float64


def _throw():
    """A ball in flight from the start, landing on the floor."""
    scene = Scene()
    scene.add_ball("ball", Ball([0.0, 1.0, 0.0], [1.2, 2.0, 0.3], radius=0.05))
    scene.add_plane("floor", Plane())
    return scene


def _landing(scene, t_end=1.5):
    return next(e for e in simulate(scene, t_end).events if e.kind == "plane")


def test_the_landing_place_has_the_closed_form_and_its_rows_are_jacrevs():
    scene = _throw()
    e = _landing(scene)
    # x(t) = x0 + v0 t - g t^2 / 2 meets y = r: t_c = (v_y + sqrt(v_y^2 + 2 g (y0 - r))) / g
    g = 9.81
    t_c = (2.0 + (4.0 + 2 * g * 0.95) ** 0.5) / g
    torch.testing.assert_close(e.after.position.detach(), torch.tensor([1.2 * t_c, 0.05, 0.3 * t_c], dtype=D),
                               rtol=0, atol=1e-12)
    c = EventPlace("land", ball="ball", other="floor", kind="plane", target=[1.0, 0.2], axes="xz")
    _, J = _rows_agree(scene, detect_events(scene, 1.5), 1.5, [c])
    # d x_land / d x0 = 1 (x does not change t_c); d x_land / d y0 = v_x dt_c/dy0 = v_x / (g t_c - v_y)
    columns = scene.control_slices()
    pos = columns["balls.ball.position"].start
    assert float(J[0, pos]) == pytest.approx(1.0, abs=1e-12)
    assert float(J[0, pos + 1]) == pytest.approx(1.2 / (g * t_c - 2.0), rel=1e-9)


@pytest.mark.parametrize("case", ["catch", "collider"])
def test_rows_of_the_place_of_a_catch_and_of_a_hit_on_a_moving_part_are_jacrevs(case):
    if case == "catch":
        (scene, detected), t_end = _caught_juggling(), 1.35
        e = next(e for e in detected if e.kind == "catch")
    else:
        scene, t_end = paddle_scene(), 1.0
        detected = detect_events(scene, t_end)
        e = next(e for e in detected if e.kind == "collider")
    c = EventPlace("place", ball=e.ball, other=e.other, kind=str(e.kind), target=[0.0, 0.0, 0.0])
    _rows_agree(scene, detected, t_end, [c])


def test_a_drag_moves_the_landing_and_the_editor_holds_it():
    scene = _throw()
    editor = Editor(scene, 1.5, check_rows=True)
    x = _landing(scene).after.position.detach()
    editor.add(EventPlace("land", ball="ball", other="floor", kind="plane", target=[float(x[0]), float(x[2])],
                          axes="xz"))
    goal = [float(x[0]) + 0.1, float(x[2]) - 0.05]
    for _ in range(8):
        editor.step({"land": goal})
    landed = _landing(scene).after.position.detach()
    assert [float(landed[0]), float(landed[2])] == pytest.approx(goal, abs=1e-9)
    assert str(next(iter(editor.rows().story.detected)).kind) == "plane"  # the landing is still the first event


def test_specs_round_trip_and_bad_input_is_refused_with_the_reason():
    c = EventPlace("land", ball="b", other="floor", kind="plane", occurrence=1, target=[1.0, 2.0], axes="xz")
    assert from_spec(c.spec()) == c
    with pytest.raises(ValueError, match="kind must be one of"):
        EventPlace("x", ball="b", other="floor", kind="bounce", target=[0.0])
    with pytest.raises(ValueError, match="target needs 2 values"):
        EventPlace("x", ball="b", other="floor", target=[0.0], axes="xz")
    with pytest.raises(ValueError, match="occurrence"):
        EventPlace("x", ball="b", other="floor", occurrence=-1, target=[0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="finite"):
        EventPlace("x", ball="b", other="floor", target=[float("nan"), 0.0, 0.0])


def test_an_event_that_is_not_in_the_story_is_refused_and_the_scene_is_unchanged():
    scene = _throw()
    editor = Editor(scene, 1.5)
    before = scene.flatten()
    with pytest.raises((EditError, LookupError)):
        editor.add(EventPlace("second", ball="ball", other="floor", kind="plane", occurrence=5, target=[0.0, 0.0, 0.0]))
        editor.step()
    assert torch.equal(scene.flatten(), before)
