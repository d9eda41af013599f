"""Story tracking (``track_events``): an edit step's predicted story, refined and verified,
against fresh exact detection at the new parameters (the independent oracle)."""
import math
from dataclasses import replace

import torch

from torchhoi.edit import BallOnPart, Editor
from torchhoi.scenes import three_ball_juggling
from torchhoi.scenes.authoring import reach
from torchhoi.scenes.juggling import BALL_RADIUS, HAND_RADIUS
from torchhoi.sim import detect_events
from torchhoi.sim.detect import track_events
from torchhoi.sim.linear import linearize

D = torch.float64
T_END = 1.35


def _caught_scene():
    """Juggling to 1.35 s: two releases from the start, a catch of b0 and its release."""
    scene = three_ball_juggling()
    editor = Editor(scene, t_end=1.0)
    pin = BallOnPart("pin", ball="b0", character="juggler", joint="LeftHand", time=scene.cascade[0][4],
                     separation=[0.0, BALL_RADIUS + HAND_RADIUS + 0.002, 0.0])
    for b in scene.balls:
        scene.exclude_pair(b, "ground")
    reach(editor, pin, label="throw")
    editor.add_grasp_at("catch", "b0", "lhand", hold=0.3)
    return scene


def _moved(scene, scale: float):
    """Predicted story after moving u by a fixed pseudo-random ``du`` of norm ``scale`` (the
    story's times moved by its time Jacobian), and the scene left at the new point."""
    detected = detect_events(scene, T_END)
    lin, _ = linearize(scene, detected, T_END, [])
    dT = torch.stack([dt for _, _, dt in lin.events])
    u = scene.flatten()
    du = torch.randn(u.shape, generator=torch.Generator().manual_seed(3), dtype=D)
    du = du / du.norm() * scale
    with torch.no_grad():
        for (name, sl) in scene.control_slices().items():
            dict(scene.named_parameters())[name].add_(du[sl].reshape(dict(scene.named_parameters())[name].shape))
    shift = (dT @ du).tolist()
    return [replace(e, time=e.time + d) for e, d in zip(detected, shift)]


def _signature(events):
    return [(e.kind, e.ball, e.other) for e in events]


def test_tracking_finds_the_roots_that_fresh_detection_finds():
    scene = _caught_scene()
    predicted = _moved(scene, 0.1)
    exact = detect_events(scene, T_END)
    off = max(abs(a.time - b.time) for a, b in zip(predicted, exact))
    assert 1e-4 < off < 1e-3  # the prediction is first order: ~5e-4 s to refine
    for refinements in (4, 1):
        tracked = track_events(scene, T_END, predicted, grid_dt=1 / 60, refinements=refinements)
        assert tracked is not None and _signature(tracked) == _signature(exact)
        err = max(abs(a.time - b.time) for a, b in zip(tracked, exact))
        assert err < (1e-13 if refinements == 4 else 1e-9)  # ~1e-11 after one
        # what the editor does after one refinement: the closed-form pass's Newton step
        lin, _ = linearize(scene, tracked, T_END, [])
        assert max(abs(a.time - b.time) for a, b in zip(lin.refined(), exact)) < 1e-13


def test_a_story_that_is_no_longer_the_story_is_not_tracked():
    scene = _caught_scene()
    predicted = _moved(scene, 2e-3)
    catch = next(i for i, e in enumerate(predicted) if e.kind == "catch")
    # the catch and the release after it forgotten: b0 would fly through the left hand
    dropped = [e for i, e in enumerate(predicted) if not (i == catch or (i > catch and e.kind == "release"
                                                                         and e.ball == "b0"))]
    assert track_events(scene, T_END, dropped, grid_dt=1 / 60, refinements=1) is None
    # events past the horizon cannot be followed either
    late = predicted + [replace(predicted[-1], time=T_END + 0.1)]
    assert track_events(scene, T_END, late, grid_dt=1 / 60) is None


def _refined_both_ways(scene, t_end, monkeypatch):
    """The refinement of a sampled story with its NumPy replay (a level's bounces and ball pairs
    on arrays, part events one by one) and with the tensor one (both NumPy paths switched off),
    and the two timelines."""
    from torchhoi.sim.detect import _Detector
    events = detect_events(scene, t_end, grid_dt=1 / 60, exact=False)
    part_times = [e.time for e in events if e.kind in ("collider", "catch", "release")]
    out = []
    for plain in (True, False):
        if not plain:
            monkeypatch.setattr(_Detector, "_apply_plain", lambda self, *a: None)
            monkeypatch.setattr(_Detector, "_batched_impact", lambda self, e: False)
        detector = _Detector(scene, t_end, 1 / 60, 0.02, exact=False, frame_times=part_times)
        # the predicted story a step would bring: every time 2e-5 s off
        refined = detector.refine([replace(e, time=e.time + 2e-5) for e in events], max_shift=5e-3)
        assert refined is not None
        out.append((refined, detector.timeline))
    return events, out


