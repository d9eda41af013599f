"""The README's main job: the demo edits the built-in scenes and writes its files."""
import json

import torchhoi
from torchhoi.cli import main
from torchhoi.demo import run_demo


def test_demo_on_the_kick_writes_videos_motion_and_a_report(tmp_path, capsys):
    assert main(["demo", "kick", "--out", str(tmp_path), "--fps", "3"]) == 0
    assert "kick:" in capsys.readouterr().out
    report = json.loads((tmp_path / "report.json").read_text())
    kick = report["scenes"]["kick"]
    assert kick["max_residual"] <= 1e-6 and kick["accepted_steps"] == kick["edit_steps"] >= 1
    assert kick["n_contacts"] >= 1 and kick["n_controls"] > 1000 and kick["n_constraints"] == 2
    for f in kick["files"]:
        assert (tmp_path / "kick" / f.split("/")[-1]).stat().st_size > 0
    skel, clip = torchhoi.read_bvh(tmp_path / "kick" / "kicker.bvh", scale=1.0)  # (exports are in metres)
    assert skel.n_joints == 43 and clip.n_frames > 100


def test_every_scripted_session_ends_with_its_constraints_satisfied(tmp_path):
    report = run_demo(None, tmp_path, video=False, progress=False)
    assert set(report["scenes"]) == {"baseball", "kick", "juggling", "paddles", "passing", "soccer"}
    for name, r in report["scenes"].items():
        assert r["max_residual"] <= 1e-6, name
        assert r["accepted_steps"] == r["edit_steps"], name
    assert main(["demo", "nosuch", "--out", str(tmp_path)]) == 2
