"""``python -m torchhoi demo``: edit built-in scenes with their scripted sessions and render them.

For each scene: simulate the input, run its scripted edit session (``torchhoi.scenes.SCENES``),
then write ``after.mp4`` (the edited scene, 1280x720 at 30 fps by default), ``before_after.mp4``
(the same with a translucent ghost of the input: bodies and ball paths), small ``before.gif`` /
``after.gif`` previews, ``onion.png`` (a still of the first contact with onion-skin frames, for
scenes with a shaded body), ``contacts.png`` (the contact timeline before and after), each
character's edited motion as BVH, the balls and events as CSV, the scene as NPZ; then one
``report.json`` for all scenes (``n_controls``, ``n_contacts``, ``n_constraints``,
``max_residual``, ``edit_steps``, ``step_ms_median``, the framing of the after movie, the files)
and ``index.html``, a page with the videos, the timelines and the numbers. Headless; shows
progress; Ctrl-C during a movie keeps the frames rendered.

With ``natural`` (the default), each scene with a person runs its session a second time kept
inside the data (:func:`~torchhoi.edit.stay_natural`: every joint's angle, speed and acceleration
within the shipped clips' ranges, as inequalities of the edit) and writes ``natural.mp4`` (that
edit with the input as a ghost) where the session finishes; the report's ``natural`` says how the
two compare (:func:`~torchhoi.motion.naturalness`' score, 1 = the data's range, and the largest
joint change from the input, :func:`~torchhoi.motion.max_joint_change_deg`) or where it stopped.
With ``prior`` (``--prior``; off by default: the juggling session through the prior takes ~8
minutes on one core), the session runs a third time with each person moved through the shipped
pose prior (:func:`~torchhoi.scenes.through_prior.through_prior`: the latent codes and, at 10x
their cost, the spline are the controls) and kept inside the data, and writes ``prior.mp4``; the
report's ``prior`` holds the same figures.
"""
from __future__ import annotations

import copy
import html
import json
import os
import statistics
import time
from pathlib import Path

from tqdm import tqdm

from .edit import EditError, Editor, export_balls_csv, export_bvh, export_events_csv, export_npz, stay_natural
from .motion import DATA_RANGE, max_joint_change_deg, naturalness
from .scenes import SCENES

__all__ = ["run_demo", "write_index"]


def _count_contacts(editor: Editor) -> int:
    return sum(kind in ("collider", "catch", "ball") for kind, _, _ in editor.trajectory().signature)


def _worst(scores: dict) -> float:
    return max(s.score for s in scores.values())


def _natural_session(name: str, inputs: dict, edited: dict, folder: Path, *, video: bool, fps: float,
                     size: tuple[int, int], progress: bool, prior=None) -> dict | None:
    """The scene's session again, kept inside the data, beside the plain one (``edited``: its
    characters after it), with ``prior`` (a :class:`~torchhoi.motion.PosePrior`) its people moved
    through it; None for a scene without a person (no joint with a data range)."""
    entry = SCENES[name]
    scene = entry.build()
    if prior is not None:
        from .scenes.through_prior import through_prior

        through_prior(scene, prior)
    editor = Editor(scene, entry.horizon)
    added = stay_natural(editor)
    if not added:
        return None
    viewer = None
    if video:  # made before the session: its ghost is the input
        from .viz import Viewer, export_movie

        viewer = Viewer(editor, off_screen=True, interactive=False, window_size=size, panel=False)
    try:
        began = time.perf_counter()
        try:
            entry.script(editor)
            status = "ok"
        except EditError as exc:  # a session that cannot stay inside the data stops: said, not hidden
            status = f"stopped: {exc}"
        seconds = time.perf_counter() - began
        people = [c for c in editor.scene.characters if f"natural_{c}" in added]
        result = {
            "constraints": added, "status": status, "seconds": seconds,
            "max_residual": max((abs(float(v)) for v in editor.residuals().values()), default=0.0),
            "naturalness_input": _worst({c: naturalness(inputs[c]) for c in people}),
            "naturalness_spline": _worst({c: naturalness(edited[c]) for c in people}),
            "naturalness": _worst({c: naturalness(editor.scene.characters[c]) for c in people}),
            "data_range": DATA_RANGE,
            "max_joint_change_deg_spline": max(max_joint_change_deg(inputs[c], edited[c]) for c in people),
            "max_joint_change_deg": max(max_joint_change_deg(inputs[c], editor.scene.characters[c]) for c in people),
            "files": [],
        }
        if viewer is not None and status == "ok":
            viewer.refresh()
            viewer.frame_camera()
            viewer.inset(entry.inset)
            movie = folder / ("prior.mp4" if prior is not None else "natural.mp4")
            export_movie(viewer, movie, fps=fps, progress=progress)
            result["files"].append(str(movie))
    finally:
        if viewer is not None:
            viewer.close()
    return result


