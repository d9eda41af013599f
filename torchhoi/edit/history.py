"""The editor's undo history (a mixin of :class:`~torchhoi.edit.Editor`): every accepted step's
control values with its label, a position in them, undo and redo, and the history as plain data
for session files (:meth:`_History.history_record`, :meth:`_History.restore_history`)."""
from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor

from .report import EditError


@dataclass
class _Record:
    states: list[dict[str, Tensor]] = field(default_factory=list)  # control name -> value
    labels: list[str] = field(default_factory=list)
    position: int = 0


class _History:
    """Undo and redo over the states of the editor's scene (``self.scene``; ``self._history``)."""

    def _snapshot(self) -> dict[str, Tensor]:
        return {n: p.detach().clone() for n, p in self.scene.control_parameters().items()}

    def _apply(self, u: Tensor) -> None:
        self._apply_values(self.scene.unflatten(u))

    def _apply_values(self, values: dict[str, Tensor]) -> None:
        every = self.scene.control_parameters()
        if not every.keys() >= values.keys():  # (a state saved before a group was frozen)
            every = dict(self.scene.named_parameters(remove_duplicate=False))
        with torch.no_grad():
            for name, value in values.items():
                if name in every:  # (a parameter added later, a grasp's hold, keeps its value)
                    every[name].copy_(value)

    def _push(self, u: Tensor | None, label: str) -> None:
        h = self._history
        del h.states[h.position + 1:], h.labels[h.position + 1:]
        if u is not None:
            self._apply(u)
        h.states.append(self._snapshot())
        h.labels.append(label)
        h.position += 1

    @property
    def history(self) -> list[str]:
        """Labels of the states, oldest first; ``history_position`` is the current one."""
        return list(self._history.labels)

    @property
    def history_position(self) -> int:
        return self._history.position

    def history_record(self) -> dict:
        """The history as plain data (a session file's): ``states`` (control name -> value, copies),
        ``labels``, ``position``, and ``u`` now."""
        h = self._history
        return {"states": [{k: v.clone() for k, v in s.items()} for s in h.states], "labels": list(h.labels),
                "position": h.position, "u": self.scene.flatten()}

    def restore_history(self, record: dict) -> None:
        """Take over a :meth:`history_record` (of an editor on a scene with the same controls):
        its states, labels and position, and its ``u`` put into the scene."""
        states, labels, position = list(record["states"]), list(record["labels"]), int(record["position"])
        if len(states) != len(labels) or not 0 <= position < len(states):
            raise EditError(f"a history of {len(states)} states and {len(labels)} labels at position {position} "
                            "is not one")
        u = torch.as_tensor(record["u"], dtype=torch.float64)
        self.scene.unflatten(u)  # the layout must match: raises otherwise, before anything changes
        self._history = _Record([dict(s) for s in states], labels, position)
        self._apply(u)

    def undo(self, steps: int = 1) -> None:
        """Go back ``steps`` accepted steps (``EditError``, nothing changed, if there are fewer)."""
        _check_steps(steps)
        if steps > self._history.position:
            raise EditError(f"cannot undo {steps} steps: only {self._history.position} in the history")
        self._history.position -= steps
        self._apply_values(self._history.states[self._history.position])

    def redo(self, steps: int = 1) -> None:
        """Go forward ``steps`` undone steps (``EditError``, nothing changed, if there are fewer)."""
        _check_steps(steps)
        h = self._history
        if h.position + steps >= len(h.states):
            raise EditError(f"cannot redo {steps} steps: only {len(h.states) - 1 - h.position} undone")
        h.position += steps
        self._apply_values(h.states[h.position])


def _check_steps(steps) -> None:
    """``undo``/``redo`` take a whole number of steps, at least 0."""
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
        raise EditError(f"steps must be a whole number >= 0, got {steps!r}")
