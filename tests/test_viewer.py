"""The pyvista viewer, off-screen: geometry follows the simulation, real interactor events edit,
renders are not blank, movies are written. pytest turns every warning (pyvista reports callback
exceptions as warnings) into an error."""
import numpy as np
import pytest
import torch

from sim_scenes import paddle_scene
import torchhoi.viz as viz  # the viewer extra is part of the test install: a missing pyvista fails here
from torchhoi.edit import Editor

D = torch.float64


@pytest.fixture
def viewer():
    v = viz.Viewer(Editor(paddle_scene(), 1.0), off_screen=True)
    yield v
    v.close()


def world_to_display(viewer, point):
    r = viewer.plotter.renderer
    r.SetWorldPoint(*[float(c) for c in point], 1.0)
    r.WorldToDisplay()
    x, y, _ = r.GetDisplayPoint()
    return int(round(x)), int(round(y))


def test_geometry_follows_simulation_and_kinematics(viewer):
    scene = viewer.scene
    names = set(viewer.plotter.actors)
    assert {"ball:ball", "trail:ball", "collider:paddle:0", "skeleton:hand", "ghost:hand", "contacts",
            "contact_times",
            "ghost_trail:ball"} | {f"plane:{p}" for p in scene.planes} <= names
    viewer.set_time(0.37)
    t = torch.tensor(0.37, dtype=D)
    with torch.no_grad():
        x = viewer.trajectory.state("ball", t).position.numpy()
        c = scene.colliders["paddle"].points[0].state(t).position.numpy()
        frames = scene.characters["hand"].kinematics(t, with_velocity=False)
    np.testing.assert_allclose(np.asarray(viewer.ball_actors["ball"].user_matrix)[:3, 3], x, atol=1e-12)
    np.testing.assert_allclose(np.asarray(viewer.collider_actors["paddle"][0].user_matrix)[:3, 3], c, atol=1e-12)
    bones = viewer.bone_meshes["character:hand"].points
    np.testing.assert_allclose(bones[: frames.positions.shape[0]], frames.positions.numpy(), atol=1e-6)
    trail = viewer.trail_meshes["ball"].points
    assert trail.shape[0] == 61  # 1 s at 60 samples per second, built once, moved in place
    n_actors = len(viewer.plotter.actors)
    viewer.set_time(0.8)
    viewer.refresh()
    assert len(viewer.plotter.actors) == n_actors  # nothing re-added


def test_render_is_not_blank_and_a_dragged_ball_moves_in_the_image(viewer):
    viewer.set_time(0.5)
    before = viewer.render().astype(float)
    assert before.std() > 10 and (before < 250).mean() > 0.05  # not a blank frame
    x = viewer.trajectory.state("ball", torch.tensor(0.5, dtype=D)).position.detach()
    viewer.drag_ball("ball", (x + torch.tensor([0.0, 0.05, 0.0], dtype=D)).tolist())
    assert viewer.last_report.accepted
    after = viewer.render().astype(float)
    changed = np.abs(after - before).sum(-1) > 60
    assert changed.mean() > 0.0005  # the ball (and its trail) moved on screen
    moved = viewer.trajectory.state("ball", torch.tensor(0.5, dtype=D)).position.detach()
    assert (moved - x)[1] > 0.01  # up (a step may be shortened to keep the story)


def test_a_real_mouse_drag_of_the_ball_handle_edits_the_scene(viewer):
    viewer.set_time(0.5)
    viewer.render()
    start = viewer.trajectory.state("ball", torch.tensor(0.5, dtype=D)).position.detach()
    x, y = world_to_display(viewer, start)
    iren = viewer.plotter.iren
    iren._mouse_left_button_press(x, y)
    iren._mouse_move(x, y + 6)
    iren._mouse_move(x, y + 12)
    iren._mouse_left_button_release(x, y + 12)
    assert viewer.editor.history[-1] == "drag ball"
    assert any(n.startswith("drag:ball@") for n in viewer.editor.constraints)
    moved = viewer.trajectory.state("ball", torch.tensor(0.5, dtype=D)).position.detach()
    assert moved[1] > start[1] + 1e-3  # dragged up on screen -> up in the world


