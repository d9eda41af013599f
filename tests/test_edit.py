"""The editor: exact linear steps, the D-metric minimum, redundancy, drags, no drift, contacts kept,
inequalities, story changes, undo, refusals, sessions and exports."""
import math

import pytest
import torch

import torchhoi
from sim_scenes import paddle_scene
from torchhoi.edit import (BallTarget, Clearance, Collision, EditError, Editor, PartTarget, SessionError, export_balls_csv,
                           export_bvh, export_events_csv, export_npz, load_session, save_session, solve_kkt)
from torchhoi.sim import Ball, Plane, Scene

D = torch.float64


def free_flight():
    s = Scene()
    s.add_ball("a", Ball([0.0, 1.0, 0.0], [1.0, 3.0, 0.0]))
    s.add_ball("b", Ball([3.0, 1.0, 0.0], [-1.0, 3.0, 0.5]))
    s.exclude_pair("a", "b")
    return s


def bouncing():
    s = Scene()
    s.add_ball("b", Ball([0.0, 1.0, 0.0], [1.0, 2.0, 0.3], radius=0.1, restitution=0.8))
    s.add_plane("ground", Plane())
    s.add_plane("wall", Plane([-1.0, 0.0, 0.0], -1.5, restitution=0.9))
    return s


def state_at(editor, ball, t):
    return editor.trajectory().state(ball, torch.tensor(t, dtype=D)).position


def test_one_step_satisfies_linear_constraints_exactly():
    ed = Editor(free_flight(), 1.0, max_drag=math.inf)
    ed.add(BallTarget("a_at_half", ball="a", time=0.5, target=[0.7, 2.0, 0.1]))
    ed.add(BallTarget("b_velocity", ball="b", time=0.8, target=[0.0, 0.0], quantity="velocity", axes="xy"))
    report = ed.step()
    assert report.accepted and report.eps == 1.0
    assert max(report.residuals.values()) < 1e-12
    torch.testing.assert_close(state_at(ed, "a", 0.5), torch.tensor([0.7, 2.0, 0.1], dtype=D), atol=1e-12, rtol=0)


def test_step_is_the_minimum_norm_solution_in_the_metric():
    torch.manual_seed(0)
    J = torch.randn(3, 8, dtype=D)
    b = torch.randn(3, dtype=D)
    Dm = torch.rand(8, dtype=D) + 0.5
    sol = solve_kkt(J, b, Dm)
    closed = (J / Dm).T @ torch.linalg.solve((J / Dm) @ J.T, b)  # D^-1 J^T (J D^-1 J^T)^-1 b
    torch.testing.assert_close(sol.du, closed)
    # any other solution of J du = b costs more in the metric
    null = torch.linalg.svd(J).Vh[3:]
    other = sol.du + null.T @ torch.randn(5, dtype=D)
    torch.testing.assert_close(J @ other, b)
    assert (other * Dm * other).sum() > (sol.du * Dm * sol.du).sum()
    # in the editor: a heavier group moves less (the ground's offset vs the ball's initial state)
    moved = {}
    for weight in (1.0, 100.0):
        scene = bouncing()
        scene.set_weight("planes.ground.geometry", weight)
        ed = Editor(scene, 1.5, max_drag=math.inf)
        x = state_at(ed, "b", 1.0)
        ed.add(BallTarget("grab", ball="b", time=1.0, target=(x + 0.01).tolist()))
        assert ed.step().accepted
        moved[weight] = abs(scene.planes["ground"].offset.item())
    assert 0 < moved[100.0] < 0.1 * moved[1.0]


def test_redundant_rows_are_handled():
    ed = Editor(free_flight(), 1.0, max_drag=math.inf)
    ed.add(BallTarget("one", ball="a", time=0.5, target=[0.7, 2.0, 0.1]))
    ed.add(BallTarget("again", ball="a", time=0.5, target=[0.7, 2.0, 0.1]))
    ed.add(BallTarget("x_only", ball="a", time=0.5, target=[0.7], axes="x"))
    report = ed.step()
    assert report.accepted and max(report.residuals.values()) < 1e-12


def test_conflicting_constraints_are_refused_by_name_and_nothing_changes():
    ed = Editor(free_flight(), 1.0)
    ed.add(BallTarget("here", ball="a", time=0.5, target=[0.7, 2.0, 0.1]))
    ed.add(BallTarget("there", ball="a", time=0.5, target=[0.9], axes="x"))
    u = ed.scene.flatten()
    with pytest.raises(EditError, match="here, there conflict"):
        ed.step()
    assert torch.equal(ed.scene.flatten(), u) and ed.history_position == 0