def _segment_values(timeline):
    return torch.cat([torch.cat([seg.x0, seg.v0, torch.tensor([t])]) for line in timeline.values()
                      for t, seg, _ in line])


def test_the_refinements_numpy_replay_is_the_tensor_replay(monkeypatch):
    """Catches and releases (juggling), impacts on moving spheres (paddles), a ball pair, and
    bounces on a floor down to rest; balls in a box (levels of many bounces and ball pairs, on
    arrays)."""
    from torchhoi.scenes import three_paddles
    from torchhoi.scenes.worlds import ball_box
    from torchhoi.sim.detect.events import story_levels
    from torchhoi.sim.detect.impact_batch import _FEW
    from torchhoi.sim import Ball, Scene
    pair = Scene(gravity=(0.0, 0.0, 0.0))
    pair.add_ball("a", Ball([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], radius=0.1, mass=1.0, restitution=0.9))
    pair.add_ball("b", Ball([1.0, 0.05, 0.0], [-0.5, 0.0, 0.0], radius=0.1, mass=2.0, restitution=0.8))
    box = ball_box(24, radius=0.08)
    for scene, t_end, kinds in ((_caught_scene(), T_END, {"catch", "release"}), (three_paddles(1.6), 1.6, {"collider"}),
                                (pair, 1.5, {"ball"}), (_resting_scene(), 3.0, {"plane", "rest"}),
                                (box, 1.2, {"plane", "ball"})):
        events, ((fast, fast_line), (slow, slow_line)) = _refined_both_ways(scene, t_end, monkeypatch)
        monkeypatch.undo()
        assert kinds <= {e.kind for e in events}
        if scene is box:  # the box: levels with more bounces than the one-by-one forms take
            assert any(sum(events[i].kind == "plane" for i in level) >= _FEW for level in story_levels(events))
        assert _signature(fast) == _signature(slow) == _signature(events)
        assert max(abs(a.time - b.time) for a, b in zip(fast, slow)) < 1e-13
        assert max(abs(a.time - b.time) for a, b in zip(fast, events)) < 1e-9  # refined back to the roots
        assert torch.allclose(_segment_values(fast_line), _segment_values(slow_line), atol=1e-12, rtol=0)


def _moved_story(scene, t_end, moves):
    """The story before and the first-order prediction after ``moves`` (parameter name -> change)."""
    detected = detect_events(scene, t_end, grid_dt=1 / 60, exact=False)
    lin, _ = linearize(scene, detected, t_end, [])
    dT = torch.stack([dt for _, _, dt in lin.events])
    du = torch.zeros_like(scene.flatten())
    params = dict(scene.named_parameters())
    for name, change in moves.items():
        sl = scene.control_slices()[name]
        du[sl] = torch.as_tensor(change, dtype=D).reshape(-1)
        with torch.no_grad():
            params[name].add_(du[sl].reshape(params[name].shape))
    return detected, [replace(e, time=e.time + d) for e, d in zip(detected, (dT @ du).tolist())]


def test_plane_contacts_predicted_late_are_tracked():
    """A dropped ball's bounces after raising it 5 cm: first order predicts them ~1e-4 s late (the
    fall time is concave in the height); the refinement finds the earlier roots."""
    from torchhoi.sim import Ball, Plane, Scene
    scene = Scene()
    scene.add_plane("ground", Plane())
    scene.add_ball("b", Ball([0.0, 0.8, 0.0], [0.3, 0.0, 0.0], radius=0.05, restitution=0.8))
    t_end = 1.5
    _, predicted = _moved_story(scene, t_end, {"balls.b.position": [0.0, 0.05, 0.0]})
    exact = detect_events(scene, t_end)
    assert _signature(predicted) == _signature(exact) and {e.kind for e in exact} == {"plane"}
    assert max(a.time - b.time for a, b in zip(predicted, exact)) > 1e-5  # late
    tracked = track_events(scene, t_end, predicted, grid_dt=1 / 60, refinements=1)
    assert tracked is not None
    lin, _ = linearize(scene, tracked, t_end, [])
    assert max(abs(a.time - b.time) for a, b in zip(lin.refined(), exact)) < 1e-12


