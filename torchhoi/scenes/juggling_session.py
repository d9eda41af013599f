"""The juggling scene's scripted session (:func:`make_it_juggle`): the cascade authored throw by
throw, the missed last throw saved with a lean, flying balls kept apart (Jain & Liu, section 7;
the scene itself: :mod:`torchhoi.scenes.juggling`).

1. :func:`author_cascade`: throw by throw, the ball is pinned just above the catching palm at its
   catch time (the horizon grows with the story), the arms change until it lands there, and the
   landing becomes a catch (a grasp held until the next throw from that hand), kept from then on
   (:func:`keep_catch`); a throw that does not reach its hand is shaped again in stages;
2. the last throw is aimed ``bad_throw`` m in front of the hand: a miss, which
   :func:`save_with_a_lean` saves by raising the blend weight toward the forward-leaning catch
   (cheap in the edit's metric) until the palm meets the ball;
3. :func:`keep_apart`: flying balls that come closer than 0.2 m get a
   :class:`~torchhoi.edit.Clearance` inequality; then the balls collide with each other and the
   floor again.

A character moved through a prior (:func:`~torchhoi.scenes.through_prior.through_prior`: its
spline at 10x the codes' cost) takes its spline at the codes' cost where the codes alone stall.
"""
from __future__ import annotations

import math
from contextlib import contextmanager
from typing import TYPE_CHECKING

import torch

from ..motion import BodyPart
from .juggling import _HANDS, _HOLD_TO_THE_END, BALL_RADIUS, HAND_RADIUS

__all__ = ["make_it_juggle", "author_cascade", "keep_catch", "keep_apart", "flight_windows", "save_with_a_lean"]

if TYPE_CHECKING:
    from ..edit import Editor


#: m a released ball must move off its hand before they can touch while its throw is being shaped
#: (:func:`author_cascade`; the scene's own ``release_separation`` holds otherwise)
_SHAPING_SEPARATION = 0.2


def author_cascade(editor, plan, *, bad_throw: float = 0.0, max_steps: int = 15) -> list:
    """Author every throw of ``plan`` (:func:`~torchhoi.scenes.juggling.cascade_plan`) in order, as the paper's animator
    does: grow the horizon to the throw's catch, pin the ball just above the catching palm
    (:func:`~torchhoi.scenes.authoring.reach`) while only the arms move, then turn the landing into
    a catch held until that hand throws the ball again (:meth:`Editor.add_grasp_at`) and keep it
    (:func:`keep_catch`). Ball-ball and ball-floor contacts are off while
    authoring; a throw that cannot be shaped without its ball falling back onto the hand that let
    it go is shaped again with the two touching only once 0.2 m apart, and a character moved
    through a prior a third time with its spline at the codes' cost. With ``bad_throw = d`` the
    last throw is aimed ``d`` m in front of the catching hand (a miss, for :func:`save_with_a_lean`)."""
    from ..edit import BallOnPart, EditError
    from ..sim import SimulationError
    from .authoring import GAP

    scene = editor.scene
    editor.max_drag = max(editor.max_drag, 0.15)  # authoring asks for moves of metres, not millimetres
    balls = list(scene.balls)
    for i, a in enumerate(balls):
        scene.exclude_pair(a, "ground")
        for b in balls[i + 1:]:
            scene.exclude_pair(a, b)
    forward = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    reports = []
    for j, (ball, _, _, catcher, catch) in enumerate(plan):
        offset = torch.tensor([0.0, BALL_RADIUS + HAND_RADIUS + GAP, 0.0], dtype=torch.float64)
        last = j == len(plan) - 1
        if last:
            offset = offset + bad_throw * forward
        pin = BallOnPart(f"throw_{j}", ball=ball, character="juggler", joint=_HANDS[catcher], time=catch,
                         separation=offset.tolist())
        label = f"throw {j}: {ball} to the {catcher}"
        # a throw too weak to clear the hand's follow-through falls back onto it, and every step
        # towards a stronger one changes that story (the session kept inside the data, whose arms
        # move slowly, meets it at throws 2 and 3): shape it again with the ball free to pass through
        # the hand that let it go until they are 0.2 m apart (the scene's own separation holds again
        # once the ball lands). Through a prior (its spline at 10x the codes' cost), kept inside the
        # data, the arms' change can stall on the joint-speed bounds short of the catch (throw 3, 1 m
        # short after 30 steps) or conflict with the last catch's arrival: a third time with the
        # spline at the codes' cost, the bounds still holding every joint inside the data
        stages = [("", False, False), (" (clear of the thrower)", True, False)]
        if _priced_splines(scene):
            stages.append((" (the spline at the codes' cost)", True, True))
        for k, (suffix, clear, at_par) in enumerate(stages):
            try:
                shaped = _shape(editor, pin, label + suffix, clear=clear, at_par=at_par, max_steps=max_steps)
            except (SimulationError, EditError):  # (a ball resting on the hand that let it go; a
                if k == len(stages) - 1:  # conflict: nothing was changed) the next stage, if any
                    raise
                shaped = []
            reports += shaped
            if _reached(shaped, pin):
                break
        if last and bad_throw:
            break  # it misses: nothing to catch
        again = next((r for b, _, r, _, _ in plan[j + 1:] if b == ball), None)
        _make_catch(editor, f"catch_{j}_{ball}", ball, catcher, until=again,
                    failure=f"throw {j}: {ball} did not reach the {catcher} at {catch:.3f} s")
    return reports