def run_demo(names: list[str] | None, out: Path, *, video: bool = True, fps: float = 30.0, width: int = 1280,
             height: int = 720, preview_fps: float = 12.0, progress: bool = True, natural: bool = True,
             prior: bool = False) -> dict:
    """Run the demo for ``names`` (default: every built-in scene) into ``out``; returns the report.
    ``natural``: also run each session with a person kept inside the data; ``prior``: and through
    the shipped pose prior (the module docstring)."""
    names = list(SCENES) if not names else names
    unknown = [n for n in names if n not in SCENES]
    if unknown:
        raise KeyError(f"no built-in scene {', '.join(map(repr, unknown))}; scenes: {', '.join(SCENES)}")
    out.mkdir(parents=True, exist_ok=True)
    report: dict = {"scenes": {}}
    pose_prior = None
    for name in tqdm(names, desc="scenes", unit="scene", disable=not progress):
        entry = SCENES[name]
        folder = out / name
        folder.mkdir(exist_ok=True)
        editor = Editor(entry.build(), entry.horizon)
        inputs = {c: copy.deepcopy(m) for c, m in editor.scene.characters.items()}
        before = list(editor.trajectory().events)
        files: list[str] = []
        viewer = None
        if video:
            from .viz import Viewer, export_movie

            viewer = Viewer(editor, off_screen=True, interactive=False, window_size=(width, height), panel=False)
            viewer.show_ghost(False)
            export_movie(viewer, folder / "before.gif", fps=preview_fps, downsample=3, progress=progress)
            files.append(str(folder / "before.gif"))
        began = time.perf_counter()
        reports = entry.script(editor)
        seconds = time.perf_counter() - began
        residuals = editor.residuals()
        framing = None
        if viewer is not None:
            from .viz import framing as framing_of

            viewer.refresh()
            viewer.frame_camera()
            viewer.inset(entry.inset)  # a wide scene's person close up in a corner
            for file, ghost, kwargs in (("after.mp4", False, {"fps": fps}), ("before_after.mp4", True, {"fps": fps}),
                                        ("after.gif", False, {"fps": preview_fps, "downsample": 3})):
                viewer.show_ghost(ghost)
                export_movie(viewer, folder / file, progress=progress, **kwargs)
                files.append(str(folder / file))
            viewer.show_ghost(False)
            framing = framing_of(viewer, 0.5 * (editor.scene.start_time + editor.t_end))
            if viewer.bodies:  # a still of the action: the body at its first contact with the user
                # around it as onion-skin frames
                contact = next((float(e.time.detach()) for e in editor.trajectory().events
                                if e.kind in ("collider", "catch")), 0.5 * (editor.scene.start_time + editor.t_end))
                viewer.set_time(contact)
                viewer.onion_skin((-0.3, -0.15, 0.15, 0.3))
                viewer.render()  # (the inset takes the onion skins too)
                viewer.plotter.screenshot(str(folder / "onion.png"))
                files.append(str(folder / "onion.png"))
                viewer.onion_skin(())
            viewer.close()
        from .viz.timeline import contact_timeline

        contact_timeline(folder / "contacts.png", list(editor.scene.balls), editor.trajectory().events, before,
                         horizon=(editor.scene.start_time, editor.t_end), title=f"{name}: contacts before and after")
        files.append(str(folder / "contacts.png"))
        for character in editor.scene.characters:
            path = folder / f"{character}.bvh"
            export_bvh(editor, character, path)
            files.append(str(path))
        export_balls_csv(editor, folder / "balls.csv")
        export_events_csv(editor, folder / "events.csv")
        export_npz(editor, folder / "scene.npz")
        files += [str(folder / "balls.csv"), str(folder / "events.csv"), str(folder / "scene.npz")]
        report["scenes"][name] = {
            "about": entry.about,
            "n_controls": editor.scene.flatten().numel(),
            "n_contacts": _count_contacts(editor),
            "n_constraints": len(editor.constraints),
            "max_residual": max(residuals.values()) if residuals else 0.0,
            "residuals": residuals,
            "edit_steps": len(reports),
            "accepted_steps": sum(r.accepted for r in reports),
            "step_ms_median": statistics.median(r.milliseconds for r in reports) if reports else 0.0,
            "edit_seconds": seconds,
            "framing": framing,
            "files": files,
        }
        if natural:
            kept = _natural_session(name, inputs, editor.scene.characters, folder, video=video, fps=fps,
                                    size=(width, height), progress=progress)
            if kept is not None:
                report["scenes"][name]["natural"] = kept
                files += kept["files"]
        if prior:
            if pose_prior is None:
                from .motion import load_prior

                pose_prior = load_prior()
            through = _natural_session(name, inputs, editor.scene.characters, folder, video=video, fps=fps,
                                       size=(width, height), progress=progress, prior=pose_prior)
            if through is not None:
                report["scenes"][name]["prior"] = through
                files += through["files"]
    path = out / "report.json"
    path.write_text(json.dumps(report, indent=2))
    report["report"] = str(path)
    report["index"] = str(write_index(out, report))
    return report


