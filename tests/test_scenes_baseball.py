"""The baseball scene: two real characters; the edited pitch meets the bat, also after the batter moves."""
import torch

from torchhoi.edit import Editor
from torchhoi.motion import BodyPart
from torchhoi.scenes import SCENES
from torchhoi.scenes.baseball import FLIGHT, meet_the_bat, move_the_batter


def check_hit(editor):
    after = editor.trajectory()
    kinds = [(k, o) for k, _, o in after.signature]
    assert kinds[0] == ("release", "pitch") and kinds[1] == ("collider", "bat")
    release, hit = after.events[0].time.item(), after.events[1].time.item()
    assert abs(hit - (release + FLIGHT)) < 0.02
    incoming, outgoing = after.events[1].before[1], after.events[1].after[1]
    assert outgoing.norm() > incoming.norm()  # batted: faster after the hit
    assert editor.residuals() == {"keep_hit": 0.0}


def test_the_captured_pitch_misses_the_edited_one_is_hit_and_it_adapts_when_the_batter_moves():
    entry = SCENES["baseball"]
    editor = Editor(entry.build(), entry.horizon)
    scene = editor.scene
    assert set(scene.characters) == {"pitcher", "batter"}
    pitcher = scene.characters["pitcher"]
    before = editor.trajectory()
    assert [k for k, _, _ in before.signature][:2] == ["release", "plane"]  # into the ground
    assert pitcher.alpha.item() == 0.0
    release0 = scene.grasps["pitch"].release_time.item()
    reports = meet_the_bat(editor)
    assert reports and all(r.accepted for r in reports)
    assert max(reports[-1].residuals.values()) < 1e-9  # the ball reached the sweet spot on time
    check_hit(editor)
    alpha1, release1 = pitcher.alpha.item(), scene.grasps["pitch"].release_time.item()
    assert 0.3 < alpha1 < 1.0 and release1 != release0  # the blend weight and the release did the work
    batter = BodyPart.on(scene.characters["batter"], "Hips")
    t = torch.tensor(scene.contact_time, dtype=torch.float64)
    with torch.no_grad():
        hips0 = batter.state(t).position
    reports = move_the_batter(editor, further=0.5, aside=0.3)
    assert reports and all(r.accepted for r in reports)
    with torch.no_grad():
        moved = batter.state(t).position - hips0
    assert abs(moved.norm().item() - (0.5 ** 2 + 0.3 ** 2) ** 0.5) < 1e-9 and abs(moved[1].item()) < 1e-12
    check_hit(editor)
    assert pitcher.alpha.item() != alpha1 and scene.grasps["pitch"].release_time.item() != release1
    assert torch.isfinite(scene.flatten()).all()