def press(viewer, key):
    """A real key press through the VTK interactor (pyvista's bindings listen to KeyPressEvent)."""
    interactor = viewer.plotter.iren.interactor
    interactor.SetKeySym(key)
    interactor.SetKeyCode(key if len(key) == 1 else " ")
    interactor.InvokeEvent("KeyPressEvent")


def test_slider_and_keys(viewer):
    rep = viewer.slider.GetRepresentation()
    rep.SetValue(0.63)
    viewer.slider.InvokeEvent("InteractionEvent")
    assert viewer.time == pytest.approx(38 / 60)  # the frame nearest 0.63 (60 frames a second from 0)
    press(viewer, "p")  # pin the selected ball here
    assert any(n.startswith("pin:ball@0.6333") for n in viewer.editor.constraints)
    viewer.set_time(0.0)
    press(viewer, "c")  # keep its next contact with the paddle
    assert any(n.startswith("keep:ball/paddle#0") for n in viewer.editor.constraints)
    x = viewer.trajectory.state("ball", torch.tensor(0.0, dtype=D)).position.detach()
    viewer.drag_ball("ball", (x + torch.tensor([0.01, 0.0, 0.0], dtype=D)).tolist())
    edited = viewer.scene.flatten().clone()
    press(viewer, "u")
    assert not torch.equal(viewer.scene.flatten(), edited)
    press(viewer, "r")
    assert torch.equal(viewer.scene.flatten(), edited)
    panel = viewer.panel.GetInput()
    assert "pin:ball@0.6333" in panel and "last step" in panel


def test_png_and_gif_export(viewer, tmp_path):
    image = viz.render_png(viewer, tmp_path / "a.png", 0.4)
    assert image.shape == (480, 640, 3) and (tmp_path / "a.png").stat().st_size > 1000
    n = viz.export_movie(viewer, tmp_path / "a.gif", fps=5, progress=False)
    assert n == 6 and (tmp_path / "a.gif").stat().st_size > 1000
    assert viewer.frames_per_second(5) > 1.0


def test_dragging_a_body_part_handle_changes_the_motion(viewer):
    viewer.set_time(0.3)
    viewer.render()
    point = viewer.scene.colliders["paddle"].points[0]
    with torch.no_grad():
        start = point.state(torch.tensor(0.3, dtype=D)).position
    control = viewer.scene.characters["hand"].control.detach().clone()
    x, y = world_to_display(viewer, start)
    iren = viewer.plotter.iren
    iren._mouse_left_button_press(x, y)
    iren._mouse_move(x + 8, y)
    iren._mouse_left_button_release(x + 8, y)
    assert viewer.editor.history[-1] == "drag paddle"
    assert not torch.equal(viewer.scene.characters["hand"].control.detach(), control)
    with torch.no_grad():
        moved = point.state(torch.tensor(0.3, dtype=D)).position
    assert (moved - start).norm() > 1e-3


@pytest.fixture(scope="module")
def kick_viewer():
    from torchhoi.scenes import SCENES
    entry = SCENES["kick"]
    v = viz.Viewer(Editor(entry.build(), entry.horizon), off_screen=True)
    yield v
    v.close()


def test_a_prop_rig_is_drawn_as_sticks_and_a_person_as_a_shaded_body(viewer, kick_viewer):
    assert not viewer.bodies and "skeleton:hand" in viewer.plotter.actors  # the paddle's 2-joint rig
    assert viewer.plotter.actors["skeleton:hand"].GetVisibility()
    assert set(kick_viewer.bodies) == {"kicker"} and not kick_viewer.plotter.actors["skeleton:kicker"].GetVisibility()


