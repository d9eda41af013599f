"""Editing sessions on disk, and exports of the edited scene.

A session file holds the format name and version, the scene's control-parameter names and values,
the constraints (as plain specs) and the whole undo history. It is written atomically (temporary
file in the same folder, then ``os.replace``), so a crash never leaves a half-written session;
loading a corrupt file, another format or a newer version fails with :class:`SessionError`.

Exports: the edited human motion as BVH (sampled at ``fps``; the project's reader and other BVH
readers load it), the ball trajectories as CSV (``t, ball, x, y, z, vx, vy, vz``), the events as
CSV (``time, kind, ball, other``), and everything as NPZ.
"""
from __future__ import annotations

import csv
import os
import tempfile
from pathlib import Path

import numpy as np
import torch

from ..bvh import Clip, write_bvh
from .constraints import from_spec
from .editor import Editor

__all__ = ["SessionError", "save_session", "load_session", "export_bvh", "export_balls_csv", "export_events_csv",
           "export_npz"]

FORMAT = "torchhoi.session"
VERSION = 1


class SessionError(ValueError):
    """A session file that cannot be loaded (corrupt, another format, newer version, other scene)."""


def _atomic_write(path: Path, write) -> None:
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save_session(editor: Editor, path: str | os.PathLike) -> None:
    """Write the editor's state (see the module docstring)."""
    h = editor.history_record()
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "control_names": editor.scene.control_names(),
        "u": h["u"],
        "constraints": [c.spec() for c in editor.constraints.values()],
        "history": h["states"],
        "labels": h["labels"],
        "position": h["position"],
        "t_end": editor.t_end,
    }
    _atomic_write(Path(path), lambda tmp: torch.save(payload, tmp))


def load_session(path: str | os.PathLike, scene, **editor_options) -> Editor:
    """An editor on ``scene`` in the state a session file holds (``scene`` must have the same controls)."""
    path = Path(path)
    try:
        payload = torch.load(path, weights_only=True)
    except Exception as exc:  # torch raises several types for corrupt pickles
        raise SessionError(f"{path}: not a readable torchhoi session ({type(exc).__name__}: {exc})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise SessionError(f"{path}: not a torchhoi session file")
    version = payload.get("version")
    if not isinstance(version, int) or version > VERSION:
        raise SessionError(f"{path}: session format version {version!r} is newer than this torchhoi reads ({VERSION})")
    if payload["control_names"] != scene.control_names():
        raise SessionError(f"{path}: the session was made for a scene with other control parameters")
    editor = Editor(scene, payload["t_end"], **editor_options)
    editor.restore_history({"states": payload["history"], "labels": payload["labels"], "position": payload["position"],
                            "u": payload["u"]})
    for spec in payload["constraints"]:
        editor.constraints[spec["name"]] = from_spec(spec)
    return editor


def export_bvh(editor: Editor, character: str, path: str | os.PathLike, *, fps: float = 120.0) -> None:
    """The character's edited motion, sampled at ``fps`` over its time range, as BVH."""
    motion = editor.scene.characters[character]
    t = motion.times(fps)
    with torch.no_grad():
        dofs = motion(t)
    write_bvh(path, motion.skeleton, Clip(dofs.detach(), 1.0 / fps))


def _samples(editor: Editor, fps: float):
    traj = editor.trajectory()
    n = int(round((editor.t_end - editor.scene.start_time) * fps)) + 1
    t = editor.scene.start_time + torch.arange(n, dtype=torch.float64) / fps
    with torch.no_grad():
        states = {b: traj.state(b, t) for b in editor.scene.balls}
    return traj, t, states


def export_balls_csv(editor: Editor, path: str | os.PathLike, *, fps: float = 120.0) -> None:
    _, t, states = _samples(editor, fps)

    def write(tmp):
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["t", "ball", "x", "y", "z", "vx", "vy", "vz"])
            for b, s in states.items():
                for ti, p, v in zip(t.tolist(), s.position.tolist(), s.velocity.tolist()):
                    w.writerow([repr(ti), b, *map(repr, p), *map(repr, v)])

    _atomic_write(Path(path), write)


def export_events_csv(editor: Editor, path: str | os.PathLike) -> None:
    traj = editor.trajectory()

    def write(tmp):
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["time", "kind", "ball", "other", "simultaneous"])
            for e, d in zip(traj.events, traj.detected):
                w.writerow([repr(float(e.time.detach())), e.kind, e.ball, e.other, int(d.simultaneous)])

    _atomic_write(Path(path), write)


def export_npz(editor: Editor, path: str | os.PathLike, *, fps: float = 120.0) -> None:
    """``times (T,)``, ``balls`` names, ``positions`` / ``velocities`` ``(T, B, 3)``, events."""
    traj, t, states = _samples(editor, fps)
    arrays = {
        "times": t.numpy(),
        "balls": np.array(list(states)),
        "positions": np.stack([s.position.numpy() for s in states.values()], 1),
        "velocities": np.stack([s.velocity.numpy() for s in states.values()], 1),
        "event_times": np.array([float(e.time.detach()) for e in traj.events]),
        "event_kinds": np.array([e.kind for e in traj.events]),
        "event_balls": np.array([e.ball for e in traj.events]),
        "event_others": np.array([e.other for e in traj.events]),
    }

    def write(tmp):
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)

    _atomic_write(Path(path), write)
