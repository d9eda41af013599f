"""Cut a BVH file down to a range of motion rows, keeping every other byte as it was.

    python tools/trim_bvh.py IN.bvh OUT.bvh START STOP [--keep-first-row]

The hierarchy, line endings and number spelling are copied byte for byte; only the ``Frames:``
count changes. ``--keep-first-row`` keeps row 0 as well (the cgspeed synthetic T-pose), so the
trimmed file reads like the original with ``drop_first_frame``. Used to make the small shipped
copies of long CMU takes (see torchhoi/data/ATTRIBUTION.md).
"""
from __future__ import annotations

import argparse
import re
from pathlib import Path


def trim(raw: bytes, start: int, stop: int, keep_first_row: bool) -> bytes:
    lines = raw.splitlines(keepends=True)
    frames_at = next(i for i, l in enumerate(lines) if l.strip().lower().startswith(b"frames:"))
    rows_from = frames_at + 2  # the "Frame Time:" line follows "Frames:"
    rows = [l for l in lines[rows_from:] if l.strip()]
    chosen = ([rows[0]] if keep_first_row else []) + rows[start:stop]
    count = re.sub(rb"(\d+)", str(len(chosen)).encode(), lines[frames_at], count=1)
    return b"".join(lines[:frames_at] + [count] + lines[frames_at + 1 : rows_from] + chosen)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", type=Path)
    parser.add_argument("target", type=Path)
    parser.add_argument("start", type=int)
    parser.add_argument("stop", type=int)
    parser.add_argument("--keep-first-row", action="store_true")
    args = parser.parse_args()
    args.target.write_bytes(trim(args.source.read_bytes(), args.start, args.stop, args.keep_first_row))


if __name__ == "__main__":
    main()
