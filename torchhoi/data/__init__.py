"""Motion-capture clips shipped with torchhoi (see ``ATTRIBUTION.md`` in this folder).

``CLIPS`` maps each shipped file name to the length scale (metres per file unit) to read it with.

>>> import torchhoi
>>> skeleton, clip = torchhoi.read_bvh(path("cmu_02_02_walk.bvh"), scale=CLIPS["cmu_02_02_walk.bvh"])
>>> skeleton.n_joints, clip.n_frames
(31, 299)
"""
from __future__ import annotations

from pathlib import Path

from ..bvh import CENTIMETRE, CMU_UNIT

__all__ = ["CLIPS", "RECORDINGS", "path", "names"]

_HERE = Path(__file__).resolve().parent

#: Shipped clip -> metres per file length unit.
CLIPS = {
    "cmu_02_02_walk.bvh": CMU_UNIT,
    "cmu_10_03_soccer_kick_daz.bvh": CENTIMETRE,
    "cmu_11_01_soccer_kick_daz.bvh": CENTIMETRE,
    "cmu_105_05_mummy_walk_trim.bvh": CMU_UNIT,
    "cmu_105_24_hurt_leg_walk_trim.bvh": CMU_UNIT,
    "cmu_124_01_baseball_pitch.bvh": CMU_UNIT,
    "cmu_124_07_baseball_swing_trim.bvh": CMU_UNIT,
}


#: Shipped marker recordings (Qualisys TSV; read with ``torchhoi.qualisys.read_qualisys_tsv``).
RECORDINGS = ("jugglebot_5_ball_slice.tsv",)


def names() -> list[str]:
    """The shipped BVH clip file names.

    >>> names()[0]
    'cmu_02_02_walk.bvh'
    """
    return sorted(CLIPS)


def path(name: str) -> Path:
    """Path of a shipped clip or recording; ``KeyError`` lists the shipped names when unknown.

    >>> path("cmu_02_02_walk.bvh").name
    'cmu_02_02_walk.bvh'
    """
    if name not in CLIPS and name not in RECORDINGS:
        raise KeyError(f"no shipped file {name!r}; shipped: {', '.join(names() + list(RECORDINGS))}")
    return _HERE / name
