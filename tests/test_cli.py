"""python -m torchhoi info."""
import subprocess
import sys
from pathlib import Path

from torchhoi.cli import main


def test_info_describes_every_shipped_clip(capsys):
    assert main(["info"]) == 0
    out = capsys.readouterr().out
    assert "cmu_02_02_walk.bvh" in out and "cmu_10_03_soccer_kick_daz.bvh" in out
    assert "31 joints, 7 end sites" in out and "43 joints, 14 end sites" in out
    assert "132 channels, 54 editable" in out and "ZXY x42, ZYX x1" in out
    assert "299 at 120 fps = 2.483 s" in out
    assert "height 0.9" in out  # hips in metres


def test_info_on_a_path_with_tree_and_errors(tmp_path, capsys, tiny_bvh):
    assert main(["info", str(tiny_bvh), "--tree"]) == 0
    out = capsys.readouterr().out
    assert "file units (pass --scale)" in out and "b  [Xrotation]" in out
    bad = tmp_path / "bad.bvh"
    bad.write_text("HIERARCHY\nROOT r\n{\nOFFSET 0 0\n}\n")
    assert main(["info", str(bad), str(tmp_path / "missing.bvh")]) == 1
    out = capsys.readouterr().out
    assert "bad.bvh:5: expected OFFSET z (a number), found '}'" in out
    assert "missing.bvh" in out


def test_module_entry_point_runs():
    result = subprocess.run([sys.executable, "-m", "torchhoi", "info", "cmu_124_01_baseball_pitch.bvh"],
                            capture_output=True, text=True, cwd=Path(__file__).parent, check=True)
    assert "644 at 120 fps" in result.stdout


def test_render_command_lists_and_writes_png_and_gif(tmp_path, capsys):
    assert main(["render", "--list"]) == 0
    listed = capsys.readouterr().out
    assert "kick" in listed and "paddles" in listed
    assert main(["render", "kick", "--out", str(tmp_path), "--gif", "--fps", "4"]) == 0
    import imageio.v3 as iio
    image = iio.imread(tmp_path / "kick.png")
    assert image.shape == (480, 640, 3) and image.std() > 10
    frames = iio.imread(tmp_path / "kick.gif", index=None)
    assert frames.shape[0] == 6  # the volley from its toss (0.6 s) to 1.9 s, at 4 fps
    assert main(["render", "nosuch", "--out", str(tmp_path)]) == 2


def test_demo_and_render_take_one_torch_thread_unless_omp_num_threads_is_set():
    import os
    import subprocess
    import sys

    script = ("import torch; torch.set_num_threads(2); from torchhoi.cli import main; "
              "main(['render', '--list']); print(torch.get_num_threads())")
    env = {k: v for k, v in os.environ.items() if k != "OMP_NUM_THREADS"}
    for extra, threads in (({}, "1"), ({"OMP_NUM_THREADS": "2"}, "2")):
        run = subprocess.run([sys.executable, "-c", script], env={**env, **extra}, capture_output=True, text=True,
                             timeout=300)
        assert run.returncode == 0, run.stderr[-2000:]
        assert run.stdout.strip().splitlines()[-1] == threads, extra
