"""Editing sessions on disk, and exports of the edited scene.

A session file holds the format name and version, and a payload with its SHA-256: the scene's
control-parameter names and values, the constraints (as plain specs) and the whole undo history.
It is written atomically (temporary file in the same folder, ``fsync``, then ``os.replace``), so a
crash never leaves a half-written session, and temporary files of killed writers are removed by
the next save. Loading checks the checksum and every value (finite, shapes, the history position,
the constraints buildable within the horizon, the controls' layout) before anything is written into
the scene; a corrupt file, another format, a newer version or another scene is a :class:`SessionError`.

Exports agree with each other: one time axis (scene time, :func:`scene_times`: BVH frame ``k`` and
CSV row ``k`` are one instant), one length unit per call (``units="m"`` by default; the BVH says
which in a header comment, the CSV in its column names, the NPZ in ``units``), files created with
the user's umask (``0644`` typically). The edited human motion as BVH (optionally in one Euler
order for every joint), the balls' states as CSV (with spin and radius), the events as CSV, and
everything, with the scene's description (balls, planes, colliders and their points over time,
events), as an NPZ that ``numpy.load`` reads alone.
"""
from __future__ import annotations

import csv
import hashlib
import io
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor

from .._files import atomic_write
from ..bvh import Clip, write_bvh
from ..units import metres_per
from .constraints import from_spec
from .editor import Editor
from .report import EditError

__all__ = ["SessionError", "save_session", "load_session", "export_bvh", "export_balls_csv", "export_events_csv",
           "export_npz", "scene_times"]

if TYPE_CHECKING:
    from ..sim import Scene

FORMAT = "torchhoi.session"
VERSION = 2  # 2: the payload carries its SHA-256 and is validated before use (1: read, validated alike)
_KEYS = ("control_names", "u", "constraints", "history", "labels", "position", "t_end")


class SessionError(ValueError):
    """A session file that cannot be loaded (corrupt, another format, newer version, other scene)."""


def save_session(editor: Editor, path: str | os.PathLike) -> None:
    """Write the editor's state (see the module docstring).

    >>> import tempfile, pathlib, torchhoi
    >>> def scene():
    ...     s = torchhoi.Scene()
    ...     _ = s.add_ball("ball", torchhoi.Ball([0.0, 1.0, 0.0], [0.3, 0.0, 0.0]))
    ...     return s
    >>> editor = torchhoi.Editor(scene(), 1.0)
    >>> _ = editor.add(torchhoi.BallTarget("pin", ball="ball", time=0.5, target=[0.2], axes="x"))
    >>> _ = editor.step()
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "session.pt"
    >>> save_session(editor, path)
    >>> again = load_session(path, scene())          # a scene built the same way
    >>> again.names(), len(again.history) == len(editor.history)
    (['pin'], True)
    """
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
    atomic_write(Path(path), lambda tmp: torch.save(outer, tmp))


def _read(path: Path, source) -> object:
    try:
        return torch.load(source, weights_only=True)
    except Exception as exc:  # torch raises several types for corrupt pickles
        raise SessionError(f"{path}: not a readable torchhoi session ({type(exc).__name__}: {exc})") from None


def load_session(path: str | os.PathLike, scene: Scene, **editor_options: Any) -> Editor:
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


def scene_times(editor: Editor, fps: float) -> Tensor:
    """The exports' one time axis: scene times ``start_time + k / fps`` up to the editor's horizon
    ``(T,)`` (s). Every export samples on it: BVH frame ``k`` and CSV row ``k`` of a ball are the
    same instant."""
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive number, got {fps!r}")
    start = editor.scene.start_time
    n = int(math.floor((editor.t_end - start) * fps + 1e-9)) + 1
    return start + torch.arange(n, dtype=torch.float64) / fps


