"""The README's main job: the demo edits the built-in scenes and writes its files."""
import json
from html.parser import HTMLParser
from pathlib import Path

import torchhoi
from torchhoi.cli import main
from torchhoi.demo import run_demo


def iio_read(path):
    import imageio.v3 as iio
    return iio.imread(path)


def test_demo_on_the_kick_writes_videos_motion_and_a_report(tmp_path, capsys):
    assert main(["demo", "kick", "--out", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    assert "kick:" in printed and "kept inside the data: ok" in printed
    report = json.loads((tmp_path / "report.json").read_text())
    kick = report["scenes"]["kick"]
    assert kick["max_residual"] <= 1e-6 and kick["accepted_steps"] == kick["edit_steps"] >= 1
    assert kick["n_contacts"] >= 1 and kick["n_controls"] > 1000 and kick["n_constraints"] == 2
    for f in kick["files"]:
        assert (tmp_path / "kick" / f.split("/")[-1]).stat().st_size > 0
    names = {Path(f).name for f in kick["files"]}
    assert {"after.mp4", "before_after.mp4", "after.gif", "before.gif", "onion.png", "contacts.png", "scene.npz",
            "natural.mp4"} <= names
    assert kick["natural"]["status"] == "ok" and kick["natural"]["naturalness"] <= kick["natural"]["data_range"]
    onion = iio_read(tmp_path / "kick" / "onion.png")
    assert onion.shape[:2] == (720, 1280) and onion.std() > 5  # the still with onion-skin frames, not blank
    assert "onion.png" in (tmp_path / "index.html").read_text()
    import imageio.v3 as iio
    for movie in ("after.mp4", "before_after.mp4", "natural.mp4"):
        meta = iio.immeta(tmp_path / "kick" / movie, plugin="pyav") if _has_pyav() else \
            iio.immeta(tmp_path / "kick" / movie)
        frame = iio.imread(tmp_path / "kick" / movie, index=10)
        assert frame.shape == (720, 1280, 3) and frame.std() > 5  # 1280x720, not blank
        assert meta["fps"] >= 30
    framing = kick["framing"]
    # the whole 11 m flight in the picture and the kicker covering 5% of it (close up in the inset)
    assert framing["not_blank"] and framing["paths_inside"] and framing["body_fraction"] >= 0.05
    _check_index(tmp_path)
    skel, clip = torchhoi.read_bvh(tmp_path / "kick" / "kicker.bvh", scale=1.0)  # (exports are in metres)
    assert skel.n_joints == 43 and clip.n_frames > 100


def test_every_scripted_session_ends_with_its_constraints_satisfied(tmp_path):
    report = run_demo(None, tmp_path, video=False, progress=False)
    assert set(report["scenes"]) == {"baseball", "kick", "juggling", "paddles", "passing", "soccer"}
    for name, r in report["scenes"].items():
        assert r["max_residual"] <= 1e-6, name
        assert r["accepted_steps"] == r["edit_steps"], name
    # each session with a person again, kept inside the data: where it finishes, every constraint
    # holds and every joint is inside the data's range, beside what the spline session gives
    kept = {name: r["natural"] for name, r in report["scenes"].items() if "natural" in r}
    assert set(kept) == {"baseball", "kick", "juggling", "passing", "soccer"}  # (paddles: no person)
    for name, n in kept.items():
        assert n["status"] == "ok" or n["status"].startswith("stopped: "), (name, n["status"])
        if n["status"] == "ok":
            assert n["max_residual"] <= 1e-8 and n["naturalness"] <= n["data_range"] == torchhoi.motion.DATA_RANGE, name
            assert n["max_joint_change_deg"] > 0, name
    # (juggling: its throws 2 and 3 are shaped with the ball clear of the hand that let it go, and
    # keep_apart takes a second round where its first solve brought b1 and b2 together)
    assert {n for n, r in kept.items() if r["status"] == "ok"} == {"baseball", "juggling", "kick", "passing", "soccer"}
    assert kept["soccer"]["naturalness_spline"] > kept["soccer"]["data_range"]  # the plain session leaves it
    assert main(["demo", "nosuch", "--out", str(tmp_path)]) == 2


def test_the_demo_runs_a_session_through_the_shipped_prior_kept_inside_the_data(tmp_path, capsys):
    assert main(["demo", "soccer", "--out", str(tmp_path), "--no-video", "--no-natural", "--prior"]) == 0
    assert "through the prior, kept inside: ok" in capsys.readouterr().out
    soccer = json.loads((tmp_path / "report.json").read_text())["scenes"]["soccer"]
    assert "natural" not in soccer
    p = soccer["prior"]
    assert p["status"] == "ok" and p["max_residual"] <= 1e-8
    assert p["naturalness"] <= p["data_range"] < p["naturalness_spline"]  # the plain session leaves the data
    assert 0 < p["max_joint_change_deg"]
    page = (tmp_path / "index.html").read_text()
    assert "through the shipped pose prior" in page and f"{p['naturalness']:.3f}" in page
    links = _Links()
    links.feed(page)
    assert links.links and all((tmp_path / link).is_file() for link in links.links)


def _has_pyav() -> bool:
    try:
        import av  # noqa: F401
    except ImportError:
        return False
    return True


class _Links(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.links: list[str] = []
        self.tags: list[str] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        self.links += [v for k, v in attrs if k in ("href", "src") and v and not v.startswith("#")]


def _check_index(out: Path) -> None:
    """index.html parses, shows the videos and the timelines, and every link resolves to a file."""
    page = _Links()
    page.feed((out / "index.html").read_text())
    assert page.tags.count("video") >= 2 and "img" in page.tags
    assert page.links
    for link in page.links:
        assert (out / link).is_file(), link
