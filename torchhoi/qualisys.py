"""Read Qualisys Track Manager TSV exports of 3D marker trajectories (e.g. juggling balls).

Format: ``KEY<TAB>value`` header lines (``NO_OF_FRAMES``, ``NO_OF_MARKERS``, ``FREQUENCY``,
``MARKER_NAMES`` ...), a column header ``Frame Time name X name Y name Z ...``, then one row per
frame. Units are millimetres, Z up; a gap is written as ``0.000 0.000 0.000``. The reader returns
metres in torchhoi's axes (+Y up: ``(x, y, z)_torchhoi = (x, z, -y)_qualisys``, still
right-handed) with gaps as NaN. Malformed input raises ``ValueError`` naming the line.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

__all__ = ["MarkerRecording", "read_qualisys_tsv"]


@dataclass(frozen=True)
class MarkerRecording:
    """``positions`` ``(F, M, 3)`` float64 metres, +Y up, NaN where the marker was not seen;
    ``times`` ``(F,)`` seconds; ``names`` the M marker names (empty for unlabelled ones)."""

    positions: Tensor
    times: Tensor
    names: list[str]
    frequency: float

    def valid(self) -> Tensor:
        """``(F, M)`` bool: marker seen in that frame."""
        return ~torch.isnan(self.positions).any(-1)


def read_qualisys_tsv(path: str | os.PathLike) -> MarkerRecording:
    """Load a QTM 3D TSV export (see the module docstring)."""
    path = Path(path)
    lines = path.read_text(encoding="utf-8", errors="strict").replace("\r\n", "\n").split("\n")
    header: dict[str, list[str]] = {}
    row = 0
    while row < len(lines) and lines[row] and not lines[row].startswith("Frame\t"):
        key, *values = lines[row].split("\t")
        header[key] = values
        row += 1
    if row >= len(lines) or not lines[row].startswith("Frame\t"):
        raise ValueError(f"{path}: no 'Frame<TAB>Time<TAB>...' column header found")
    try:
        n_markers = int(header["NO_OF_MARKERS"][0])
        frequency = float(header["FREQUENCY"][0])
        n_frames = int(header["NO_OF_FRAMES"][0])
    except (KeyError, IndexError, ValueError) as exc:
        raise ValueError(f"{path}: header needs NO_OF_MARKERS, FREQUENCY and NO_OF_FRAMES ({exc})") from None
    names = (header.get("MARKER_NAMES", []) + [""] * n_markers)[:n_markers]
    expected = 2 + 3 * n_markers
    values = []
    for k, line in enumerate(lines[row + 1:], start=row + 2):
        if not line.strip():
            continue
        fields = line.split("\t")
        if len(fields) != expected:
            raise ValueError(f"{path}:{k}: expected {expected} tab-separated values, found {len(fields)}")
        try:
            values.append([float(f) for f in fields])
        except ValueError:
            raise ValueError(f"{path}:{k}: non-numeric value in a data row") from None
    if len(values) != n_frames:
        raise ValueError(f"{path}: header says {n_frames} frames, found {len(values)} rows")
    data = np.array(values, dtype=np.float64).reshape(n_frames, expected)
    xyz = data[:, 2:].reshape(n_frames, n_markers, 3) / 1000.0
    xyz[np.all(data[:, 2:].reshape(n_frames, n_markers, 3) == 0.0, axis=-1)] = np.nan
    y_up = np.stack([xyz[..., 0], xyz[..., 2], -xyz[..., 1]], axis=-1)
    return MarkerRecording(torch.from_numpy(y_up), torch.from_numpy(data[:, 1].copy()), list(names), frequency)
