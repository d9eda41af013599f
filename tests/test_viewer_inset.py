"""The close-up inset: a second renderer in a corner that follows one character with the main
view's actors, framing its pose; the wide scenes' movies use it."""
import numpy as np
import pytest
import torch

import torchhoi.viz as viz
from torchhoi.edit import Editor
from torchhoi.scenes import SCENES


@pytest.fixture(scope="module")
def kick():
    entry = SCENES["kick"]
    v = viz.Viewer(Editor(entry.build(), entry.horizon), off_screen=True, window_size=(1280, 720),
                   interactive=False, panel=False)
    yield v
    v.close()


def _display(renderer, p):
    renderer.SetWorldPoint(*[float(c) for c in p], 1.0)
    renderer.WorldToDisplay()
    return renderer.GetDisplayPoint()


def test_the_inset_follows_the_character_and_frames_its_pose(kick):
    viewer = kick
    before = viz.framing(viewer, 1.25)["body_fraction"]
    without = viewer.render().astype(int)
    viewer.inset("kicker", corner="upper right", width=0.3, height=0.8, reframe=False)
    try:
        renderer = viewer.inset_renderer
        x0, y0, x1, y1 = renderer.GetViewport()
        assert (x0, y1) == pytest.approx((1 - 0.012 - 0.3, 1 - 0.012))
        W, H = viewer.plotter.window_size
        for t in (0.7, 1.25, 1.8):  # the pose at each time inside the inset, its box filling it
            viewer.set_time(t)
            with torch.no_grad():
                frames = viewer.scene.characters["kicker"].kinematics(torch.tensor(t, dtype=torch.float64),
                                                                      with_velocity=False)
            joints = torch.cat([frames.positions, frames.end_site_positions]).numpy()
            xy = np.array([_display(renderer, p)[:2] for p in joints]) / [W, H]
            assert (xy[:, 0] > x0).all() and (xy[:, 0] < x1).all() and (xy[:, 1] > y0).all() and (xy[:, 1] < y1).all()
            fill = max(np.ptp(xy[:, 0]) / (x1 - x0), np.ptp(xy[:, 1]) / (y1 - y0))
            assert 0.6 < fill < 0.95  # the joints' box: 0.95 of the inset less the flesh around it
            centre = 0.5 * (xy.min(0) + xy.max(0))
            # centred (the world box centre, seen in perspective: within 4% of the inset)
            np.testing.assert_allclose(centre, [(x0 + x1) / 2, (y0 + y1) / 2], atol=0.03)
        after = viz.framing(viewer, 1.25)
        assert after["paths_inside"] and after["body_fraction"] > before + 0.02  # the person large in the corner
        viewer.set_time(1.25)
        image = viewer.render().astype(int)
        changed = np.abs(image - without).sum(-1) > 30
        rows, cols = np.nonzero(changed)
        assert changed.mean() > 0.02 and ((cols >= x0 * W - 2) & (rows <= (1 - y0) * H + 2)).all()  # the inset only
    finally:
        viewer.inset(None)
    assert viewer.inset_renderer is None
    viewer.set_time(1.25)
    np.testing.assert_array_equal(viewer.render().astype(int), without)  # removed without a trace


def test_the_main_view_makes_room_for_the_inset(kick):
    viewer = kick
    viewer.set_time(1.25)
    without = viewer.render().astype(int)
    before = viz.framing(viewer, 1.25)["body_fraction"]
    viewer.inset("kicker", corner="upper right")  # the main view framed again beside its strip
    try:
        x0 = viewer.inset_renderer.GetViewport()[0]
        pts, _, _ = viewer.action_points()
        W = viewer.plotter.window_size[0]
        x = np.array([_display(viewer.plotter.renderer, p)[0] for p in pts[::5]]) / W
        assert x.max() < x0  # no point of the action under the inset
        after = viz.framing(viewer, 1.25)
        assert after["paths_inside"] and after["body_fraction"] > before + 0.02
    finally:
        viewer.inset(None)  # framed again without the strip: the picture as it was
    viewer.set_time(1.25)
    np.testing.assert_array_equal(viewer.render().astype(int), without)


def test_the_inset_takes_the_emptiest_corner_and_refuses_bad_arguments(kick):
    viewer = kick
    with pytest.raises(KeyError, match="no character 'goalie'"):
        viewer.inset("goalie")
    with pytest.raises(ValueError, match="corner must be"):
        viewer.inset("kicker", corner="middle")
    with pytest.raises(ValueError, match="0.1-0.6 of the picture's width"):
        viewer.inset("kicker", width=0.9)
    counts = {}
    for corner in ("upper right", "upper left", "lower right", "lower left"):
        counts[corner] = viewer._points_in_corner(corner, 0.3, 0.8)
    viewer.inset("kicker")
    try:
        x0, y0, _, _ = viewer.inset_renderer.GetViewport()
        chosen = ("upper" if y0 > 0.1 else "lower") + (" right" if x0 > 0.1 else " left")
        assert counts[chosen] == min(counts.values())
    finally:
        viewer.inset(None)


@pytest.mark.parametrize("name", ["baseball", "juggling", "kick", "passing", "soccer"])
def test_every_scene_with_a_person_is_framed_as_the_demo_films_it(name):
    """After its session, at mid-horizon and 1280x720, as ``python -m torchhoi demo`` frames the
    movies (the camera fitted, the scene's inset): not blank, every ball's path inside the picture
    and the people covering at least 5% of it (paddles: a prop rig, no person)."""
    entry = SCENES[name]
    editor = Editor(entry.build(), entry.horizon)
    entry.script(editor)
    viewer = viz.Viewer(editor, off_screen=True, window_size=(1280, 720), interactive=False, panel=False)
    try:
        viewer.refresh()
        viewer.frame_camera()
        viewer.inset(entry.inset)
        report = viz.framing(viewer, 0.5 * (editor.scene.start_time + editor.t_end))
    finally:
        viewer.close()
    assert report["not_blank"] and report["paths_inside"], report
    assert report["body_fraction"] >= 0.05, report
