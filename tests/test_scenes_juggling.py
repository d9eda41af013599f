"""The three-ball juggling scene: crude input, then the scripted session makes it a cascade."""
import itertools

import pytest
import torch

from torchhoi.edit import Clearance, Editor
from torchhoi.scenes import SCENES
from torchhoi.scenes.juggling import cascade_plan
from torchhoi.scenes.juggling_session import flight_windows


def per_ball(signature):
    story = {}
    for kind, ball, other in signature:
        story.setdefault(ball, []).append(kind)
    return story


def test_cascade_plan_alternates_hands_and_rethrows_each_ball_three_beats_later():
    plan = cascade_plan(6)
    assert [p[1] for p in plan] == ["rhand", "lhand"] * 3 and [p[0] for p in plan] == ["b0", "b1", "b2"] * 2
    for (ball, _, release, catcher, catch), again in zip(plan, plan[3:]):
        assert again[0] == ball and again[1] == catcher and abs(again[2] - release - 1.2) < 1e-12
        assert abs(catch - release - 0.6) < 1e-12


def test_crude_input_throws_nowhere_and_the_session_makes_a_cascade_with_a_saved_miss():
    entry = SCENES["juggling"]
    editor = Editor(entry.build(), entry.horizon)
    scene = editor.scene
    before = editor.trajectory()
    assert not any(kind == "catch" for kind, _, _ in before.signature)  # thrown weakly, nothing is caught
    reports = entry.script(editor)
    assert all(r.accepted for r in reports)
    assert max(editor.residuals().values()) <= 1e-6
    after = editor.trajectory()
    assert per_ball(after.signature) == {b: ["release", "catch", "release", "catch"] for b in ("b0", "b1", "b2")}
    catches = sorted((e.time.item(), e.ball) for e in after.events if e.kind == "catch")
    for (t, ball), (b, _, _, _, planned) in zip(catches, scene.cascade):
        late = 0.05 if b == scene.cascade[-1][0] and planned == scene.cascade[-1][4] else 0.0  # the saved miss
        assert ball == b and abs(t - planned - late) < 0.01, (ball, t, planned)
    throws = [e.after[1] for e in after.events if e.kind == "release"]
    assert len(throws) == 6 and all(v[1] > 1.5 for v in throws)  # real upward throws
    # the miss was saved by the blend toward the forward-leaning catch, not by the arms alone
    assert 0.1 < scene.characters["juggler"].alpha.item() < 1.0
    # flying balls keep their distance (at the clearance samples) and never hit each other
    assert not any(kind == "ball" for kind, _, _ in after.signature)
    assert [c for c in editor.constraints.values() if isinstance(c, Clearance)]
    t = torch.linspace(0.0, entry.horizon, 3301, dtype=torch.float64)
    with torch.no_grad():
        x = {b: after.state(b, t).position for b in scene.balls}
    for a, b in itertools.combinations(scene.balls, 2):
        both = torch.ones_like(t, dtype=torch.bool)
        for ball, mask in ((a, torch.zeros_like(both)), (b, torch.zeros_like(both))):
            for s, e in flight_windows(after, ball, 0.0):
                mask |= (t > s + 0.02) & (t < e - 0.02)
            both &= mask
        gap = (x[a] - x[b]).norm(dim=-1)[both]
        # (0.2 m is asked at 16 samples of each window; between them, and outside the windows after
        # later edits, a pair may come a little closer: 0.179 m after the Newton-corrected session)
        assert gap.numel() == 0 or gap.min() > 0.17, (a, b)
    assert scene.flatten().numel() > 200


def test_the_scene_module_still_answers_the_sessions_names():
    import torchhoi.scenes.juggling as scene_module
    import torchhoi.scenes.juggling_session as session

    for name in session.__all__:  # (the session lived in the scene's module before)
        assert getattr(scene_module, name) is getattr(session, name)
    with pytest.raises(AttributeError, match="no attribute 'nosuch'"):
        scene_module.nosuch
    assert SCENES["juggling"].script is session.make_it_juggle


_TWO_THREADS = """
import json
from torchhoi.edit import Editor, stay_natural
from torchhoi.motion import naturalness
from torchhoi.scenes import SCENES
entry = SCENES["juggling"]
editor = Editor(entry.build(), entry.horizon)
stay_natural(editor)
entry.script(editor)
print(json.dumps({"residual": max(editor.residuals().values()),
                  "naturalness": naturalness(editor.scene.characters["juggler"]).score}))
"""


@pytest.mark.slow
def test_the_session_kept_inside_the_data_finishes_with_two_torch_threads():
    """Two intra-op threads from the start (a fresh process: this suite runs on one) round
    differently and move the session's path; with catches' arrivals kept 10 ms before them,
    keep_apart's second round conflicted with catch 5's arrival and the session stopped."""
    import json
    import os
    import subprocess
    import sys

    from torchhoi.motion import DATA_RANGE

    env = dict(os.environ, OMP_NUM_THREADS="2")
    run = subprocess.run([sys.executable, "-c", _TWO_THREADS], env=env, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-2000:]
    result = json.loads(run.stdout.strip().splitlines()[-1])
    assert result["residual"] <= 1e-8 and result["naturalness"] <= DATA_RANGE