def test_a_flight_that_starts_at_an_impact_on_a_fast_part_is_tracked():
    """The kick: after the toe's impact the gap on the sampled path is ~1e-7 m (the toe's jerk
    and the interpolation), and the interval from the impact to the next sample looks like a
    dip at every subdivision; verification takes the detection's rule (nothing found at the last
    level is no crossing), so the story is followed."""
    from torchhoi.scenes import SCENES
    entry = SCENES["kick"]
    scene = entry.build()
    editor = Editor(scene, entry.horizon)
    entry.script(editor)
    t_end = editor.t_end
    exact0 = detect_events(scene, t_end)
    assert [e.kind for e in exact0] == ["collider"]
    name = next(n for n in scene.control_slices() if n.startswith("characters."))
    sl = scene.control_slices()[name]
    change = torch.zeros(sl.stop - sl.start, dtype=D)
    change[::7] = 1e-3
    _, predicted = _moved_story(scene, t_end, {name: change})
    exact = detect_events(scene, t_end)
    tracked = track_events(scene, t_end, predicted, grid_dt=1 / 60, refinements=1)
    assert tracked is not None and _signature(tracked) == _signature(exact)
    lin, _ = linearize(scene, tracked, t_end, [])
    assert max(abs(a.time - b.time) for a, b in zip(lin.refined(), exact)) < 1e-12


def test_impacts_on_a_moving_capsule_are_tracked():
    """Balls hitting a capsule (two part points) in its interior and past one end, after an edit
    of their drops: the refinement's Newton steps on the segment's closest point and the
    capsule gap checks follow the story to the roots fresh exact detection finds."""
    from sim_scenes import capsule_scene
    scene = capsule_scene()
    t_end = 1.2
    _, predicted = _moved_story(scene, t_end, {"balls.high.position": [0.01, 0.02, 0.0],
                                               "balls.end.velocity": [0.0, 0.05, 0.0]})
    exact = detect_events(scene, t_end)
    assert {e.ball for e in exact if e.other == "bar"} == {"high", "end"}
    assert sorted(_signature(predicted)) == sorted(_signature(exact))
    tracked = track_events(scene, t_end, predicted, grid_dt=1 / 60, refinements=1)
    assert tracked is not None
    lin, _ = linearize(scene, tracked, t_end, [])
    refined = {(e.kind, e.ball, e.other, round(e.time, 6)): e.time for e in lin.refined()}
    for e in exact:
        match = min(refined.items(), key=lambda kv: abs(kv[1] - e.time) if kv[0][:3] == (e.kind, e.ball, e.other)
                    else math.inf)
        assert abs(match[1] - e.time) < 1e-10


def test_vectorised_broad_phase_bounds_equal_the_per_window_ones():
    """verify()'s broad phase: PartPaths.boxes and _flight_boxes (all windows at once) against
    PartPaths.box and _Segment.box window by window, on random windows (empty ones, windows
    past either end of the grid, parabola vertices inside and outside)."""
    import numpy as np

    from torchhoi.sim.detect import _Detector
    from torchhoi.sim.detect.segments import _flight_boxes
    scene = _caught_scene()
    detected = detect_events(scene, T_END)
    detector = _Detector(scene, T_END, 1 / 60, 0.02, "auto", exact=False)
    assert detector.refine(detected) is not None
    rng = np.random.default_rng(0)
    t0 = rng.uniform(scene.start_time - 0.2, T_END + 0.1, 300)
    t1 = t0 + rng.uniform(0.0, 0.8, 300)
    t1[:10] = t0[:10]
    lo, hi = detector.paths.boxes(t0, t1, [0, 1])
    for k in range(300):
        a, b = detector.paths.box(t0[k], t1[k], [0, 1])
        np.testing.assert_array_equal(lo[k], a)
        np.testing.assert_array_equal(hi[k], b)
    flights = [s for line in detector.timeline.values() for _, s, _ in line if s.kind == "free"]
    assert len(flights) >= 3
    segs = [flights[k % len(flights)] for k in range(300)]
    lo, hi = _flight_boxes(segs, t0, t1)
    for k in range(300):
        a, b = segs[k].box(t0[k], t1[k])
        np.testing.assert_allclose(lo[k], a, rtol=0, atol=1e-15)
        np.testing.assert_allclose(hi[k], b, rtol=0, atol=1e-15)