def test_bad_targets_are_refused_and_nothing_changes():
    ed = Editor(bouncing(), 1.5)
    ed.add(BallTarget("pin", ball="b", time=1.0, target=state_at(ed, "b", 1.0).tolist()))
    u = ed.scene.flatten()
    target = list(ed.constraints["pin"].target)
    for bad in ([float("nan"), 0.0, 0.0], [float("inf"), 1.0, 1.0], [1.0, 2.0]):
        with pytest.raises(EditError):
            ed.step({"pin": bad})
        assert torch.equal(ed.scene.flatten(), u) and ed.constraints["pin"].target == target
    with pytest.raises(EditError, match="no constraint 'nope'"):
        ed.step({"nope": [0.0, 0.0, 0.0]})
    with pytest.raises(ValueError, match="finite"):
        BallTarget("x", ball="b", time=float("nan"), target=[0.0, 0.0, 0.0])
    with pytest.raises(EditError, match="already exists"):
        ed.add(BallTarget("pin", ball="b", time=0.2, target=[0.0, 0.0, 0.0]))
    with pytest.raises(EditError, match="cannot be evaluated"):
        ed.add(Collision("ghost", ball="b", other="ground", occurrence=99, kind="plane"))


def test_drag_converges_to_its_target():
    ed = Editor(bouncing(), 1.5)
    start = state_at(ed, "b", 1.2)
    ed.add(BallTarget("grab", ball="b", time=1.2, target=start.tolist()))
    goal = start + torch.tensor([0.03, 0.08, -0.05], dtype=D)
    reports = ed.drag("grab", goal.tolist())
    assert reports[-1].accepted and len(reports) >= 2  # more than max_drag away: several steps
    torch.testing.assert_close(state_at(ed, "b", 1.2), goal, atol=1e-9, rtol=0)


def test_many_random_edits_do_not_drift():
    torch.manual_seed(1)
    ed = Editor(bouncing(), 1.5, max_drag=0.01)
    pin = state_at(ed, "b", 0.4)
    ed.add(BallTarget("pin", ball="b", time=0.4, target=pin.tolist()))
    handle = state_at(ed, "b", 1.3)
    ed.add(BallTarget("handle", ball="b", time=1.3, target=handle.tolist(), axes="xyz"))
    worst = 0.0
    for _ in range(500):
        handle = handle + 0.002 * torch.randn(3, dtype=D)
        report = ed.step({"handle": handle.tolist()})
        if report.accepted:
            worst = max(worst, report.residuals["pin"])
    assert worst < 1e-8
    assert ed.residuals()["pin"] < 1e-8


def test_floating_collision_keeps_its_contact_while_its_time_moves():
    scene = paddle_scene()
    ed = Editor(scene, 1.0)
    traj = ed.trajectory()
    first = [e for e in traj.events if e.kind == "collider"][0]
    ed.add(Collision("keep", ball="ball", other="paddle", occurrence=0))
    apex_t = first.time.item() + 0.15
    x = traj.state("ball", torch.tensor(apex_t, dtype=D)).position
    ed.add(BallTarget("after", ball="ball", time=apex_t, target=x.tolist()))
    ed.drag("after", (x + torch.tensor([0.0, 0.02, 0.0], dtype=D)).tolist())
    new = [e for e in ed.trajectory().events if e.kind == "collider"][0]
    assert abs(new.time.item() - first.time.item()) > 1e-4  # the contact moved in time ...
    assert ed.trajectory().signature[0] == ("collider", "ball", "paddle")  # ... and it is still there
    # fixing its time holds it there instead
    fixed = Editor(paddle_scene(), 1.0)
    fixed.add(Collision("keep", ball="ball", other="paddle", occurrence=0, time=first.time.item()))
    fixed.add(BallTarget("after", ball="ball", time=apex_t, target=x.tolist()))
    fixed.drag("after", (x + torch.tensor([0.0, 0.02, 0.0], dtype=D)).tolist())
    kept = [e for e in fixed.trajectory().events if e.kind == "collider"][0]
    assert abs(kept.time.item() - first.time.item()) < 1e-9


def test_clearance_inequality_holds():
    s = Scene(gravity=(0.0, 0.0, 0.0))
    s.add_ball("a", Ball([0.0, 1.0, 0.0], [1.0, 0.0, 0.0]))
    s.add_ball("b", Ball([2.0, 1.2, 0.0], [-1.0, 0.0, 0.0]))
    s.exclude_pair("a", "b")
    ed = Editor(s, 2.0)
    ed.add(Clearance("apart", ball="a", other="b", start=0.5, end=1.5, distance=0.5, samples=21))
    assert ed.residuals()["apart"] > 0.2  # they pass 0.2 m apart
    for _ in range(3):
        ed.step()
    traj = ed.trajectory()
    t = torch.linspace(0.5, 1.5, 101, dtype=D)
    gap = (traj.state("a", t).position - traj.state("b", t).position).norm(dim=-1)
    assert gap.min() > 0.5 - 1e-3  # between the 21 samples it may dip by a hair
    assert ed.residuals()["apart"] < 1e-9