def export_bvh(editor: Editor, character: str, path: str | os.PathLike, *, fps: float = 120.0, units: str = "m",
               rotation_order: str | None = None) -> None:
    """The character's edited motion as BVH, on the scene's time axis (:func:`scene_times`: the
    frames of ``export_balls_csv``'s rows), lengths in ``units`` (``"m"``, ``"cm"``, ``"mm"``,
    ``"in"``), every joint in one Euler ``rotation_order`` if given. The header's comment lines
    (``# torchhoi: ...``, skipped by readers) state the units, the scene time of frame 0 and the
    time range the motion is defined by data over (outside it, the model's extrapolation)."""
    if character not in editor.scene.characters:
        raise KeyError(f"no character {character!r}; characters: {', '.join(editor.scene.characters)}")
    metres_per(units)
    motion = editor.scene.characters[character]
    t = scene_times(editor, fps)
    with torch.no_grad():
        dofs = motion(t)
    start, end = motion.time_range
    notes = [f"frame 0 at scene time {float(t[0])!r} s, one frame every 1/{fps:g} s",
             f"the motion is defined by data over [{start:.6g}, {end:.6g}] s of scene time"]
    write_bvh(path, motion.skeleton, Clip(dofs.detach(), 1.0 / fps), units=units, rotation_order=rotation_order,
              notes=notes)


def _samples(editor: Editor, fps: float):
    traj = editor.trajectory()
    t = scene_times(editor, fps)
    with torch.no_grad():
        states = {b: traj.state(b, t) for b in editor.scene.balls}
    return traj, t, states


def export_balls_csv(editor: Editor, path: str | os.PathLike, *, fps: float = 120.0, units: str = "m") -> None:
    """The balls' states on the scene's time axis (:func:`scene_times`), one row per ball and
    time: ``t_s, ball, x, y, z, vx, vy, vz, wx, wy, wz, radius``; each column's unit is in its
    name (``x_m``, ``vx_m_per_s``, ``wx_rad_per_s``, ``radius_m``; ``units`` chooses the length
    unit: ``"m"``, ``"cm"``, ``"mm"``, ``"in"``)."""
    k = 1.0 / metres_per(units)
    _, t, states = _samples(editor, fps)
    radius = {b: editor.scene.balls[b].radius for b in states}

    def write(tmp):
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["t_s", "ball", *(f"{a}_{units}" for a in "xyz"), *(f"v{a}_{units}_per_s" for a in "xyz"),
                        *(f"w{a}_rad_per_s" for a in "xyz"), f"radius_{units}"])
            for b, s in states.items():
                r = repr(float(radius[b]) * k)
                for ti, p, v, w_ in zip(t.tolist(), (s.position * k).tolist(), (s.velocity * k).tolist(),
                                        s.spin.tolist()):
                    w.writerow([repr(ti), b, *map(repr, p), *map(repr, v), *map(repr, w_), r])

    atomic_write(Path(path), write)


def export_events_csv(editor: Editor, path: str | os.PathLike, *, units: str = "m") -> None:
    """The story's events: ``time_s, kind, ball, other, simultaneous`` and the ball's position
    there (``x, y, z`` in ``units``, named in the columns)."""
    k = 1.0 / metres_per(units)
    traj = editor.trajectory()

    def write(tmp):
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["time_s", "kind", "ball", "other", "simultaneous", *(f"{a}_{units}" for a in "xyz")])
            for e, d in zip(traj.events, traj.detected):
                x = (e.before[0].detach() * k).tolist()
                w.writerow([repr(float(e.time.detach())), e.kind, e.ball, e.other, int(d.simultaneous), *map(repr, x)])

    atomic_write(Path(path), write)


def _number(x) -> float:
    return float(torch.as_tensor(x).detach())