def test_suspect_intervals_sampled_together_give_the_one_by_one_verdicts():
    """verify()'s second phase: _clear_intervals (all suspect intervals level by level) against
    the recursion per interval it replaced (here, as the reference) on gaps that dip near zero:
    near misses that stay suspect for several levels, grazing ones that clear, and crossings
    found only at the deeper levels; each interval alone and all of them together, and
    _blocked_owners (many worlds' check) names exactly the intervals the recursion rejects."""
    import numpy as np

    from torchhoi.sim.detect.scans import _blocked_owners, _clear_intervals, _crossings
    rng = np.random.default_rng(1)
    M = 200
    centre = rng.uniform(0.0, 1.0, M)
    curve = rng.uniform(5.0, 500.0, M)
    low = rng.choice([-1e-3, -1e-7, 1e-12, 1e-7, 1e-5, 1e-3, 0.05], M)  # the gap's minimum
    t0 = centre - rng.uniform(0.001, 0.02, M)
    t1 = centre + rng.uniform(0.001, 0.02, M)

    def gap(T, k):  # a parabola dipping to ``low`` at ``centre``, and a bound on its rate
        return curve[k] * (T - centre[k]) ** 2 + low[k], np.abs(2 * curve[k] * (T - centre[k])) + 1e-3

    def together(T, owner):
        g, s = gap(T, owner[:, None])
        return g.reshape(-1), s.reshape(-1)

    def one_by_one(gap_and_speed, T, depth):  # the recursion per interval the story check had
        g, speed = gap_and_speed(T)
        hit, suspect = _crossings(T, g, speed, 0.0, np.zeros(T.shape[0], dtype=np.int64), np.zeros(1, np.int64))
        if hit.any():
            return False
        return all(depth >= 8 or one_by_one(gap_and_speed, np.linspace(T[i], T[i + 1], 9), depth + 1)
                   for i in np.flatnonzero(suspect))

    verdicts = []
    for k in range(M):
        T = np.linspace(t0[k], t1[k], 9)
        one = one_by_one(lambda T, k=k: gap(T, k), T, 1)
        verdicts.append(one)
        assert _clear_intervals(together, t0[k: k + 1], t1[k: k + 1], np.array([k])) == one, k
    verdicts = np.array(verdicts)
    assert verdicts.any() and not verdicts.all()  # both kinds occur
    assert _clear_intervals(together, t0, t1, np.arange(M)) == verdicts.all()
    clear = np.flatnonzero(verdicts)
    assert _clear_intervals(together, t0[clear], t1[clear], clear)
    assert _blocked_owners(together, t0, t1, np.arange(M)).tolist() == np.flatnonzero(~verdicts).tolist()


def test_a_sampled_story_one_refinement_cannot_follow_is_tracked_not_detected_again(monkeypatch):
    """detect_events(exact=False) when the sampled times are beyond one refinement's reach (here:
    a refinement allowed to move no event at all; in the ten-throw cascade the interpolated
    hands' errors add up to 2.6e-4 s by the tenth catch): the story is followed as an edit step's
    (track_events: refinements, then the story check), not searched again exactly, and it is the
    exact search's story at its times."""
    from torchhoi.sim.detect import _Detector
    scene = _caught_scene()
    exact = detect_events(scene, T_END)
    original = _Detector.refine
    calls = {"strict": 0, "exact runs": 0}

    def strict_first(self, events, newton_steps=3, max_shift=1e-4):
        if max_shift == 1e-4:  # detect_events' own refinement: fails
            calls["strict"] += 1
            return None
        return original(self, events, newton_steps, max_shift)

    run = _Detector.run

    def counted(self, max_events):
        calls["exact runs"] += self.exact
        return run(self, max_events)

    monkeypatch.setattr(_Detector, "refine", strict_first)
    monkeypatch.setattr(_Detector, "run", counted)
    found = detect_events(scene, T_END, grid_dt=1 / 120, exact=False)
    assert calls == {"strict": 1, "exact runs": 0}
    assert _signature(found) == _signature(exact)
    assert max(abs(a.time - b.time) for a, b in zip(found, exact)) < 1e-9


def _resting_scene():
    """Two balls dropped onto the floor, bouncing down to rest (one starts at rest), a paddle
    hitting the other after it rests: tracking must follow rests, refuse a rest that would now
    bounce, and see a resting ball that is hit."""
    from torchhoi.sim import Ball, Plane, Scene
    scene = Scene()
    scene.add_ball("falls", Ball([0.0, 0.4, 0.0], [0.3, 0.0, 0.0], radius=0.05, restitution=0.5))
    scene.add_ball("lies", Ball([-1.0, 0.05, 0.0], [0.0, 0.0, 0.0], radius=0.05, restitution=0.5))
    scene.add_plane("floor", Plane())
    return scene


