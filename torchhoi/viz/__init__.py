"""The pyvista viewer (needs the ``viewer`` extra: pyvista, imageio with imageio-ffmpeg, matplotlib, tqdm).

Only this package imports pyvista; nothing else in torchhoi imports it.
"""
from .render import export_movie, framing, render_png
from .timeline import contact_timeline
from .viewer import Viewer

__all__ = ["Viewer", "contact_timeline", "export_movie", "framing", "render_png"]
