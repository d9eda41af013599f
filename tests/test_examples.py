"""Every example runs headless with tiny settings."""
import importlib.util
from pathlib import Path

import torch

import torchhoi

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def load(name):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_pose_and_write(tmp_path, capsys):
    path = load("pose_and_write").main(["--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert "right-foot speed peaks at" in out and "turned by 30.0 degrees" in out
    skel, clip = torchhoi.read_bvh(path, scale=torchhoi.CENTIMETRE)
    _, original = torchhoi.read_bvh(torchhoi.data.path("cmu_10_03_soccer_kick_daz.bvh"),
                                    scale=torchhoi.CENTIMETRE, drop_first_frame=True)
    changed = (clip.dofs - original.dofs).abs().amax(0) > 1e-9
    assert [skel.dof_names[i] for i in torch.nonzero(changed).flatten()] == ["head.Yrotation"]


def test_train_throws_learns_through_the_simulator(capsys):
    result = load("train_throws").main(["--steps", "20", "--throws", "2"])
    assert result["loss"][-1] < 0.1 * result["loss"][0]
    # plain Adam steps on the release times move bounces after the landing in or out of the horizon:
    # the report says so (the loss, of the first landing only, does not mind)
    assert 1 <= result["stories_changed"] < 2 * 20
    assert "learnt release times" in capsys.readouterr().out


def test_learned_prior_and_pose_examples_have_a_main():
    for name in ("learned_prior", "pose_and_write", "train_throws"):
        assert callable(load(name).main)