def test_the_shaded_body_follows_the_joints_and_the_ghost_the_input_motion(kick_viewer):
    viewer = kick_viewer
    scene = viewer.scene
    t = 1.0
    viewer.set_time(t)
    tt = torch.tensor(t, dtype=D)
    body = viewer.bodies["kicker"]
    with torch.no_grad():
        frames = scene.characters["kicker"].kinematics(tt, with_velocity=False)
    R, p = frames.rotations.numpy()[body.owner], frames.positions.numpy()[body.owner]
    want = p + np.einsum("vij,vj->vi", R, body.local_points)  # every vertex rides on its joint's frame
    np.testing.assert_allclose(body.mesh.points, want, atol=1e-5)
    normals = body.mesh.point_data["Normals"]
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-5)
    ghost_before = viewer.ghosts["kicker"][0].mesh.points.copy()
    np.testing.assert_allclose(ghost_before, body.mesh.points, atol=1e-5)  # nothing edited yet
    collider = next(iter(scene.colliders))  # the kicking foot: dragging it edits the kicker's motion
    with torch.no_grad():
        x = scene.colliders[collider].points[0].state(tt).position
    viewer.drag_part(collider, (x + torch.tensor([0.0, 0.03, 0.0], dtype=D)).tolist())
    assert viewer.last_report.accepted
    viewer.set_time(t)
    np.testing.assert_allclose(viewer.ghosts["kicker"][0].mesh.points, ghost_before, atol=1e-12)  # the input stays
    assert np.abs(body.mesh.points - ghost_before).max() > 1e-4  # the edited body moved
    ghost_path = viewer.ghost_trails["ball"].points
    assert np.abs(viewer.trail_meshes["ball"].points - ghost_path).max() > 1e-3


def test_capsule_and_box_colliders_are_drawn_as_what_they_are():
    from torchhoi.viz.geometry import box_matrix, capsule_shaft, placed, unit_cube, unit_cylinder
    a, b = np.array([0.1, 0.2, 0.3]), np.array([0.5, -0.1, 0.9])
    shaft = placed(unit_cylinder(), capsule_shaft(a, b, 0.04))
    axis = (b - a) / np.linalg.norm(b - a)
    rel = shaft.points - a
    along = rel @ axis
    assert along.min() == pytest.approx(0.0, abs=1e-6) and along.max() == pytest.approx(np.linalg.norm(b - a), abs=1e-6)
    np.testing.assert_allclose(np.linalg.norm(rel - np.outer(along, axis), axis=1), 0.04, atol=1e-6)
    c = np.array([1.0, 1.0, 0.0])
    faces = [c + [0.2, 0, 0], c + [0, 0.1, 0], c + [0, 0, 0.05]]
    box = placed(unit_cube(), box_matrix(c, faces))
    np.testing.assert_allclose(box.bounds, [0.8, 1.2, 0.9, 1.1, -0.05, 0.05], atol=1e-6)


def test_composing_into_a_users_plotter_renders_the_viewers_pixels():
    import pyvista as pv
    own = viz.Viewer(Editor(paddle_scene(), 1.0), off_screen=True, interactive=False, panel=False)
    mine = pv.Plotter(off_screen=True, window_size=[640, 480])
    mine.disable_anti_aliasing()
    composed = viz.Viewer(Editor(paddle_scene(), 1.0), plotter=mine, interactive=False, panel=False)
    try:
        assert composed.plotter is mine
        a, b = own.render().astype(int), composed.render().astype(int)
        assert a.shape == b.shape and a.std() > 10
        assert (np.abs(a - b).sum(-1) > 30).mean() < 1e-3  # the same picture
        meshes = composed.meshes(0.4)
        assert {"skeleton:hand", "ball:ball", "trail:ball", "collider:paddle"} <= set(meshes)
        with torch.no_grad():
            x = composed.editor.ball_paths(torch.tensor([0.4], dtype=D))["ball"][0].numpy()
        np.testing.assert_allclose(meshes["ball:ball"].center, x, atol=1e-6)
        users = pv.Plotter(off_screen=True, window_size=[320, 240])
        for mesh in meshes.values():
            users.add_mesh(mesh)
        assert users.screenshot(return_img=True).std() > 5  # plain meshes a user's scene can show
        users.close()
    finally:
        own.close()
        composed.close()


def test_the_camera_frames_every_ball_path_and_a_large_enough_juggler():
    from torchhoi.scenes import SCENES
    entry = SCENES["juggling"]
    viewer = viz.Viewer(Editor(entry.build(), entry.horizon), off_screen=True, window_size=(1280, 720),
                        interactive=False, panel=False)
    try:
        report = viz.framing(viewer, 0.5 * entry.horizon)
        assert report["not_blank"] and report["paths_inside"]
        assert report["body_fraction"] >= 0.05  # the juggler covers at least 5% of the picture
    finally:
        viewer.close()


