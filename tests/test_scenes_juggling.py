"""The three-ball juggling scene: crude input, then the scripted session makes it juggle."""
from torchhoi.edit import Editor
from torchhoi.scenes import SCENES
from torchhoi.scenes.juggling import FLIGHT, PLAN


def per_ball(signature):
    story = {}
    for kind, ball, other in signature:
        story.setdefault(ball, []).append(kind)
    return story


def test_crude_input_throws_nowhere_and_the_session_makes_every_throw_a_catch():
    entry = SCENES["juggling"]
    editor = Editor(entry.build(), entry.horizon)
    before = editor.trajectory()
    for ball, story in per_ball(before.signature).items():  # thrown weakly, they bounce on the floor
        assert story[0] == "release" and "catch" not in story and "plane" in story, (ball, story)
    reports = entry.script(editor)
    assert all(r.accepted for r in reports) and len(reports) <= 15
    assert max(editor.residuals().values()) <= 1e-6
    after = editor.trajectory()
    assert per_ball(after.signature) == {"b0": ["release", "catch"], "b1": ["release", "catch"],
                                         "b2": ["release", "catch"]}
    catches = {e.ball: e.time.item() for e in after.events if e.kind == "catch"}
    for ball, _, release, _ in PLAN:
        assert abs(catches[ball] - (release + FLIGHT)) < 0.05  # caught where the session asked
    throws = {e.ball: e.after[1] for e in after.events if e.kind == "release"}
    assert all(v[1] > 1.5 for v in throws.values())  # real upward throws (the crude ones were weak)
    assert editor.scene.flatten().numel() > 200
