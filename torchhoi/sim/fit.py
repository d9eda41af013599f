"""Fit ball flights (initial states and gravity) to observed positions with the simulator itself.

Symbols: flights ``k = 1..K`` with observed centres ``y_k(t_i)`` at times relative to the
flight's first sample; unknowns ``u = (x0_k, v0_k for all k, g)``. Each flight is a ball of one
:class:`~torchhoi.sim.Scene`; the residual ``r(u) = S(t_i; u) - y_k(t_i)`` is evaluated through
``torch.func.functional_call`` (gravity passed in as the scene's buffer) and minimised by
Gauss-Newton with ``J = dr/du`` from ``torch.func.jacrev``: the same differentiable path an edit
uses, so the same fit works with drag (ODE flights) or bounces in the window.
"""
from __future__ import annotations

from typing import NamedTuple, Sequence

import torch
from torch import Tensor

from .bodies import Ball
from .scene import Scene

__all__ = ["FlightFit", "fit_flights", "flight_windows"]


class FlightFit(NamedTuple):
    """``gravity`` ``(3,)``; per flight ``positions`` / ``velocities`` ``(K, 3)`` at its first sample;
    residual ``rms`` and ``max_abs`` ``(K,)`` in metres; the scene the fit used."""

    gravity: Tensor
    positions: Tensor
    velocities: Tensor
    rms: Tensor
    max_abs: Tensor
    scene: Scene


def flight_windows(height: Tensor, valid: Tensor, *, min_apex: float = 1.0, drop: float = 0.3,
                   min_samples: int = 15) -> list[slice]:
    """Sample ranges around each apex of a tracked ball where it is surely in free flight: the
    track is valid and within ``drop`` metres below an apex that is higher than ``min_apex``."""
    h = torch.where(valid, height, torch.full_like(height, float("-inf"))).tolist()
    ok = valid.tolist()
    windows = []
    i = 1
    while i < len(h) - 1:
        if ok[i] and h[i] >= min_apex and h[i] >= h[i - 1] and h[i] > h[i + 1]:
            lo = i
            while lo > 0 and ok[lo - 1] and h[lo - 1] >= h[i] - drop:
                lo -= 1
            hi = i
            while hi < len(h) - 1 and ok[hi + 1] and h[hi + 1] >= h[i] - drop:
                hi += 1
            if hi - lo + 1 >= min_samples:
                windows.append(slice(lo, hi + 1))
            i = hi + 1
        else:
            i += 1
    return windows


def fit_flights(flights: Sequence[tuple[Tensor, Tensor]], *, fit_gravity: bool = True,
                gravity: Tensor | Sequence[float] = (0.0, -9.81, 0.0), iterations: int = 3, radius: float = 0.035) -> FlightFit:
    """Fit every flight ``(times (N,), positions (N, 3))`` (times in seconds, any origin).

    With ``fit_gravity`` one gravity vector shared by all flights is estimated too."""
    if not flights:
        raise ValueError("no flights to fit")
    scene = Scene(gravity=gravity)
    local = []
    for k, (t, y) in enumerate(flights):
        t = torch.as_tensor(t, dtype=torch.float64)
        y = torch.as_tensor(y, dtype=torch.float64)
        if t.shape[0] < 3 or y.shape != (t.shape[0], 3) or not torch.isfinite(y).all():
            raise ValueError(f"flight {k}: need >= 3 finite samples (N, 3) at N times")
        tau = t - t[0]
        # initial guess from the first and last samples (ballistic with the prior gravity)
        g0 = torch.as_tensor(gravity, dtype=torch.float64)
        v0 = (y[-1] - y[0]) / tau[-1] - 0.5 * g0 * tau[-1]
        scene.add_ball(f"f{k}", Ball(y[0], v0, radius=radius))
        local.append((tau, y))
    names = list(scene.balls)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            scene.exclude_pair(a, b)
    end = max(float(tau[-1]) for tau, _ in local)

    def residual(params: dict[str, Tensor]) -> Tensor:
        tensors = dict(params)
        g = tensors.pop("gravity") if "gravity" in tensors else scene.gravity
        traj = torch.func.functional_call(scene, {**tensors, "gravity": g}, (end,))
        return torch.cat([(traj.state(n, tau).position - y).reshape(-1) for n, (tau, y) in zip(names, local)])

    params = {f"balls.{n}.{p}": scene.get_parameter(f"balls.{n}.{p}").detach() for n in names
              for p in ("position", "velocity")}
    if fit_gravity:
        params["gravity"] = scene.gravity.clone()
    for _ in range(iterations):
        r = residual(params)
        J = torch.func.jacrev(residual)(params)
        keys = list(params)
        A = torch.cat([J[k].reshape(r.shape[0], -1) for k in keys], dim=1)
        step = torch.linalg.lstsq(A, -r[:, None]).solution[:, 0]
        offset = 0
        for k in keys:
            n = params[k].numel()
            params[k] = params[k] + step[offset: offset + n].reshape(params[k].shape)
            offset += n
    r = residual(params)
    per_flight = torch.split(r.reshape(-1, 3), [y.shape[0] for _, y in local])
    rms = torch.stack([torch.linalg.vector_norm(e, dim=-1).pow(2).mean().sqrt() for e in per_flight])
    max_abs = torch.stack([torch.linalg.vector_norm(e, dim=-1).max() for e in per_flight])
    g = params.get("gravity", scene.gravity)
    with torch.no_grad():
        for n in names:
            scene.balls[n].position.copy_(params[f"balls.{n}.position"])
            scene.balls[n].velocity.copy_(params[f"balls.{n}.velocity"])
        scene.gravity.copy_(g)
    return FlightFit(g.detach(), torch.stack([params[f"balls.{n}.position"] for n in names]).detach(),
                     torch.stack([params[f"balls.{n}.velocity"] for n in names]).detach(), rms.detach(),
                     max_abs.detach(), scene)
