"""Editing sessions on disk, and exports of the edited scene.

A session file holds the format name and version, and a payload with its SHA-256: the scene's
control-parameter names and values, the constraints (as plain specs) and the whole undo history.
It is written atomically (temporary file in the same folder, ``fsync``, then ``os.replace``), so a
crash never leaves a half-written session, and temporary files of killed writers are removed by
the next save. Loading checks the checksum and every value (finite, shapes, the history position,
the constraints buildable within the horizon, the controls' layout) before anything is written into
the scene; a corrupt file, another format, a newer version or another scene is a :class:`SessionError`.

Exports: the edited human motion as BVH (sampled at ``fps``; the project's reader and other BVH
readers load it), the ball trajectories as CSV (``t, ball, x, y, z, vx, vy, vz``), the events as
CSV (``time, kind, ball, other``), and everything as NPZ.
"""
from __future__ import annotations

import csv
import glob
import hashlib
import io
import math
import os
import tempfile
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from ..bvh import Clip, write_bvh
from .constraints import from_spec
from .editor import Editor
from .report import EditError

__all__ = ["SessionError", "save_session", "load_session", "export_bvh", "export_balls_csv", "export_events_csv",
           "export_npz"]

FORMAT = "torchhoi.session"
VERSION = 2  # 2: the payload carries its SHA-256 and is validated before use (1: read, validated alike)
_KEYS = ("control_names", "u", "constraints", "history", "labels", "position", "t_end")


class SessionError(ValueError):
    """A session file that cannot be loaded (corrupt, another format, newer version, other scene)."""


