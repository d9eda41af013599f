"""``Viewer``: a pyvista adapter over an :class:`~torchhoi.edit.Editor`.

Everything is built once and then moved in place: balls, collider parts (spheres, a capsule's
shaft, a box) are actors whose ``user_matrix`` is set from the simulated or forward-kinematics
state; the shaded bodies and their ghosts (:mod:`~torchhoi.viz.body`), skeleton sticks, ball
trajectories and contact markers are PolyData whose points are overwritten. The scene's planes are
patches sized to the action, the camera frames it (:mod:`~torchhoi.viz.camera`). All logic lives in
plain methods (``set_time``, ``refresh``, and the edits of :mod:`~torchhoi.viz.edits`:
``drag_ball``, ``drag_part``, ``pin_selected``, ``keep_next_contact``, ``grasp_next_contact``,
``undo``, ``redo``) that tests call directly; the widget and key callbacks only forward to them
(pyvista turns exceptions in callbacks into warnings, so tests also fail on warnings). A user's own
``pyvista.Plotter`` can host it (``plotter=``), or take its meshes (:meth:`Viewer.meshes`).
Rendering: off-screen with EGL (``VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow``), MSAA off by
default (4x faster on llvmpipe, DESIGN.md section 2 item 8).
"""
from __future__ import annotations

import copy
import os
import time
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
import pyvista as pv  # noqa: E402  (the environment variable must be set first)
import vtkmodules.vtkRenderingFreeType  # noqa: E402,F401  (registers the text renderer)
from vtkmodules.vtkRenderingCore import vtkTextRenderer  # noqa: E402

from ..edit import Editor  # noqa: E402
from .body import BodyMesh, StickMesh  # noqa: E402
from .frames import Frames, _FrameLookup, frame_times, pose_figure  # noqa: E402
from .edits import _ViewerEdits  # noqa: E402
from .camera import _CameraControl  # noqa: E402
from .inset import _Inset  # noqa: E402
from .onion import _OnionSkins  # noqa: E402
from .overlays import ContactTimes, corner_panel  # noqa: E402
from .shadows import PlanarShadows  # noqa: E402
from .geometry import box_matrix, capsule_shaft, placed, plane_patch, transform, unit_cube, unit_cylinder  # noqa: E402

if TYPE_CHECKING:
    from ..sim import Scene

__all__ = ["Viewer"]

D = torch.float64
_BALL_COLOURS = ["orange", "deepskyblue", "limegreen", "magenta", "gold", "tomato"]
#: characters with fewer joints are rigs (paddles, a bat's carrier), drawn as sticks, not as a body
_SHADED_MIN_JOINTS = 10


def _light(plotter: pv.Plotter) -> None:
    """Replace the plotter's lights by a key light above and to the right of the camera and a
    dimmer headlight as fill. VTK's light kit (five lights) looks the same on these matte bodies
    and costs each lit pixel five light evaluations: 29 against 25 ms a 1280x720 frame on
    llvmpipe, side by side."""
    plotter.remove_all_lights()
    plotter.add_light(pv.Light(position=(1.0, 1.5, 1.0), focal_point=(0.0, 0.0, 0.0), light_type="camera light",
                               intensity=0.8))
    plotter.add_light(pv.Light(light_type="headlight", intensity=0.45))


