"""The viewer's user path: a ball handle dragged and released, timed to the next rendered frame.

Each drag is what releasing the sphere widget does (``Viewer.drag_ball``: one editor step, then
``refresh``: the trajectory, the trails and the pose at the current time) followed by one render
at the viewer's size (off-screen, EGL, MSAA off; shaded body and ghost on, as the viewer opens).
Keys per scene: ``drag_to_frame_ms`` (median over the drags), ``step_ms`` (the editor step inside
it), ``refresh_ms`` (the rest of ``drag_ball``), ``render_ms``, ``accepted`` (steps the editor
took), ``window``; then ``redraw_fps`` (scrubbing time over the horizon: pose and render, at
``redraw_window``, 1280x720 by default), ``redraw_fps_sticks`` (the same with stick bodies and no
ghost, side by side), ``n_actors``. The scrub steps through the viewer's frames (its slider's
steps: one batched evaluation per 120-frame chunk after an edit, then a lookup a frame, :mod:`torchhoi.viz.frames`);
``redraw_fps_between_frames`` scrubs times halfway between them, each evaluated alone.

The drags move the ball's target by ``spacing`` m a drag, up and down in turn around its place
at ``time`` (a hand on a mouse moving a handle a little, released each time), on the scene as
``SCENES[name].build()`` makes it, which is what the README opens the viewer on.
"""
from __future__ import annotations

import inspect
import statistics
import time

import torch

D = torch.float64


def bench_viewer(name: str = "juggling", *, drags: int = 12, at: float = 0.6, spacing: float = 0.01,
                 window=(640, 480), ball: str | None = None, redraw_window=(1280, 720), redraw_frames: int = 30) -> dict:
    from torchhoi.edit import Editor
    from torchhoi.scenes import SCENES
    from torchhoi.viz import Viewer

    entry = SCENES[name]
    viewer = Viewer(Editor(entry.build(), entry.horizon), off_screen=True, window_size=window)
    try:
        ball = ball or next(iter(viewer.scene.balls))
        viewer.set_time(at)
        viewer.render()  # the first frame (pyvista renders nothing before its first screenshot)
        home = viewer.trajectory.state(ball, torch.tensor(viewer.time, dtype=D)).position.detach()
        rows = []
        for k in range(drags):
            lift = spacing * (1 + k // 2) * (1 if k % 2 == 0 else -1)
            target = (home + torch.tensor([0.0, lift, 0.0], dtype=D)).tolist()
            t0 = time.perf_counter()
            viewer.drag_ball(ball, target)
            t1 = time.perf_counter()
            viewer.plotter.render()
            t2 = time.perf_counter()
            report = viewer.last_report
            rows.append({"total": (t2 - t0) * 1e3, "step": report.milliseconds,
                         "refresh": (t1 - t0) * 1e3 - report.milliseconds, "render": (t2 - t1) * 1e3,
                         "accepted": report.accepted})
    finally:
        viewer.close()

    def median(key: str) -> float:
        return round(statistics.median(r[key] for r in rows), 2)

    redraw = {}
    styles = (("shaded", True), ("sticks", False)) if "body" in inspect.signature(Viewer).parameters else ()
    for style, ghost in styles:  # (none for a version before the shaded body: user_paths' --ref)
        viewer = Viewer(Editor(entry.build(), entry.horizon), off_screen=True, window_size=redraw_window,
                        interactive=False, body=style, ghost=ghost)
        try:
            viewer.render()
            between = None
            if "on_frames" in inspect.signature(viewer.frames_per_second).parameters:  # (a version with frames)
                between = viewer.frames_per_second(redraw_frames, on_frames=False)
            redraw[style] = (viewer.frames_per_second(redraw_frames), len(viewer.plotter.actors), between)
        finally:
            viewer.close()
    return {"scene": name, "ball": ball, "time": at, "drags": drags, "window": list(window),
            "redraw_window": list(redraw_window),
            "redraw_fps": round(redraw["shaded"][0], 1) if redraw else None,
            "redraw_fps_sticks": round(redraw["sticks"][0], 1) if redraw else None,
            "redraw_fps_between_frames": (round(redraw["shaded"][2], 1)
                                          if redraw and redraw["shaded"][2] is not None else None),
            "n_actors": redraw["shaded"][1] if redraw else None,
            "drag_to_frame_ms": median("total"), "step_ms": median("step"), "refresh_ms": median("refresh"),
            "render_ms": median("render"), "accepted": sum(r["accepted"] for r in rows),
            "drag_to_frame_ms_all": [round(r["total"], 1) for r in rows], "threads": torch.get_num_threads()}