def _shape(editor, pin, label: str, *, clear: bool, at_par: bool, max_steps: int) -> list:
    """One shaping of a throw (:func:`author_cascade`): ``clear``: the thrower's contact held off
    until 0.2 m apart; ``at_par``: the spline at the codes' cost, with three times the steps."""
    from .authoring import reach

    scene = editor.scene
    apart = scene.release_separation
    if clear:
        scene.release_separation = max(apart, _SHAPING_SEPARATION)
    try:
        if at_par:
            with _splines_at_the_codes_cost(scene):
                return reach(editor, pin, label=label, max_steps=3 * max_steps)
        return reach(editor, pin, label=label, max_steps=max_steps)
    finally:
        scene.release_separation = apart


def _reached(shaped: list, pin) -> bool:
    """Whether a reach's steps ended accepted with ``pin`` held (within 1e-6 m)."""
    return bool(shaped) and shaped[-1].accepted and shaped[-1].residuals.get(pin.name, 0.0) <= 1e-6


def _priced_splines(scene) -> dict[str, float]:
    """The spline groups of characters moved through a prior (``characters.<c>.motion`` beside a
    ``characters.<c>.prior`` group) and their weights."""
    groups = set(scene.groups())
    splines = (g.removesuffix("prior") + "motion" for g in groups if g.startswith("characters.") and g.endswith(".prior"))
    return {g: scene.weight(g) for g in splines if g in groups}


@contextmanager
def _splines_at_the_codes_cost(scene):
    """The :func:`_priced_splines` at weight 1 while it runs, their weights restored after."""
    weights = _priced_splines(scene)
    try:
        for group in weights:
            scene.set_weight(group, 1.0)
        yield
    finally:
        for group, w in weights.items():
            scene.set_weight(group, w)


def _make_catch(editor, name: str, ball: str, catcher: str, *, until: float | None, failure: str) -> None:
    """Turn the first landing of ``ball`` on ``catcher`` into the catch ``name``, held until the
    time ``until`` (the next throw; ``None``: to the end) with its timing frozen, and keep it
    (:func:`keep_catch`); ``failure`` is the error message when there is no landing."""
    from ..edit import EditError
    from .authoring import contacts

    landings = contacts(editor, ball, catcher)
    if not landings:
        raise EditError(failure)
    t_catch = landings[0].time.item()
    editor.add_grasp_at(name, ball, catcher, hold=(until - t_catch) if until is not None else _HOLD_TO_THE_END)
    editor.scene.freeze(f"grasps.{name}.timing")  # thrown again on the beat
    keep_catch(editor, name, ball, catcher, t_catch, before=_arrival_lead(editor))