def test_a_story_change_is_detected_and_handled():
    scene = paddle_scene()
    ed = Editor(scene, 1.0, max_drag=1.0)
    before = ed.trajectory()
    x = ed.trajectory().state("ball", torch.tensor(0.1, dtype=D)).position
    ed.add(BallTarget("throw", ball="ball", time=0.1, target=x.tolist()))
    report = ed.step({"throw": (x + torch.tensor([0.9, 0.0, 0.0], dtype=D)).tolist()})  # off the paddle
    assert report.signature_changed
    # a shorter step kept the story (events in the last story_guard seconds may come and go), or none was taken
    assert before.same_story(ed.trajectory(), tail=ed.story_guard)
    assert not before.same_story(before.__class__(before.scene, before.events, before.segments, [], before.t_end))
    if not report.accepted:
        assert ed.signature_changes_rejected == 1 and "different story" in report.reason


def test_a_story_difference_names_the_first_event_that_differs():
    ed = Editor(paddle_scene(), 1.0)
    story = ed.trajectory()
    assert story.difference(story) is None and story.events
    first = story.detected[0]
    lost = story.__class__(story.scene, story.events, story.segments, story.detected[1:], story.t_end)
    assert story.difference(lost) is not None and f"{first.ball}:" in story.difference(lost)
    assert "that the story does not have" in lost.difference(story)
    # an event in the last `tail` seconds may come and go, as same_story reads it
    assert story.difference(lost, tail=story.t_end - first.time + 1e-9) is None
    assert story.same_story(lost, tail=story.t_end - first.time + 1e-9)


def test_a_refused_step_says_why_its_shortest_length_failed():
    scene = paddle_scene()
    ed = Editor(scene, 1.0, max_drag=1.0, max_halvings=2)
    x = ed.trajectory().state("ball", torch.tensor(0.1, dtype=D)).position
    ed.add(BallTarget("throw", ball="ball", time=0.1, target=x.tolist()))
    u0 = scene.flatten().clone()
    report = ed.step({"throw": (x + torch.tensor([0.9, 0.0, 0.0], dtype=D)).tolist()})
    assert not report.accepted and report.signature_changed and torch.equal(scene.flatten(), u0)
    # the story changed at every length tried (three): the event that changed is named
    assert report.reason.startswith("every step length changes the contact sequence")
    assert "ball: a plane event with ground at" in report.reason and "collider event with paddle" in report.reason
    assert report.reason.endswith("nothing was changed")


def test_undo_and_redo_restore_parameters_bit_for_bit():
    ed = Editor(bouncing(), 1.5)
    x = state_at(ed, "b", 1.0)
    ed.add(BallTarget("grab", ball="b", time=1.0, target=x.tolist()))
    states = [ed.scene.flatten().clone()]
    for k in range(3):
        ed.step({"grab": (x + 0.01 * (k + 1)).tolist()})
        states.append(ed.scene.flatten().clone())
    assert ed.history == ["start", "step", "step", "step"]
    ed.undo(2)
    assert torch.equal(ed.scene.flatten(), states[1])
    ed.redo()
    assert torch.equal(ed.scene.flatten(), states[2])
    ed.undo(2)
    assert torch.equal(ed.scene.flatten(), states[0])
    with pytest.raises(EditError, match="cannot undo"):
        ed.undo()
    ed.redo(3)
    assert torch.equal(ed.scene.flatten(), states[3])


def test_session_round_trip_and_corrupt_files(tmp_path):
    ed = Editor(bouncing(), 1.5)
    x = state_at(ed, "b", 1.0)
    ed.add(BallTarget("grab", ball="b", time=1.0, target=x.tolist()))
    ed.add(Collision("first", ball="b", other="ground", occurrence=0, kind="plane"))
    ed.step({"grab": (x + 0.02).tolist()})
    path = tmp_path / "s.pt"
    save_session(ed, path)
    again = load_session(path, bouncing())
    assert torch.equal(again.scene.flatten(), ed.scene.flatten())
    assert again.names() == ["grab", "first"] and again.constraints["grab"].target == ed.constraints["grab"].target
    assert again.history == ed.history
    again.undo()
    assert torch.equal(again.scene.flatten(), bouncing().flatten())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.pt"]  # no temporary files left
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(SessionError, match="not a readable torchhoi session"):
        load_session(path, bouncing())
    future = {"format": "torchhoi.session", "version": 99}
    torch.save(future, path)
    with pytest.raises(SessionError, match="version 99 is not one this torchhoi reads"):
        load_session(path, bouncing())
    torch.save({"format": "something else"}, path)
    with pytest.raises(SessionError, match="not a torchhoi session"):
        load_session(path, bouncing())


