"""Call any function of a module with its parameters swapped (``torch.func.functional_call``
only calls ``forward``); used where results are evaluated lazily after a functional call
(trajectories) or where a Jacobian is taken of something other than ``forward``."""
from __future__ import annotations

from typing import Any, Callable

import torch
from torch import Tensor, nn


class _Call(nn.Module):
    def __init__(self, module: nn.Module, fn: Callable[..., Any]) -> None:
        super().__init__()
        self.module = module
        self.fn = fn

    def forward(self, *args):
        return self.fn(*args)


def call_with(module: nn.Module, tensors: dict[str, Tensor], fn: Callable[..., Any], *args):
    """``fn(*args)`` while ``module``'s parameters/buffers named in ``tensors`` are replaced.
    A replacement that is the tensor already in place is not swapped (a trajectory's tensors are
    mostly the scene's own: 28 of the juggling scene's 105 differ, and each swap in and out costs
    ~10 us)."""
    now = current_tensors(module)
    swapped = {f"module.{k}": v for k, v in tensors.items() if now.get(k) is not v}
    if not swapped:
        return fn(*args)
    return torch.func.functional_call(_Call(module, fn), swapped, args, strict=False, tie_weights=False)


def current_tensors(module: nn.Module) -> dict[str, Tensor]:
    """The module's parameters and buffers as they are now (inside a functional call: the swapped ones)."""
    out = dict(module.named_parameters(remove_duplicate=False))
    out.update(dict(module.named_buffers(remove_duplicate=False)))
    return out


def unique_tensors(module: nn.Module) -> dict[str, Tensor]:
    """The module's parameters and buffers, each under one name (a module shared by two owners,
    e.g. a skeleton, once): what a dict of *replacements* for :func:`call_with` must be keyed by.
    Two names of one tensor, each given its own replacement, would be swapped in one after the
    other and restored in the same way, leaving the second replacement in place."""
    out = dict(module.named_parameters())
    out.update(dict(module.named_buffers()))
    return out


def submodule_at(module: nn.Module, path) -> nn.Module:
    """The submodule of ``module`` at ``path`` (its names in order) through the modules' own
    tables: ``get_submodule``'s walk without its checks (~1.3 against ~5.9 us; the closed-form
    pass and ``Scene.control_parameters`` look parameters up many times a step). ``KeyError``
    where there is none."""
    for name in path:
        module = module._modules[name]
        if module is None:
            raise KeyError(name)
    return module


def floats_in_float64(module: nn.Module) -> bool:
    """:func:`stored_in_float64` of :func:`unique_tensors` without their names: a walk over the
    modules' own parameter and buffer tables (a third of the named walks' time on the juggling
    scene, ~90 against ~180 us; an edit step and its display ask three or four times)."""
    stack, seen = [module], set()
    while stack:
        m = stack.pop()
        if id(m) in seen:
            continue
        seen.add(id(m))
        for table in (m._parameters, m._buffers):
            for t in table.values():
                if t is not None and (t.dtype is not torch.float64 or not t.is_cpu) and t.is_floating_point():
                    return False
        stack.extend(c for c in m._modules.values() if c is not None)
    return True


def stored_in_float64(tensors: dict[str, Tensor]) -> bool:
    """Whether every floating tensor of ``tensors`` (:func:`unique_tensors`) is float64 on the CPU."""
    return all(t.dtype == torch.float64 and t.device.type == "cpu" for t in tensors.values() if t.is_floating_point())


def float64_copies(module: nn.Module, tensors: dict[str, Tensor] | None = None) -> dict[str, Tensor] | None:
    """Detached float64 CPU copies of the module's floating parameters and buffers (the others
    detached, on the CPU), or None where every one already is float64 on the CPU: what
    :func:`call_with` evaluates a float32 (or CUDA) module's detached quantities with, at
    float64 precision (event detection, finite-difference accelerations). ``tensors``: the
    module's :func:`unique_tensors`, where the caller has them already."""
    tensors = unique_tensors(module) if tensors is None else tensors
    if stored_in_float64(tensors):
        return None
    return {k: t.detach().to("cpu", torch.float64) if t.is_floating_point() else t.detach().cpu()
            for k, t in tensors.items()}
