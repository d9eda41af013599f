"""The pyvista viewer (needs the ``viewer`` extra: pyvista, trimesh, imageio, tqdm).

Only this package imports pyvista; nothing else in torchhoi imports it.
"""
from .render import export_movie, render_png
from .viewer import Viewer

__all__ = ["Viewer", "export_movie", "render_png"]
