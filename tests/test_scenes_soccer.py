"""Soccer-ball juggling: a crude keepie-uppie, then the session authors foot, knee, head, foot."""
import math

from torchhoi.edit import Editor
from torchhoi.scenes import SCENES
from torchhoi.scenes.soccer import TOUCHES


def touches(traj):
    return [(e.other, e.time.item()) for e in traj.events if e.kind == "collider"]


def test_the_session_turns_one_crude_kick_into_foot_knee_head_foot():
    entry = SCENES["soccer"]
    editor = Editor(entry.build(), entry.horizon)
    before = editor.trajectory()
    assert [o for o, _ in touches(before)] == ["right_foot"]  # the crude kick sends the ball away
    assert any(e.kind == "plane" for e in before.events)  # ... onto the floor
    motion = editor.scene.characters["player"]
    t = motion.times(60)
    crude = motion(t).detach().clone()
    reports = entry.script(editor)
    assert all(r.accepted for r in reports) and len(reports) <= 30
    assert max(editor.residuals().values()) <= 1e-6
    after = touches(editor.trajectory())
    assert [o for o, _ in after] == [c for c, _, _ in TOUCHES]
    for (_, t_k, _), (_, t_c) in zip(TOUCHES, after):
        assert abs(t_c - t_k) < 0.01  # each touch where the session planned it
    # every touch sends the ball up and the ball stays off the floor until the last touch
    events = editor.trajectory().events
    assert all(e.after[1][1] > 0.5 for e in events if e.kind == "collider")
    assert not any(e.kind == "plane" and e.time.item() < TOUCHES[-1][1] for e in events)
    # the player's motion changed, but moderately (the crude motion was nearly right)
    change = (motion(t).detach() - crude).abs().max()
    assert 0.05 < change.item() < math.radians(45)
    assert editor.scene.flatten().numel() > 200
