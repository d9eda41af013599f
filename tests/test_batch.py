"""simulate_batch: many worlds at once, each on its own story, values and gradients equal to
simulating each world alone (the per-world loop is the oracle), and inputs it refuses."""
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import torchhoi
from torchhoi.scenes import SCENES
from torchhoi.sim import Ball, Plane, Scene, simulate, simulate_batch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
from train_throws import make_throw  # noqa: E402

D = torch.float64


def _loop(scene, worlds: dict, readout, t_end):
    """The oracle: each world by simulate on the scene with its values written in, and the
    gradients of the readout's sum with respect to every world tensor."""
    params = dict(scene.named_parameters())
    saved = {k: params[k].detach().clone() for k in worlds}
    values, grads, stories = [], {k: [] for k in worlds}, []
    B = next(iter(worlds.values())).shape[0]
    try:
        for w in range(B):
            with torch.no_grad():
                for k, v in worlds.items():
                    params[k].copy_(v[w])
            scene.zero_grad()
            trajectory = simulate(scene, t_end)
            out = readout(trajectory)
            out.sum().backward()
            values.append(out.detach())
            stories.append(trajectory.story)
            for k in worlds:
                grads[k].append(params[k].grad.clone())
    finally:
        with torch.no_grad():
            for k, v in saved.items():
                params[k].copy_(v)
        scene.zero_grad()
    return torch.stack(values), {k: torch.stack(g) for k, g in grads.items()}, stories


def _compare(scene, worlds: dict, readout, t_end, *, atol=1e-9, rtol=1e-7):
    leaves = {k: v.clone().requires_grad_() for k, v in worlds.items()}
    batch = simulate_batch(scene, leaves, readout, t_end)
    batch.values.sum().backward()
    values, grads, stories = _loop(scene, worlds, readout, t_end)
    assert torch.allclose(batch.values.detach(), values, rtol=0, atol=atol), (batch.values - values).abs().max()
    for k in worlds:
        scale = grads[k].abs().amax().clamp(min=1e-12)
        assert ((leaves[k].grad - grads[k]).abs() <= rtol * scale + 1e-12).all(), (k, (leaves[k].grad - grads[k]).abs().max())
    # each world's story is the one simulate finds for it
    for w, story in enumerate(stories):
        assert torchhoi.sim.Story(scene.balls, batch.detected(w), t_end).story == story
    return batch


def test_throws_with_different_stories_equal_the_loop_per_world():
    """The training example's throw, release times +-50 ms: some worlds bounce three times
    before 2.5 s, others twice; every world's landing point, later state and gradients are
    the per-world simulation's, and fewer worlds are detected than there are worlds."""
    scene = make_throw(0.45)
    rel = 0.45 + torch.linspace(-0.05, 0.05, 13, dtype=D)

    def readout(trajectory):
        landing = next(e for e in trajectory.events if e.kind == "plane")
        return torch.cat([landing.after.position, trajectory.state("ball", torch.tensor(2.4, dtype=D)).position])

    batch = _compare(scene, {"grasps.throw.release_time": rel}, readout, 2.5)
    assert batch.distinct_stories == 2 and batch.detections < 13
    assert sorted(len(s.detected) for s in batch.stories) == [3, 4]


def test_juggling_with_perturbed_throws_equals_the_loop():
    """Three balls, catches, releases, bounces and rests; each throw's release time moved by up
    to 10 ms per world (events of different balls change places; the story holds)."""
    scene = SCENES["juggling"].build()
    names = [f"grasps.throw_b{i}.release_time" for i in range(3)]
    params = dict(scene.named_parameters())
    g = torch.Generator().manual_seed(0)
    worlds = {n: params[n].detach() + 0.01 * (2 * torch.rand(3, generator=g, dtype=D) - 1) for n in names}
    t = torch.linspace(0.5, 3.5, 7, dtype=D)
    batch = _compare(scene, worlds, lambda trajectory: trajectory.positions(t), 3.6)
    assert batch.detections == 1