def test_exports(tmp_path):
    scene = paddle_scene()
    ed = Editor(scene, 1.0)
    export_bvh(ed, "hand", tmp_path / "hand.bvh", fps=60)
    skel, clip = torchhoi.read_bvh(tmp_path / "hand.bvh")
    motion = scene.characters["hand"]
    with torch.no_grad():  # (frame 0 at the scene's start time, 0 here)
        torch.testing.assert_close(clip.dofs, motion(clip.times), atol=1e-9, rtol=0)
    export_balls_csv(ed, tmp_path / "balls.csv", fps=50)
    lines = (tmp_path / "balls.csv").read_text().splitlines()
    assert lines[0] == ("t_s,ball,x_m,y_m,z_m,vx_m_per_s,vy_m_per_s,vz_m_per_s,wx_rad_per_s,wy_rad_per_s,"
                        "wz_rad_per_s,radius_m") and len(lines) == 1 + 51
    export_events_csv(ed, tmp_path / "events.csv")
    assert (tmp_path / "events.csv").read_text().splitlines()[1].split(",")[1] == "collider"
    export_npz(ed, tmp_path / "all.npz", fps=50)
    import numpy as np
    data = np.load(tmp_path / "all.npz")
    assert data["positions"].shape == (51, 1, 3) and data["event_kinds"][0] == "collider"


def test_a_contact_becomes_a_grasp():
    from sim_scenes import catching_scene
    s = catching_scene()
    ed = Editor(s, 1.5)
    before = ed.trajectory()
    assert before.signature[0] == ("collider", "ball", "palm")
    u_before = s.flatten()
    with pytest.raises(EditError, match="no #5"):
        ed.add_grasp_at("catch", "ball", "palm", hold=0.45, occurrence=5)
    ed.add_grasp_at("catch", "ball", "palm", hold=0.45)
    after = ed.trajectory()
    assert [k for k, _, _ in after.signature][:2] == ["catch", "release"]
    assert after.events[0].time.item() == pytest.approx(before.events[0].time.item(), abs=1e-12)
    assert "grasps.catch.hold" in s.control_names() and ed.history[-1] == "grasp catch"
    ed.undo()
    assert torch.equal(s.flatten()[:u_before.numel()], u_before)


def test_dragging_a_body_part_keeps_a_planted_foot():
    skel, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_02_02_walk.bvh"), scale=torchhoi.CMU_UNIT,
                                   drop_first_frame=True)
    from torchhoi.motion import BodyPart, SplineMotion
    motion = SplineMotion.fit(skel, clip)
    s = Scene()
    s.add_character("walker", motion)
    ed = Editor(s, 2.0, max_drag=math.inf)
    hand = BodyPart.on(motion, "RightHand")
    foot = BodyPart.on(motion, "LeftFoot")
    times = [0.9, 1.0, 1.1]
    with torch.no_grad():
        x = hand.state(torch.tensor(1.0, dtype=D)).position
        planted = foot.state(torch.tensor(times, dtype=D)).position[:, [0, 2]]
    ed.add(PartTarget("hand", character="walker", joint="RightHand", time=1.0, target=x.tolist()))
    from torchhoi.edit import FootPlant
    ed.add(FootPlant("left_foot", character="walker", joint="LeftFoot", times=times,
                     target=planted.mean(0).tolist()))
    goal = x + torch.tensor([0.0, 0.05, 0.05], dtype=D)
    ed.drag("hand", goal.tolist())
    with torch.no_grad():
        torch.testing.assert_close(hand.state(torch.tensor(1.0, dtype=D)).position, goal, atol=1e-9, rtol=0)
        feet = foot.state(torch.tensor(times, dtype=D)).position[:, [0, 2]]
    torch.testing.assert_close(feet, planted.mean(0).expand(3, 2), atol=1e-9, rtol=0)