def test_stories_with_rests_are_tracked_as_fresh_detection_finds_them():
    scene = _resting_scene()
    t_end = 3.0
    exact = detect_events(scene, t_end)
    assert exact[0].kind == "rest" and any(e.rests for e in exact)
    with torch.no_grad():
        scene.balls["falls"].position.add_(torch.tensor([0.0, 1e-3, 0.0], dtype=D))
    moved = detect_events(scene, t_end)
    assert _signature(moved) == _signature(exact)
    tracked = track_events(scene, t_end, exact, grid_dt=1 / 60)  # the old times, refined
    assert tracked is not None and _signature(tracked) == _signature(moved)
    assert [e.rests for e in tracked] == [e.rests for e in moved]
    assert max(abs(a.time - b.time) for a, b in zip(tracked, moved)) < 1e-12


def test_a_rest_that_would_bounce_or_a_resting_ball_hit_is_not_tracked():
    from torchhoi.sim import simulate
    scene = _resting_scene()
    t_end = 3.0
    traj = simulate(scene, t_end)
    exact = traj.detected
    assert track_events(scene, t_end, exact, grid_dt=1 / 60) is not None
    # the same times, but a lower rest speed: the bounce that came to rest now bounces on
    k = next(i for i, e in enumerate(exact) if e.rests and e.kind == "plane")
    leaving = 0.5 * -float(traj.events[k].before[1][1].detach())  # restitution x normal speed
    assert track_events(scene, t_end, exact, grid_dt=1 / 60, rest_speed=0.9 * leaving) is None
    assert track_events(scene, t_end, exact, grid_dt=1 / 60, rest_speed=1.1 * leaving) is not None
    # the ball that lies on the floor no longer starts at rest (it is thrown up)
    with torch.no_grad():
        scene.balls["lies"].velocity.copy_(torch.tensor([0.0, 1.0, 0.0], dtype=D))
    assert track_events(scene, t_end, exact, grid_dt=1 / 60) is None
    # the falling ball, aimed at the lying one, slides into it after coming to rest: a story
    # without that hit (its times exact) is refused by the story check of the resting pieces
    with torch.no_grad():
        scene.balls["lies"].velocity.fill_(0.0)
        scene.balls["falls"].velocity.copy_(torch.tensor([-0.6, 0.0, 0.0], dtype=D))
    hit = detect_events(scene, t_end)
    t_hit = next(e.time for e in hit if e.kind == "ball")
    assert any(e.rests and e.ball == "falls" and e.time < t_hit for e in hit)
    assert track_events(scene, t_hit + 0.2, [e for e in hit if e.time < t_hit], grid_dt=1 / 60) is None
    assert track_events(scene, t_hit - 0.01, [e for e in hit if e.time < t_hit], grid_dt=1 / 60) is not None


def test_the_pair_check_refuses_balls_passing_through_each_other():
    """verify's ball-pair check (all near pairs at once, piece_checks.pairs_blocked): the box's
    true story passes; without its first ball-ball impact (the two balls then pass through each
    other) it is refused, and the pair check is what refuses it, marking those two balls' pieces."""
    import torchhoi.sim.detect.story_check as story_check
    from torchhoi.scenes.worlds import ball_box
    from torchhoi.sim.detect import EventKind, detect_events
    from torchhoi.sim.detect.detector import _Detector

    scene = ball_box(16)
    with torch.inference_mode():
        events = detect_events(scene, 1.0, exact=False)
        first = next(k for k, e in enumerate(events) if e.kind == EventKind.BALL)
        pair = {events[first].ball, events[first].other}
        broken = [e for k, e in enumerate(events) if k < first or not ({e.ball, e.other} & pair)]
        detector = _Detector(scene, 1.0, 1 / 60, 0.02, "auto", exact=False, frame_times=[])
        blocked = story_check.pairs_blocked
        seen = []

        def recorded(pieces, A, B, grid):
            out = blocked(pieces, A, B, grid)
            seen.append({pieces.ball[i] for i in range(out.size) if out[i]})
            return out

        results = []
        for story in (events, broken):
            refined = detector.refine(story, max_shift=5e-3)
            assert refined is not None
            try:
                story_check.pairs_blocked = recorded
                results.append(detector.verify(refined))
            finally:
                story_check.pairs_blocked = blocked
    assert results == [True, False] and seen[0] == set() and seen[1] == pair