class Viewer(_CameraControl, _Inset, _ViewerEdits, _OnionSkins, _FrameLookup):
    """Display and edit ``editor``'s scene (see the module docstring).

    Args:
        editor: the :class:`~torchhoi.edit.Editor` (or a scene, for which one is made).
        off_screen: render without a window (tests, movies, CI).
        window_size: pixels (when the viewer makes its plotter).
        msaa: multi-sample anti-aliasing (prettier, slower).
        trajectory_fps: samples per second of the ball trajectory polylines.
        interactive: add the handles, the time slider and the keys.
        plotter: draw into this ``pyvista.Plotter`` (a user's own scene) instead of a new one.
        body: ``"shaded"`` (capsules per bone, a head, hands: :class:`~torchhoi.viz.body.BodyMesh`;
            characters of fewer than 10 joints, prop rigs, stay sticks) or ``"sticks"`` (the
            skeleton's bones as lines).
        ghost: also draw the scene as it was when the viewer was made (translucent bodies, grey
            ball paths): before and after in one picture.
        panel: the corner text (time, keys, residuals, the last step).
        contact_times: label each contact marker with its time.
        spin_markers: a dark cap on each ball turned with its orientation, shown where the exact
            trajectory is at hand (movies make it; a drag does not wait for it).
        shadows: bodies, balls and colliders cast shadows on the scene's ground planes under a
            high sun (:mod:`~torchhoi.viz.shadows`; ``viewer.shadows.show(False)`` hides them).
    """

    def __init__(self, editor: Editor | Scene, *, off_screen: bool = False, window_size: tuple[int, int] = (640, 480),
                 msaa: bool = False, trajectory_fps: float = 60.0, interactive: bool = True,
                 plotter: pv.Plotter | None = None, body: str = "shaded", ghost: bool = True,
                 panel: bool = True, contact_times: bool = True, spin_markers: bool = True,
                 shadows: bool = True) -> None:
        if body not in ("shaded", "sticks"):
            raise ValueError(f"body must be 'shaded' or 'sticks', got {body!r}")
        self.editor = editor if isinstance(editor, Editor) else Editor(editor)
        self.scene = self.editor.scene
        self.plotter = plotter if plotter is not None else pv.Plotter(off_screen=off_screen,
                                                                      window_size=list(window_size))
        # VTK's default text backend sends strings to matplotlib's mathtext when matplotlib is
        # installed, and the corner panel fits its font size by rendering its text many times:
        # a changed panel then costs ~200 ms a frame, with FreeType ~2 ms (the panel has no TeX)
        vtkTextRenderer.GetInstance().SetDefaultBackend(vtkTextRenderer.FreeType)
        if plotter is None:  # (a user's plotter keeps its anti-aliasing and translucency settings)
            if not msaa:
                self.plotter.disable_anti_aliasing()
            # VTK's order-independent translucency (extra float buffers, a composite pass) costs
            # ~9 of 36 ms a 1280x720 frame on llvmpipe. Every translucent actor (ghosts, onion
            # skins, colliders) has its back faces culled, so each pixel blends the near surface
            # of each convex part, and draw order changes 0.1% of the pixels (where a ghost's own
            # capsules overlap, by at most 23 of 255). Unculled, a collider's far side blended
            # over its near side in draw order (patches on 12% of a paddle scene's pixels).
            self.plotter.renderer.SetUseOIT(False)
        _light(self.plotter)  # (a user's plotter too, as before: the same picture either way)
        self.trajectory_fps = float(trajectory_fps)
        self.body_style = body
        self.time = self.scene.start_time
        self.selected: str | None = next(iter(self.scene.balls), None)
        self.last_report = None
        self.message = ""
        self.playing = False
        self.ball_actors, self.collider_actors, self.bone_meshes, self.trail_meshes = {}, {}, {}, {}
        self.spin_actors: dict[str, object] = {}
        self.spin_markers = bool(spin_markers)
        self.bodies: dict[str, BodyMesh] = {}
        self._shadow_bodies: dict[str, BodyMesh] = {}
        self.ghosts: dict[str, tuple[BodyMesh | StickMesh, object]] = {}  # (figure, the motion as it was)
        self._ghosts_at: dict[str, float] = {}  # the time each ghost is posed at
        self.ghost_trails: dict[str, pv.PolyData] = {}
        self.collider_meshes: dict[str, dict[str, tuple[pv.PolyData, object]]] = {}
        self._trajectory = None
        self.frame_times = frame_times(self.scene.start_time, self.editor.t_end, self.trajectory_fps)
        self._frames: Frames | None = None  # what each frame shows since the last edit (made by refresh)
        self._ghost_frames: Frames | None = None  # the ghosts' poses at the frame times (made once)
        self._reserved_bottom = 0.16 if interactive else 0.0  # the picture's share under the time slider
        self._reserved_side = 0.0  # the picture's share beside the action kept for an inset (+ right, - left)
        self.contact_times = bool(contact_times)
        self._follow: tuple[str, float] | None = None
        self.shadows = PlanarShadows(self.plotter, {})
        self.shadows.visible = bool(shadows)
        self._build(ghost)
        self.refresh()
        self.frame_camera()
        self.panel.SetVisibility(bool(panel))
        if interactive:
            self._add_interaction()

    # ------------------------------------------------------------------ building
    def _plane_equations(self) -> dict[str, tuple[np.ndarray, float]]:
        """Each scene plane's unit normal and offset (``n . x = offset``) now."""
        return {name: (plane.unit_normal().detach().numpy(), float(plane.offset.detach()))
                for name, plane in self.scene.planes.items()}

    def _build(self, ghost: bool) -> None:
        p = self.plotter
        # one colour, the middle of the white-to-blue-grey gradient it was: VTK draws a gradient
        # as a full-window pass before anything else, 6 ms a 1280x720 frame on llvmpipe (29-32
        # against 34-36 fps scrubbing the juggling scene, side by side)
        p.set_background("#eef2f6")
        for name, plane in self.scene.planes.items():  # sized and placed by frame_camera
            mesh = plane_patch(plane.unit_normal().detach().numpy(), 0.0, np.zeros(3), 1.0)
            self.bone_meshes[f"plane:{name}"] = mesh
            # unlit: a flat patch shades to one colour anyway, and lighting its many pixels was a
            # third of a 1280x720 frame on llvmpipe (25 of 69 ms)
            p.add_mesh(mesh, color="#d8d8d0", lighting=False, name=f"plane:{name}")
        self.shadows.place(self._plane_equations())
        for k, (name, ball) in enumerate(self.scene.balls.items()):
            colour = _BALL_COLOURS[k % len(_BALL_COLOURS)]
            sphere = pv.Sphere(radius=ball.radius, theta_resolution=24, phi_resolution=16)
            self.ball_actors[name] = p.add_mesh(sphere, color=colour, smooth_shading=True, specular=0.4, name=f"ball:{name}")
            # (its shadow a coarser sphere: a flattened disc shows no facets)
            self.shadows.cast(self.ball_actors[name], pv.Sphere(radius=ball.radius, theta_resolution=12, phi_resolution=8))
            # the spin marker: a dark cap on the ball's local +y pole, turned with its orientation
            cap = pv.Sphere(radius=0.45 * ball.radius, center=(0.0, 0.75 * ball.radius, 0.0), theta_resolution=12,
                            phi_resolution=8)
            self.spin_actors[name] = p.add_mesh(cap, color="#303030", smooth_shading=True, name=f"spin:{name}")
            trail = pv.PolyData(np.zeros((2, 3)), lines=np.array([2, 0, 1]))
            self.trail_meshes[name] = trail
            p.add_mesh(trail, color=colour, line_width=2, name=f"trail:{name}")
        if ghost and self.scene.balls:  # the balls' paths as they are now, kept as they are
            n = self.frame_times.size
            with torch.no_grad():
                paths = self.editor.ball_paths(torch.as_tensor(self.frame_times, dtype=D))
            for name, path in paths.items():
                mesh = pv.PolyData(path.numpy(), lines=np.concatenate([[n], np.arange(n)]))
                self.ghost_trails[name] = mesh
                p.add_mesh(mesh, color="#9a9a9a", line_width=1, opacity=0.7, name=f"ghost_trail:{name}")
        for name, collider in self.scene.colliders.items():  # each as what it is
            vertices, edges = collider.wireframe([np.zeros(3)] * len(collider.points))
            shape = type(collider).__name__
            if shape == "BoxCollider":
                mesh = unit_cube()
                actors = [p.add_mesh(mesh, color="steelblue", opacity=0.75, smooth_shading=False, culling="back",
                                     name=f"collider:{name}:box")]
            else:
                actors = [p.add_mesh(pv.Sphere(radius=collider.radius, theta_resolution=16, phi_resolution=12),
                                     color="steelblue", opacity=0.6, smooth_shading=True, culling="back",
                                     name=f"collider:{name}:{k}")
                          for k in range(len(vertices))] if collider.radius > 0 else []
                if edges:
                    actors.append(p.add_mesh(unit_cylinder(), color="steelblue", opacity=0.6, smooth_shading=True,
                                             culling="back",
                                             name=f"collider:{name}:shaft"))
            if edges:  # the wireframe's edges too (a box's, a capsule's axis): what tests and users read
                shaft = pv.PolyData(np.zeros((len(vertices), 3)), lines=np.array([x for i, j in edges for x in (2, i, j)]))
                p.add_mesh(shaft, color="#2a4a6a", line_width=2, name=f"collider:{name}:edges")
                self.bone_meshes[f"shaft:{name}"] = shaft
            self.collider_actors[name] = actors
            for k, actor in enumerate(actors):
                self.shadows.cast(actor, actor.mapper.dataset)
        for name, motion in self.scene.characters.items():
            skeleton = motion.skeleton
            sticks = StickMesh(skeleton)
            self.bone_meshes[f"character:{name}"] = sticks.mesh
            shown = p.add_mesh(sticks.mesh, color="#404048", line_width=5, name=f"skeleton:{name}")
            self.shadows.cast(shown, sticks.mesh)
            human = skeleton.n_joints >= _SHADED_MIN_JOINTS  # (a prop rig stays sticks)
            if self.body_style == "shaded" and human:
                shown.SetVisibility(False)
                self.bodies[name] = BodyMesh(skeleton)
                # back faces culled (closed parts, seen from outside): 2.4 of 18 ms a 1280x720 frame
                body = p.add_mesh(self.bodies[name].mesh, color="#7f95b5", smooth_shading=True, specular=0.25,
                                  culling="back", name=f"body:{name}")
                # its shadow from a coarser body, posed too: the flattened 4010-vertex body's
                # overlapping layers cost ~3 ms a 1280x720 frame on llvmpipe, this one's 578 ~0.5
                self._shadow_bodies[name] = BodyMesh(skeleton, resolution=4)
                self.shadows.cast(body, self._shadow_bodies[name].mesh)
            if ghost:
                figure = BodyMesh(skeleton) if self.body_style == "shaded" and human else StickMesh(skeleton)
                self.ghosts[name] = (figure, copy.deepcopy(motion).requires_grad_(False))
                # its back faces culled: only the near surface is blended (the far one, seen
                # through it, doubled the translucent pixels: 22 -> 20 ms a 1280x720 frame)
                p.add_mesh(figure.mesh, color="#b0b0b0", opacity=0.3, smooth_shading=True, line_width=3,
                           culling="back", name=f"ghost:{name}")
        self.markers = pv.PolyData(np.zeros((1, 3)))
        p.add_mesh(self.markers, color="crimson", point_size=10, render_points_as_spheres=True, name="contacts")
        self.contact_labels = ContactTimes(p, visible=self.contact_times)
        self.panel = corner_panel(p)

    def meshes(self, t: float | None = None) -> dict[str, pv.PolyData]:
        """The scene at ``t`` (default: the viewer's time) as plain pyvista meshes, copies placed in
        world coordinates, for a user's own plotter or file: ``body:<character>`` (or
        ``skeleton:<character>`` with stick bodies and for prop rigs), ``ball:<name>``, ``trail:<name>`` (its whole
        path), ``collider:<name>`` (its parts merged), ``plane:<name>``, and ``onion:<character>:<offset>``
        with onion-skin frames on (:meth:`onion_skin`).

        >>> import torchhoi
        >>> scene = torchhoi.Scene()
        >>> _ = scene.add_ball("ball", torchhoi.Ball([0.0, 1.0, 0.0], [0.3, 0.0, 0.0]))
        >>> _ = scene.add_plane("ground", torchhoi.Plane())
        >>> viewer = Viewer(torchhoi.Editor(scene, 1.0), off_screen=True, interactive=False)
        >>> sorted(viewer.meshes(0.2))
        ['ball:ball', 'plane:ground', 'trail:ball']
        >>> [round(v, 4) for v in viewer.meshes(0.2)["ball:ball"].center]   # the ball's centre then
        [0.06, 0.8038, 0.0]
        >>> viewer.close()
        """
        if t is not None:
            self.set_time(t)
        out = {}
        for name, body in self.bodies.items():
            out[f"body:{name}"] = body.mesh.copy()
        for name in self.scene.characters:
            if name not in self.bodies:  # sticks (asked for, or a prop rig)
                out[f"skeleton:{name}"] = self.bone_meshes[f"character:{name}"].copy()
        for name, actor in self.ball_actors.items():
            out[f"ball:{name}"] = placed(actor.mapper.dataset, np.asarray(actor.user_matrix))
            out[f"trail:{name}"] = self.trail_meshes[name].copy()
        for name, actors in self.collider_actors.items():
            parts = [placed(a.mapper.dataset, np.asarray(a.user_matrix)) for a in actors]
            if parts:
                out[f"collider:{name}"] = pv.merge(parts)
        for name in self.scene.planes:
            out[f"plane:{name}"] = self.bone_meshes[f"plane:{name}"].copy()
        for (name, offset), figure in getattr(self, "onion", {}).items():
            out[f"onion:{name}:{offset:+.4f}"] = figure.mesh.copy()
        return out

    def show_ghost(self, visible: bool = True) -> None:
        """Show or hide the ghost (the scene as the viewer found it: bodies and ball paths)."""
        for name in self.plotter.actors:
            if name.startswith(("ghost:", "ghost_trail:")):
                self.plotter.actors[name].SetVisibility(bool(visible))

    # ------------------------------------------------------------------ state -> geometry
    def refresh(self) -> None:
        """Show the scene after an edit: every trail and contact marker from one batched
        evaluation of the balls' paths (the editor's evaluation at the current parameters: no
        replay, no detection), then the pose at ``time``."""
        self._trajectory = None  # made again when something asks for it (pins, contacts)
        self._residuals = self.editor.residuals() if self.editor.constraints else {}
        self.story = self.editor.story()
        start, end = self.scene.start_time, self.editor.t_end
        self.frame_times = frame_times(start, end, self.trajectory_fps)
        n = self.frame_times.size
        events = [e for e in self.story.detected if e.kind != "rest"]
        self.time = float(min(max(self.time, start), end))
        # the trails (the balls at every frame time), the contacts and the balls now, in one evaluation
        t = torch.cat([torch.as_tensor(self.frame_times, dtype=D),
                       torch.tensor([e.time for e in events] + [self.time], dtype=D)])
        paths = {b: x.numpy() for b, x in self.editor.ball_paths(t).items()}
        self._frames = Frames(self.frame_times, {b: x[:n] for b, x in paths.items()}, self.scene.flatten())
        for name, trail in self.trail_meshes.items():
            pts = paths[name][:n]
            if trail.n_points != n:
                trail.copy_from(pv.PolyData(pts, lines=np.concatenate([[n], np.arange(n)])))
            else:
                trail.points[:] = pts
        contacts = [paths[e.ball][n + k] for k, e in enumerate(events)]
        self.markers.copy_from(pv.PolyData(np.array(contacts) if contacts else np.zeros((1, 3)) + 1e3))
        if self.contact_times:  # each contact's time beside its marker: the labelled points replaced in place
            self.contact_labels.show([(x, f"{e.time:.2f}s") for x, e in zip(contacts, events) if e.kind != "release"])
        self.set_time(self.time, {b: x[-1] for b, x in paths.items()})

    @property
    def trajectory(self):
        """The editor's :class:`~torchhoi.sim.Trajectory` now (made on first use after an edit)."""
        if self._trajectory is None:
            self._trajectory = self.editor.trajectory()
        return self._trajectory

    def set_time(self, t: float, balls: dict[str, np.ndarray] | None = None) -> None:
        """Show the scene at time ``t``; ``balls``: their positions then, where the caller has
        them already. At a frame time (:attr:`frame_times`) everything is read from the frames'
        batched evaluation (:class:`~torchhoi.viz.frames.Frames`), elsewhere evaluated at ``t``."""
        k, balls, poses, centres = self._scene_at(t, balls)
        tt = torch.tensor(self.time, dtype=D)
        for name, pose in poses.items():  # the shaded bodies (and their shadows') on the joints' frames
            if name in self.bodies:
                self.bodies[name].pose(pose.positions, pose.rotations)
                self._shadow_bodies[name].pose(pose.positions, pose.rotations)
        if self.ghosts and any(self._ghosts_at.get(name) != self.time for name in self.ghosts):  # (an edit leaves them)
            for name, pose in self._ghost_poses(k, tt).items():
                pose_figure(self.ghosts[name][0], pose)
                self._ghosts_at[name] = self.time
        bones = {name: pose.bones for name, pose in poses.items()}
        spin = self._orientations(k, tt)
        for name, actor in self.ball_actors.items():
            actor.user_matrix = transform(balls[name])
            marker = self.spin_actors[name]
            marker.SetVisibility(name in spin)
            if name in spin:
                marker.user_matrix = transform(balls[name], spin[name])
        for name, points in centres.items():
            collider = self.scene.colliders[name]
            vertices = np.array(collider.wireframe(list(points))[0])
            actors = self.collider_actors[name]
            if type(collider).__name__ == "BoxCollider":
                matrix = box_matrix(points[0], points[1:])
                actors[0].user_matrix = matrix
                # the far faces culled: which are far flips with a left-handed set of face points
                right_handed = bool(np.linalg.det(matrix[:3, :3]) > 0)
                actors[0].prop.SetBackfaceCulling(right_handed)
                actors[0].prop.SetFrontfaceCulling(not right_handed)
            else:
                for actor, c in zip(actors, vertices):
                    actor.user_matrix = transform(c)
                if len(points) == 2:  # a capsule's shaft
                    actors[-1].user_matrix = capsule_shaft(points[0], points[1], collider.radius)
            if f"shaft:{name}" in self.bone_meshes:
                self.bone_meshes[f"shaft:{name}"].points[:] = vertices
        for name, pts in bones.items():
            self.bone_meshes[f"character:{name}"].points[:] = pts
        self.shadows.update()
        self._pose_onion()
        if self._follow is not None:
            self._follow_camera(bones[self._follow[0]][0])
        self._pose_inset(bones)
        if hasattr(self, "handles"):
            for name, handle in self.handles.items():
                handle.SetCenter(*balls[name].tolist())
            for name, handle in self.part_handles.items():
                handle.SetCenter(*centres[name][0].tolist())
        self._update_panel()

    def _update_panel(self) -> None:
        lines = [f"t = {self.time:.3f} s   selected: {self.selected}   [n]ext [p]in [c]ontact [g]rasp [u]ndo [r]edo"]
        for name, value in self._residuals.items():
            lines.append(f"{name}: |C| = {value:.2e}")
        if self.last_report is not None:
            r = self.last_report
            lines.append(f"last step: {'accepted' if r.accepted else 'refused'} in {r.milliseconds:.0f} ms"
                         + (" (shortened to keep the story)" if r.accepted and r.signature_changed else "")
                         + (f": {r.reason}" if r.reason else ""))
        if self.message:
            lines.append(self.message)
        self.panel.SetInput("\n".join(lines))

    # ------------------------------------------------------------------ output
    def render(self) -> np.ndarray:
        """The current image ``(H, W, 3)`` uint8."""
        if self._inset is not None:
            self._sync_inset()  # (actors added since the last pose: onion skins)
        self.plotter.render()
        return self.plotter.screenshot(return_img=True)

    def show(self, **kwargs: Any) -> Any:
        """Open the window (or, in Jupyter, ``jupyter_backend="trame"``)."""
        return self.plotter.show(**kwargs)

    def close(self) -> None:
        """Close the window and release the renderer."""
        self.plotter.close()

    def frames_per_second(self, n: int = 30, *, on_frames: bool = True) -> float:
        """Redraw rate while scrubbing time (pose update + render), measured over ``n`` times
        spread over the horizon: frame times, as the slider steps (``on_frames``; the first
        frame after an edit evaluates them all), or times between them (each evaluated alone)."""
        f = self.frame_times
        times = f if on_frames else (f[:-1] + f[1:]) / 2  # (frames, or halfway between them)
        times = times[np.unique(np.round(np.linspace(0, times.size - 1, n)).astype(int))]
        t0 = time.perf_counter()
        for t in times:
            self.set_time(float(t))
            self.plotter.render()
        return len(times) / (time.perf_counter() - t0)