def test_reusing_the_detected_events_gives_the_same_rows():
    ed = Editor(bouncing(), 1.5, fast=False)  # the jacrev path's cache of detected events
    x = state_at(ed, "b", 1.0)
    ed.add(BallTarget("grab", ball="b", time=1.0, target=x.tolist()))
    ed.step({"grab": (x + 0.01).tolist()})  # leaves the events at the new u cached
    u = ed.scene.flatten()
    constraints = list(ed.constraints.values())
    J_cached, C_cached, _, _ = ed._rows(u, constraints)
    ed._recent = []
    J_fresh, C_fresh, _, _ = ed._rows(u, constraints)
    assert torch.equal(J_cached, J_fresh) and torch.equal(C_cached, C_fresh)
    # a frozen parameter changed behind the editor's back is not served from the cache
    ed.scene.freeze("planes.wall.geometry")
    u = ed.scene.flatten()
    ed._evaluate(u, constraints)
    assert ed._cached_events(u) is not None
    with torch.no_grad():
        ed.scene.planes["wall"].offset.fill_(-1.4)
    assert ed._cached_events(u) is None
    # nor after a change of which pairs collide, or of the horizon
    ed._evaluate(u, constraints)
    assert ed._cached_events(u) is not None
    ed.scene.exclude_pair("b", "ground")
    assert ed._cached_events(u) is None
    ed.scene.allow_pair("b", "ground")
    assert ed._cached_events(u) is not None
    ed.t_end = 1.2
    assert ed._cached_events(u) is None


def test_the_fast_path_cache_follows_parameters_structure_horizon_and_targets():
    ed = Editor(bouncing(), 1.5, fast=True)
    x = state_at(ed, "b", 1.0)
    ed.add(BallTarget("grab", ball="b", time=1.0, target=x.tolist()))
    constraints = list(ed.constraints.values())
    u = ed.scene.flatten()
    first = ed._fast_rows(u, constraints)
    assert ed._fast_rows(u, constraints) is first  # served from the cache
    ed.scene.freeze("planes.wall.geometry")
    u = ed.scene.flatten()
    cached = ed._fast_rows(u, constraints)
    with torch.no_grad():
        ed.scene.planes["wall"].offset.fill_(-1.4)  # a frozen value changed behind the editor's back
    assert ed._fast_rows(u, constraints) is not cached
    cached = ed._fast_rows(u, constraints)
    ed.scene.exclude_pair("b", "ground")
    assert ed._fast_rows(u, constraints) is not cached
    ed.scene.allow_pair("b", "ground")
    ed.t_end = 1.2
    assert ed._fast_rows(u, constraints) is not cached
    cached = ed._fast_rows(u, constraints)
    ed.constraints["grab"].target = (x + 0.1).tolist()
    moved = ed._fast_rows(u, constraints)
    assert moved is not cached and torch.allclose(moved[1] - cached[1], torch.full((3,), -0.1, dtype=D))


def test_kkt_cholesky_and_svd_paths_agree_with_the_pseudo_inverse():
    from torchhoi.edit.kkt import solve_kkt
    g = torch.Generator().manual_seed(0)
    J = torch.randn(7, 40, dtype=D, generator=g)
    b = torch.randn(7, dtype=D, generator=g)
    w = torch.rand(40, dtype=D, generator=g) + 0.5
    sol = solve_kkt(J, b, w)  # well conditioned: the Cholesky path
    scale = w.rsqrt()
    expected = scale * (torch.linalg.pinv(J * scale) @ b)
    assert sol.rank == 7 and torch.allclose(sol.du, expected, atol=1e-12) and not sol.conflicting
    redundant = torch.cat([J, J[:1]])  # a repeated row: rank 7 of 8, consistent target
    sol = solve_kkt(redundant, torch.cat([b, b[:1]]), w)
    assert sol.rank == 7 and torch.allclose(sol.du, expected, atol=1e-9) and not sol.conflicting
    sol = solve_kkt(redundant, torch.cat([b, b[:1] + 1.0]), w)  # the copy asks for something else
    assert sol.conflicting


