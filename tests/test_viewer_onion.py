"""Onion-skin frames: translucent bodies at times around the shown one, posed from the edited
motion, in the picture and in viewer.meshes(t)."""
import numpy as np
import pytest
import torch

import torchhoi.viz as viz
from torchhoi.edit import Editor
from torchhoi.scenes import SCENES

D = torch.float64


@pytest.fixture(scope="module")
def kick():
    entry = SCENES["kick"]
    v = viz.Viewer(Editor(entry.build(), entry.horizon), off_screen=True, interactive=False, window_size=(320, 240),
                   ghost=False, panel=False)
    v.frame_camera()
    yield v
    v.close()


def test_onion_skins_are_the_body_at_the_offset_times_and_add_to_the_picture(kick):
    viewer = kick
    t = 1.2
    viewer.set_time(t)
    viewer.plotter.render()
    plain = viewer.plotter.screenshot(return_img=True).copy()
    viewer.onion_skin((-0.2, 0.2), opacity=0.4)
    meshes = viewer.meshes(t)
    assert {"onion:kicker:-0.2000", "onion:kicker:+0.2000"} <= set(meshes)
    for offset in (-0.2, 0.2):  # each copy is the shaded body as it is at t + offset
        at = viewer.meshes(t + offset)["body:kicker"].points
        viewer.set_time(t)
        np.testing.assert_allclose(viewer.meshes()[f"onion:kicker:{offset:+.4f}"].points, at, atol=1e-9)
    viewer.plotter.render()
    onion = viewer.plotter.screenshot(return_img=True)
    changed = np.abs(onion.astype(int) - plain.astype(int)).sum(-1) > 30
    assert changed.mean() > 0.002  # the translucent copies tint pixels the body alone left as they were
    viewer.onion_skin(())  # off again
    assert not [n for n in viewer.plotter.actors if n.startswith("onion:")]
    assert not [k for k in viewer.meshes(t) if k.startswith("onion:")]


def test_bad_onion_skin_input_is_refused(kick):
    with pytest.raises(ValueError, match="offset of 0"):
        kick.onion_skin((0.0, 0.1))
    with pytest.raises(ValueError, match="opacity"):
        kick.onion_skin((0.1,), opacity=0.0)