def _arrival_lead(editor) -> float:
    """How long before a kept catch its arrival is kept (:func:`keep_catch`): 10 ms, or 30 ms
    where the arms are slow (a character moved through a prior or kept inside the data by
    :class:`~torchhoi.edit.WithinData` bounds). There the next throws' steps let a kept catch drift
    by up to ~16 ms (throw 4 through the prior), an arrival 10 ms before it falls inside the hold,
    where its rows lose a rank, and the session stops (so did the session kept inside the data,
    with two torch threads, at keep_apart's second round against catch 5's arrival). The spline
    session keeps 10 ms: at 30 ms two of its throws fall back onto the thrower first."""
    from ..edit import WithinData

    slow = _priced_splines(editor.scene) or any(isinstance(c, WithinData) for c in editor.constraints.values())
    return 0.03 if slow else 0.01


def keep_catch(editor, name: str, ball: str, catcher: str, t_catch: float, *, before: float = 0.01) -> None:
    """Keep the catch ``name`` of ``ball`` by ``catcher`` (at ``t_catch``) through later edits:
    the catch keeps its time (a timed :class:`~torchhoi.edit.Collision`) and the ball arrives over
    the palm as it does now (a :class:`~torchhoi.edit.BallOnPart` ``before`` s earlier, at its
    current offset). Either alone is not enough: a hand that slides sideways keeps the time to
    first order and then misses the ball; one that drops away after the arrival is never reached."""
    from ..edit import BallOnPart, Collision

    scene = editor.scene
    t = torch.tensor(t_catch - before, dtype=torch.float64)
    with torch.no_grad():
        x = editor.trajectory().state(ball, t).position
        hand = BodyPart.on(scene.characters["juggler"], _HANDS[catcher]).state(t).position
    editor.add(Collision(f"keep_{name}", ball=ball, other=name, kind="catch", time=t_catch))
    editor.add(BallOnPart(f"arrive_{name}", ball=ball, character="juggler", joint=_HANDS[catcher],
                          time=t_catch - before, separation=(x - hand).tolist()))


def save_with_a_lean(editor, plan, *, max_steps: int = 15) -> list:
    """Save the missed last throw of ``plan`` the paper's way: the blend weight toward the
    forward-leaning catch (:func:`~torchhoi.scenes.juggling.lean_motion`, cheap in the edit's metric) and the arms change
    until the catching palm meets the ball 0.05 s after its planned catch; then it is caught."""
    from ..edit import BallOnPart
    from .authoring import GAP, reach

    ball, _, _, catcher, catch = plan[-1]
    scene = editor.scene
    scene.unfreeze("characters.juggler.blend")
    pin = BallOnPart("save", ball=ball, character="juggler", joint=_HANDS[catcher], time=catch + 0.05,
                     separation=[0.0, BALL_RADIUS + HAND_RADIUS + GAP, 0.0])
    reports = reach(editor, pin, label=f"lean to catch {ball}", max_steps=max_steps)
    scene.freeze("characters.juggler.blend")
    _make_catch(editor, f"catch_{len(plan) - 1}_{ball}", ball, catcher, until=None,
                failure=f"the lean did not bring the {catcher} to {ball}")
    return reports


def flight_windows(traj, ball: str, start: float) -> list[tuple[float, float]]:
    """``[(start, end)]`` of the intervals after ``start`` in which ``ball`` flies (not held);
    a ball whose story begins with a release starts held."""
    story = traj.timed_story().get(ball, [])
    windows = []
    held = bool(story) and story[0][0] == "release"
    for kind, _, t in story:
        if kind == "release":
            held, start = False, t
        elif kind == "catch" and not held:
            windows.append((start, t))
            held = True
    if not held:
        windows.append((start, traj.t_end))
    return windows


