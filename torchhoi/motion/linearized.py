"""Body-part states as their first-order expansion in the motion's parameters, for Jacobians
with many rows (the editor's ``jacrev`` rows through the replay).

Reverse mode through the chain kinematics (:func:`~torchhoi.motion.chains.part_states`) costs
one backward of the whole kernel per row: on the juggling cascade the kinematics were about half
the replay's graph and half its ``jacrev``. Within :func:`linearized_kinematics`, a part state
with a graph is instead

    s(theta) = s(theta*) + (ds/dtheta)(theta*) (theta - theta*),       theta* = theta detached

with the value ``s(theta*)`` and the Jacobian ``ds/dtheta`` from the kinematic jets
(:func:`~torchhoi.motion.jets.point_jets`: closed-form chain columns, tested against
``torch.func`` on the plain kinematics), evaluated without a graph; a rotation moves by its
rotation vector, ``R(theta) = R* + [dtheta]_x R*``. Its value is exactly the state and its first
derivative exactly the kinematics' (to the jets' roundoff), and the graph holds one product
instead of the kernel. Its second derivative is zero, so it is taken only where no second
derivative can be asked: inside exactly one ``torch.func`` reverse transform (``jacrev``,
``vjp``, ``grad``) entered with gradients off outside it, with nothing batched (no ``vmap``), on
the CPU, at times that are constants, differentiating only the motion's own parameters. Anywhere
else the plain kinematics run, as outside the block.
"""
from __future__ import annotations

import contextlib
import contextvars
from typing import Iterator, Sequence

import torch
from torch import Tensor

from .._functional import call_with, current_tensors
from ..rotations import skew
from .body_part import BodyPart
from .chains import _point_states
from .jets import point_jet_columns

__all__ = ["linearized_kinematics", "point_states"]

_ON = contextvars.ContextVar("torchhoi_linearized_kinematics", default=False)
_functorch = torch._C._functorch


@contextlib.contextmanager
def linearized_kinematics() -> Iterator[None]:
    """Within the block, body-part states with a graph are their first-order expansion by the
    kinematic jets wherever that is exact to first order (module docstring); elsewhere, and
    outside the block, the plain chain kinematics."""
    token = _ON.set(True)
    try:
        yield
    finally:
        _ON.reset(token)


def point_states(points: Sequence[BodyPart], times: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Positions ``(T, P, 3)``, rotations ``(T, P, 3, 3)``, velocities and angular velocities of
    ``points`` (all on one motion) at ``times`` ``(T,)``, with gradients where they are on: the
    first-order expansion within :func:`linearized_kinematics` where it applies, else the plain
    chain kinematics (:func:`~torchhoi.motion.chains._point_states`)."""
    if _ON.get() and torch.is_grad_enabled():
        found = _expanded(points, times)
        if found is not None:
            return found
    return _point_states(points, times)


def _single_reverse_level() -> bool:
    """Whether exactly one ``torch.func`` transform is active, a reverse one, entered with
    gradients off (so that nothing outside it can differentiate its derivatives)."""
    try:  # (torch's functorch internals: where another torch lacks them, the plain kinematics)
        stack = _functorch.get_interpreter_stack()
        if not stack or len(stack) != 1:
            return False
        from torch._functorch.pyfunctorch import TransformType, retrieve_current_functorch_interpreter
        interpreter = retrieve_current_functorch_interpreter()
        return interpreter.key() == TransformType.Grad and not interpreter.prev_grad_mode()
    except (AttributeError, ImportError):  # pragma: no cover - (another torch)
        return False


def _expanded(points: Sequence[BodyPart], times: Tensor):
    """:func:`point_states` by the jets' expansion, or None where it does not apply."""
    wrapped = _functorch.is_functorch_wrapped_tensor
    if times.requires_grad or times.device.type != "cpu" or not _single_reverse_level():
        return None
    # (inside the transform, a wrapped tensor requires grad where the transform differentiates
    # it; a plain one that requires grad is a constant there: gradients are off outside it)
    if any(p.offset.requires_grad and wrapped(p.offset) or p.rotation.requires_grad and wrapped(p.rotation)
           for p in points):
        return None  # (a point's own placement differentiated: the jets hold the motion's parameters only)
    motion = points[0].motion
    tensors = current_tensors(motion)
    parameters = dict(motion.named_parameters(remove_duplicate=False))
    varied = {n: t for n, t in tensors.items() if wrapped(t) and t.requires_grad}
    if not varied or any(n not in parameters for n in varied):
        return None  # nothing differentiated (the plain kinematics are no dearer), or a buffer
    if len({id(t) for t in varied.values()}) != len(varied):
        return None  # (one tensor under two names: its columns would be counted twice)
    plain = {n: _functorch.get_unwrapped(t) if wrapped(t) else t for n, t in tensors.items()}
    columns, offset = {}, 0
    for name, t in varied.items():
        columns[name] = slice(offset, offset + t.numel())
        offset += t.numel()
    T, P = times.shape[0], len(points)
    at = _functorch.get_unwrapped(times) if wrapped(times) else times

    def jets():  # (every tensor made in here is plain: made outside the transforms)
        which = torch.arange(P).repeat(T)  # request n = (time n // P, point n % P)
        states, parts = point_jet_columns(points, which, at.repeat_interleave(P), columns, prefix="",
                                          accelerations=False)
        # the Jacobian on the columns it touches (a B-spline's support: a few hundred of the
        # motion's controls), dense: its product's backward is then one matrix product for all
        # of jacrev's rows (a product over the sparse parts had a backward that copied its
        # values once per row: 45 ms on the juggling scene's 59 rows)
        if not parts:  # (no differentiated column reaches these points' chains)
            return states, torch.zeros(T * P * 12, 0, dtype=states[0].dtype), torch.zeros(0, dtype=torch.long)
        index = torch.cat([part.index for part in parts], 1)
        used, slot = torch.unique(index, return_inverse=True)
        J = torch.zeros(T * P, 12, used.shape[0], dtype=states[0].dtype)
        J.scatter_add_(2, slot[:, None, :].expand(-1, 12, -1), torch.cat([part.values for part in parts], 2))
        return states, J.reshape(T * P * 12, -1), used

    with torch.no_grad(), _outside_transforms():
        (x, R, v, w), J, used = call_with(motion, plain, jets)
    # theta - theta*: zero, with the identity as derivative (the transform's own columns)
    delta = torch.cat([(t - t.detach()).reshape(-1) for t in varied.values()]).to(x.dtype)
    moved = J @ delta[used]  # (T P 12,)
    dx, dtheta, dv, dw = moved.reshape(T, P, 4, 3).unbind(2)
    R = R.reshape(T, P, 3, 3)
    return x.reshape(T, P, 3) + dx, R + skew(dtheta) @ R, v.reshape(T, P, 3) + dv, w.reshape(T, P, 3) + dw


def _outside_transforms():
    """A block in which ops on plain tensors skip the active transforms' dispatch (~25% of the
    jets' cost inside ``jacrev``); a no-op where torch does not offer it."""
    try:
        from torch._functorch.pyfunctorch import temporarily_clear_interpreter_stack
    except ImportError:  # pragma: no cover - (another torch)
        return contextlib.nullcontext()
    return temporarily_clear_interpreter_stack()