def test_kkt_nearly_dependent_rows_take_the_qr_path_not_the_svd(monkeypatch):
    """Rows pinning a catch's time and its place together are nearly dependent (cond ~1e6-1e7,
    the cascade's 43 rows): the Cholesky test fails, and a QR of the scaled rows gives the SVD's
    minimum-norm step (to its own accuracy) without the SVD's cost; a truly repeated row still
    reaches the SVD path."""
    from torchhoi.edit import kkt
    g = torch.Generator().manual_seed(1)
    J = torch.randn(12, 60, dtype=D, generator=g)
    J[10:] = J[:2] + 1e-7 * torch.randn(2, 60, dtype=D, generator=g)  # cond ~1e7
    b = J @ torch.randn(60, dtype=D, generator=g)  # reachable targets, as a step's
    w = torch.rand(60, dtype=D, generator=g) + 0.5
    scale = w.rsqrt()
    expected = scale * (torch.linalg.pinv(J * scale) @ b)
    svd = torch.linalg.svd
    calls = []
    monkeypatch.setattr(kkt.torch.linalg, "svd", lambda *a, **k: calls.append(1) or svd(*a, **k))
    sol = kkt.solve_kkt(J, b, w)
    assert not calls and sol.rank == 12 and not sol.conflicting
    assert float((sol.du - expected).abs().max() / expected.abs().max()) < 1e-7
    assert float((J @ sol.du - b).abs().max()) < 1e-9
    sol = kkt.solve_kkt(torch.cat([J, J[:1]]), torch.cat([b, b[:1]]), w)  # exactly redundant: the SVD
    assert calls and sol.rank == 12 and not sol.conflicting


def test_fast_steps_leave_nothing_of_inference_mode_behind():
    """The closed-form path runs in torch.inference_mode; what it hands back (rows, residuals,
    the scene's parameters after the step, the metric) is ordinary tensors, so a training script
    can differentiate through the scene afterwards and the jacrev path still works."""
    from torchhoi.sim import simulate
    ed = Editor(bouncing(), 1.5, fast=True)
    x = state_at(ed, "b", 1.0)
    ed.add(BallTarget("grab", ball="b", time=1.0, target=x.tolist()))
    for k in range(3):
        assert ed.step({"grab": (x + 0.01 * (k + 1)).tolist()}).accepted
    u = ed.scene.flatten()
    J, C, _, _ = ed._rows(u, list(ed.constraints.values()))
    assert not J.is_inference() and not C.is_inference()
    assert not any(p.is_inference() for p in ed.scene.parameters())
    assert not ed.scene.metric().is_inference()
    loss = simulate(ed.scene, 1.5).state("b", torch.tensor(1.0, dtype=D)).position.sum()
    loss.backward()  # autograd through parameters the fast path wrote
    grads = [p.grad for p in ed.scene.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)
    slow = Editor(ed.scene, 1.5, fast=False)
    slow.add(BallTarget("grab", ball="b", time=1.0, target=(x + 0.05).tolist()))
    assert slow.step().accepted



def test_a_trial_in_another_story_takes_no_rows(monkeypatch):
    """The closed-form path refuses a step length whose detected story differs before it takes
    any rows (the kinematic jets, the event algebra and the constraints' rows cost most of a
    trial, and a refused trial needs none of them): in the story-change step of the paddle scene
    only the accepted trial takes rows, and the step ends as when every trial took them."""
    import torchhoi.sim.linear as linear
    evaluate = Editor._evaluate

    def stepped(early: bool):
        scene = paddle_scene()
        ed = Editor(scene, 1.0, max_drag=1.0, fast=True)
        x = ed.trajectory().state("ball", torch.tensor(0.1, dtype=D)).position
        ed.add(BallTarget("throw", ball="ball", time=0.1, target=x.tolist()))
        ed.step()  # the start point's rows on the fast path
        calls = []
        original = linear.linearize
        with monkeypatch.context() as m:
            m.setattr(linear, "linearize", lambda *a, **k: calls.append(1) or original(*a, **k))
            if not early:  # every trial with its rows, as before
                m.setattr(Editor, "_evaluate", lambda self, u, c, split=False, missing_ok=False, same_as=None,
                          detached=False: evaluate(self, u, c, split, missing_ok, detached=detached))
            report = ed.step({"throw": (x + torch.tensor([0.9, 0.0, 0.0], dtype=D)).tolist()})
        return report, len(calls), scene.flatten()

    fast, rows_fast, u_fast = stepped(True)
    slow, rows_slow, u_slow = stepped(False)
    assert fast.signature_changed and fast.tries > 1
    assert rows_fast == int(fast.accepted) < rows_slow == slow.tries
    assert (fast.accepted, fast.tries, fast.eps) == (slow.accepted, slow.tries, slow.eps)
    torch.testing.assert_close(u_fast, u_slow, rtol=0, atol=0)