def test_balls_that_meet_in_some_worlds_and_miss_in_others():
    """Two balls thrown at each other; the second's height decides whether they collide: worlds
    with and without the ball-ball impact (and the bounces after), against the loop."""
    scene = Scene()
    scene.add_ball("a", Ball([-1.0, 1.0, 0.0], [2.0, 1.0, 0.0], radius=0.1))
    scene.add_ball("b", Ball([1.0, 1.0, 0.0], [-2.0, 1.0, 0.0], radius=0.1))
    scene.add_plane("ground", Plane())
    heights = torch.tensor([1.0, 1.05, 1.12, 1.3, 1.5], dtype=D)
    start = torch.stack([torch.tensor([1.0, 0.0, 0.0], dtype=D).expand(5, 3)[:, 0], heights,
                         torch.zeros(5, dtype=D)], 1)

    def readout(trajectory):
        return trajectory.positions(torch.tensor([0.4, 0.9, 1.4], dtype=D))

    batch = _compare(scene, {"balls.b.position": start}, readout, 1.5)
    kinds = [{e.kind for e in batch.detected(w)} for w in range(5)]
    assert "ball" in kinds[0] and "ball" not in kinds[-1]


def test_bounces_that_come_to_rest_in_some_worlds():
    """Drops whose last bounce rests on the floor (speed under rest_speed) or not, by
    restitution per world: the rest decisions are each world's own."""
    scene = Scene()
    scene.add_ball("ball", Ball([0.0, 0.3, 0.0], [0.2, 0.0, 0.0]))
    scene.add_plane("ground", Plane())
    restitution = torch.tensor([0.2, 0.3, 0.5, 0.7], dtype=D)
    batch = _compare(scene, {"balls.ball.restitution": restitution},
                     lambda trajectory: trajectory.state("ball", torch.tensor(1.9, dtype=D)).position, 2.0)
    assert batch.distinct_stories > 1
    assert any(e.rests for w in range(4) for e in batch.detected(w))


def test_kicks_that_hit_or_miss_the_foot():
    """The kick scene with the ball moved sideways per world: the foot's impact in some worlds,
    none in others (a collider on a moving body part)."""
    scene = SCENES["kick"].build()
    params = dict(scene.named_parameters())
    base = params["balls.ball.position"].detach()
    shifts = torch.tensor([0.0, 0.02, 0.05, 0.4, 1.0], dtype=D)
    worlds = {"balls.ball.position": base + torch.stack([torch.zeros(5, dtype=D), torch.zeros(5, dtype=D), shifts], 1)}
    t_end = float(scene.end_time)
    batch = _compare(scene, worlds, lambda trajectory: trajectory.positions(torch.tensor([t_end - 0.1], dtype=D)),
                     t_end)
    hits = [any(e.kind == "collider" for e in batch.detected(w)) for w in range(5)]
    assert hits[0] and not hits[-1]


def test_shared_parameters_get_the_sum_of_every_worlds_gradient():
    scene = make_throw(0.45)
    rel = torch.tensor([0.42, 0.45, 0.48], dtype=D)
    control = scene.characters["arm"].control
    scene.zero_grad()
    simulate_batch(scene, {"grasps.throw.release_time": rel},
                   lambda trajectory: trajectory.state("ball", torch.tensor(1.0, dtype=D)).position[0], 2.0).values.sum().backward()
    batched = control.grad.clone()
    _, _, _ = _loop(scene, {"grasps.throw.release_time": rel}, lambda t: t.state("ball", torch.tensor(1.0, dtype=D)).position[0], 2.0)
    total = torch.zeros_like(control)
    params = dict(scene.named_parameters())
    for r in rel:
        with torch.no_grad():
            params["grasps.throw.release_time"].copy_(r)
        scene.zero_grad()
        simulate(scene, 2.0).state("ball", torch.tensor(1.0, dtype=D)).position[0].backward()
        total += control.grad
    with torch.no_grad():
        params["grasps.throw.release_time"].copy_(torch.tensor(0.45, dtype=D))
    assert torch.allclose(batched, total, atol=1e-10, rtol=1e-9)