def export_npz(editor: Editor, path: str | os.PathLike, *, fps: float = 120.0, units: str = "m") -> None:
    """Everything as one NPZ that ``numpy.load`` reads alone (no pickles), lengths in ``units``:

    * ``units`` (the length unit's name), ``metres_per_unit``, ``times (T,)`` (s, :func:`scene_times`);
    * balls: ``balls (B,)`` names, ``positions``, ``velocities``, ``spins (T, B, 3)``,
      ``orientations (T, B, 4)`` (w, x, y, z), ``ball_radius``, ``ball_mass`` (kg),
      ``ball_restitution``, ``ball_friction (B,)``;
    * planes: ``planes (P,)``, ``plane_normals (P, 3)`` (unit), ``plane_offsets (P,)``
      (``n . x = offset``), ``plane_restitution (P,)``;
    * colliders: ``colliders (C,)``, ``collider_kinds (C,)`` (``sphere``, ``capsule``, ``box``),
      ``collider_radius``, ``collider_restitution (C,)``, and per collider ``collider.<name>.points
      (T, k, 3)`` (its body-part points over time: a sphere's centre, a capsule's two ends, a box's
      centre and three face centres) and, for boxes, ``collider.<name>.half_extents (3,)``;
    * characters: ``characters (H,)``, ``character_time_ranges (H, 2)`` (s);
    * events: ``event_times``, ``event_kinds``, ``event_balls``, ``event_others (E,)``,
      ``event_positions``, ``event_velocities_before``, ``event_velocities_after (E, 3)``.
    """
    k = 1.0 / metres_per(units)
    traj, t, states = _samples(editor, fps)
    scene = editor.scene
    names = list(states)

    def stack(field: str, scale: float = 1.0, width: int = 3):
        if not names:
            return np.zeros((t.numel(), 0, width))
        return np.stack([getattr(states[b], field).detach().numpy() * scale for b in names], 1)

    def column(values, width: int | None = None):
        out = np.array(values, dtype=np.float64)
        return out.reshape(-1, width) if width else out

    arrays = {
        "units": np.array(units), "metres_per_unit": np.array(metres_per(units)), "times": t.numpy(),
        "balls": np.array(names, dtype=str), "positions": stack("position", k), "velocities": stack("velocity", k),
        "spins": stack("spin"), "orientations": stack("orientation", width=4),
        "ball_radius": column([scene.balls[b].radius * k for b in names]),
        "ball_mass": column([scene.balls[b].mass for b in names]),
        "ball_restitution": column([_number(scene.balls[b].restitution) for b in names]),
        "ball_friction": column([_number(scene.balls[b].friction) for b in names]),
        "planes": np.array(list(scene.planes), dtype=str),
        "plane_normals": column([p.unit_normal().detach().tolist() for p in scene.planes.values()], 3),
        "plane_offsets": column([_number(p.offset) * k for p in scene.planes.values()]),  # (n unit: plane_gap's)
        "plane_restitution": column([_number(p.restitution) for p in scene.planes.values()]),
        "colliders": np.array(list(scene.colliders), dtype=str),
        "collider_kinds": np.array([type(c).__name__.removesuffix("Collider").lower()
                                    for c in scene.colliders.values()], dtype=str),
        "collider_radius": column([c.radius * k for c in scene.colliders.values()]),
        "collider_restitution": column([_number(c.restitution) for c in scene.colliders.values()]),
        "characters": np.array(list(scene.characters), dtype=str),
        "character_time_ranges": column([list(m.time_range) for m in scene.characters.values()], 2),
        "event_times": column([float(e.time.detach()) for e in traj.events]),
        "event_kinds": np.array([e.kind for e in traj.events], dtype=str),
        "event_balls": np.array([e.ball for e in traj.events], dtype=str),
        "event_others": np.array([e.other for e in traj.events], dtype=str),
        "event_positions": column([(e.before[0].detach() * k).tolist() for e in traj.events], 3),
        "event_velocities_before": column([(e.before[1].detach() * k).tolist() for e in traj.events], 3),
        "event_velocities_after": column([(e.after[1].detach() * k).tolist() for e in traj.events], 3),
    }
    with torch.no_grad():
        for name, c in scene.colliders.items():
            arrays[f"collider.{name}.points"] = np.stack([p.state(t).position.detach().numpy() * k
                                                          for p in c.points], 1)
            if hasattr(c, "half_extents"):
                arrays[f"collider.{name}.half_extents"] = np.array(c.half_extents) * k

    def write(tmp):
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)

    atomic_write(Path(path), write)
