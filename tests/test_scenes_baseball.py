"""The baseball scene: two real characters; the edited pitch meets the bat."""
import torch

from torchhoi.edit import Editor
from torchhoi.scenes import SCENES
from torchhoi.scenes.baseball import FLIGHT


def test_the_captured_pitch_misses_and_the_edited_one_is_hit_by_the_bat():
    entry = SCENES["baseball"]
    editor = Editor(entry.build(), entry.horizon)
    scene = editor.scene
    assert set(scene.characters) == {"pitcher", "batter"}
    before = editor.trajectory()
    assert [k for k, _, _ in before.signature][:2] == ["release", "plane"]  # into the ground
    reports = entry.script(editor)
    assert reports and all(r.accepted for r in reports)
    assert max(reports[-1].residuals.values()) < 1e-9  # the ball reached the sweet spot on time
    after = editor.trajectory()
    kinds = [(k, o) for k, _, o in after.signature]
    assert kinds[0] == ("release", "pitch") and kinds[1] == ("collider", "bat")
    release, hit = after.events[0].time.item(), after.events[1].time.item()
    assert abs(hit - (release + FLIGHT)) < 0.02
    incoming, outgoing = after.events[1].before[1], after.events[1].after[1]
    assert outgoing.norm() > incoming.norm()  # batted: faster after the hit
    assert editor.residuals() == {"keep_hit": 0.0}
    assert torch.isfinite(editor.scene.flatten()).all()
