"""Read and write Biovision Hierarchy (BVH) motion files.

A BVH file has a ``HIERARCHY`` (joints with ``OFFSET``, ``CHANNELS`` and ``End Site`` blocks) and
a ``MOTION`` section (``Frames:``, ``Frame Time:``, then one row of channel values per frame).
Each joint's rotation channels are composed in the order its own ``CHANNELS`` line lists them
(intrinsic; see :mod:`torchhoi.skeleton`), so MotionBuilder-style (ZYX everywhere) and DAZ-style
(ZXY joints under a ZYX root) files both read correctly; non-root joints may have position
channels too.

Inside the library, angles are radians and lengths are file units times ``scale``
(:data:`CMU_UNIT` for the CMU/cgspeed MotionBuilder files, :data:`CENTIMETRE` for the DAZ ones).
Text quirks that real files have are accepted: CRLF/LF/CR line endings mixed in one file, tabs,
numbers such as ``.0083333``, ``-1.5e-14`` and ``-0.0``, trailing spaces, blank lines. Anything
malformed raises :class:`BVHError` (a ``ValueError``) naming the line and what was expected: the
``Frames:`` count is checked against the rows present (a hierarchy without channels holds at most
one frame), the frame time must lie in 1e-6..3600 s, and values or offsets that overflow once
multiplied by ``scale`` are refused with their line. Setup is linear in the number of joints.
"""
from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from .bvh_writer import format_bvh, write_bvh
from .skeleton import CHANNEL_NAMES, Skeleton
from .units import CENTIMETRE, CMU_UNIT, INCH, UnitsWarning, check_height

__all__ = ["BVHError", "Clip", "CMU_UNIT", "CENTIMETRE", "INCH", "UnitsWarning", "read_bvh", "parse_bvh",
           "write_bvh", "format_bvh"]

# Characters a motion value may contain; rejects what Python's float() would also accept
# ("1_000", "nan", "inf", "infinity") but no BVH writer produces.
_NOT_NUMERIC = re.compile(r"[^0-9eE+\-.\s]")
#: the frame times (s) a clip may have: 1 MHz to one frame an hour (beyond: a corrupt header)
_FRAME_TIME = (1e-6, 3600.0)
_CHANNEL_LOOKUP = {c.lower(): c for c in CHANNEL_NAMES}
# A channel whose range over frames 1.. stays below these (file units) is locked by default.
_CONSTANT_DEGREES = 1e-4
_CONSTANT_LENGTH = 1e-6


class BVHError(ValueError):
    """A malformed BVH file. ``line`` is the 1-based line number (``None`` if not applicable)."""

    def __init__(self, message: str, line: int | None = None, source: str | None = None) -> None:
        self.line = line
        self.source = source
        self.reason = message
        where = source or "<bvh>"
        super().__init__(f"{where}:{line}: {message}" if line is not None else f"{where}: {message}")


@dataclass(frozen=True)
class Clip:
    """Motion samples for a :class:`~torchhoi.skeleton.Skeleton`.

    Attributes:
        dofs: ``(F, n_dofs)`` DOF vectors (radians, scaled lengths), one per frame.
        frame_time: seconds between frames, as the file states it.
    """

    dofs: Tensor
    frame_time: float
    #: frame 0 is a converter's synthetic rest pose, not motion (the rule: :func:`read_bvh`)
    synthetic_first_frame: bool = False

    @property
    def n_frames(self) -> int:
        """The number of frames ``F``."""
        return int(self.dofs.shape[0])

    @property
    def fps(self) -> float:
        """Frames per second, ``1 / frame_time``."""
        return 1.0 / self.frame_time

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return max(self.n_frames - 1, 0) * self.frame_time

    @property
    def times(self) -> Tensor:
        """``(F,)`` sample times in seconds, starting at 0."""
        return torch.arange(self.n_frames, dtype=self.dofs.dtype, device=self.dofs.device) * self.frame_time

    def trimmed(self, start: int = 0, stop: int | None = None) -> "Clip":
        """The frames ``start:stop`` as a new clip."""
        return Clip(self.dofs[start:stop], self.frame_time, self.synthetic_first_frame and start == 0)


