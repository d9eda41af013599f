"""Constraint specs: the plain dicts sessions store (:meth:`~torchhoi.edit.Constraint.spec`) and
the constraints they describe (:func:`from_spec`), by a registry of the constraint types by name
(``_TYPES``: each constraint module registers its own classes), reading the names of versions
before the constraint vocabulary without a warning."""
from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .constraints import Constraint

__all__ = ["from_spec"]

#: constraint classes by name (filled by the modules that define them)
_TYPES: dict[str, type] = {}
#: specs written before the vocabulary (sessions of earlier versions): type and field renames
_LEGACY_TYPES = {"BallState": "BallTarget", "PartState": "PartTarget"}
_LEGACY_FIELDS = {"PartTarget": {"offset": "part_offset"}, "FootPlant": {"offset": "part_offset"},
                  "BallOnPart": {"offset": "separation"}, "Collision": {"event_kind": "kind"}}


def from_spec(spec: dict) -> Constraint:
    """The constraint a :meth:`Constraint.spec` dict describes (also specs of earlier versions,
    whose names it translates without a warning).

    >>> from_spec({"type": "PartState", "name": "p", "character": "c", "joint": "j", "offset": [0, 0, 0.1],
    ...            "time": 0.5, "target": [0, 1, 0]}).part_offset
    [0.0, 0.0, 0.1]
    """
    spec = dict(spec)
    kind = _LEGACY_TYPES.get(spec.get("type"), spec.pop("type", None))
    if kind not in _TYPES:
        raise ValueError(f"unknown constraint type {kind!r}; known: {', '.join(_TYPES)}")
    for old, new in _LEGACY_FIELDS.get(kind, {}).items():
        if old in spec and new not in spec:
            spec[new] = spec.pop(old)
    if kind == "Clearance" and ":" in str(spec.get("other", "")) and not spec.get("character"):
        spec["character"], spec["joint"] = spec.pop("other").split(":", 1)
        spec["other"] = ""
    return _TYPES[kind](**spec)