def _near_pairs_every_pair(p, lo, hi, places, collides):
    """The oracle for the broad phase: every pair of places of every world compared at once."""
    import numpy as np
    W, P = places.shape
    there = places >= 0
    at = np.where(there, places, 0)
    L, H, t0, t1, r = lo[at], hi[at], p.t0[at], p.t1[at], p.radius[at]
    reach = (r[:, :, None] + r[:, None, :])[..., None]
    apart = ((L[:, :, None] - H[:, None, :] > reach) | (L[:, None, :] - H[:, :, None] > reach)).any(-1)
    near = ~apart & (np.maximum(t0[:, :, None], t0[:, None, :]) < np.minimum(t1[:, :, None], t1[:, None, :])) & \
        there[:, :, None] & there[:, None, :]
    ball = [p.ball[at[np.argmax(there[:, i]), i]] for i in range(P)]
    meet = np.zeros((P, P), dtype=bool)
    for i, j in zip(*np.nonzero(np.triu(near.any(0), 1))):
        meet[i, j] = ball[i] != ball[j] and collides(ball[i], ball[j])
    w, i, j = np.nonzero(near & meet[None])
    return places[w, i], places[w, j]


def test_the_sweep_and_prune_broad_phase_finds_exactly_the_pairs_of_comparing_every_pair():
    """near_pairs sorts the pieces by world and lower x and pairs each with those whose lower x is
    within its reach; the pairs (and their order) are those of comparing every pair of places,
    over worlds with places left empty, a pair of balls that does not collide, pieces of one
    ball, touching boxes and unbounded ones."""
    import numpy as np
    from torchhoi.sim.detect.piece_checks import Pieces, near_pairs
    rng = np.random.default_rng(0)
    for W, P in ((1, 300), (5, 60), (3, 1), (2, 2)):
        balls = [f"b{rng.integers(0, 12)}" for _ in range(P)]
        K = W * P
        places = np.arange(K).reshape(W, P)
        places[rng.random((W, P)) < 0.15] = -1
        centre = rng.uniform(-1.0, 1.0, (K, 3))
        size = rng.uniform(0.0, 0.3, (K, 3))
        lo, hi = centre - size, centre + size
        if K > 10:
            lo[3, 0], hi[7, 2] = -np.inf, np.inf  # an unbounded box
            lo[5], hi[5] = hi[4] + 0.08, hi[4] + 0.5  # within two radii of another (radius 0.04 each)
        t0 = rng.uniform(0.0, 1.0, K)
        pieces = Pieces([balls[q % P] for q in range(K)], np.repeat(np.arange(W), P), t0,
                        t0 + rng.uniform(0.0, 0.5, K), *(np.zeros((K, 3)),) * 3, np.zeros(K), np.full(K, 0.04),
                        [None] * K, [None] * K, [None] * K, [()] * K)

        def collides(a, b):
            return {a, b} != {"b1", "b2"}

        got = near_pairs(pieces, lo, hi, places, collides)
        want = _near_pairs_every_pair(pieces, lo, hi, places, collides)
        assert got[0].tolist() == want[0].tolist() and got[1].tolist() == want[1].tolist(), (W, P)
        if K > 10:
            assert want[0].size > 0


def test_an_event_refined_past_the_horizon_is_not_tracked():
    """A bounce predicted 1 ms before the horizon that the scene now puts 3 ms after it: the
    tracked story would keep an event past ``t_end``; it is refused, and fresh detection finds
    the story without it (it was kept before)."""
    from torchhoi.sim import Ball, Plane, Scene
    scene = Scene()
    scene.add_ball("b", Ball([0.0, 1.0, 0.0], [0.3, 0.0, 0.0], radius=0.1))
    scene.add_plane("ground", Plane())
    (bounce,) = detect_events(scene, 1.0)
    t_end = bounce.time + 1e-3
    with torch.no_grad():
        scene.balls["b"].position[1] += 0.02  # higher: the bounce ~4 ms later
    assert detect_events(scene, t_end) == []
    assert track_events(scene, t_end, [bounce], grid_dt=1 / 60) is None
    with torch.no_grad():
        scene.balls["b"].position[1] -= 0.02 + 1e-4  # a little lower: still before the horizon
    tracked = track_events(scene, t_end, [bounce], grid_dt=1 / 60)
    assert tracked is not None and tracked[0].time < bounce.time < t_end
