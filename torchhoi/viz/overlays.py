"""The text drawn over the picture: each contact's time beside its marker, and the corner panel.

Both are measured choices on llvmpipe: VTK >= 9.7's batched label mapper draws every label in one
pass from a glyph atlas (the one-draw-call-a-label mapper cost ~3-4 ms a frame for a scene's ~30
contact times), and the panel is a plain text actor (VTK's corner annotation fits its font to the
viewport by rendering a changed text many times: 6-8 ms a frame whose panel changed, and
scrubbing changes its time line every frame; this one ~1 ms).
"""
from __future__ import annotations

import numpy as np
import pyvista as pv
from vtkmodules import vtkRenderingLabel
from vtkmodules.vtkRenderingCore import vtkActor2D, vtkTextActor

__all__ = ["ContactTimes", "corner_panel"]


class ContactTimes:
    """Labels ``points (N, 3)`` with texts, drawn by ``plotter`` (actor ``contact_times``);
    :meth:`show` replaces them in place."""

    def __init__(self, plotter: pv.Plotter, *, visible: bool = True) -> None:
        self.points = pv.PolyData(np.zeros((1, 3)) + 1e3)
        self.points.point_data["label"] = np.array([""])
        batched = hasattr(vtkRenderingLabel, "vtkBatchedLabeledDataMapper")
        mapper = (vtkRenderingLabel.vtkBatchedLabeledDataMapper if batched else vtkRenderingLabel.vtkLabeledDataMapper)()
        self._pad = "" if batched else " "  # (the time beside its marker, not on it)
        if batched:  # (it centres a label on its point unless told where to anchor it)
            mapper.SetTextAnchor(mapper.LeftEdge)
            mapper.SetDisplayOffset(4, 0)
        mapper.SetInputData(self.points)
        mapper.SetLabelModeToLabelFieldData()
        mapper.SetFieldDataName("label")
        text = mapper.GetLabelTextProperty()
        text.SetFontSize(12)
        text.SetColor(0.55, 0.0, 0.0)
        text.SetShadow(False)
        text.SetBold(True)  # (the one-draw-a-label mapper's defaults; the batched one's are plain)
        text.SetItalic(True)
        self.actor = vtkActor2D()
        self.actor.SetMapper(mapper)
        self.actor.SetVisibility(visible)
        plotter.add_actor(self.actor, name="contact_times", reset_camera=False)

    def show(self, labelled: list[tuple[np.ndarray, str]]) -> None:
        """Label each point with its text (none: an empty label far away)."""
        points = pv.PolyData(np.array([x for x, _ in labelled]) if labelled else np.zeros((1, 3)) + 1e3)
        points.point_data["label"] = np.array([self._pad + label for _, label in labelled] or [""])
        self.points.copy_from(points)


def corner_panel(plotter: pv.Plotter) -> vtkTextActor:
    """A text actor in the upper left corner (actor ``panel``), sized to the window's height."""
    panel = vtkTextActor()
    panel.GetPositionCoordinate().SetCoordinateSystemToNormalizedViewport()
    panel.SetPosition(0.005, 0.995)
    style = panel.GetTextProperty()
    style.SetFontSize(max(10, round(plotter.window_size[1] / 52)))
    style.SetColor(0.0, 0.0, 0.0)
    style.SetVerticalJustificationToTop()
    plotter.add_actor(panel, name="panel", reset_camera=False)
    return panel
