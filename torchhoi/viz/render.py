"""Off-screen output: a PNG at any time, the whole clip as GIF or MP4 (imageio), with progress.

Movie export shows a tqdm progress bar and can be interrupted (Ctrl-C): the frames rendered so
far are still written, so nothing done is lost.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .viewer import Viewer

__all__ = ["render_png", "export_movie"]


def render_png(viewer: Viewer, path: str | os.PathLike, time: float | None = None) -> np.ndarray:
    """Write the scene at ``time`` (default: the viewer's current time) to ``path``; returns the image."""
    import imageio.v3 as iio

    if time is not None:
        viewer.set_time(time)
    image = viewer.render()
    iio.imwrite(Path(path), image)
    return image


def export_movie(viewer: Viewer, path: str | os.PathLike, *, fps: float = 20.0, start: float | None = None,
                 end: float | None = None, progress: bool = True) -> int:
    """Render ``[start, end]`` at ``fps`` to a GIF (``.gif``) or MP4 (``.mp4``, needs imageio-ffmpeg).
    Returns the number of frames written."""
    import imageio.v2 as imageio
    from tqdm import tqdm

    path = Path(path)
    start = viewer.scene.start_time if start is None else start
    end = viewer.editor.t_end if end is None else end
    times = np.arange(start, end + 1e-9, 1.0 / fps)
    frames = []
    try:
        for t in tqdm(times, desc=f"rendering {path.name}", unit="frame", disable=not progress):
            viewer.set_time(float(t))
            frames.append(viewer.render())
    except KeyboardInterrupt:
        pass  # write what was rendered
    if not frames:
        return 0
    if path.suffix.lower() == ".gif":
        imageio.mimsave(path, frames, duration=1.0 / fps, loop=0)
    else:
        imageio.mimsave(path, frames, fps=fps)
    return len(frames)
