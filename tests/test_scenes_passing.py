"""Two jugglers passing six balls: every pass is caught by the other juggler's opposite hand."""
from torchhoi.edit import Editor
from torchhoi.scenes import SCENES
from torchhoi.scenes.passing import PASS_FLIGHT, PASSES


def test_two_crude_jugglers_end_up_passing_six_balls():
    entry = SCENES["passing"]
    editor = Editor(entry.build(), entry.horizon)
    assert set(editor.scene.characters) == {"A", "B"} and len(editor.scene.balls) == 6
    before = editor.trajectory()
    assert not any(k == "catch" for k, _, _ in before.signature)
    reports = entry.script(editor)
    assert reports and all(r.accepted for r in reports)
    assert max(editor.residuals().values()) <= 1e-6
    after = editor.trajectory()
    story = {}
    for kind, ball, other in after.signature:
        story.setdefault(ball, []).append((kind, other))
    for k, (thrower, catcher) in enumerate(PASSES):
        assert story[f"b{k}"] == [("release", f"throw_b{k}"), ("catch", f"catch_b{k}")]
        catch = next(e for e in after.events if e.kind == "catch" and e.ball == f"b{k}")
        assert abs(catch.time.item() - (0.3 + 0.2 * k + PASS_FLIGHT)) < 0.05
        # the catching hand belongs to the other juggler
        assert editor.scene.grasps[f"catch_b{k}"].collider == catcher and catcher[0] != thrower[0]
