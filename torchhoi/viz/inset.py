"""A close-up inset: one character followed in a corner of the picture, the whole action around it.

A wide scene (an 11 m kick, a batted ball, a pitcher and a batter 7 m apart) framed whole leaves
its people a few pixels tall; a followed camera shows them large and loses the flight. The inset
does both, as sports broadcasts do: a second VTK renderer in a corner of the same window draws the
same actors (shared, not copied: what moves in the main view moves in the inset) from a camera
that follows the character: aimed at its pose's box centre, as far away as makes the box fill
``fill`` of the inset (the eye moving in and out with the pose), from a fixed horizontal
direction (of 16, the nearest the main view's where the balls near the character and its body
hide each other least) raised by ``elevation`` (rise over run). Its strip is at the side (and
corner) the action's points fall in least, and the main view is framed again beside it
(``reserved_side`` of :func:`~torchhoi.viz.camera.frame_points`): the inset hides none of the
action. A thin border marks it. Text (the panel, the
contact times) stays in the main view only.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pyvista as pv
from .camera import FramingSamples, _hidden_share
from vtkmodules.vtkRenderingCore import vtkActor, vtkActor2D, vtkCoordinate, vtkPolyDataMapper2D, vtkRenderer

_FLESH = 0.06  # m: the body's surface beyond its joints (a head's radius), each side
_CORNERS = {"upper right": (1, 1), "upper left": (0, 1), "lower right": (1, 0), "lower left": (0, 0)}


@dataclass
class _InsetState:
    """A shown inset: its character, renderer and border, how its pose fills it (``fill`` of its
    height or width, ``aspect`` its width over height in pixels), its horizontal view direction
    ``flat`` and ``elevation``, and the main view's actors it draws (by ``id``)."""

    character: str
    renderer: vtkRenderer
    border: vtkActor2D
    fill: float
    aspect: float
    flat: np.ndarray
    elevation: float
    actors: dict[int, vtkActor] = field(default_factory=dict)