#: the sessions run again (report key, movie, heading, the run's name in the table)
_SECOND_RUNS = (
    ("natural", "natural.mp4", "<h3>the same session kept inside the data</h3><p>Every joint's angle, speed and "
     "acceleration held within the shipped clips' ranges as inequalities of the edit "
     "(<code>stay_natural</code>); the input as a ghost.</p>", "kept inside"),
    ("prior", "prior.mp4", "<h3>the same session through the shipped pose prior, kept inside the data</h3><p>"
     "Each person moved through the pose prior (<code>through_prior</code>: its latent codes and, at 10x "
     "their cost, the spline) with <code>stay_natural</code>; the input as a ghost.</p>", "through the prior"),
)


def _second_run(n: dict, movie: str, heading: str, label: str, rel) -> list[str]:
    """The index's section of a session run again (:func:`_natural_session`'s result ``n``)."""
    parts = [heading]
    found = [f for f in n["files"] if f.endswith(movie)]
    if found:
        parts.append(f"<video controls loop muted src=\"{rel(found[0])}\"></video>")
    where = "" if n["status"] == "ok" else " (where it stopped)"
    rows = [("session", n["status"]),
            ("naturalness (1 = the data's range)", f"input {n['naturalness_input']:.3f}, spline session "
                                                   f"{n['naturalness_spline']:.3f}, {label} {n['naturalness']:.3f}{where}"),
            ("largest joint change from the input", f"spline session {n['max_joint_change_deg_spline']:.1f} "
                                                    f"deg, {label} {n['max_joint_change_deg']:.1f} deg{where}"),
            ("largest residual", f"{n['max_residual']:.2e}"), ("time", f"{n['seconds']:.1f} s")]
    parts.append("<table>" + "".join(f"<tr><td>{html.escape(k)}</td><td>{html.escape(str(v))}</td></tr>"
                                     for k, v in rows) + "</table>")
    return parts


def write_index(out: Path, report: dict) -> Path:
    """``out/index.html``: per scene its description, the videos, the contact timeline, the
    numbers and links to every file (relative links: the folder can be moved or served as is)."""
    def rel(file: str) -> str:
        return html.escape(os.path.relpath(file, out).replace(os.sep, "/"), quote=True)

    parts = ["<!DOCTYPE html>", "<html lang=\"en\"><head><meta charset=\"utf-8\"><title>torchhoi demo</title>",
             "<style>body{font-family:sans-serif;max-width:1320px;margin:auto;padding:1em}video,img{max-width:100%}"
             "table{border-collapse:collapse}td{padding:2px 10px}</style></head><body>",
             "<h1>torchhoi demo</h1>", "<p>Each built-in scene edited by its scripted session. "
             "<a href=\"report.json\">report.json</a></p>"]
    for name, r in report["scenes"].items():
        files = r["files"]
        parts.append(f"<h2 id=\"{html.escape(name)}\">{html.escape(name)}</h2><p>{html.escape(r['about'])}</p>")
        for movie in ("after.mp4", "before_after.mp4"):
            found = [f for f in files if f.endswith(os.sep + movie) or f.endswith("/" + movie)]
            if found:
                label = "after the edit" if movie == "after.mp4" else "after, with the input as a ghost"
                parts.append(f"<h3>{label}</h3><video controls loop muted src=\"{rel(found[0])}\"></video>")
        onion = [f for f in files if f.endswith("onion.png")]
        if onion:
            parts.append(f"<h3>the first contact, with onion-skin frames 0.15 and 0.3 s around it</h3>"
                         f"<img alt=\"onion-skin still of {html.escape(name)}\" src=\"{rel(onion[0])}\">")
        timeline = [f for f in files if f.endswith("contacts.png")]
        if timeline:
            parts.append(f"<h3>contacts</h3><img alt=\"contact timeline of {html.escape(name)}\" "
                         f"src=\"{rel(timeline[0])}\">")
        rows = [("controls", r["n_controls"]), ("contacts", r["n_contacts"]), ("constraints", r["n_constraints"]),
                ("largest residual", f"{r['max_residual']:.2e}"),
                ("edit steps", f"{r['accepted_steps']} of {r['edit_steps']} accepted, median "
                               f"{r['step_ms_median']:.0f} ms")]
        parts.append("<table>" + "".join(f"<tr><td>{html.escape(k)}</td><td>{html.escape(str(v))}</td></tr>"
                                         for k, v in rows) + "</table>")
        for key, movie, heading, label in _SECOND_RUNS:
            if key in r:
                parts += _second_run(r[key], movie, heading, label, rel)
        parts.append("<p>files: " + ", ".join(f"<a href=\"{rel(f)}\">{html.escape(Path(f).name)}</a>"
                                                for f in files) + "</p>")
    parts.append("</body></html>")
    path = out / "index.html"
    path.write_text("\n".join(parts) + "\n")
    return path
