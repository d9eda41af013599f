"""The shipped pose prior against the spline, side by side (``tools/bench.py prior``).

* ``train_s``, ``heldout_recon_mm``, ``train_recon_mm``: the shipped checkpoint's training report
  (``python tools/train_prior.py`` measures them anew);
* ``step_ms_spline``, ``step_ms_prior``: the editor's step on the soccer scene as built, dragging
  the player's right foot at t = 1 s up by 1 mm a step (a ``PartTarget``), the spline scene and the
  same scene through the prior (:func:`torchhoi.scenes.through_prior.through_prior`) in
  alternating rounds;
* ``sessions``: per scripted session (juggling, soccer, baseball), four runs of its script:
  ``*_spline`` on the scene as built; ``*_prior`` through the prior
  (:func:`~torchhoi.scenes.through_prior.through_prior`: the latent codes and, at 10x the cost,
  the spline are the controls) with :func:`torchhoi.edit.stay_natural` (every joint's angle,
  speed and acceleration held within the data's ranges as inequalities of the edit): the route
  this library offers for edits that stay human; ``*_prior_unguarded``: through the prior alone;
  ``*_natural``: the spline scene with ``stay_natural``. Per run: ``max_joint_change_deg_*`` (the
  largest rotation, over joints and frames at 120 fps, between a joint's rotation relative to its
  parent before and after the session), ``naturalness_*`` (:attr:`torchhoi.motion.Naturalness.score`,
  the worst character), ``prior_nll_ratio_*``, ``session_s_*``, ``status_*`` (``"ok"`` or the
  error that stopped the session) and ``max_residual_*`` (``max_residual``: the prior run's
  largest constraint residual); ``data_range`` (:data:`torchhoi.motion.DATA_RANGE`) and
  ``naturalness_input``.
"""
from __future__ import annotations

import copy
import statistics
import time

import torch

from torchhoi.edit import Editor, PartTarget, stay_natural
from torchhoi.motion import DATA_RANGE, BodyPart, load_prior, max_joint_change_deg, naturalness
from torchhoi.scenes import SCENES
from torchhoi.scenes.through_prior import through_prior

D = torch.float64
SESSIONS = ("juggling", "soccer", "baseball")


def _session(name: str, prior, with_prior: bool, natural: bool = False) -> dict:
    entry = SCENES[name]
    scene = entry.build()
    if with_prior:
        through_prior(scene, prior)
    inputs = {c: copy.deepcopy(m) for c, m in scene.characters.items()}
    editor = Editor(scene, entry.horizon)
    if natural:
        stay_natural(editor)
    began = time.perf_counter()
    status = "ok"
    try:
        entry.script(editor)
    except Exception as exc:  # a session that cannot finish is a measured outcome here
        status = f"{type(exc).__name__}: {str(exc)[:160]}"
    seconds = time.perf_counter() - began
    residuals = editor.residuals()
    scores = {c: naturalness(m, prior=prior) for c, m in scene.characters.items()}
    return {"status": status, "seconds": seconds,
            "max_residual": max((abs(float(v)) for v in residuals.values()), default=0.0),
            "max_joint_change_deg": max(max_joint_change_deg(inputs[c], m) for c, m in scene.characters.items()),
            "naturalness": max(s.score for s in scores.values()),
            "naturalness_input": max(naturalness(m).score for m in inputs.values()),
            "prior_nll_ratio": max(s.prior_nll_ratio for s in scores.values())}


def _drag_editors(prior):
    editors = []
    for with_prior in (False, True):
        scene = SCENES["soccer"].build()
        if with_prior:
            through_prior(scene, prior)
        editor = Editor(scene, SCENES["soccer"].horizon)
        with torch.no_grad():
            x = BodyPart.on(scene.characters["player"], "RightFoot").state(torch.tensor(1.0, dtype=D)).position
        editor.add(PartTarget("drag", character="player", joint="RightFoot", time=1.0, target=x.tolist()))
        editors.append((editor, x))
    return editors


def bench_prior(rounds: int = 5, sessions=SESSIONS) -> dict:
    """The figures of the module docstring."""
    prior = load_prior()
    report = prior.report
    out = {"train_s": report["train_s"], "heldout_recon_mm": report["heldout_recon_mm"],
           "train_recon_mm": report["train_recon_mm"], "latent": report["latent"]}
    (spline, x_s), (latent, x_p) = _drag_editors(prior)
    times = {"spline": [], "prior": []}
    for k in range(rounds + 1):
        step = torch.tensor([0.0, 1e-3 * (k + 1), 0.0], dtype=D)
        for label, editor, x in (("spline", spline, x_s), ("prior", latent, x_p)):
            began = time.perf_counter()
            editor.step({"drag": (x + step).tolist()})
            if k:  # the first round warms caches
                times[label].append((time.perf_counter() - began) * 1000)
    out["step_ms_spline"] = statistics.median(times["spline"])
    out["step_ms_prior"] = statistics.median(times["prior"])
    out["step_ratio"] = out["step_ms_prior"] / out["step_ms_spline"]
    out["sessions"] = {}
    for name in sessions:
        runs = {"spline": _session(name, prior, False), "prior": _session(name, prior, True, True),
                "prior_unguarded": _session(name, prior, True), "natural": _session(name, prior, False, True)}
        entry = {"data_range": DATA_RANGE, "naturalness_input": runs["spline"]["naturalness_input"],
                 "max_residual": runs["prior"]["max_residual"]}
        for label, r in runs.items():
            entry.update({f"max_joint_change_deg_{label}": r["max_joint_change_deg"],
                          f"naturalness_{label}": r["naturalness"], f"prior_nll_ratio_{label}": r["prior_nll_ratio"],
                          f"max_residual_{label}": r["max_residual"], f"session_s_{label}": r["seconds"],
                          f"status_{label}": r["status"]})
        out["sessions"][name] = entry
    return out
