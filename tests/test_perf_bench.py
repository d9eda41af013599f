"""The performance benchmark's pieces on small inputs: a scene row, a scaling row, batched
throughput and the plots (the full run is `tools/bench.py perf`, minutes long)."""
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
import perf_bench  # noqa: E402

from torchhoi.scenes import SCENES  # noqa: E402


def test_a_scene_row_measures_the_step_its_parts_and_central_differences():
    entry = SCENES["kick"]
    row = perf_bench.bench_scene("kick", entry.build, entry.horizon, entry.script, repeats=2, fd_columns=6,
                                 jacrev=False)
    for key in ("n_controls", "n_contacts", "step_ms_median", "fd_step_ms_median", "speedup_vs_fd", "detect_ms",
                "track_ms", "rows_ms", "kkt_ms"):
        assert row[key] > 0, key
    assert row["fast_path"] and row["steps_accepted"] == row["steps"]
    assert row["fd_columns"] == 6 and row["fd_max_rel_diff"] < 1e-4  # the rows are the derivatives


def test_scaling_rows_and_slopes():
    row = perf_bench._world_step(2, balls=2, duration=1.0)
    assert row["n_contacts"] > 0 and row["step_ms"] > 0 and row["n_controls"] > 0
    rows = [{"x": x, "step_ms": 3.0 * x ** 1.5} for x in (1.0, 2.0, 4.0)]
    assert perf_bench._slope(rows, "x") == pytest.approx(1.5)


def test_simulate_scaling_rows_count_balls_events_and_time(monkeypatch):
    from torchhoi.scenes import worlds
    real = worlds.ball_box
    monkeypatch.setattr(worlds, "ball_box", lambda balls: real(balls // 8))  # (2, 4, 8 balls: seconds)
    rows, growth = perf_bench.bench_scaling_simulate(quick=True)
    assert [r["balls"] for r in rows] == [16, 32, 64]
    assert all(r["events"] > 0 and r["ms"] > 0 for r in rows)
    assert rows[-1]["events"] > rows[0]["events"]  # more balls, more events
    assert set(growth) == {"simulate_vs_balls", "simulate_vs_events"}
    assert rows[0]["edit_step_ms"] > 0 and "edit_step_ms" not in rows[1]  # (quick: the smallest box only)


def test_a_ball_box_has_its_balls_clear_of_each_other_and_the_walls():
    from torchhoi.scenes.worlds import ball_box
    from torchhoi.sim import simulate
    scene = ball_box(9, seed=3)
    assert len(scene.balls) == 9 and len(scene.planes) == 5
    traj = simulate(scene, 0.5)  # (a ball inside a wall or another would be refused)
    assert any(e.kind == "plane" for e in traj.detected)


def test_batched_throughput_rows():
    rows = perf_bench.bench_batched([1, 8], "cpu")
    assert [r["batch"] for r in rows] == [1, 8] and all(r["scenes_per_s"] > 0 for r in rows)


def test_plots_are_written(tmp_path):
    pytest.importorskip("matplotlib")
    result = {"scaling": [{"sweep": s, "n_contacts": c, "n_controls": 10 * c, "characters": c, "step_ms": c}
                          for s in ("balls", "duration", "knot_spacing", "characters") for c in (1, 2)],
              "batched": [{"device": "cpu", "batch": b, "scenes_per_s": 10.0 * b} for b in (1, 4)],
              "scenes": {"a": {"step_ms_median": 3.0}, "b": {"step_ms_median": 30.0}}}
    written = perf_bench.plot(result, tmp_path)
    assert {p.name for p in written} == {"scaling.png", "batched.png", "scenes.png"}
    assert all(p.stat().st_size > 1000 for p in written)


@pytest.mark.filterwarnings("ignore:.*is deprecated:DeprecationWarning")  # torch.compile's own imports
@pytest.mark.filterwarnings("ignore:.*is deprecated:FutureWarning")
def test_compiled_kinematics_match_eager():
    """The optional compiled kernel (padded sizes) gives the eager values."""
    from torchhoi.motion import BodyPart
    from torchhoi.motion import jets
    from torchhoi.scenes import three_paddles
    scene = three_paddles(1.0)
    motion = scene.characters["paddler"]
    points = [BodyPart.on(motion, "p0", [0.0, 0.3, 0.0]), BodyPart.on(motion, "p2")]
    times = torch.linspace(0.1, 0.9, 5, dtype=torch.float64)
    eager = jets.point_values(points, times)
    jets.set_compiled(True)
    try:
        compiled = jets.point_values(points, times)
    except torch._dynamo.exc.BackendCompilerFailed as exc:  # no working C++ toolchain for inductor: the
        pytest.skip(f"torch.compile's backend unavailable here: {exc}")  # option unavailable, not broken
    finally:
        jets.set_compiled(False)
    for a, b in zip(eager, compiled):
        assert torch.allclose(a, b, atol=1e-12)
    assert 64 in jets.compiled_sizes()
    # other points on the same joints: not the first call's offsets
    moved = [BodyPart.on(motion, "p0", [0.1, -0.2, 0.05]), BodyPart.on(motion, "p2", [0.0, 0.0, 0.3])]
    eager = jets.point_values(moved, times)
    jets.set_compiled(True)
    try:
        compiled = jets.point_values(moved, times)
    finally:
        jets.set_compiled(False)
    for a, b in zip(eager, compiled):
        assert torch.allclose(a, b, atol=1e-12)


def test_ab_step_compares_a_commit_with_the_working_tree_in_one_process():
    import ab_step
    out = ab_step.main(["HEAD", "--scene", "kick", "--rounds", "3", "--steps", "1"])
    assert out["ref"]["steps"] == out["tree"]["steps"] == 3
    assert 0 < out["ratio_paired"] < 10  # the median of the three rounds' ratios
    assert out["ref"]["median_ms"] > 0 and out["tree"]["median_ms"] > 0
    assert out["ratio_tree_over_ref"] == pytest.approx(out["tree"]["median_ms"] / out["ref"]["median_ms"], rel=1e-2)
    assert "torchhoi_ref" in sys.modules and sys.modules["torchhoi_ref"].__file__ != sys.modules["torchhoi"].__file__