def test_the_contact_timeline_shows_the_story_before_and_after(tmp_path):
    import imageio.v3 as iio
    editor = Editor(paddle_scene(), 1.0)
    before = list(editor.trajectory().events)
    path = viz.contact_timeline(tmp_path / "contacts.png", ["ball"], before, before, horizon=(0.0, 1.0))
    image = iio.imread(path)
    assert image.shape[1] == 1280 and image[..., :3].std() > 5


def test_the_trame_backend_builds_around_the_viewer_off_screen():
    """The Jupyter / web path: a trame page with the viewer's plotter as a server-rendered view
    (what ``viewer.show(jupyter_backend="trame")`` serves), built off-screen, and the viewer still
    renders and edits behind it."""
    from trame.app import get_server
    from trame.ui.vuetify3 import SinglePageLayout
    from trame_pyvista.ui import plotter_ui

    viewer = viz.Viewer(Editor(paddle_scene(), 1.0), off_screen=True)
    try:
        server = get_server("torchhoi_viewer_test", client_type="vue3")
        with SinglePageLayout(server) as layout:
            with layout.content:
                view = plotter_ui(viewer.plotter, mode="server")
        assert type(view).__name__ == "PyVistaRemoteView" and "vtk" in layout.html.lower()
        x = viewer.trajectory.state("ball", torch.tensor(0.5, dtype=D)).position.detach()
        viewer.set_time(0.5)
        viewer.drag_ball("ball", (x + torch.tensor([0.0, 0.03, 0.0], dtype=D)).tolist())
        assert viewer.last_report.accepted and viewer.render().std() > 10
    finally:
        viewer.close()


def test_spin_markers_turn_with_the_balls_orientation():
    import torchhoi
    from torchhoi.rotations import quat_to_matrix
    scene = torchhoi.Scene()
    scene.add_ball("ball", torchhoi.Ball([0.0, 1.0, 0.0], [0.5, 1.0, 0.0], spin=[0.0, 0.0, 12.0]))
    scene.add_plane("ground", torchhoi.Plane())
    viewer = viz.Viewer(Editor(scene, 1.0), off_screen=True, interactive=False)
    try:
        traj = viewer.trajectory  # made: the markers show
        for t in (0.1, 0.35):
            viewer.set_time(t)
            R = quat_to_matrix(traj.state("ball", torch.tensor(t, dtype=D)).orientation.detach()).numpy()
            m = np.asarray(viewer.spin_actors["ball"].user_matrix)
            np.testing.assert_allclose(m[:3, :3], R, atol=1e-9)
            assert viewer.spin_actors["ball"].GetVisibility()
        a = np.asarray(viewer.spin_actors["ball"].user_matrix)[:3, :3]  # at 0.35 s
        viewer.set_time(0.1)
        turned = np.asarray(viewer.spin_actors["ball"].user_matrix)[:3, :3]
        assert np.abs(turned - a).max() > 0.5  # 12 rad/s over 0.25 s: the cap has turned ~3 rad
        viewer.refresh()  # an edit: no exact trajectory yet, the cap hides rather than lag
        assert not viewer.spin_actors["ball"].GetVisibility()
    finally:
        viewer.close()


def test_a_followed_character_stays_put_in_the_picture(kick_viewer):
    viewer = kick_viewer
    viewer.follow("kicker", distance=3.0)
    try:
        spots = []
        for t in (0.7, 1.2, 1.6):
            viewer.set_time(t)
            viewer.render()
            with torch.no_grad():
                root = viewer.scene.characters["kicker"].kinematics(torch.tensor(t, dtype=D),
                                                                    with_velocity=False).positions[0]
            spots.append(world_to_display(viewer, root))
            eye = np.asarray(viewer.plotter.camera.position)
            assert abs(np.linalg.norm(eye - root.numpy()) - 3.0) < 1e-6
        assert max(abs(a - b) for s in spots for a, b in zip(s, spots[0])) <= 1  # the root stays on its pixel
        with pytest.raises(KeyError, match="no character 'nobody'"):
            viewer.follow("nobody")
    finally:
        viewer.follow(None)
        viewer.frame_camera()


