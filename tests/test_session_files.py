"""Session files are verified before use: a checksum over the payload, every value checked against
the scene before anything is written into it, saves synced and their temporary files cleaned
(issue 18 item 7; each case loaded silently or failed with a bare error before)."""
import hashlib
import io
import os
import subprocess
import sys

import pytest
import torch

from torchhoi.edit import BallTarget, Collision, Editor, SessionError, load_session, save_session
from sim_scenes import bouncing_ball

D = torch.float64


@pytest.fixture
def saved(tmp_path):
    ed = Editor(bouncing_ball(), 1.5)
    x = ed.trajectory().state("b", torch.tensor(1.0, dtype=D)).position.detach()
    ed.add(BallTarget("grab", ball="b", time=1.0, target=x.tolist()))
    ed.add(Collision("first", ball="b", other="ground", occurrence=0, kind="plane"))
    ed.step({"grab": (x + 0.02).tolist()})
    path = tmp_path / "s.pt"
    save_session(ed, path)
    return ed, path


def _content(path):
    outer = torch.load(path, weights_only=True)
    return torch.load(io.BytesIO(outer["payload"]), weights_only=True)


def _write(path, content, version=2):
    """A session as a writer with a bug would make it: a valid checksum over bad contents."""
    buffer = io.BytesIO()
    torch.save(content, buffer)
    blob = buffer.getvalue()
    torch.save({"format": "torchhoi.session", "version": version, "sha256": hashlib.sha256(blob).hexdigest(),
                "payload": blob}, path)


def test_flipped_bytes_never_load_changed_values(saved):
    ed, path = saved
    data = path.read_bytes()
    gen = torch.Generator().manual_seed(0)
    refused = 0
    for k in torch.randint(0, len(data), (150,), generator=gen).tolist():
        damaged = bytearray(data)
        damaged[k] ^= 1 << int(torch.randint(0, 8, (1,), generator=gen))
        path.write_bytes(bytes(damaged))
        scene = bouncing_ball()
        try:
            again = load_session(path, scene)
        except SessionError:
            refused += 1
            assert torch.equal(scene.flatten(), bouncing_ball().flatten())  # nothing written into the scene
            continue
        # a flip the container does not read (zip padding): the same session
        assert torch.equal(again.scene.flatten(), ed.scene.flatten()) and again.history == ed.history
    assert refused >= 100  # (125 of 150 with this seed: the rest hit bytes the zip container never reads)


@pytest.mark.parametrize("damage, message", [
    (lambda c: c["u"].__setitem__(0, float("nan")), "u has non-finite values"),
    (lambda c: c["history"][0]["balls.b.position"].__setitem__(1, float("inf")), "history state 0: balls.b.position"),
    (lambda c: c.__setitem__("position", 9999), "history position 9999 is outside its 2 states"),
    (lambda c: c.pop("labels"), "lacks labels"),
    (lambda c: c.__setitem__("u", torch.zeros(3, dtype=D)), "a scene of another size"),
    (lambda c: c["constraints"].append({"type": "BallState", "name": "x", "ball": "b", "time": "soon"}),
     "constraint 2 cannot be built"),
    (lambda c: c["constraints"].append({"type": "Nonsense", "name": "x"}), "constraint 2 cannot be built"),
    (lambda c: c["constraints"][0].__setitem__("time", 7.0), "reads times \\[7.0\\] outside the horizon"),
    (lambda c: c.__setitem__("t_end", float("nan")), "horizon"),
])
def test_bad_contents_are_refused_before_the_scene_changes(saved, damage, message):
    _, path = saved
    content = _content(path)
    damage(content)
    _write(path, content)
    scene = bouncing_ball()
    with pytest.raises(SessionError, match=message):
        load_session(path, scene)
    assert torch.equal(scene.flatten(), bouncing_ball().flatten())


def test_a_version_1_file_still_loads_and_is_validated_alike(saved):
    ed, path = saved
    content = _content(path)
    torch.save({"format": "torchhoi.session", "version": 1, **content}, path)
    again = load_session(path, bouncing_ball())
    assert torch.equal(again.scene.flatten(), ed.scene.flatten()) and again.names() == ["grab", "first"]
    content["position"] = -1
    torch.save({"format": "torchhoi.session", "version": 1, **content}, path)
    with pytest.raises(SessionError, match="position -1"):
        load_session(path, bouncing_ball())


def test_a_failed_save_leaves_the_old_file_and_no_temporary(saved, monkeypatch):
    ed, path = saved
    before = path.read_bytes()

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", broken)
    with pytest.raises(OSError, match="disk full"):
        save_session(ed, path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in path.parent.iterdir()) == ["s.pt"]


def test_temporaries_of_killed_saves_are_removed_by_the_next_save(saved):
    ed, path = saved
    # a writer killed mid-save: its process is gone, its temporary file is not
    child = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead = int(child.stdout)
    stale = path.parent / f".s.pt.{dead}.abc123.tmp"
    stale.write_bytes(b"half a session")
    mine = path.parent / f".s.pt.{os.getpid()}.live.tmp"  # a save in progress in a live process stays
    mine.write_bytes(b"being written")
    other = path.parent / ".t.pt.1.x.tmp"  # another file's: not ours to remove
    other.write_bytes(b"x")
    save_session(ed, path)
    assert sorted(p.name for p in path.parent.iterdir()) == sorted([".t.pt.1.x.tmp", mine.name, "s.pt"])
    assert load_session(path, bouncing_ball()).names() == ["grab", "first"]