def test_refused_inputs_say_what_to_fix():
    scene = make_throw(0.45)

    def readout(trajectory):
        return trajectory.events[0].time

    rel = torch.tensor([0.4, 0.5], dtype=D)
    with pytest.raises(KeyError, match="release_time"):
        simulate_batch(scene, {"grasps.throw.release": rel}, readout, 2.0)
    with pytest.raises(ValueError, match=r"shape \(B, 3\)"):
        simulate_batch(scene, {"balls.ball.position": torch.zeros(2, dtype=D)}, readout, 2.0)
    with pytest.raises(ValueError, match="not finite in world 1"):
        simulate_batch(scene, {"grasps.throw.release_time": torch.tensor([0.4, float("nan")], dtype=D)}, readout, 2.0)
    with pytest.raises(ValueError, match=r"\[0, 1\].*world 0"):
        simulate_batch(scene, {"balls.ball.restitution": torch.tensor([1.5, 0.5], dtype=D)}, readout, 2.0)
    with pytest.raises(ValueError, match="same number of worlds"):
        simulate_batch(scene, {"grasps.throw.release_time": rel, "balls.ball.restitution": torch.tensor([0.5], dtype=D)},
                       readout, 2.0)
    with pytest.raises(ValueError, match="map parameter names"):
        simulate_batch(scene, {}, readout, 2.0)
    with pytest.raises(ValueError, match="float64"):
        simulate_batch(scene, {"grasps.throw.release_time": rel.float()}, readout, 2.0)
    with pytest.raises(ValueError, match="one shape for every world"):  # a readout whose shape follows the story
        simulate_batch(scene, {"grasps.throw.release_time": torch.tensor([0.40, 0.50], dtype=D)},
                       lambda trajectory: trajectory.contact_times(), 2.5)


def test_a_world_the_simulator_refuses_is_refused_with_its_reason():
    """A world whose ball starts inside the ground: the simulator's own error, not a silent world."""
    scene = Scene()
    scene.add_ball("ball", Ball([0.0, 1.0, 0.0], [0.0, 0.0, 0.0]))
    scene.add_plane("ground", Plane())
    start = torch.tensor([[0.0, 1.0, 0.0], [0.0, -0.5, 0.0]], dtype=D)
    with pytest.raises(ValueError, match="inside plane"):
        simulate_batch(scene, {"balls.ball.position": start}, lambda t: t.state("ball", torch.tensor(0.5)).position, 1.0)


def test_story_followed_in_many_worlds_matches_each_worlds_detection():
    """follow_story itself: the worlds it accepts have the detected story at the detected times
    (to 1e-12 s), and it rejects the worlds whose story differs."""
    from torchhoi._functional import call_with
    from torchhoi.sim.detect import detect_events
    from torchhoi.sim.detect.worlds import follow_story
    scene = make_throw(0.45)
    story = detect_events(scene, 2.5, exact=False)
    rel = 0.45 + torch.linspace(-0.05, 0.05, 9, dtype=D)
    ok, times = follow_story(scene, story, {"grasps.throw.release_time": rel}, 2.5, grid_dt=1 / 240, rest_speed=0.02)
    for w in range(9):
        own = call_with(scene, {"grasps.throw.release_time": rel[w]}, lambda: detect_events(scene, 2.5, exact=False))
        same = [(e.kind, e.other) for e in own] == [(e.kind, e.other) for e in story]
        assert bool(ok[w]) == same, w
        if same:
            assert np.abs(times[w] - [e.time for e in own]).max() < 1e-12
    assert ok.any() and not ok.all()


def test_a_story_of_a_release_and_bounces_is_on_its_roots_in_one_replay(monkeypatch):
    """Each world starts from its own release time and a bounce's step is from its flight's own
    root, so the worlds of a throw's story need one replay (a second only where a step moved a
    time), and the times are those each world's own detection finds."""
    from torchhoi._functional import call_with
    from torchhoi.sim.detect import detect_events
    from torchhoi.sim.detect.worlds import follow_story
    scene = make_throw(0.45)
    story = detect_events(scene, 2.5, exact=False)
    rel = 0.45 + torch.linspace(-0.02, 0.02, 5, dtype=D)  # (a story all five worlds tell)
    simulate_module = sys.modules["torchhoi.sim.simulate"]  # (torchhoi.sim.simulate is the function)
    calls = []
    replay = simulate_module._replay
    monkeypatch.setattr(simulate_module, "_replay", lambda *a, **k: calls.append(1) or replay(*a, **k))
    ok, times = follow_story(scene, story, {"grasps.throw.release_time": rel}, 2.5, grid_dt=1 / 240, rest_speed=0.02)
    assert ok.all() and len(calls) == 1  # (under vmap: one call for all worlds)
    for w in range(5):
        own = call_with(scene, {"grasps.throw.release_time": rel[w]}, lambda: detect_events(scene, 2.5, exact=False))
        assert np.abs(times[w] - [e.time for e in own]).max() < 1e-12