def test_the_trajectory_after_a_step_is_its_story_replayed_without_detection(monkeypatch):
    from torchhoi.scenes import SCENES
    import torchhoi.edit.evaluation as editor_module
    from torchhoi.sim import simulate
    entry = SCENES["juggling"]
    scene = entry.build()
    editor = Editor(scene, entry.horizon)
    x = editor.trajectory().state("b0", torch.tensor(0.6, dtype=D)).position.detach()
    editor.add(BallTarget("drag", ball="b0", time=0.6, target=x.tolist()))
    report = editor.step({"drag": (x + torch.tensor([0.0, 0.01, 0.0], dtype=D)).tolist()})
    assert report.accepted
    calls = []
    monkeypatch.setattr(editor_module, "simulate", lambda *a, **k: calls.append(1) or simulate(*a, **k))
    shown = editor.trajectory()
    assert calls == []  # the story found by the step, replayed
    fresh = simulate(scene, entry.horizon)  # the oracle: detected afresh, exactly
    assert shown.signature == fresh.signature
    t = torch.linspace(0.0, entry.horizon, 67, dtype=D)
    torch.testing.assert_close(shown.positions(t), fresh.positions(t), atol=1e-9, rtol=0)
    # parameters changed behind the editor's back: no story is kept for them, it simulates
    with torch.no_grad():
        scene.balls["b1"].velocity.add_(torch.tensor([0.0, 0.01, 0.0], dtype=D))
    editor.trajectory()
    assert calls == [1]


def test_ball_paths_before_and_after_a_step_are_the_simulated_positions(monkeypatch):
    from torchhoi.scenes import SCENES
    from torchhoi.sim import simulate
    import torchhoi.edit.evaluation as editor_module
    entry = SCENES["juggling"]
    scene = entry.build()
    editor = Editor(scene, entry.horizon)
    t = torch.linspace(0.0, entry.horizon, 41, dtype=D)
    calls = []
    monkeypatch.setattr(editor_module, "simulate", lambda *a, **k: calls.append(1) or simulate(*a, **k))
    before = editor.ball_paths(t)
    editor.ball_paths(t[:3])  # a display scrubbing time: the trajectory is kept, not made again
    assert calls == [1]
    oracle = simulate(scene, entry.horizon)
    for b in scene.balls:
        torch.testing.assert_close(before[b], oracle.state(b, t).position.detach(), atol=1e-12, rtol=0)
    x = editor.ball_paths([0.6])["b0"][0]  # in flight
    editor.add(BallTarget("drag", ball="b0", time=0.6, target=x.tolist()))
    report = editor.step({"drag": (x + torch.tensor([0.0, 0.01, 0.0], dtype=D)).tolist()})
    assert report.accepted and report.eps == 1.0
    after = editor.ball_paths(t)  # from the step's closed-form evaluation
    assert calls == [1]
    oracle = simulate(scene, entry.horizon)
    assert editor.story().story == oracle.story
    for b in scene.balls:
        torch.testing.assert_close(after[b], oracle.state(b, t).position.detach(), atol=1e-9, rtol=0)
    assert float((editor.ball_paths([0.6])["b0"][0] - x)[1]) == pytest.approx(0.01, abs=1e-4)  # one linearised step


def test_check_rows_compares_the_closed_form_rows_with_jacrev_and_refuses_a_mismatch():
    import numpy as np
    from sim_scenes import paddle_scene
    from torchhoi.motion import SplineMotion
    from torchhoi.sim import SphereCollider
    scene = paddle_scene()
    editor = Editor(scene, 1.0, check_rows=True)
    x = editor.ball_paths([0.9])["ball"][0]
    editor.add(BallTarget("drag", ball="ball", time=0.9, target=x.tolist()))
    assert editor.step({"drag": (x + torch.tensor([0.0, 0.005, 0.0], dtype=D)).tolist()}).accepted

    class Raised(SphereCollider):
        """A user's collider whose core sits 1 cm above its point (point_core left on): the
        closed-form rows take the impact from the collider's own core_point, as the replay does."""

        def core_point(self, x, positions, velocities):  # on tensors and NumPy arrays, as the protocol asks
            p = positions[0]
            lift = torch.tensor([0.0, 0.01, 0.0], dtype=D) if isinstance(p, torch.Tensor) else np.array([0.0, 0.01, 0.0])
            return p + lift, velocities[0]

    paddle = scene.colliders["paddle"]
    scene.colliders["paddle"] = Raised(paddle.points[0], paddle.radius, restitution=float(paddle.restitution.detach()))
    editor = Editor(scene, 1.0, check_rows=True)
    x = editor.ball_paths([0.9])["ball"][0]
    editor.constraints["drag"] = BallTarget("drag", ball="ball", time=0.9, target=x.tolist())
    assert editor.step({"drag": (x + torch.tensor([0.0, 0.005, 0.0], dtype=D)).tolist()}).accepted

    class Skewed(SplineMotion):
        """A user's motion whose hand-given DOF Jacobians are 10% off (the primitive check_rows is for)."""

        def dof_blocks(self, t):
            return [(name, dofs, rows, 1.1 * w_h, 1.1 * w_hd) for name, dofs, rows, w_h, w_hd in super().dof_blocks(t)]

    hand = scene.characters["hand"]
    hand.__class__ = Skewed
    editor = Editor(scene, 1.0, check_rows=True)
    x = editor.ball_paths([0.9])["ball"][0]
    editor.constraints["drag"] = BallTarget("drag", ball="ball", time=0.9, target=x.tolist())
    before = scene.flatten()
    with pytest.raises(EditError, match="differ from jacrev.*drag"):
        editor.step({"drag": (x + torch.tensor([0.0, 0.01, 0.0], dtype=D)).tolist()})
    assert torch.equal(scene.flatten(), before)