def test_translucent_surfaces_draw_the_same_without_order_independent_translucency():
    # the viewer's own plotter blends in draw order (OIT costs ~9 of 36 ms a 1280x720 frame on
    # llvmpipe); that is right only where each translucent pixel has one surface: every translucent
    # surface (colliders, the ghost body) has its far faces culled, and the picture is the one OIT
    # makes (unculled, the paddle's far side showed through on 12% of the pixels)
    from torchhoi.scenes import SCENES
    entry = SCENES["baseball"]  # a capsule bat, sphere colliders, shaded bodies and their ghosts
    for v in (viz.Viewer(Editor(entry.build(), entry.horizon), off_screen=True, interactive=False, panel=False),
              viz.Viewer(Editor(paddle_scene(), 1.0), off_screen=True, interactive=False, panel=False)):
        try:
            renderer = v.plotter.renderer
            assert not renderer.GetUseOIT()
            translucent = {name: a for name, a in v.plotter.actors.items()
                           if hasattr(a, "prop") and a.prop.opacity < 1 and a.mapper.dataset.GetNumberOfPolys() > 0}
            assert {n.split(":")[0] for n in translucent} <= {"collider", "ghost"} and translucent
            assert all(a.prop.GetBackfaceCulling() or a.prop.GetFrontfaceCulling() for a in translucent.values())
            v.set_time(v.story.detected[0].time)
            drawn = v.render().astype(int)
            renderer.SetUseOIT(True)
            reference = v.render().astype(int)
            assert drawn.std() > 10
            assert (np.abs(drawn - reference).sum(-1) > 30).mean() < 2e-3
        finally:
            v.close()


def test_the_shadow_matrix_flattens_along_the_sun_onto_the_lifted_plane():
    from torchhoi.viz.shadows import shadow_matrix
    rng = np.random.default_rng(3)
    sun = np.array([0.3, -1.0, 0.2]) / np.linalg.norm([0.3, -1.0, 0.2])
    for normal, offset in (((0.0, 1.0, 0.0), 0.0), ((0.2, 1.0, -0.1), 0.4)):
        n = np.asarray(normal) / np.linalg.norm(normal)
        S = shadow_matrix(n, offset, sun, lift=0.01)
        for x in rng.normal(size=(5, 3)) + [0.0, 2.0, 0.0]:
            s = (n @ x - offset - 0.01) / (n @ sun)  # the ray x + s' sun meets the lifted plane at s' = -s
            want = x - s * sun
            got = S[:3, :3] @ x + S[:3, 3]
            np.testing.assert_allclose(got, want, atol=1e-12)
            assert n @ got == pytest.approx(offset + 0.01, abs=1e-12)
    with pytest.raises(ValueError, match="does not shine onto"):
        shadow_matrix((1.0, 0.0, 0.0), 0.0, (0.0, -1.0, 0.0))  # a wall, lit from straight above


def test_bodies_and_balls_cast_shadows_on_the_ground_and_walls_get_none(kick_viewer):
    from torchhoi.viz.shadows import SUN
    viewer = kick_viewer
    viewer.set_time(1.2)
    ground = {n: p for n, p in viewer.scene.planes.items() if float(p.unit_normal().detach()[1]) > 0.5}
    assert ground and all(f"shadow:{g}:surfaces" in viewer.plotter.actors for g in ground)  # one actor a plane
    ball = viewer.ball_actors["ball"]
    body = viewer.plotter.actors["body:kicker"]
    for g, plane in ground.items():
        n, d = plane.unit_normal().detach().numpy(), float(plane.offset.detach())
        flat = viewer.shadows.of(ball)[g]
        np.testing.assert_allclose(flat @ n, d + 0.004, atol=1e-9)  # on the plane, lifted 4 mm
        x = np.asarray(ball.user_matrix)[:3, 3]
        want = x - (n @ x - d - 0.004) / (n @ SUN) * SUN  # the centre's shadow along the sun
        np.testing.assert_allclose(flat.mean(0), want, atol=1e-6)
        flat = viewer.shadows.of(body)[g]
        np.testing.assert_allclose(flat @ n, d + 0.004, atol=1e-9)
        posed = viewer.bodies["kicker"].mesh.points  # the coarse shadow body is posed with the body
        along = posed - np.outer((posed @ n - d - 0.004) / (n @ SUN), SUN)
        assert np.abs(flat.mean(0) - along.mean(0)).max() < 0.05
        hidden = viewer.shadows.of(viewer.plotter.actors["skeleton:kicker"])[g]  # (the sticks: hidden)
        assert np.ptp(hidden, axis=0).max() == 0.0
    on = viewer.render().astype(int)
    viewer.shadows.show(False)
    try:
        off = viewer.render().astype(int)
    finally:
        viewer.shadows.show(True)
    changed = np.abs(on - off).sum(-1) > 30
    assert changed.mean() > 1e-3 and (on[changed].sum(-1) < off[changed].sum(-1)).all()  # darker ground
    import torchhoi
    scene = torchhoi.Scene()
    scene.add_ball("ball", torchhoi.Ball([0.5, 1.0, 0.0], [0.0, 0.0, 0.0]))
    scene.add_plane("ground", torchhoi.Plane())
    scene.add_plane("wall", torchhoi.Plane([1.0, 0.0, 0.0], 0.0))
    walled = viz.Viewer(Editor(scene, 0.5), off_screen=True, interactive=False)
    try:
        assert set(walled.shadows.of(walled.ball_actors["ball"])) == {"ground"}
        assert not any(n.startswith("shadow:wall") for n in walled.plotter.actors)
    finally:
        walled.close()


