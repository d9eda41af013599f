"""Exports of a built-in scene agree with each other and with the scene: one unit per call, one
time axis (scene time), the user's umask, a single-rotation-order BVH equal to the forward
kinematics, and another project's BVH reader (the ``bvh`` package) reading the same poses."""
import csv
import os
import stat

import numpy as np
import pytest
import torch

import torchhoi
from torchhoi.edit import Editor, export_balls_csv, export_bvh, export_events_csv, export_npz, scene_times
from torchhoi.scenes import SCENES

from reference_bvh import forward_kinematics, read, read_with_bvh_package


@pytest.fixture(scope="module")
def kick():
    entry = SCENES["kick"]
    return Editor(entry.build(), entry.horizon)


def _rows(path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _header_notes(path) -> list[str]:
    return [line for line in path.read_text().splitlines()[:6] if line.startswith("# torchhoi:")]


@pytest.mark.parametrize("order", [None, "ZXY", "XYZ"])
def test_the_bvh_is_on_the_scene_time_axis_in_metres_and_equals_the_motion(kick, tmp_path, order):
    path = tmp_path / "kicker.bvh"
    export_bvh(kick, "kicker", path, fps=60, rotation_order=order)
    t = scene_times(kick, 60)
    assert t[0] == kick.scene.start_time and t[-1] <= kick.t_end < t[-1] + 1 / 60
    notes = _header_notes(path)
    assert notes[0] == "# torchhoi: lengths in m (1 unit = 1 m)"
    assert f"frame 0 at scene time {float(t[0])!r} s" in notes[1]
    skel, clip = torchhoi.read_bvh(path, scale=1.0)  # metres: no units warning (errors here)
    assert clip.n_frames == t.numel() and abs(clip.frame_time - 1 / 60) < 1e-15
    motion = kick.scene.characters["kicker"]
    with torch.no_grad():
        want = motion.kinematics(t, with_velocity=False)
    got = skel.forward_kinematics(clip.dofs)
    torch.testing.assert_close(got.positions, want.positions, atol=1e-9, rtol=0)
    torch.testing.assert_close(got.end_site_positions, want.end_site_positions, atol=1e-9, rtol=0)
    if order is not None:
        assert {skel.rotation_order(j) for j in range(skel.n_joints)} == {order}
        assert notes[-1] == f"# torchhoi: every joint's rotation channels in the order {order}"
    # two independent readers (ours for the tests, and the bvh package) agree with the FK
    for reader in (read, read_with_bvh_package):
        joints, data, frame_time = reader(path)
        ref_positions, _, ref_sites = forward_kinematics(joints, data)
        np.testing.assert_allclose(ref_positions, want.positions.numpy(), atol=1e-9, rtol=0)
        np.testing.assert_allclose(ref_sites, want.end_site_positions.numpy(), atol=1e-9, rtol=0)


def test_units_scale_every_length_of_every_export(kick, tmp_path):
    export_bvh(kick, "kicker", tmp_path / "m.bvh", fps=30)
    export_bvh(kick, "kicker", tmp_path / "cm.bvh", fps=30, units="cm")
    assert _header_notes(tmp_path / "cm.bvh")[0] == "# torchhoi: lengths in cm (1 unit = 0.01 m)"
    s_m, c_m = torchhoi.read_bvh(tmp_path / "m.bvh", scale=1.0)
    s_cm, c_cm = torchhoi.read_bvh(tmp_path / "cm.bvh", scale=torchhoi.CENTIMETRE)
    torch.testing.assert_close(s_cm.offsets, s_m.offsets, atol=1e-12, rtol=0)
    torch.testing.assert_close(c_cm.dofs, c_m.dofs, atol=1e-12, rtol=0)
    export_balls_csv(kick, tmp_path / "m.csv", fps=30)
    export_balls_csv(kick, tmp_path / "cm.csv", fps=30, units="cm")
    rows_m = _rows(tmp_path / "m.csv")
    rows_cm = _rows(tmp_path / "cm.csv")
    assert float(rows_cm[5]["x_cm"]) == pytest.approx(100 * float(rows_m[5]["x_m"]), rel=1e-12)
    assert float(rows_cm[5]["vy_cm_per_s"]) == pytest.approx(100 * float(rows_m[5]["vy_m_per_s"]), rel=1e-12)
    assert float(rows_cm[5]["wx_rad_per_s"]) == float(rows_m[5]["wx_rad_per_s"])
    ball = kick.scene.balls["ball"]
    assert float(rows_m[0]["radius_m"]) == ball.radius and float(rows_cm[0]["radius_cm"]) == pytest.approx(100 * ball.radius)
    with pytest.raises(ValueError, match="units must be one of m, cm, mm, in"):
        export_balls_csv(kick, tmp_path / "x.csv", units="feet")
    assert not (tmp_path / "x.csv").exists()


def test_the_csv_rows_and_the_bvh_frames_are_the_same_instants(kick, tmp_path):
    export_balls_csv(kick, tmp_path / "balls.csv", fps=60)
    export_bvh(kick, "kicker", tmp_path / "kicker.bvh", fps=60)
    rows = _rows(tmp_path / "balls.csv")
    times = [float(r["t_s"]) for r in rows if r["ball"] == "ball"]
    _, clip = torchhoi.read_bvh(tmp_path / "kicker.bvh", scale=1.0)
    assert len(times) == clip.n_frames
    np.testing.assert_allclose(times, kick.scene.start_time + clip.times.numpy(), atol=1e-12, rtol=0)
    traj = kick.trajectory()
    with torch.no_grad():
        state = traj.state("ball", torch.tensor(times, dtype=torch.float64))
    got = np.array([[float(r[k]) for k in ("x_m", "y_m", "z_m")] for r in rows if r["ball"] == "ball"])
    np.testing.assert_allclose(got, state.position.numpy(), atol=1e-12, rtol=0)
    spin = np.array([[float(r[k]) for k in ("wx_rad_per_s", "wy_rad_per_s", "wz_rad_per_s")] for r in rows])
    np.testing.assert_allclose(spin, state.spin.numpy(), atol=1e-12, rtol=0)


def test_the_npz_describes_the_scene_for_numpy_alone(kick, tmp_path):
    export_npz(kick, tmp_path / "scene.npz", fps=60, units="cm")
    data = np.load(tmp_path / "scene.npz", allow_pickle=False)
    scene = kick.scene
    assert str(data["units"]) == "cm" and float(data["metres_per_unit"]) == 0.01
    T = scene_times(kick, 60).numel()
    assert data["positions"].shape == (T, len(scene.balls), 3) and data["orientations"].shape == (T, 1, 4)
    assert list(data["balls"]) == list(scene.balls) and list(data["planes"]) == list(scene.planes)
    np.testing.assert_allclose(data["ball_radius"], [100 * b.radius for b in scene.balls.values()])
    for k, (name, c) in enumerate(scene.colliders.items()):
        assert data["colliders"][k] == name
        assert data["collider_kinds"][k] in ("sphere", "capsule", "box")
        points = data[f"collider.{name}.points"]
        assert points.shape == (T, len(c.points), 3)
        with torch.no_grad():
            first = c.points[0].state(torch.tensor([scene.start_time], dtype=torch.float64)).position
        np.testing.assert_allclose(points[0, 0], 100 * first[0].numpy(), atol=1e-9)
    traj = kick.trajectory()
    assert list(data["event_kinds"]) == [e.kind for e in traj.events]
    np.testing.assert_allclose(data["event_times"], [float(e.time.detach()) for e in traj.events])
    export_events_csv(kick, tmp_path / "events.csv")
    events = _rows(tmp_path / "events.csv")
    assert [r["kind"] for r in events] == [e.kind for e in traj.events]
    np.testing.assert_allclose([float(r["x_m"]) for r in events], data["event_positions"][:, 0] / 100, atol=1e-12)


def test_exported_files_get_the_users_umask(kick, tmp_path):
    old = os.umask(0o022)
    try:
        files = {"a.bvh": lambda p: export_bvh(kick, "kicker", p, fps=10),
                 "b.csv": lambda p: export_balls_csv(kick, p, fps=10), "c.csv": lambda p: export_events_csv(kick, p),
                 "d.npz": lambda p: export_npz(kick, p, fps=10)}
        for name, write in files.items():
            write(tmp_path / name)
            assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o644, name
        os.umask(0o077)
        export_balls_csv(kick, tmp_path / "private.csv", fps=10)
        assert stat.S_IMODE((tmp_path / "private.csv").stat().st_mode) == 0o600
    finally:
        os.umask(old)
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_write_bvh_expands_joints_with_fewer_rotation_channels(tmp_path):
    # tiny.bvh's joints carry one, two and three rotation channels in several orders
    path = os.path.join(os.path.dirname(__file__), "data", "tiny.bvh")
    skel, clip = torchhoi.read_bvh(path)
    out = tmp_path / "one_order.bvh"
    torchhoi.write_bvh(out, skel, clip, rotation_order="YXZ")
    again, clip2 = torchhoi.read_bvh(out)
    assert {again.rotation_order(j) for j in range(again.n_joints) if again.rotation_order(j)} == {"YXZ"}
    a, b = skel.forward_kinematics(clip.dofs), again.forward_kinematics(clip2.dofs)
    torch.testing.assert_close(b.positions, a.positions, atol=1e-9, rtol=0)
    torch.testing.assert_close(b.end_site_positions, a.end_site_positions, atol=1e-9, rtol=0)
    with pytest.raises(ValueError, match="rotation_order must be one of"):
        torchhoi.write_bvh(out, skel, clip, rotation_order="XXY")


@pytest.mark.parametrize("order", ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"])
@pytest.mark.parametrize("clip_name", ["cmu_02_02_walk.bvh", "cmu_10_03_soccer_kick_daz.bvh"])
def test_the_bvh_package_reads_every_dialect_in_every_order(tmp_path, clip_name, order):
    """Both shipped dialects (MotionBuilder: CMU units, ZYX; DAZ: cm, ZXY) written in each single
    order read back by the bvh package to the poses of the original file, to 1e-9 (file units)."""
    skeleton, clip = torchhoi.read_bvh(torchhoi.data.path(clip_name))
    clip = clip.trimmed(0, 40)
    out = tmp_path / "one_order.bvh"
    torchhoi.write_bvh(out, skeleton, clip, rotation_order=order)
    want = skeleton.forward_kinematics(clip.dofs)
    joints, data, frame_time = read_with_bvh_package(out)
    assert {"".join(c[0] for c in j.channels if c.endswith("rotation")) for j in joints} == {order}
    positions, _, sites = forward_kinematics(joints, data)
    np.testing.assert_allclose(positions, want.positions.numpy(), atol=1e-9, rtol=0)
    np.testing.assert_allclose(sites, want.end_site_positions.numpy(), atol=1e-9, rtol=0)
    assert frame_time == pytest.approx(clip.frame_time, rel=1e-12)


def test_the_npz_planes_are_the_planes_the_physics_uses(tmp_path):
    """A plane given with a normal that is not unit length: the exported (unit normal, offset)
    puts a ball touching it at gap 0, as ``plane_gap`` (the physics) does."""
    import torchhoi
    from torchhoi.sim.contact import plane_gap
    scene = torchhoi.Scene()
    scene.add_plane("ramp", torchhoi.Plane([0.0, 2.0, 2.0], 0.5))
    scene.add_ball("b", torchhoi.Ball([0.0, 2.0, 0.0], [0.0, 0.0, 0.0]))
    export_npz(Editor(scene, 0.2), tmp_path / "s.npz", fps=10)
    data = np.load(tmp_path / "s.npz")
    n, d = data["plane_normals"][0], float(data["plane_offsets"][0])
    plane = scene.planes["ramp"]
    x = torch.tensor([0.3, 1.2, -0.4], dtype=torch.float64)
    with torch.no_grad():
        want = float(plane_gap(x, 0.0, plane.unit_normal(), plane.offset))
    assert float(n @ x.numpy()) - d == pytest.approx(want, abs=1e-12)
