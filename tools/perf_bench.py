"""``python tools/bench.py perf``: edit-step cost on the paper's scenes, scaling laws, batched throughput.

Everything is measured in one run, one thread, medians over repeats:

* ``scenes``: each built-in scene after its scripted session (plus ``juggling_cascade``, a ten-throw
  cascade: 10 catches and 10 releases), with a drag of one ball added to the session's
  constraints. ``step_ms_median`` is the full edit step (story at the new point, rows, KKT,
  update; ``Editor(fast=True, corrections=0)``; the median of the accepted ones of ``3 * repeats``
  drag steps, ``refused_step_ms_median`` that of steps refused for a story change); its
  parts are timed on their own at the same u (in inference mode, as the editor runs them)
  (``detect_ms``: fresh sampled detection; ``track_ms``: the story followed from the last point,
  refined once as the editor does;
  ``rows_ms``: the closed-form linear pass; ``kkt_ms``). ``fd_step_ms_median`` is the same
  step with central-difference rows (2 n_u evaluations of the constraints through the same fast
  simulation; for scenes with ``fd_columns < n_controls`` the columns were sampled and the time
  scaled to all of them), ``speedup_vs_fd`` their ratio, ``fd_max_rel_diff`` how far the rows are
  from the differences. ``jacrev_step_ms`` is the step with rows by ``torch.func.jacrev``
  through the replay (a copy of the editor on that path; median of four after a warm-up one),
  taken in alternating rounds with four closed-form steps (``jacrev_paired_step_ms``, their
  median: slower than ``step_ms_median``, each following a ``jacrev`` step's use of the caches);
  ``jacrev_over_step`` the ratio of the two medians.
* ``scaling``: the step on :func:`~torchhoi.scenes.worlds.paddle_world` against balls, contacts
  (duration), controls (knot density), clip length and characters, and ``growth`` the fitted
  log-log slopes next to the expected ones.
* ``batched``: ``torch.func.vmap`` of the differentiable replay over perturbed copies of a scene
  (a training script's batch), scenes per second for batch 1 to 4096, and the peak resident
  memory; on CUDA too when a GPU is there.
* ``compiled``: the juggling step with the kinematics kernel under ``torch.compile`` (padded
  batch sizes, compiled once; optional, eager is the default).
"""
from __future__ import annotations

import copy
import math
import platform
import random
import resource
import statistics
import time

import torch

from torchhoi.edit import BallTarget, EditError, Editor
from torchhoi.edit.kkt import solve_kkt
from torchhoi.scenes import SCENES
from torchhoi.scenes.worlds import paddle_world
from torchhoi.sim import detect_events, replay
from torchhoi.sim.detect import track_events
from torchhoi.sim.linear import linearize

D = torch.float64


from bench_fk import median_ms as _median_ms  # noqa: E402  (tools/ is the script's folder)


def _contacts(detected) -> dict[str, int]:
    out: dict[str, int] = {}
    for e in detected:
        if e.kind != "rest":
            out[e.kind] = out.get(e.kind, 0) + 1
    return out


def _add_drag(editor: Editor) -> str | None:
    """A drag of the first ball that flies at mid-horizon (its position then), or None."""
    traj = editor.trajectory()
    t = 0.5 * (editor.scene.start_time + editor.t_end)
    for ball, seq in traj.timed_story().items():
        later = [x for x in seq if x[2] > t]
        earlier = [x for x in seq if x[2] <= t]
        if later and earlier and earlier[-1][0] == "catch":
            continue  # held then
        x = traj.state(ball, torch.tensor(t, dtype=D)).position.detach()
        try:
            editor.add(BallTarget("bench_drag", ball=ball, time=t, target=x.tolist()))
        except EditError:
            return None
        return "bench_drag"
    return None


def _drag_steps(editor: Editor, name: str | None, steps: int, delta: float = 1e-3, error=EditError) -> list:
    """``steps`` edit steps, each dragging ``name`` by ``delta`` in x (or, without a drag or when
    the drag conflicts with the session's constraints, re-satisfying them; ``error``: the
    editor's ``EditError``, for another version of torchhoi)."""
    reports = []
    for k in range(steps):
        if name is not None and name in editor.constraints:
            target = [v + (delta if i == 0 else 0.0) for i, v in enumerate(editor.constraints[name].target)]
            try:
                reports.append(editor.step({name: target}, label="bench"))
                continue
            except error:  # e.g. the session pins that ball's flight: drag nothing
                editor.remove(name)
        reports.append(editor.step(label="bench"))
    return reports