def test_a_ball_behind_a_bone_is_hidden_and_beside_it_is_not():
    from torchhoi.viz.camera import FramingSamples, _hidden_share
    pose = np.array([[[0.0, 0.0, 0.0], [0.0, 1.8, 0.0]]])  # one vertical bone
    bones = [np.array([[0, 1]])]
    behind = FramingSamples([pose], bones, np.array([[[0.0, 1.0, -0.5]]]), np.array([0.1]))
    eye, forward = np.array([0.0, 1.0, 5.0]), np.array([0.0, 0.0, -1.0])
    assert _hidden_share(eye, forward, behind) == 1.0  # straight behind the bone
    assert _hidden_share(np.array([5.0, 1.0, 0.0]), np.array([-1.0, 0.0, 0.0]), behind) == 0.0  # seen from the side
    in_front = behind._replace(balls=np.array([[[0.0, 1.0, 0.5]]]))
    assert _hidden_share(eye, forward, in_front) == 0.0  # between the eye and the bone
    beside = behind._replace(balls=np.array([[[0.3, 1.0, -0.5]]]))  # 0.3 m off: outside the 0.07 m half width
    assert _hidden_share(eye, forward, beside) == 0.0
    far = behind._replace(balls=np.array([[[0.0, 1.0, -3.0]]]))  # hidden, but 3 m from the body: not counted
    assert _hidden_share(eye, forward, far) == 0.0


def test_the_framing_does_not_hide_the_players_ball_behind_him():
    from torchhoi.scenes import SCENES
    from torchhoi.viz.camera import _hidden_share, frame_points
    entry = SCENES["soccer"]
    viewer = viz.Viewer(Editor(entry.build(), entry.horizon), off_screen=True, window_size=(1280, 720),
                        interactive=False, panel=False)
    try:
        def hidden() -> float:
            c = viewer.plotter.camera
            eye = np.array(c.position)
            forward = np.array(c.focal_point) - eye
            return _hidden_share(eye, forward / np.linalg.norm(forward), samples)

        pts, bodies, samples = viewer.action_points()
        assert hidden() == 0.0 and viz.framing(viewer, 1.4)["body_fraction"] >= 0.05  # the viewer's own framing
        frame_points(viewer.plotter, pts, bodies)  # by the body's size alone: from behind, the ball hidden
        assert hidden() > 0.1
    finally:
        viewer.close()


def test_each_contact_is_labelled_with_its_time_at_its_marker(viewer):
    viewer.refresh()
    events = [e for e in viewer.story.detected if e.kind not in ("rest", "release")]
    assert events  # the paddle's hits
    labels = viewer.contact_labels.points
    texts = [str(s).strip() for s in labels.point_data["label"]]
    assert texts == [f"{e.time:.2f}s" for e in events]
    with torch.no_grad():
        at = [viewer.editor.ball_paths(torch.tensor([e.time], dtype=D))[e.ball][0].numpy() for e in events]
    np.testing.assert_allclose(labels.points, np.array(at), atol=1e-9)