def _atomic_write(path: Path, write) -> None:
    """``write(tmp)`` to a temporary file beside ``path``, flushed to disk (``fsync``), then moved
    over ``path`` (``os.replace``; the folder synced too). The temporary file is removed on any
    failure; those of earlier writers that were killed (their process gone) are removed first."""
    path = Path(path)
    _remove_stale_temporaries(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    try:  # the rename itself, on file systems that sync folders
        folder = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(folder)
    except OSError:
        pass
    finally:
        os.close(folder)


def _remove_stale_temporaries(path: Path) -> None:
    """Temporary files of ``path`` left by writers that no longer run (``.name.<pid>.*.tmp``)."""
    for tmp in path.parent.glob(f".{glob.escape(path.name)}.*.tmp"):
        pid = tmp.name[len(path.name) + 2:].split(".", 1)[0]
        if pid.isdigit() and not _alive(int(pid)):
            tmp.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # (another user's process, or no permission to ask: leave its file)
        return True
    return True


def save_session(editor: Editor, path: str | os.PathLike) -> None:
    """Write the editor's state (see the module docstring)."""
    h = editor.history_record()
    content = {
        "control_names": editor.scene.control_names(),
        "u": h["u"],
        "constraints": [c.spec() for c in editor.constraints.values()],
        "history": h["states"],
        "labels": h["labels"],
        "position": h["position"],
        "t_end": editor.t_end,
    }
    buffer = io.BytesIO()
    torch.save(content, buffer)
    blob = buffer.getvalue()
    outer = {"format": FORMAT, "version": VERSION, "sha256": hashlib.sha256(blob).hexdigest(), "payload": blob}
    _atomic_write(Path(path), lambda tmp: torch.save(outer, tmp))


def _read(path: Path, source) -> object:
    try:
        return torch.load(source, weights_only=True)
    except Exception as exc:  # torch raises several types for corrupt pickles
        raise SessionError(f"{path}: not a readable torchhoi session ({type(exc).__name__}: {exc})") from None


def load_session(path: str | os.PathLike, scene, **editor_options) -> Editor:
    """An editor on ``scene`` in the state a session file holds (``scene`` must have the same
    controls). The file is checked whole (its checksum, every value finite, the history and its
    position, the constraints buildable, the controls' layout) before anything is written into
    ``scene``; any failure is a :class:`SessionError` saying what is wrong."""
    path = Path(path)
    outer = _read(path, path)
    if not isinstance(outer, dict) or outer.get("format") != FORMAT:
        raise SessionError(f"{path}: not a torchhoi session file")
    version = outer.get("version")
    if not isinstance(version, int) or not 1 <= version <= VERSION:
        raise SessionError(f"{path}: session format version {version!r} is not one this torchhoi reads "
                           f"(1 to {VERSION})")
    if version == 1:
        content = outer
    else:
        blob, digest = outer.get("payload"), outer.get("sha256")
        if not isinstance(blob, bytes) or not isinstance(digest, str):
            raise SessionError(f"{path}: the session has no payload or no checksum")
        if hashlib.sha256(blob).hexdigest() != digest:
            raise SessionError(f"{path}: the session's checksum does not match its contents (the file is damaged)")
        content = _read(path, io.BytesIO(blob))
    u, t_end, constraints = _validated(path, content, scene)
    editor = Editor(scene, t_end, **editor_options)
    try:
        editor.restore_history({"states": content["history"], "labels": content["labels"],
                                "position": content["position"], "u": u})
    except (EditError, ValueError) as exc:
        raise SessionError(f"{path}: {exc}") from None
    for c in constraints:
        editor.constraints[c.name] = c
    return editor


def _validated(path: Path, content, scene) -> tuple[Tensor, float, list]:
    """``u``, the horizon and the built constraints of a session's ``content``, each checked
    against ``scene`` (nothing is written into it)."""
    def bad(what: str) -> SessionError:
        return SessionError(f"{path}: {what}")

    if not isinstance(content, dict):
        raise bad("the session's contents are not a record")
    missing = [k for k in _KEYS if k not in content]
    if missing:
        raise bad(f"the session lacks {', '.join(missing)}")
    if content["control_names"] != scene.control_names():
        raise bad("the session was made for a scene with other control parameters")
    shapes = {n: tuple(scene.get_parameter(n).shape) for n in scene.control_names()}
    u = content["u"]
    n_u = sum(math.prod(s) for s in shapes.values())
    if not isinstance(u, Tensor) or u.shape != (n_u,):
        raise bad(f"u has shape {tuple(getattr(u, 'shape', ()))}, the scene's controls need ({n_u},): "
                  "a scene of another size")
    if not torch.isfinite(u).all():
        raise bad("u has non-finite values")
    history, labels, position = content["history"], content["labels"], content["position"]
    if not isinstance(history, list) or not history or not isinstance(labels, list) or len(labels) != len(history):
        raise bad("the history is not a list of states with one label each")
    if not all(isinstance(x, str) for x in labels):
        raise bad("the history's labels are not strings")
    if isinstance(position, bool) or not isinstance(position, int) or not 0 <= position < len(history):
        raise bad(f"the history position {position!r} is outside its {len(history)} states")
    for k, state in enumerate(history):
        if not isinstance(state, dict):
            raise bad(f"history state {k} is not a record of control values")
        for name, value in state.items():
            if name not in shapes:
                continue  # (a control added after the state was taken, e.g. a grasp's hold)
            if not isinstance(value, Tensor) or tuple(value.shape) != shapes[name]:
                raise bad(f"history state {k}: {name} is not a tensor of shape {shapes[name]}")
            if not torch.isfinite(value).all():
                raise bad(f"history state {k}: {name} has non-finite values")
    t_end = content["t_end"]
    if isinstance(t_end, bool) or not isinstance(t_end, (int, float)) or not math.isfinite(t_end) or \
            t_end < scene.start_time:
        raise bad(f"the horizon t_end = {t_end!r} is not a finite time after the scene's start")
    constraints = []
    for k, spec in enumerate(content["constraints"] if isinstance(content["constraints"], list) else [None]):
        try:
            c = from_spec(spec)
        except (TypeError, ValueError, AttributeError) as exc:
            raise bad(f"constraint {k} cannot be built ({exc})") from None
        outside = [t for t in c.times_read() if not scene.start_time <= t <= t_end]
        if outside:
            raise bad(f"constraint {c.name!r} reads times {outside} outside the horizon")
        constraints.append(c)
    return u, float(t_end), constraints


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