class _Inset:
    """The inset (a mixin of :class:`~torchhoi.viz.Viewer`)."""

    _inset: _InsetState | None = None

    def inset(self, character: str | None, *, width: float = 0.3, height: float = 0.95,
              fill: float = 0.95, elevation: float = 0.2, corner: str = "auto", reframe: bool = True) -> None:
        """Show ``character`` close up in a corner (None: remove the inset). ``width``, ``height``:
        the inset's share of the picture's (a standing person: taller than wide); ``fill``: the share
        of the inset's height (or width) the pose's box fills, the eye moving in and out with it;
        ``corner``: ``"upper right"``, ``"upper left"``, ``"lower right"``,
        ``"lower left"`` or ``"auto"`` (the one the action covers least); ``reframe``: frame the
        main view again beside the inset's strip (:meth:`frame_camera`), so the inset hides none of
        the action (removing the inset frames it again without the strip)."""
        self._remove_inset()
        if character is None:
            return
        if character not in self.scene.characters:
            raise KeyError(f"no character {character!r}; characters: {', '.join(self.scene.characters)}")
        if not (0.1 <= width <= 0.6 and 0.1 <= height <= 0.976):
            raise ValueError(f"an inset is 0.1-0.6 of the picture's width and 0.1-0.976 of its height, got {width}, {height}")
        if corner != "auto" and corner not in _CORNERS:
            raise ValueError(f"corner must be 'auto' or one of {', '.join(_CORNERS)}, got {corner!r}")
        if not 0.2 <= fill <= 1.0:
            raise ValueError(f"fill is a share of the inset in [0.2, 1], got {fill}")
        w_px, h_px = self.plotter.window_size
        aspect = (width * w_px) / (height * h_px)
        cx, cy = _CORNERS[corner] if corner != "auto" else self._emptiest_corner(width, height)
        if reframe:
            self._reserved_side = (width + 0.024) * (1 if cx else -1)
            self.frame_camera()
        flat = self._inset_direction(character, elevation)
        margin = 0.012
        x0 = 1 - margin - width if cx else margin
        y0 = 1 - margin - height if cy else margin
        viewport = (x0, y0, x0 + width, y0 + height)
        renderer = vtkRenderer()
        renderer.SetViewport(*viewport)
        renderer.SetBackground(*self.plotter.renderer.GetBackground())
        renderer.SetLayer(self.plotter.renderer.GetLayer())
        for light in self.plotter.renderer.lights:  # the main view's key and fill, by the inset's camera
            renderer.AddLight(light.copy())
        border = _border(viewport)
        self.plotter.renderer.AddViewProp(border)
        self.plotter.ren_win.AddRenderer(renderer)
        self._inset = _InsetState(character, renderer, border, float(fill), aspect, flat, float(elevation))
        self._sync_inset()
        self.set_time(self.time)

    @property
    def inset_renderer(self) -> vtkRenderer | None:
        """The inset's VTK renderer (its viewport, its camera), None without an inset."""
        return None if self._inset is None else self._inset.renderer

    def _remove_inset(self) -> None:
        if self._inset is None:
            return
        self.plotter.ren_win.RemoveRenderer(self._inset.renderer)
        self.plotter.renderer.RemoveViewProp(self._inset.border)
        self._inset = None
        if self._reserved_side:
            self._reserved_side = 0.0
            self.frame_camera()

    def _sync_inset(self) -> None:
        """Every 3-D actor of the main view in the inset too (onion skins come and go)."""
        inset = self._inset
        main = self.plotter.renderer.GetActors()
        now = {id(a): a for a in (main.GetItemAsObject(i) for i in range(main.GetNumberOfItems()))
               if isinstance(a, vtkActor)}
        for key in inset.actors.keys() - now.keys():
            inset.renderer.RemoveActor(inset.actors[key])
        for key in now.keys() - inset.actors.keys():
            inset.renderer.AddActor(now[key])
        inset.actors = now

    def _pose_inset(self, bones: dict[str, np.ndarray]) -> None:
        """The inset's camera on its character's pose at the current time."""
        inset = self._inset
        if inset is None:
            return
        self._sync_inset()
        joints = bones[inset.character]
        view = inset.flat + np.array([0.0, inset.elevation, 0.0])
        view /= np.linalg.norm(view)
        right = np.cross(np.array([0.0, 1.0, 0.0]), view)
        right /= np.linalg.norm(right)
        up = np.cross(view, right)
        # the pose's box as the inset's camera sees it: centred, filling `fill` of the height or width
        mean = joints.mean(0)
        coords = (joints - mean) @ np.stack([right, up, view]).T
        lo, hi = coords.min(0), coords.max(0)
        centre = mean + 0.5 * (lo[0] + hi[0]) * right + 0.5 * (lo[1] + hi[1]) * up
        across, tall, deep = hi - lo + 2 * _FLESH
        distance = max(tall, across / inset.aspect) / inset.fill / (2 * np.tan(np.radians(15.0))) + 0.5 * deep
        camera = inset.renderer.GetActiveCamera()
        camera.SetViewAngle(30.0)
        camera.SetFocalPoint(*centre.tolist())
        camera.SetPosition(*(centre + distance * view).tolist())
        camera.SetViewUp(0.0, 1.0, 0.0)
        inset.renderer.ResetCameraClippingRange()

    def _inset_direction(self, character: str, elevation: float) -> np.ndarray:
        """The inset's horizontal view direction (unit, towards the eye): of 16 around the
        character, the nearest to the main view's where the balls near it and its body
        hide each other least (:func:`~torchhoi.viz.camera._hidden_share`, an eye 4 m away)."""
        _, bodies, samples = self.action_points()
        k = list(self.scene.characters).index(character)
        own = FramingSamples([bodies[k]], [samples.bones[k]], samples.balls, samples.radii)
        centre = bodies[k].reshape(-1, 3).mean(0)
        main = np.asarray(self.plotter.camera.position) - np.asarray(self.plotter.camera.focal_point)
        start = np.arctan2(main[0], main[2])
        best = None
        for j in range(16):
            turn = j if j <= 8 else j - 16  # 0, 1, ..., 8, -7, ..., -1: nearest the main view first
            a = start + turn * 2 * np.pi / 16
            flat = np.array([np.sin(a), 0.0, np.cos(a)])
            view = flat + np.array([0.0, elevation, 0.0])
            view /= np.linalg.norm(view)
            hidden = round(_hidden_share(centre + 4.0 * view, -view, own, both_ways=True), 2)
            key = (hidden, abs(turn))
            if best is None or key < best[0]:
                best = (key, flat)
        return best[1]

    def _points_in_corner(self, corner: str, width: float, height: float) -> int:
        """How many of the action's points (a subsample) fall in ``corner``'s ``width`` x
        ``height`` box of the main view."""
        pts, _, _ = self.action_points()
        renderer = self.plotter.renderer
        w_px, h_px = self.plotter.window_size
        cx, cy = _CORNERS[corner]
        n = 0
        for p in pts[:: max(1, len(pts) // 400)]:
            renderer.SetWorldPoint(*[float(c) for c in p], 1.0)
            renderer.WorldToDisplay()
            x, y, _ = renderer.GetDisplayPoint()
            x, y = x / w_px, y / h_px
            n += bool((x >= 1 - width if cx else x <= width) and (y >= 1 - height if cy else y <= height))
        return n

    def _emptiest_corner(self, width: float, height: float) -> tuple[int, int]:
        """The corner whose ``width`` x ``height`` box the action's points fall in least, in the
        main view (ties: the first, upper right)."""
        return _CORNERS[min(_CORNERS, key=lambda c: self._points_in_corner(c, width, height))]


def _border(viewport: tuple[float, float, float, float]) -> vtkActor2D:
    """A thin dark frame around ``viewport`` (normalized coordinates), drawn by the main view."""
    x0, y0, x1, y1 = viewport
    square = pv.PolyData(np.array([[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]]),
                         lines=np.array([5, 0, 1, 2, 3, 0]))
    mapper = vtkPolyDataMapper2D()
    mapper.SetInputData(square)
    coordinate = vtkCoordinate()
    coordinate.SetCoordinateSystemToNormalizedViewport()
    mapper.SetTransformCoordinate(coordinate)
    actor = vtkActor2D()
    actor.SetMapper(mapper)
    actor.GetProperty().SetColor(0.25, 0.27, 0.3)
    actor.GetProperty().SetLineWidth(2)
    return actor