def test_rows_values_and_the_history_record_are_public():
    ed = Editor(bouncing(), 1.5)
    x = state_at(ed, "b", 1.0)
    ed.add(BallTarget("grab", ball="b", time=1.0, target=x.tolist()))
    rows = ed.rows()
    assert rows.closed_form and rows.J.shape == (3, ed.scene.flatten().numel()) and rows.sizes == [3]
    torch.testing.assert_close(rows.C, ed.values(), atol=1e-12, rtol=0)
    slow = Editor(ed.scene, 1.5, fast=False)
    slow.add(BallTarget("grab", ball="b", time=1.0, target=x.tolist()))
    ref = slow.rows()
    assert not ref.closed_form
    torch.testing.assert_close(rows.J, ref.J, atol=1e-9 * float(ref.J.abs().max()), rtol=0)
    ed.step({"grab": (x + 0.01).tolist()})
    record = ed.history_record()
    other = Editor(ed.scene, 1.5)
    u_now = ed.scene.flatten()
    other.restore_history(record)
    assert other.history == ed.history and other.history_position == 1
    torch.testing.assert_close(ed.scene.flatten(), u_now)
    other.undo()
    with pytest.raises(EditError, match="is not one"):
        other.restore_history({**record, "position": 5})


def test_an_edit_step_pauses_the_garbage_collector_and_leaves_it_as_it_was():
    """A step runs with Python's cyclic collector paused (on a large story its full passes cost
    more than the step's own work), and leaves it on, or off where the caller had it off, also
    when the step fails."""
    import gc
    ed = Editor(bouncing(), 1.5, max_drag=math.inf)
    ed.add(BallTarget("pin", ball="b", time=0.3, target=[0.3, 1.5, 0.1]))
    seen = []
    step = ed._step

    def watched(*args, **kwargs):
        seen.append(gc.isenabled())
        return step(*args, **kwargs)

    ed._step = watched
    assert gc.isenabled()
    assert ed.step().accepted and seen == [False] and gc.isenabled()
    gc.disable()
    try:
        ed.step()
        assert seen == [False, False] and not gc.isenabled()
    finally:
        gc.enable()

    def failing(*args, **kwargs):
        raise RuntimeError("a fault inside the step")

    ed._step = failing
    with pytest.raises(RuntimeError, match="a fault inside"):
        ed.step()
    assert gc.isenabled()


def test_a_steps_trial_on_the_replay_path_builds_no_graph_and_values_keep_theirs():
    """The replay path's trial evaluations (values only) run without a graph; ``editor.values(u)``
    still differentiates where ``u`` asks for it (a training loss on the residuals)."""
    ed = Editor(bouncing(), 1.5, max_drag=math.inf, fast=False)
    ed.add(BallTarget("pin", ball="b", time=0.3, target=[0.3, 1.5, 0.1]))
    u = ed.scene.flatten().requires_grad_(True)
    _, trial = ed._evaluate(u, list(ed.constraints.values()), detached=True)
    assert trial.grad_fn is None
    values = ed.values(u)
    assert values.grad_fn is not None
    (grad,) = torch.autograd.grad(values.sum(), u)
    assert torch.isfinite(grad).all() and grad.abs().max() > 0
    assert ed.step().accepted and max(ed.residuals().values()) < 1e-9


def test_simulate_pauses_the_garbage_collector_and_leaves_it_as_it_was(monkeypatch):
    """``simulate`` (detection and the replay) runs with the cyclic collector paused, as a step does."""
    import gc
    import importlib
    simulate_module = importlib.import_module("torchhoi.sim.simulate")
    seen = []
    replay = simulate_module.replay

    def watched(*args, **kwargs):
        seen.append(gc.isenabled())
        return replay(*args, **kwargs)

    monkeypatch.setattr(simulate_module, "replay", watched)
    traj = simulate_module.simulate(bouncing(), 1.0)
    assert seen == [False] and gc.isenabled() and traj.detected