def _fast_parts(editor: Editor, repeats: int) -> dict:
    """The step's parts at the editor's current u, each timed on its own (in inference mode, as
    the editor runs them)."""
    scene, t_end = editor.scene, editor.t_end
    constraints = list(editor.constraints.values())
    grid = editor.fast_grid_dt
    with torch.inference_mode():
        detected = detect_events(scene, t_end, grid_dt=grid, exact=False)
        out = {"detect_ms": _median_ms(lambda: detect_events(scene, t_end, grid_dt=grid, exact=False), repeats),
               "track_ms": _median_ms(lambda: track_events(scene, t_end, detected, grid_dt=editor.track_grid_dt,
                                                           refinements=1), repeats),
               "rows_ms": _median_ms(lambda: linearize(scene, detected, t_end, constraints), repeats)}
    J, C, sizes, _, _ = editor.rows()
    # the rows a step solves: the equalities and the violated inequalities (the active set)
    active = torch.cat([(C[o: o + k] > 0) if c.inequality else torch.ones(k, dtype=torch.bool)
                        for c, k, o in zip(constraints, sizes, [sum(sizes[:i]) for i in range(len(sizes))])])
    Dm = scene.metric()
    out["kkt_ms"] = _median_ms(lambda: solve_kkt(J[active], -C[active], Dm), repeats)
    return out


def _fd_rows(editor: Editor, columns: list[int], eps: float) -> tuple[torch.Tensor, float]:
    """Central-difference columns of the constraints (values by the same fast simulation) and the
    seconds it took."""
    u = editor.scene.flatten()
    cols = []
    t0 = time.perf_counter()
    for j in columns:
        e = torch.zeros_like(u)
        e[j] = eps
        plus = editor.values(u + e, missing_ok=True)
        minus = editor.values(u - e, missing_ok=True)
        cols.append((plus - minus) / (2 * eps))
    return torch.stack(cols, -1), time.perf_counter() - t0


def bench_scene(name: str, build, horizon: float, script, *, repeats: int, fd_columns: int | None,
                fd_eps: float = 1e-6, jacrev: bool = True) -> dict:
    scene = build()
    editor = Editor(scene, horizon)
    t0 = time.perf_counter()
    script(editor)
    session_s = time.perf_counter() - t0
    editor.corrections = 0
    drag = _add_drag(editor)
    u = scene.flatten()
    constraints = list(editor.constraints.values())
    from torchhoi.sim.linear import Unsupported
    editor.fast = True  # the closed-form path or its reason why not
    try:
        fast, reason = editor.rows(u).closed_form, ""
    except Unsupported as exc:
        fast, reason = False, str(exc)
    finally:
        editor.fast = None
    if not fast:
        return _bench_jacrev_only(editor, drag, session_s, repeats, fd_columns or 48, fd_eps, reason)
    # the step's median over 3x repeats drag steps (after 2 warm-up ones): a step is ~10 ms and
    # the machine's speed swings 1.4x within a second, so five samples were a noisy median
    reports = _drag_steps(editor, drag, 3 * repeats + 2)
    # accepted steps (a refused one, a drag into a story change, tries every halving of the step)
    steps = [r.milliseconds for r in reports[2:] if r.accepted] or [r.milliseconds for r in reports[2:]]
    refused = [r.milliseconds for r in reports[2:] if not r.accepted]
    u = scene.flatten()
    n_u = u.numel()
    constraints = list(editor.constraints.values())  # the drag may have been dropped
    J, C, _, story, _ = editor.rows(u)
    row = {"n_controls": n_u, "n_contacts": sum(_contacts(story.detected).values()),
           "contacts": _contacts(story.detected), "n_constraints": len(constraints), "n_rows": int(J.shape[0]),
           "session_s": round(session_s, 2), "fast_path": True, "step_ms_median": round(statistics.median(steps), 2),
           "steps_accepted": sum(r.accepted for r in reports), "steps": len(reports)}
    if refused:
        row["refused_step_ms_median"] = round(statistics.median(refused), 2)
    row.update({k: round(v, 3) for k, v in _fast_parts(editor, repeats).items()})
    # the same step with central-difference rows
    rng = random.Random(0)
    cols = list(range(n_u)) if fd_columns is None or fd_columns >= n_u else sorted(rng.sample(range(n_u), fd_columns))
    J_fd, seconds = _fd_rows(editor, cols, fd_eps)
    scale = n_u / len(cols)
    fd_ms = seconds * 1e3 * scale + row["kkt_ms"]
    ref = J[:, cols]
    row.update({"fd_step_ms_median": round(fd_ms, 1), "fd_columns": len(cols), "fd_eps": fd_eps,
                "speedup_vs_fd": round(fd_ms / row["step_ms_median"], 1),
                "fd_max_rel_diff": float((J_fd - ref).abs().max() / ref.abs().max().clamp(min=1e-300))})
    if jacrev:
        # the step with rows by jacrev through the replay beside the closed-form step: a copy of
        # the editor on the replay path, the two stepping in alternating rounds after a warm-up
        # step each (the chain-kinematics index tables, the first graph; the machine's speed
        # drifts between two phases run one after the other by more than the ratio's accuracy)
        replay = copy.deepcopy(editor)
        replay.fast = False
        _drag_steps(replay, drag, 1)
        paired: dict[bool, list[float]] = {True: [], False: []}
        for k in range(4):
            for ed in ((editor, replay) if k % 2 else (replay, editor)):
                paired[ed is editor] += [r.milliseconds for r in _drag_steps(ed, drag, 1)]
        row["jacrev_step_ms"] = round(statistics.median(paired[False]), 1)
        row["jacrev_paired_step_ms"] = round(statistics.median(paired[True]), 2)
        row["jacrev_over_step"] = round(statistics.median(paired[False]) / statistics.median(paired[True]), 2)
    return row