# ---------------------------------------------------------------------------------- reading
class _Tokens:
    """Whitespace tokens of the hierarchy with their 1-based line numbers."""

    def __init__(self, lines: list[str], source: str) -> None:
        self.lines = lines
        self.source = source
        self.line = 0  # index of the next line to tokenize
        self.pending: list[str] = []
        self.pending_line = 0

    def _fill(self) -> bool:
        while not self.pending:
            if self.line >= len(self.lines):
                return False
            self.pending = self.lines[self.line].split()
            if self.pending and self.pending[0].startswith("#"):  # a comment line (torchhoi's header notes)
                self.pending = []
            self.pending_line = self.line + 1
            self.line += 1
        return True

    def error(self, message: str, line: int | None = None) -> BVHError:
        return BVHError(message, self.pending_line if line is None else line, self.source)

    def peek(self, expected: str) -> str:
        if not self._fill():
            raise BVHError(f"unexpected end of file; expected {expected}", len(self.lines), self.source)
        return self.pending[0]

    def next(self, expected: str) -> str:
        tok = self.peek(expected)
        self.pending.pop(0)
        return tok

    def expect(self, keyword: str) -> None:
        tok = self.next(repr(keyword))
        if tok.upper() != keyword.upper():
            raise self.error(f"expected {keyword!r}, found {tok!r}")

    def rest_of_line(self) -> list[str]:
        rest, self.pending = self.pending, []
        return rest

    def number(self, what: str) -> float:
        tok = self.next(what)
        return _parse_number(tok, what, self.pending_line, self.source)

    def integer(self, what: str) -> int:
        tok = self.next(what)
        try:
            value = int(tok)
        except ValueError:
            raise self.error(f"expected {what} (an integer), found {tok!r}") from None
        return value


def _parse_number(tok: str, what: str, line: int, source: str) -> float:
    if _NOT_NUMERIC.search(tok):
        raise BVHError(f"expected {what} (a number), found {tok!r}", line, source)
    try:
        value = float(tok)
    except ValueError:
        raise BVHError(f"expected {what} (a number), found {tok!r}", line, source) from None
    if not math.isfinite(value):
        raise BVHError(f"{what} {tok!r} is out of range", line, source)
    return value


def _split_lines(text: str) -> list[str]:
    return text.replace("\r\n", "\n").replace("\r", "\n").split("\n")


