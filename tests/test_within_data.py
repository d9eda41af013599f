"""WithinData: the naturalness ratio as an inequality of the edit. Its value is naturalness'
own, its rows match jacrev through the replay and central differences, a drag that would carry
a joint past the data's range is held on its boundary, and the shipped ranges count mirror
images and the DAZ kicks' bones."""
import importlib.util
import math
from pathlib import Path

import pytest
import torch

import torchhoi
from torchhoi._functional import call_with
from torchhoi.edit import Editor, EditError, PartTarget, WithinData, from_spec, stay_natural
from torchhoi.motion import JOINT_RANGES, BodyPart, SplineMotion, naturalness
from torchhoi.motion.naturalness import joint_motion, relative_rotations
from torchhoi.sim.linear.records import control_columns

D = torch.float64
ROOT = Path(__file__).resolve().parent.parent


def _walker(frames: int = 90, joints=("RightArm", "RightForeArm")):
    skeleton, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_02_02_walk.bvh"), scale=torchhoi.CMU_UNIT,
                                       drop_first_frame=True)
    skeleton = skeleton.lock().unlock(list(joints))
    clip = torchhoi.Clip(clip.dofs[:frames], clip.frame_time)
    scene = torchhoi.Scene()
    scene.add_character("walker", SplineMotion.fit(skeleton, clip, knot_spacing=6))
    return scene


class _Lin:  # what WithinData.linearize reads of a LinearTrajectory (it reads no story)
    def __init__(self, scene):
        self.scene, self.recording = scene, False
        self.columns, self.n_u = control_columns(scene)


def test_local_rotations_are_the_rotations_relative_to_the_parent():
    skeleton, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_124_01_baseball_pitch.bvh"), scale=torchhoi.CMU_UNIT,
                                       drop_first_frame=True)
    h = clip.dofs[::20]
    child, rel = relative_rotations(skeleton, skeleton.forward_kinematics(h))
    torch.testing.assert_close(skeleton.local_rotations(h, child), rel, rtol=0, atol=1e-12)


def test_the_residual_is_the_naturalness_ratio_and_the_rows_are_its_derivative():
    scene = _walker()
    c = WithinData("natural", character="walker", limit=0.9)
    report = naturalness(scene.characters["walker"])
    pairs = c.pairs(scene)
    assert [(scene.characters["walker"].skeleton.joint_names[j], q) for j, q, _ in pairs] == \
        [(j, q) for j in ("RightArm", "RightForeArm") for q in ("angle", "speed", "acceleration")]
    with torch.no_grad():
        C = c.residual(None, scene)
    expected = torch.stack([report.ratio[q][report.joints.index(scene.characters["walker"].skeleton.joint_names[j])]
                            for j, q, _ in pairs]) - 0.9
    rows = C.view(len(pairs), c.band)
    torch.testing.assert_close(rows[:, 0], expected, rtol=0, atol=1e-12)  # each pair's first row: the ratio
    # the band: the percentile were the sample ranked k below take its rank, from a plain sort
    stats = joint_motion(scene.characters["walker"].skeleton,
                         scene.characters["walker"](scene.characters["walker"].times(120.0)), 1 / 120)
    for m, (j, q, r) in enumerate(pairs):
        v = torch.sort(stats[q][:, stats["joints"].index(scene.characters["walker"].skeleton.joint_names[j])]).values
        p = 0.99 * (v.numel() - 1)
        lo, f = int(p), p - int(p)
        band = torch.stack([(1 - f) * v[lo - k] + f * v[lo + 1] for k in range(c.band)]) / r - 0.9
        torch.testing.assert_close(rows[m], band, rtol=0, atol=1e-12)
    assert bool((rows <= rows[:, :1] + 1e-15).all())  # the constraint's value is still the ratio
    with torch.inference_mode():
        C_fast, J = c.linearize(_Lin(scene))
    torch.testing.assert_close(C_fast, C, rtol=0, atol=1e-12)
    # central differences in float64 on a few control entries of each moving DOF
    motion = scene.characters["walker"]
    control = motion.control
    columns, _ = control_columns(scene)
    start = columns["characters.walker.control"].start
    worst = 0.0
    for flat in range(0, control.numel(), 7):
        step = 1e-6
        with torch.no_grad():
            control.view(-1)[flat] += step
            up = c.residual(None, scene)
            control.view(-1)[flat] -= 2 * step
            down = c.residual(None, scene)
            control.view(-1)[flat] += step
        fd = (up - down) / (2 * step)
        worst = max(worst, float((fd - J[:, start + flat]).abs().max()))
    assert worst < 1e-5 * max(1.0, float(J.abs().max()))
    assert float(J.abs().max()) > 0


def test_the_rows_match_jacrev_through_the_replay_and_vmap_runs():
    scene = _walker()
    editor = Editor(scene, 1.0, check_rows=True)
    editor.add(WithinData("natural", character="walker"))
    J, C, sizes, _ = editor._rows(scene.flatten(), list(editor.constraints.values()))  # (raises on a mismatch)
    n = 6 * editor.constraints["natural"].band
    assert sizes == [n] and J.shape == (n, scene.flatten().numel())
    # the residual under vmap over perturbed controls (each world its own ranked samples)
    c = editor.constraints["natural"]
    u0 = scene.flatten()

    def residual(u):
        return call_with(scene, editor._at(u), lambda: c.residual(None, scene))

    batch = u0 + 1e-3 * torch.randn(3, u0.numel(), dtype=D, generator=torch.Generator().manual_seed(0))
    out = torch.func.vmap(residual)(batch)
    for k in range(3):
        torch.testing.assert_close(out[k], residual(batch[k]), rtol=0, atol=1e-12)
    torch.testing.assert_close(torch.func.jacrev(residual)(u0), J, rtol=0, atol=1e-9 * max(1.0, float(J.abs().max())))


