"""Ball flight between events: closed-form ballistic (the default) or an ODE with air forces.

Ballistic: ``x(t) = x0 + v0 tau + g tau^2 / 2``. With aerodynamic drag and Magnus lift (a soccer
ball curving; per unit mass, coefficients ``k_d`` in 1/m and ``k_m`` dimensionless)::

    dx/dt = v,    dv/dt = g - k_d |v| v + k_m (w x v)

which has no closed form and is integrated by ``torchdiffeq.odeint`` (dopri5, rtol 1e-10).
With ``k_d = k_m = 0`` both agree to ~1e-10. The ODE path is differentiable by autograd
(``backward``, ``torch.autograd.functional.jacobian``) but not by ``torch.func``: torchdiffeq's
solvers are old-style autograd Functions (DESIGN.md section 2 item 1). The event interface is the
same for both (detect on samples, then the implicit-function Newton step).
"""
from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["AirForces", "ballistic", "ode_flight"]


def ballistic(x0, v0, a, tau):
    """Position and velocity ``tau`` after ``(x0, v0)`` under constant acceleration ``a``:
    ``(x0 + (v0 + a tau / 2) tau, v0 + a tau)``. Plain arithmetic, so the same definition serves
    tensors (differentiable; ``tau`` ``(..., 1)`` against ``(..., 3)`` states) and NumPy arrays."""
    return x0 + (v0 + 0.5 * a * tau) * tau, v0 + a * tau


class AirForces(torch.nn.Module):
    """The ODE right-hand side ``f(t, (x, v))`` for one ball."""

    def __init__(self, gravity: Tensor, drag: Tensor | float, lift: Tensor | float, spin: Tensor) -> None:
        super().__init__()
        self.gravity, self.drag, self.lift, self.spin = gravity, drag, lift, spin

    def forward(self, t: Tensor, state: tuple[Tensor, Tensor]) -> tuple[Tensor, Tensor]:
        x, v = state
        speed = torch.linalg.vector_norm(v, dim=-1, keepdim=True)
        return v, self.gravity - self.drag * speed * v + self.lift * torch.linalg.cross(self.spin.expand_as(v), v, dim=-1)


def ode_flight(forces: AirForces, x0: Tensor, v0: Tensor, t0: Tensor | float, times: Tensor, *,
               rtol: float = 1e-10, atol: float = 1e-12) -> tuple[Tensor, Tensor]:
    """Positions and velocities ``(N, 3)`` at increasing ``times`` ``(N,)`` (all >= ``t0``)."""
    import torchdiffeq  # only the ODE flight needs it (DESIGN.md section 3)

    t0 = torch.as_tensor(t0, dtype=torch.float64).reshape(1)
    times = times.reshape(-1)
    later = (times.detach() > t0.detach()).tolist()
    n_at_start = later.index(True) if True in later else len(later)
    if not all(later[n_at_start:]):
        raise ValueError("ode_flight needs increasing times")
    xs = [x0.expand(n_at_start, 3)]
    vs = [v0.expand(n_at_start, 3)]
    if n_at_start < len(later):
        grid = torch.cat([t0, times[n_at_start:]])
        x, v = torchdiffeq.odeint(forces, (x0, v0), grid, rtol=rtol, atol=atol, method="dopri5")
        xs.append(x[1:])
        vs.append(v[1:])
    return torch.cat(xs), torch.cat(vs)