def parse_bvh(text: str, *, scale: float | None = None, drop_first_frame: bool | str = False,
              source: str = "<string>") -> tuple[Skeleton, Clip]:
    """Parse BVH text; see :func:`read_bvh`. ``source`` names the text in error messages."""
    check_units = scale is not None
    scale = 1.0 if scale is None else scale
    if not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a positive finite number, got {scale!r}")
    lines = _split_lines(text.removeprefix("\ufeff"))
    tokens = _Tokens(lines, source)
    if not tokens._fill():
        raise BVHError("empty file; expected 'HIERARCHY'", 1, source)
    tokens.expect("HIERARCHY")

    names: list[str] = []
    parents: list[int] = []
    offsets: list[tuple[float, float, float]] = []
    channels: list[tuple[str, ...]] = []
    site_parents: list[int] = []
    site_offsets: list[tuple[float, float, float]] = []
    name_lines: dict[str, int] = {}

    last_offset_line = [0]
    offset_lines: list[int] = []  # the line of each joint's and each end site's OFFSET
    site_lines: list[int] = []

    def offset() -> tuple[float, float, float]:
        tokens.expect("OFFSET")
        last_offset_line[0] = tokens.pending_line  # (the line of its values)
        return (tokens.number("OFFSET x"), tokens.number("OFFSET y"), tokens.number("OFFSET z"))

    def open_joint(keyword: str, parent: int) -> int:
        line = tokens.pending_line
        rest = tokens.rest_of_line()
        opens_here = bool(rest) and rest[-1] == "{"
        if opens_here:
            rest = rest[:-1]
        if not rest:
            raise BVHError(f"expected a joint name after {keyword}", line, source)
        name = " ".join(rest)
        if name in name_lines:
            raise BVHError(f"joint name {name!r} already used on line {name_lines[name]}", line, source)
        name_lines[name] = line
        if not opens_here:
            tokens.expect("{")
        off = offset()
        ch: tuple[str, ...] = ()
        if tokens.peek("CHANNELS, JOINT, End Site or '}'").upper() == "CHANNELS":
            tokens.next("CHANNELS")
            count = tokens.integer("the number of channels")
            if not 0 <= count <= 6:
                raise tokens.error(f"expected 0 to 6 channels, found {count}")
            found = []
            for k in range(count):
                tok = tokens.next(f"channel {k + 1} of {count}")
                canonical = _CHANNEL_LOOKUP.get(tok.lower())
                if canonical is None:
                    raise tokens.error(f"unknown channel {tok!r} (channel {k + 1} of {count}); "
                                       f"expected one of {', '.join(CHANNEL_NAMES)}")
                if canonical in found and canonical.endswith("position"):
                    raise tokens.error(f"channel {canonical} listed twice")
                found.append(canonical)
            ch = tuple(found)
        names.append(name)
        parents.append(parent)
        offsets.append(off)
        offset_lines.append(last_offset_line[0])
        channels.append(ch)
        return len(names) - 1

    # Iterative descent (an explicit stack), so deeply nested input cannot overflow Python's stack.
    stack: list[int] = []
    while True:
        if not stack:
            tok = tokens.next("'ROOT' or 'MOTION'")
            key = tok.upper()
            if key == "ROOT":
                stack.append(open_joint("ROOT", -1))
            elif key == "MOTION" and names:
                break
            else:
                expected = "'ROOT' or 'MOTION'" if names else "'ROOT'"
                raise tokens.error(f"expected {expected}, found {tok!r}")
            continue
        tok = tokens.next("JOINT, End Site or '}'")
        key = tok.upper()
        if key == "JOINT":
            stack.append(open_joint("JOINT", stack[-1]))
        elif key == "END":
            tokens.expect("Site")
            tokens.expect("{")
            site_offsets.append(offset())
            site_lines.append(last_offset_line[0])
            site_parents.append(stack[-1])
            tokens.expect("}")
        elif tok == "}":
            stack.pop()
        elif key in ("MOTION", "ROOT"):
            name = names[stack[-1]]
            raise tokens.error(f"unbalanced braces: joint {name!r} (line {name_lines[name]}) is not closed "
                               f"before {tok!r}; expected '}}'")
        else:
            raise tokens.error(f"expected JOINT, End Site or '}}' inside joint {names[stack[-1]]!r}, found {tok!r}")

    # MOTION header. "Frames:" / "Frame Time:" may be written with or without space before the value.
    tok = tokens.next("'Frames:'")
    if tok.lower() == "frames:":
        n_frames = tokens.integer("the frame count after 'Frames:'")
    elif tok.lower().startswith("frames:"):
        try:
            n_frames = int(tok[7:])
        except ValueError:
            raise tokens.error(f"expected the frame count after 'Frames:', found {tok[7:]!r}") from None
    else:
        raise tokens.error(f"expected 'Frames:', found {tok!r}")
    if n_frames < 0:
        raise tokens.error(f"the frame count must not be negative, found {n_frames}")
    frames_line = tokens.pending_line
    if n_frames > 1 and not any(channels):
        raise BVHError(f"'Frames: {n_frames}' but the hierarchy has no channels: its motion rows are empty, so "
                       "it holds at most one (static) frame", frames_line, source)
    tok = tokens.next("'Frame Time:'")
    if tok.lower() != "frame":
        raise tokens.error(f"expected 'Frame Time:', found {tok!r}")
    tok = tokens.next("'Time:'")
    if tok.lower() == "time:":
        frame_time = tokens.number("the frame time")
    elif tok.lower().startswith("time:"):
        frame_time = _parse_number(tok[5:], "the frame time", tokens.pending_line, source)
    else:
        raise tokens.error(f"expected 'Frame Time:', found 'Frame {tok}'")
    if not _FRAME_TIME[0] <= frame_time <= _FRAME_TIME[1]:
        raise tokens.error(f"the frame time must be between {_FRAME_TIME[0]:g} and {_FRAME_TIME[1]:g} s, "
                           f"found {frame_time!r}")
    if tokens.pending:
        raise tokens.error(f"unexpected {tokens.pending[0]!r} after the frame time; motion rows start on the next line")

    n_channels = sum(len(c) for c in channels)
    values, row_lines = [], []
    for index in range(tokens.line, len(lines)):
        row = lines[index].split()
        if not row:
            continue
        line = index + 1
        if n_channels == 0:
            raise BVHError("the hierarchy has no channels, so motion rows must be empty", line, source)
        if len(row_lines) == n_frames:
            raise BVHError(f"more motion rows than 'Frames: {n_frames}' announces", line, source)
        if len(row) != n_channels:
            raise BVHError(f"expected {n_channels} values in motion row {len(row_lines) + 1}, found {len(row)}",
                           line, source)
        if _NOT_NUMERIC.search(lines[index]):
            bad = next(t for t in row if _NOT_NUMERIC.search(t))
            raise BVHError(f"expected a number in motion row {len(row_lines) + 1}, found {bad!r}", line, source)
        values.extend(row)
        row_lines.append(line)
    if len(row_lines) < n_frames and n_channels > 0:
        raise BVHError(f"file ends after {len(row_lines)} of the {n_frames} motion rows that 'Frames:' announces",
                       len(lines), source)
    try:
        data = np.array(values, dtype=np.float64).reshape(n_frames, n_channels)
    except ValueError:
        for k, tok in enumerate(values):
            _parse_number(tok, f"a number in motion row {k // max(n_channels, 1) + 1}",
                          row_lines[k // n_channels], source)
        raise  # unreachable: some token failed above
    if not np.isfinite(data).all():
        k = int(np.flatnonzero(~np.isfinite(data.reshape(-1)))[0])
        raise BVHError(f"value {values[k]!r} in motion row {k // n_channels + 1} is out of range",
                       row_lines[k // n_channels], source)

    for what, values_of, line_of in (("offset", offsets, offset_lines), ("end site offset", site_offsets, site_lines)):
        with np.errstate(over="ignore"):
            scaled = np.asarray(values_of, dtype=np.float64).reshape(-1, 3) * scale
        bad = np.flatnonzero(~np.isfinite(scaled).all(1))
        if bad.size:
            raise BVHError(f"{what} {values_of[int(bad[0])]} times scale {scale:g} is out of range",
                           line_of[int(bad[0])], source)
    is_rotation = np.array([c.endswith("rotation") for ch in channels for c in ch], dtype=bool)
    synthetic = _synthetic_first_frame(data, is_rotation)
    skeleton = _build_skeleton(names, parents, offsets, channels, site_parents, site_offsets, data, scale,
                               is_rotation, synthetic)
    dofs = torch.from_numpy(data).clone()
    dofs = torch.where(skeleton.is_rotation_dof, torch.deg2rad(dofs), dofs * scale)
    if not torch.isfinite(dofs).all():
        k = int(torch.nonzero(~torch.isfinite(dofs.reshape(-1)))[0])
        raise BVHError(f"value {values[k]!r} in motion row {k // n_channels + 1} times scale {scale:g} is out of "
                       "range", row_lines[k // n_channels], source)
    if check_units:
        check_height(skeleton, scale, source)
    if drop_first_frame == "auto":
        drop_first_frame = synthetic
    elif not isinstance(drop_first_frame, bool):
        raise ValueError(f"drop_first_frame must be True, False or 'auto', got {drop_first_frame!r}")
    if drop_first_frame:
        return skeleton, Clip(dofs[1:], float(frame_time))
    return skeleton, Clip(dofs, float(frame_time), synthetic)


#: a frame-0 rotation channel within this of 0 degrees counts as a rest-pose zero
_REST_ZERO_DEGREES = 1e-4
#: the share of moving rotation channels that must read 0 in frame 0 for a synthetic rest pose
_REST_ZERO_SHARE = 0.25
def _synthetic_first_frame(data: np.ndarray, is_rotation: np.ndarray) -> bool:
    """Whether frame 0 of the file values ``data (F, C)`` is a converter's synthetic rest pose:
    with at least 3 frames, at least a quarter of the rotation channels that move over frames 1..
    read 0 (within 1e-4 degrees) in frame 0. Converters write exact zeros there (cgspeed's T-pose
    keeps a few tweaked joints: 90% of the moving channels are 0; the DAZ files 53%); a captured
    frame has a moving channel at exactly 0 by chance only (0 of them in every shipped clip's
    frames 1 and 2)."""
    if data.shape[0] < 3 or not is_rotation.any():
        return False
    rotations = data[:, is_rotation]
    moving = np.ptp(rotations[1:], axis=0) > _CONSTANT_DEGREES
    if not moving.any():
        return False
    return float((np.abs(rotations[0, moving]) <= _REST_ZERO_DEGREES).mean()) >= _REST_ZERO_SHARE


def _build_skeleton(names, parents, offsets, channels, site_parents, site_offsets, data: np.ndarray,
                    scale: float, is_rotation: np.ndarray, synthetic: bool) -> Skeleton:
    # Default editable mask: lock channels that never change over the motion's frames (CMU's
    # unrecorded fingers, collars and wrist twists stay constant); a synthetic rest pose in frame 0
    # is left out. The DAZ conversions jitter such channels by ~1e-7 degrees, hence the tolerance.
    motion = data[1:] if synthetic else data
    tolerance = np.where(is_rotation, _CONSTANT_DEGREES, _CONSTANT_LENGTH)
    constant = (np.ptp(motion, axis=0) <= tolerance) if motion.shape[0] >= 2 else \
        np.zeros(data.shape[1], dtype=bool)
    site_names = []
    for p in site_parents:
        base = f"{names[p]}_end"
        site_names.append(base if base not in site_names else f"{base}{site_parents[:len(site_names)].count(p)}")
    return Skeleton(
        names, parents, torch.tensor(offsets, dtype=torch.float64).reshape(-1, 3) * scale, channels,
        end_site_parents=site_parents,
        end_site_offsets=torch.tensor(site_offsets, dtype=torch.float64).reshape(-1, 3) * scale,
        end_site_names=site_names,
        editable=torch.from_numpy(~constant),
        source_scale=scale,
    )


def read_bvh(path: str | os.PathLike, scale: float | None = None, *,
             drop_first_frame: bool | str = False) -> tuple[Skeleton, Clip]:
    """Load a BVH file.

    Args:
        path: the file.
        scale: metres per file length unit; :data:`CMU_UNIT` for CMU/cgspeed MotionBuilder
            files, :data:`CENTIMETRE` for DAZ files. Given, the skeleton's size is checked: a
            rest pose whose largest side is outside 0.5-2.5 m is a :class:`UnitsWarning` that
            names the unit that fits. Default (None): file units, unchecked.
        drop_first_frame: ``True`` drops frame 0, ``"auto"`` drops it where it is a synthetic
            rest pose (the rule below), ``False`` (default) keeps every frame.
    Returns:
        ``(skeleton, clip)``; ``clip.dofs`` is ``(F, skeleton.n_dofs)`` float64 in radians and
        scaled lengths. ``clip.synthetic_first_frame`` says whether frame 0 (still in the clip) is
        a converter's rest pose. The skeleton's editable mask locks the channels that are
        constant over the motion's frames (frame 0 left out where it is a rest pose).

    **The rest-pose rule.** Converters (cgspeed's CMU files, the DAZ files) put a synthetic
    T-pose in frame 0; other exporters (3ds Max) do not. Frame 0 counts as one when the file has
    at least 3 frames and at least a quarter of the rotation channels that move over frames 1..
    read 0 (within 1e-4 degrees) in frame 0: converters write exact zeros there (cgspeed: 90% of
    the moving channels, DAZ: 53%), while a captured frame has a moving channel at exactly 0 only
    by chance.
    Raises:
        BVHError: malformed file (the message names the line). ``OSError`` if it cannot be read.

    >>> import torchhoi
    >>> skeleton, clip = read_bvh(torchhoi.data.path("cmu_02_02_walk.bvh"), scale=CMU_UNIT)
    >>> clip.dofs.shape, clip.fps
    (torch.Size([299, 96]), 120.00048000192001)
    """
    path = Path(path)
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise BVHError(f"not UTF-8 text (byte 0x{raw[exc.start]:02x})", line, str(path)) from None
    return parse_bvh(text, scale=scale, drop_first_frame=drop_first_frame, source=str(path))
