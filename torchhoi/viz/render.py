"""Off-screen output: a PNG at any time, the whole clip as MP4 (H.264 through imageio-ffmpeg) or
GIF, with progress, and a check of a picture's framing.

Movies stream their frames to the file as they are rendered (no clip held in memory), show a tqdm
progress bar and can be interrupted (Ctrl-C): the frames rendered so far are a valid, shorter file,
so nothing done is lost. The viewer's corner panel is off in movies unless asked for.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .viewer import Viewer

__all__ = ["export_movie", "framing", "render_png"]


def render_png(viewer: Viewer, path: str | os.PathLike, time: float | None = None) -> np.ndarray:
    """Write the scene at ``time`` (default: the viewer's current time) to ``path``; returns the image."""
    import imageio.v3 as iio

    if time is not None:
        viewer.set_time(time)
    image = viewer.render()
    iio.imwrite(Path(path), image)
    return image


def export_movie(viewer: Viewer, path: str | os.PathLike, *, fps: float = 30.0, start: float | None = None,
                 end: float | None = None, progress: bool = True, panel: bool = False, downsample: int = 1) -> int:
    """Render ``[start, end]`` (default: the whole horizon) at ``fps`` to an MP4 (``.mp4``: H.264,
    ``yuv420p``, what browsers and players read) or a GIF (``.gif``: a small preview; ``downsample``
    keeps every n-th pixel). ``panel``: keep the corner text in the frames. Returns the number of
    frames written."""
    import imageio.v2 as imageio
    from tqdm import tqdm

    path = Path(path)
    start = viewer.scene.start_time if start is None else start
    end = viewer.editor.t_end if end is None else end
    times = np.arange(start, end + 1e-9, 1.0 / fps)
    gif = path.suffix.lower() == ".gif"
    if gif:
        writer = imageio.get_writer(path, mode="I", duration=1000.0 / fps, loop=0)
    else:
        writer = imageio.get_writer(path, fps=fps, codec="libx264", quality=8, pixelformat="yuv420p",
                                    macro_block_size=8, ffmpeg_log_level="error")
    if viewer.spin_markers:
        viewer.trajectory  # (the exact trajectory, once: the balls' orientations for the spin markers)
    was_shown = bool(viewer.panel.GetVisibility())
    viewer.panel.SetVisibility(panel)
    n = 0
    try:
        for t in tqdm(times, desc=f"rendering {path.name}", unit="frame", disable=not progress):
            viewer.set_time(float(t))
            frame = viewer.render()
            writer.append_data(frame[::downsample, ::downsample] if downsample > 1 else frame)
            n += 1
    except KeyboardInterrupt:
        pass  # the frames so far make the file
    finally:
        viewer.panel.SetVisibility(was_shown)
        writer.close()
    return n


def framing(viewer: Viewer, time: float | None = None) -> dict:
    """How well the picture at ``time`` frames the action: ``body_fraction`` (the share of the
    picture's pixels the characters' bodies cover: a render without them against one with them),
    ``paths_inside`` (every ball's whole path, its trail's points, projects inside the picture),
    ``not_blank`` (the picture's pixels vary)."""
    if time is not None:
        viewer.set_time(time)
    image = viewer.render().astype(np.int16)
    actors = [viewer.plotter.actors[n] for n in viewer.plotter.actors if n.startswith(("body:", "skeleton:"))]
    shown = [a.GetVisibility() for a in actors]
    for a in actors:
        a.SetVisibility(False)
    try:
        without = viewer.render().astype(np.int16)
    finally:
        for a, s in zip(actors, shown):
            a.SetVisibility(s)
    covered = float((np.abs(image - without).sum(-1) > 30).mean())
    renderer = viewer.plotter.renderer
    width, height = viewer.plotter.window_size
    inside = True
    for trail in viewer.trail_meshes.values():
        for p in trail.points[:: max(1, trail.n_points // 200)]:
            renderer.SetWorldPoint(*[float(c) for c in p], 1.0)
            renderer.WorldToDisplay()
            x, y, z = renderer.GetDisplayPoint()
            inside &= bool(0 <= x <= width and 0 <= y <= height and 0 <= z <= 1)
    return {"body_fraction": covered, "paths_inside": inside, "not_blank": float(image.std()) > 5.0}
