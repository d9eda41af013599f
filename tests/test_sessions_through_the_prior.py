"""The paper's sessions through the shipped pose prior, kept inside the data (issue: edits that
stay human): each ends with every constraint held and every joint inside the data's range.
Slow (~10 minutes: juggling's session through the prior takes ~8 on one core); soccer's runs
in the default suite (``test_demo``)."""
import pytest

from torchhoi.demo import run_demo
from torchhoi.motion import DATA_RANGE


@pytest.mark.slow
def test_juggling_and_baseball_through_the_prior_end_inside_the_data_with_every_constraint_held(tmp_path):
    report = run_demo(["juggling", "baseball"], tmp_path, video=False, progress=False, natural=False, prior=True)
    for name, scene in report["scenes"].items():
        p = scene["prior"]
        assert p["status"] == "ok", (name, p["status"])
        assert p["max_residual"] <= 1e-8, name
        assert p["naturalness"] <= p["data_range"] == DATA_RANGE, name
        assert p["max_joint_change_deg"] > 0, name
    # the spline session leaves the data on both; through the prior it stays inside
    assert all(s["prior"]["naturalness_spline"] > DATA_RANGE for s in report["scenes"].values())