def test_worlds_benchmark_reports_every_key_on_a_small_batch():
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
    from worlds_bench import bench_worlds
    result = bench_worlds("throw", [6], loop_worlds=2, check=6)
    assert set(result) == {"scene", "dtype", "device", "batch", "loop_worlds_per_s_grad"}
    row = result["batch"][0]
    assert set(row) >= {"B", "worlds_per_s_value", "worlds_per_s_grad", "distinct_stories", "max_abs_err_vs_loop",
                        "max_rel_grad_err_vs_loop", "peak_mib"}
    assert row["B"] == 6 and row["max_abs_err_vs_loop"] <= 1e-9 and row["max_rel_grad_err_vs_loop"] <= 1e-7
    result = bench_worlds("throw", [4], dtype="float32", loop_worlds=2, check=4)
    row = result["batch"][0]
    assert result["dtype"] == "float32" and row["max_abs_err_vs_loop"] <= 1e-5
    assert row["max_abs_err_vs_float64"] <= 1e-4 and row["max_rel_grad_err_vs_float64"] <= 1e-4
    with pytest.raises(SystemExit, match="float64 or float32"):
        bench_worlds("throw", [2], dtype="float16")


def test_a_scenes_state_dict_rebuilds_its_edit_state_in_a_fresh_scene():
    """state_dict carries freezes, weights, dense metric blocks and excluded pairs (no caches):
    loaded into a freshly built scene it gives the same controls u, metric and collision pairs;
    a state naming a group the scene lacks is refused and changes nothing."""
    scene = SCENES["juggling"].build()
    scene.unfreeze("grasps.throw_b1.timing", "grasps.throw_b2.offset")  # (the built scene edits the motion only)
    scene.freeze("characters.juggler.motion")
    scene.set_weight("grasps.throw_b1.timing", 4.0)
    scene.set_metric("grasps.throw_b2.offset", torch.diag(torch.arange(1.0, 4.0, dtype=D)))
    scene.exclude_pair("b1", "b2")
    with torch.no_grad():
        scene.grasps["throw_b1"].release_time.add_(0.01)
    fresh = SCENES["juggling"].build()
    assert fresh.control_names() != scene.control_names()
    fresh.load_state_dict(scene.state_dict())
    assert fresh.control_names() == scene.control_names()
    assert torch.equal(fresh.flatten(), scene.flatten())
    assert torch.equal(fresh.metric(), scene.metric())
    assert [(a, b, M.tolist()) for a, b, M in fresh.metric_blocks()] == [(a, b, M.tolist()) for a, b, M in scene.metric_blocks()]
    assert not fresh.collides("b1", "b2") and fresh.collides("b0", "b1")
    assert not any("_layout" in k or "cache" in k for k in scene.state_dict())
    bad = scene.state_dict()
    bad["_extra_state"] = {**bad["_extra_state"], "frozen": ["balls.nowhere"]}
    before = fresh.control_names()
    with pytest.raises(KeyError, match="balls.nowhere"):
        fresh.load_state_dict(bad)
    assert fresh.control_names() == before


def test_a_training_loops_next_batch_follows_the_last_batchs_stories_without_detecting():
    """The stories a batch told are the next call's first candidates (a training loop's next
    step): at nearby release times no world is detected on its own and the values still equal
    the loop's; a story no world tells any more is not reported."""
    scene = make_throw(0.45)

    def readout(trajectory):
        return next(e for e in trajectory.events if e.kind == "plane").after.position

    rel = 0.45 + torch.linspace(-0.05, 0.05, 9, dtype=D)
    first = simulate_batch(scene, {"grasps.throw.release_time": rel}, readout, 2.5)
    assert first.detections == 2 and first.distinct_stories == 2
    nearby = rel + 1e-4
    again = _compare(scene, {"grasps.throw.release_time": nearby}, readout, 2.5)
    assert again.detections == 0 and again.distinct_stories == 2
    one_story = simulate_batch(scene, {"grasps.throw.release_time": nearby[:2]}, readout, 2.5)
    assert one_story.detections == 0 and one_story.distinct_stories == 1 and one_story.story_of.tolist() == [0, 0]