def keep_apart(editor, *, distance: float = 0.2, window: float = 0.15, samples: int = 16,
               max_steps: int = 10, rounds: int = 3) -> list:
    """The paper's fix for balls that fly too close: wherever two flying balls come within
    ``distance`` (m), a :class:`~torchhoi.edit.Clearance` inequality over ``window`` s either side of
    the closest approach, solved by the arms; again (up to ``rounds`` times) where the solve
    brought a pair within ``distance`` outside the windows kept so far; then the balls collide
    with each other again. A character moved through a prior solves with its spline at the codes'
    cost (as :func:`author_cascade`'s third stage), with three times the steps."""
    import itertools

    from ..edit import Clearance
    from .authoring import solve

    scene = editor.scene
    t = torch.linspace(scene.start_time, editor.t_end, int((editor.t_end - scene.start_time) * 500) + 1,
                       dtype=torch.float64)
    reports: list = []
    kept: dict[tuple[str, str], list[tuple[float, float]]] = {}  # each pair's Clearance windows
    for k in range(rounds):
        traj = editor.trajectory()
        flying = {b: torch.zeros_like(t, dtype=torch.bool) for b in scene.balls}
        for b in scene.balls:
            for start, end in flight_windows(traj, b, scene.start_time):
                flying[b] |= (t > start + 0.02) & (t < end - 0.02)  # not the instants of release and catch
        with torch.no_grad():
            x = {b: traj.state(b, t).position for b in scene.balls}
        added = False
        for a, b in itertools.combinations(scene.balls, 2):
            outside = flying[a] & flying[b]
            for lo, hi in kept.get((a, b), []):
                outside &= (t < lo) | (t > hi)
            d = torch.where(outside, (x[a] - x[b]).norm(dim=-1), torch.full_like(t, math.inf))
            if float(d.min()) < distance:
                t0 = float(t[d.argmin()])
                name = f"apart_{a}_{b}" if (a, b) not in kept else f"apart_{a}_{b}_{k}"
                editor.add(Clearance(name, ball=a, other=b, start=t0 - window, end=t0 + window,
                                     distance=distance, samples=samples))
                kept.setdefault((a, b), []).append((t0 - window, t0 + window))
                added = True
        if not added:
            break
        # through a prior kept inside the data, the codes alone move the arms in steps of 1/64 that
        # let the lean's catch drift off (its keep 0.03 s, then refused at a clearance of 0.107 m);
        # with the spline at the codes' cost, the bounds still holding, it solves in ~25 steps (for
        # a spline character the context changes nothing)
        steps = 3 * max_steps if _priced_splines(scene) else max_steps
        with _splines_at_the_codes_cost(scene):
            reports += solve(editor, "keep the balls apart", max_steps=steps)
    for a, b in itertools.combinations(scene.balls, 2):
        scene.allow_pair(a, b)
    return reports


def make_it_juggle(editor: Editor, *, bad_throw: float = 0.3, clearance: float = 0.2, max_steps: int = 15) -> list:
    """The scripted session: author the cascade (the last throw a miss ``bad_throw`` m in front
    of the hand), save the miss with a lean, keep flying balls ``clearance`` m apart, then let the
    balls and the floor collide again (the horizon is restored)."""
    scene = editor.scene
    horizon = editor.t_end
    reports = author_cascade(editor, scene.cascade, bad_throw=bad_throw, max_steps=max_steps)
    if bad_throw:
        reports += save_with_a_lean(editor, scene.cascade, max_steps=max_steps)
    editor.t_end = horizon
    reports += keep_apart(editor, distance=clearance)
    for ball in scene.balls:
        scene.allow_pair(ball, "ground")
    return reports