def test_a_drag_that_would_turn_the_arm_too_fast_is_held_on_the_boundary():
    scene = _walker()
    motion = scene.characters["walker"]
    t = 0.4
    with torch.no_grad():
        x = BodyPart.on(motion, "RightHand").state(torch.tensor(t, dtype=D)).position
    far = (x + torch.tensor([0.0, 0.35, 0.0], dtype=D)).tolist()  # a hand raised 35 cm in a moment

    def run(natural: bool):
        s = _walker()
        editor = Editor(s, 1.0, max_drag=0.05)
        editor.add(PartTarget("hand", character="walker", joint="RightHand", time=t, target=x.tolist()))
        if natural:
            editor.add(WithinData("natural", character="walker", quantities=["speed", "acceleration"]))
        editor.drag("hand", far, max_steps=30)
        return editor, naturalness(s.characters["walker"])

    free, free_report = run(False)
    held, held_report = run(True)
    assert free.residuals()["hand"] < 1e-9 and free_report.score > 1.0  # the plain edit leaves the data
    assert held.residuals()["natural"] <= held.inequality_tol
    for j in ("RightArm", "RightForeArm"):
        k = held_report.joints.index(j)
        for q in ("speed", "acceleration"):
            assert float(held_report.ratio[q][k]) <= 1.0 + 1e-6
    # the hand went as far as it can within the data (not refused at the first step)
    with torch.no_grad():
        y = BodyPart.on(held.scene.characters["walker"], "RightHand").state(torch.tensor(t, dtype=D)).position
    assert float((y - x)[1]) > 0.02


def test_specs_round_trip_and_bad_input_is_refused():
    c = WithinData("natural", character="juggler", joints=["LeftArm"], quantities=["angle"], limit=0.8)
    assert from_spec(c.spec()) == c
    with pytest.raises(ValueError, match="quantities"):
        WithinData("n", character="juggler", quantities=["jerk"])
    with pytest.raises(ValueError, match="limit"):
        WithinData("n", character="juggler", limit=0.0)
    with pytest.raises(ValueError, match="character"):
        WithinData("n")
    for band in (0, 2.5, True):
        with pytest.raises(ValueError, match="band"):
            WithinData("n", character="juggler", band=band)
    scene = _walker()
    with pytest.raises(KeyError, match="no joints"):
        WithinData("n", character="walker", joints=["Tail"]).pairs(scene)
    with pytest.raises(ValueError, match="no parent"):
        WithinData("n", character="walker", joints=["Hips"]).pairs(scene)
    editor = Editor(scene, 1.0)
    with pytest.raises(EditError, match="cannot be evaluated"):
        editor.add(WithinData("n", character="nobody"))


def test_a_float32_scene_gives_the_float64_residual_to_its_rounding():
    c = WithinData("natural", character="walker")
    single, double = _walker(frames=40).to(torch.float32), _walker(frames=40)
    with torch.no_grad():
        C32, C64 = c.residual(None, single), c.residual(None, double)
        times = single.characters["walker"].times(120.0)
        assert C32.dtype == single.characters["walker"](times).dtype
    assert bool(torch.isfinite(C32).all())
    torch.testing.assert_close(C32.to(D), C64, rtol=0, atol=1e-4)


def test_the_ranges_count_mirror_images_and_the_kicks_bones():
    spec = importlib.util.spec_from_file_location("joint_ranges", ROOT / "tools" / "joint_ranges.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    assert tool.mirrored("LeftArm") == "RightArm" and tool.mirrored("RHipJoint") == "LHipJoint"
    assert tool.mirrored("lThigh") == "rThigh" and tool.mirrored("Head") is None and tool.mirrored("LowerBack") is None
    assert ("LeftUpLeg", ("speed", "acceleration")) in tool.same_bones("rThigh")
    for side in ("Arm", "ForeArm", "Hand", "UpLeg", "Leg", "Foot"):
        assert JOINT_RANGES["Left" + side] == JOINT_RANGES["Right" + side]
    # a kick's thigh is faster than any walk's or pitch's: the DAZ kicks' bones count
    assert JOINT_RANGES["LeftUpLeg"]["acceleration"] == pytest.approx(JOINT_RANGES["lThigh"]["acceleration"])
    assert math.isfinite(JOINT_RANGES["LeftUpLeg"]["angle"])


def test_the_soccer_session_ends_inside_the_data_with_every_touch_kept():
    entry = torchhoi.SCENES["soccer"]
    scene = entry.build()
    before = naturalness(scene.characters["player"]).score
    editor = Editor(scene, entry.horizon)
    assert stay_natural(editor) == ["natural_player"]
    entry.script(editor)
    residuals = editor.residuals()
    assert max(residuals.values()) <= 1e-8, residuals
    after = naturalness(scene.characters["player"])
    assert before > 1.0 >= after.score and after.within_data  # the key-posed input was outside
