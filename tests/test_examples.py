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