def _bench_jacrev_only(editor: Editor, drag, session_s: float, repeats: int, fd_columns: int, fd_eps: float,
                       reason: str) -> dict:
    """A scene outside the closed-form path: the jacrev step, and central differences of the
    constraints through the exact simulation on sampled columns."""
    editor.fast = False
    reports = _drag_steps(editor, drag, max(3, repeats // 2))
    u = editor.scene.flatten()
    n_u = u.numel()
    constraints = list(editor.constraints.values())
    J, C, _, story, _ = editor.rows(u)
    rng = random.Random(0)
    cols = sorted(rng.sample(range(n_u), min(fd_columns, n_u)))
    t0 = time.perf_counter()
    fd = []
    with torch.no_grad():
        for j in cols:
            e = torch.zeros_like(u)
            e[j] = fd_eps
            fd.append((editor.values(u + e, missing_ok=True) - editor.values(u - e, missing_ok=True)) / (2 * fd_eps))
    seconds = time.perf_counter() - t0
    step = statistics.median(r.milliseconds for r in reports[1:])
    fd_ms = seconds * 1e3 * n_u / len(cols)
    ref = J[:, cols]
    J_fd = torch.stack(fd, -1)
    return {"n_controls": n_u, "n_contacts": sum(_contacts(story.detected).values()),
            "contacts": _contacts(story.detected), "n_constraints": len(constraints), "n_rows": int(J.shape[0]),
            "session_s": round(session_s, 2), "fast_path": False, "why_not_fast": reason,
            "step_ms_median": round(step, 2), "jacrev_step_ms": round(step, 2),
            "steps_accepted": sum(r.accepted for r in reports), "steps": len(reports),
            "fd_step_ms_median": round(fd_ms, 1), "fd_columns": len(cols), "fd_eps": fd_eps,
            "speedup_vs_fd": round(fd_ms / step, 1),
            "fd_max_rel_diff": float((J_fd - ref).abs().max() / ref.abs().max().clamp(min=1e-300))}


def _cascade(throws: int = 10):
    from torchhoi.scenes.juggling import three_ball_juggling
    from torchhoi.scenes.juggling_session import author_cascade

    def build():
        return three_ball_juggling(throws=throws, release_separation=0.01)

    def script(editor):
        editor.t_end = editor.scene.cascade[-1][4] + 0.3
        return author_cascade(editor, editor.scene.cascade)

    return build, 1.0 + 0.4 * throws, script


def bench_scenes(repeats: int, quick: bool, only: list[str] | None = None) -> dict:
    out = {}
    build, horizon, script = _cascade()
    entries = [("juggling", SCENES["juggling"].build, SCENES["juggling"].horizon, SCENES["juggling"].script),
               ("juggling_cascade", build, horizon, script)]
    entries += [(n, e.build, e.horizon, e.script) for n, e in SCENES.items() if n != "juggling"]
    for name, build, horizon, script in entries:
        if (quick and name not in ("juggling", "juggling_cascade")) or (only and name not in only):
            continue
        fd = None if name.startswith("juggling") else 48
        try:
            out[name] = bench_scene(name, build, horizon, script, repeats=repeats, fd_columns=fd)
        except Exception as exc:  # report the scene's failure, measure the others
            out[name] = {"error": f"{type(exc).__name__}: {exc}"[:400]}
    return out


def _world_step(repeats: int, **size) -> dict:
    duration = size.get("duration", 2.0)
    scene = paddle_world(**size)
    editor = Editor(scene, duration, fast=True, corrections=0)
    _add_drag(editor)  # held at its current place: over seconds of bouncing any drag changes the story
    reports, moved = [], []
    for _ in range(repeats + 1):
        u = scene.flatten()
        reports.append(editor.step(label="bench"))
        moved.append(not torch.equal(u, scene.flatten()))
    # a held drag converges until u stops changing, and then a step is a cache hit (a 1.2 ms
    # "step" set the knot sweep's slope to 1.5 in one run): steps that moved u are timed
    timed = [r.milliseconds for r, m in zip(reports[1:], moved[1:]) if m] or [r.milliseconds for r in reports[1:]]
    story = editor.rows().story
    return {**size, "n_controls": scene.flatten().numel(), "n_contacts": sum(_contacts(story.detected).values()),
            "step_ms": round(statistics.median(timed), 2), "steps_timed": len(timed)}


def _slope(rows: list[dict], x: str, y: str = "step_ms") -> float:
    xs = [math.log(r[x]) for r in rows]
    ys = [math.log(r[y]) for r in rows]
    mx, my = statistics.fmean(xs), statistics.fmean(ys)
    return sum((a - mx) * (b - my) for a, b in zip(xs, ys)) / sum((a - mx) ** 2 for a in xs)


def bench_scaling(repeats: int, quick: bool) -> tuple[list[dict], dict]:
    rows = []
    sweeps = {
        "balls": [dict(balls=b) for b in ((1, 4, 16) if quick else (1, 4, 16, 64))],
        "duration": [dict(balls=8, duration=d) for d in ((1.0, 2.0, 4.0) if quick else (1.0, 2.0, 4.0, 8.0))],
        "knot_spacing": [dict(balls=8, knot_spacing=k) for k in ((24, 12, 6) if quick else (24, 12, 6, 3))],
        "characters": [dict(balls=8, characters=c) for c in ((1, 2, 4) if quick else (1, 2, 4, 8))],
    }
    for sweep, sizes in sweeps.items():
        for size in sizes:
            rows.append({"sweep": sweep, **_world_step(repeats, **size)})
    by = lambda s: [r for r in rows if r["sweep"] == s]  # noqa: E731
    growth = {
        "step_vs_contacts (balls sweep)": {"observed": round(_slope(by("balls"), "n_contacts"), 2),
                                           "expected": "1 (event algebra and kinematics per contact; detection "
                                                       "adds ball pairs: up to 2 in balls)"},
        "step_vs_contacts (duration sweep)": {"observed": round(_slope(by("duration"), "n_contacts"), 2),
                                              "expected": "1"},
        "step_vs_controls (knot sweep)": {"observed": round(_slope(by("knot_spacing"), "n_controls"), 2),
                                          "expected": "0 to 1 (rows are dense in u: each op is O(n_u) but costs "
                                                      "its dispatch first)"},
        "step_vs_characters": {"observed": round(_slope(by("characters"), "characters"), 2),
                               "expected": "~1 (one kinematics pass per character)"},
    }
    return rows, growth


def bench_scaling_simulate(quick: bool) -> tuple[list[dict], dict]:
    """``simulate`` of :func:`~torchhoi.scenes.worlds.ball_box` (balls in an open box that grows with
    them, 2 s) against the number of balls: its cost per event should not grow with the balls
    (the ball-pair search is windowed and vectorised), so the cost grows as the events do."""
    from torchhoi.scenes.worlds import ball_box
    from torchhoi.sim import simulate
    rows = []
    for balls in ((16, 32, 64) if quick else (16, 32, 64, 128, 256)):
        scene = ball_box(balls)
        began = time.perf_counter()
        traj = simulate(scene, 2.0)
        rows.append({"balls": balls, "events": len(traj.detected), "ms": round((time.perf_counter() - began) * 1e3, 1)})
    for row in rows:  # and the box's edit step (asked: <= 150 ms at 64 balls)
        if row["balls"] in ((16,) if quick else (16, 64)):
            row["edit_step_ms"] = _box_edit_step(row["balls"])
    growth = {"simulate_vs_balls": {"observed": round(_slope(rows, "balls", "ms"), 2),
                                    "expected": "~1 (events grow with the balls; <= 1.3 asked)"},
              "simulate_vs_events": {"observed": round(_slope(rows, "events", "ms"), 2), "expected": "~1"}}
    return rows, growth


def _box_edit_step(balls: int, steps: int = 3) -> float:
    """Median ms of an edit step on the box (its planes frozen: the closed-form path does not take
    rests on editable planes) pinning one ball at 1 s and moving the pin by 1e-7 m a step (a real
    drag changes a chaotic box's story at any step length)."""
    from torchhoi.scenes.worlds import ball_box
    scene = ball_box(balls)
    scene.freeze(*[g for g in scene.groups() if g.startswith("planes.")])
    editor = Editor(scene, 2.0)
    x = editor.trajectory().state("b0", torch.tensor(1.0, dtype=torch.float64)).position.detach()
    editor.add(BallTarget("pin", ball="b0", time=1.0, target=x.tolist()))
    times = []
    for k in range(steps + 1):
        report = editor.step({"pin": (x + torch.tensor([0.0, 1e-7 * (k + 1), 0.0], dtype=torch.float64)).tolist()})
        times.append(report.milliseconds)
    return round(statistics.median(times[1:]), 1)


def _resident_mib() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2 ** 20


class _PeakResident:
    """The largest resident set (MiB) seen by a thread polling ``/proc/self/statm`` every 0.2 ms."""

    def __enter__(self):
        import threading
        self.peak, self._stop = _resident_mib(), threading.Event()

        def poll():
            while not self._stop.wait(2e-4):
                self.peak = max(self.peak, _resident_mib())
        self._thread = threading.Thread(target=poll, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, _resident_mib())


def _batched_run(B: int, device: str) -> dict:
    """Perturbed copies of the three-paddle scene (their ball drop heights) through one vmapped
    differentiable replay of the nominal story; positions of every ball at 8 times."""
    from torchhoi._functional import call_with
    from torchhoi.scenes import three_paddles

    scene = three_paddles(1.5).to(device)
    detected = detect_events(scene, 1.5)
    names = [f"balls.{b}.position" for b in scene.balls]
    params = dict(scene.named_parameters())
    base = torch.stack([params[n].detach() for n in names])
    times = torch.linspace(0.2, 1.4, 8, dtype=D, device=device)

    def positions(x0: torch.Tensor) -> torch.Tensor:
        def run():
            traj = replay(scene, detected, 1.5)
            return torch.stack([traj.state(b, times).position for b in scene.balls])
        return call_with(scene, dict(zip(names, x0.unbind(0))), run)

    batched = torch.func.vmap(positions)
    batched(base[None])  # warm up
    x0 = base + 1e-4 * torch.randn(B, *base.shape, dtype=D, generator=torch.Generator().manual_seed(B)).to(device)
    if device == "cuda":
        torch.cuda.reset_peak_memory_stats()
    before = _resident_mib()
    with _PeakResident() as sampler:  # the first batch-size call (later ones reuse freed memory),
        batched(x0)                   # untimed: the polling thread would slow it
    peak = torch.cuda.max_memory_allocated() / 2 ** 20 if device == "cuda" else sampler.peak - before
    ms = _median_ms(lambda: batched(x0), 2 if B >= 1024 else 3)
    return {"device": device, "batch": B, "ms": round(ms, 2), "scenes_per_s": round(B / ms * 1e3, 1),
            "peak_mib": round(peak, 1)}


def bench_batched(sizes: list[int], device: str) -> list[dict]:
    """:func:`_batched_run` for each batch size, each in a fresh process: ``peak_mib`` is the
    largest growth of the resident set during the batched calls (CUDA: the peak allocation)."""
    import json
    import subprocess
    import sys

    rows = []
    for B in sizes:
        out = subprocess.run([sys.executable, __file__, "--batched-child", str(B), device], capture_output=True,
                             text=True, timeout=1200)
        if out.returncode != 0:
            rows.append({"device": device, "batch": B, "error": out.stderr[-300:]})
            continue
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    return rows


def bench_compiled(repeats: int) -> dict:
    """The juggling step with the kinematics under torch.compile (padded sizes, compiled once)."""
    from torchhoi.motion import jets

    try:
        scene = SCENES["juggling"].build()
        editor = Editor(scene, SCENES["juggling"].horizon, fast=True)
        SCENES["juggling"].script(editor)
        editor.corrections = 0
        drag = _add_drag(editor)
        eager = statistics.median(r.milliseconds for r in _drag_steps(editor, drag, repeats + 2)[2:])
        t0 = time.perf_counter()
        jets.set_compiled(True)
        _drag_steps(editor, drag, 3)  # compiles the padded sizes it meets
        compile_s = time.perf_counter() - t0
        warmed = jets.compiled_sizes()
        compiled = statistics.median(r.milliseconds for r in _drag_steps(editor, drag, repeats + 2)[2:])
        return {"scene": "juggling", "eager_step_ms": round(eager, 2), "compiled_step_ms": round(compiled, 2),
                "compile_s": round(compile_s, 1), "compiled_sizes": warmed,
                "recompiles_while_editing": sorted(set(jets.compiled_sizes()) - set(warmed))}
    except Exception as exc:  # an optional path: report why it is unavailable
        return {"available": False, "reason": f"{type(exc).__name__}: {exc}"[:300]}
    finally:
        jets.set_compiled(False)


def bench_perf(*, repeats: int = 5, quick: bool = False, compiled: bool = True, scenes: list[str] | None = None,
               sections: tuple[str, ...] = ("scenes", "scaling", "batched", "compiled")) -> dict:
    torch.set_num_threads(1)
    result = {"machine": {"python": platform.python_version(), "torch": torch.__version__,
                          "processor": platform.processor() or platform.machine(), "threads": 1}}
    if "scenes" in sections:
        result["scenes"] = bench_scenes(repeats, quick, scenes)
    if sections == ("scenes",):
        return result
    # medians of `repeats` steps a world (two were noisy: one slow step set a row)
    result["scaling"], result["growth"] = bench_scaling(repeats, quick)
    result["scaling_simulate"], growth = bench_scaling_simulate(quick)
    result["growth"].update(growth)
    sizes = [1, 4, 16, 64, 256] if quick else [1, 4, 16, 64, 256, 1024, 4096]
    result["batched"] = bench_batched(sizes, "cpu")
    if torch.cuda.is_available():
        result["batched"] += bench_batched(sizes, "cuda")
    result["compiled"] = bench_compiled(repeats) if compiled else {"available": False, "reason": "skipped"}
    return result


def plot(result: dict, folder) -> list:
    """PNG plots of the scaling rows and the batched throughput into ``folder``."""
    from pathlib import Path

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written = []

    def save(fig, name: str) -> None:
        fig.tight_layout()
        fig.savefig(folder / name, dpi=90)
        written.append(folder / name)
        plt.close(fig)

    fig, axes = plt.subplots(1, 4, figsize=(16, 3.6))
    for ax, (sweep, x) in zip(axes, [("balls", "n_contacts"), ("duration", "n_contacts"),
                                      ("knot_spacing", "n_controls"), ("characters", "characters")]):
        rows = [r for r in result["scaling"] if r["sweep"] == sweep]
        ax.loglog([r[x] for r in rows], [r["step_ms"] for r in rows], "o-")
        ax.set(xlabel=x, ylabel="edit step (ms)", title=f"{sweep} sweep")
        ax.grid(True, which="both", alpha=0.3)
    save(fig, "scaling.png")
    fig, ax = plt.subplots(figsize=(5, 3.6))
    for device in sorted({r["device"] for r in result["batched"]}):
        rows = [r for r in result["batched"] if r["device"] == device and "scenes_per_s" in r]
        ax.loglog([r["batch"] for r in rows], [r["scenes_per_s"] for r in rows], "o-", label=device)
    ax.set(xlabel="batch (perturbed scenes)", ylabel="scenes / s")
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    save(fig, "batched.png")
    fig, ax = plt.subplots(figsize=(7, 3.6))
    names = [n for n, row in result["scenes"].items() if "step_ms_median" in row]
    ax.bar(names, [result["scenes"][n]["step_ms_median"] for n in names])
    ax.set_yscale("log")
    ax.set_ylabel("edit step (ms)")
    ax.tick_params(axis="x", rotation=30)
    save(fig, "scenes.png")
    return written


if __name__ == "__main__":  # the batched benchmark's child process
    import json
    import sys

    if sys.argv[1:2] == ["--batched-child"]:
        torch.set_num_threads(1)
        print(json.dumps(_batched_run(int(sys.argv[2]), sys.argv[3])))
