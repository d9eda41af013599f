"""``python -m torchhoi demo``: edit built-in scenes with their scripted sessions and render them.

For each scene: simulate the input, run its scripted edit session (``torchhoi.scenes.SCENES``),
then write ``before.gif`` / ``after.gif`` (or MP4), each character's edited motion as BVH, the
ball trajectories and events as CSV, and one ``report.json`` for all scenes (``n_controls``,
``n_contacts``, ``n_constraints``, ``max_residual``, ``edit_steps``, ``step_ms_median`` and the
files written). Headless; shows progress; Ctrl-C during a movie keeps the frames rendered.
"""
from __future__ import annotations

import json
import statistics
import time
from pathlib import Path

from tqdm import tqdm

from .edit import Editor, export_balls_csv, export_bvh, export_events_csv, export_npz
from .scenes import SCENES

__all__ = ["run_demo"]


def _count_contacts(editor: Editor) -> int:
    return sum(kind in ("collider", "catch", "ball") for kind, _, _ in editor.trajectory().signature)


def run_demo(names: list[str] | None, out: Path, *, video: bool = True, fps: float = 12.0, width: int = 480,
             height: int = 360, progress: bool = True) -> dict:
    """Run the demo for ``names`` (default: every built-in scene) into ``out``; returns the report."""
    names = list(SCENES) if not names else names
    unknown = [n for n in names if n not in SCENES]
    if unknown:
        raise KeyError(f"no built-in scene {', '.join(map(repr, unknown))}; scenes: {', '.join(SCENES)}")
    out.mkdir(parents=True, exist_ok=True)
    report: dict = {"scenes": {}}
    for name in tqdm(names, desc="scenes", unit="scene", disable=not progress):
        entry = SCENES[name]
        folder = out / name
        folder.mkdir(exist_ok=True)
        editor = Editor(entry.build(), entry.horizon)
        files: list[str] = []
        viewer = None
        if video:
            from .viz import Viewer, export_movie

            viewer = Viewer(editor, off_screen=True, interactive=False, window_size=(width, height))
            export_movie(viewer, folder / "before.gif", fps=fps, progress=progress)
            files.append(str(folder / "before.gif"))
        began = time.perf_counter()
        reports = entry.script(editor)
        seconds = time.perf_counter() - began
        residuals = editor.residuals()
        if viewer is not None:
            viewer.refresh()
            viewer.frame_camera()
            export_movie(viewer, folder / "after.gif", fps=fps, progress=progress)
            files.append(str(folder / "after.gif"))
            viewer.close()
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
            "files": files,
        }
    path = out / "report.json"
    path.write_text(json.dumps(report, indent=2))
    report["report"] = str(path)
    return report
