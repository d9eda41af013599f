"""Ball flight between events: closed-form ballistic (the default) or an ODE with air forces.

Ballistic: ``x(t) = x0 + v0 tau + g tau^2 / 2``. With aerodynamic drag and Magnus lift (a soccer
ball curving; per unit mass, coefficients ``k_d`` in 1/m and ``k_m`` dimensionless)::

    dx/dt = v,    dv/dt = g - k_d |v| v + k_m (w x v)

which has no closed form and is integrated by ``torchdiffeq.odeint`` (dopri5, rtol 1e-10).
With ``k_d = k_m = 0`` both agree to ~1e-10. The ODE path is differentiable by autograd
(``backward``, ``torch.autograd.functional.jacobian``) but not by ``torch.func``: torchdiffeq's
solvers are old-style autograd Functions (DESIGN.md section 2 item 1). A flight meeting planes
only is integrated once, to its first contact, by :func:`ode_event` (``torchdiffeq.odeint_event``
with the planes' gap functions as the event function); flights that moving parts or other balls
may meet are sampled on the detection grid. Either way the event time's gradient is the
implicit-function Newton step of the replay.
"""
from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["AirForces", "ballistic", "ode_event", "ode_flight"]


def ballistic(x0, v0, a, tau):
    """Position and velocity ``tau`` after ``(x0, v0)`` under constant acceleration ``a``:
    ``(x0 + (v0 + a tau / 2) tau, v0 + a tau)``. Plain arithmetic, so the same definition serves
    tensors (differentiable; ``tau`` ``(..., 1)`` against ``(..., 3)`` states) and NumPy arrays."""
    return x0 + (v0 + 0.5 * a * tau) * tau, v0 + a * tau


class AirForces(torch.nn.Module):
    """The ODE right-hand side ``f(t, y)`` for one ball on the flat state ``y = (x, v)`` ``(6,)``
    (a flat tensor: torchdiffeq's tuple states cost a wrapper per evaluation)."""

    def __init__(self, gravity: Tensor, drag: Tensor | float, lift: Tensor | float, spin: Tensor) -> None:
        super().__init__()
        self.gravity, self.drag, self.lift, self.spin = gravity, drag, lift, spin

    def acceleration(self, v: Tensor) -> Tensor:
        """``g - k_d |v| v + k_m (w x v)`` for velocities ``v`` ``(..., 3)``."""
        speed = torch.linalg.vector_norm(v, dim=-1, keepdim=True)
        return self.gravity - self.drag * speed * v + self.lift * torch.linalg.cross(self.spin.expand_as(v), v, dim=-1)

    def forward(self, t: Tensor, y: Tensor) -> Tensor:
        v = y[..., 3:]
        return torch.cat([v, self.acceleration(v)], dim=-1)


def ode_flight(forces: AirForces, x0: Tensor, v0: Tensor, t0: Tensor | float, times: Tensor, *,
               rtol: float = 1e-10, atol: float = 1e-12) -> tuple[Tensor, Tensor]:
    """Positions and velocities ``(N, 3)`` at increasing ``times`` ``(N,)`` (all >= ``t0``)."""
    import torchdiffeq  # only the ODE flight needs it (DESIGN.md section 3)

    t0 = torch.as_tensor(t0, dtype=x0.dtype, device=x0.device).reshape(1)
    times = times.reshape(-1).to(x0.dtype)
    if x0.dtype != torch.float64:  # tolerances float32 can meet (else dopri5 steps to its floor)
        rtol, atol = max(rtol, 1e-6), max(atol, 1e-7)
    later = (times.detach() > t0.detach()).tolist()
    n_at_start = later.index(True) if True in later else len(later)
    if not all(later[n_at_start:]):
        raise ValueError("ode_flight needs increasing times")
    xs = [x0.expand(n_at_start, 3)]
    vs = [v0.expand(n_at_start, 3)]
    if n_at_start < len(later):
        grid = torch.cat([t0, times[n_at_start:]])
        y = torchdiffeq.odeint(forces, torch.cat([x0, v0]), grid, rtol=rtol, atol=atol, method="dopri5")
        xs.append(y[1:, :3])
        vs.append(y[1:, 3:])
    return torch.cat(xs), torch.cat(vs)


def ode_event(forces: AirForces, x0: Tensor, v0: Tensor, t0: float, t_stop: float, gaps, *,
              shift: float = 1e-9, rtol: float = 1e-10, atol: float = 1e-12):
    """The flight from ``(t0, x0, v0)`` (detached) until the first of the gap functions ``gaps``
    (``[g(x) -> scalar tensor]``, positive apart: the interactions' own, e.g.
    :func:`~torchhoi.sim.contact.plane_gap`) reaches ``-shift`` or ``t_stop`` comes, by
    :func:`torchdiffeq.odeint_event`. Returns ``(t, x, v, k)``: the time, the state there and the
    index of the gap that met (``None``: ``t_stop``). ``shift`` keeps a gap that starts at its
    root (a bounce just left it) positive; the caller's Newton step on the gap takes the time
    back to the root itself (``shift / |g_dot|``, ~1e-9 s, one step)."""
    import torchdiffeq

    def event(t: Tensor, y: Tensor) -> Tensor:
        x = y[:3]
        return torch.stack([g(x) + shift for g in gaps] + [t_stop - t])

    with torch.no_grad():
        start = torch.tensor(float(t0), dtype=torch.float64)
        t, y = torchdiffeq.odeint_event(forces, torch.cat([x0, v0]).detach(), start, event_fn=event,
                                        rtol=rtol, atol=atol, method="dopri5")
        end = y[-1]
        values = event(t, end)
    k = int(torch.argmin(values))
    return float(t), end[:3], end[3:], (k if k < len(gaps) else None)
