"""Cut a Qualisys TSV export down to some markers and a range of frames (same format).

    python tools/slice_qualisys_tsv.py IN.tsv OUT.tsv START STOP MARKER [MARKER ...]

Markers are 0-based column indices. The header counts (NO_OF_FRAMES, NO_OF_MARKERS, MARKER_NAMES,
TRAJECTORY_TYPES) are rewritten to match; data values are copied as text. Used to make the small
shipped slice of the Jugglebot recording (see torchhoi/data/ATTRIBUTION.md).
"""
from __future__ import annotations

import argparse
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", type=Path)
    parser.add_argument("target", type=Path)
    parser.add_argument("start", type=int)
    parser.add_argument("stop", type=int)
    parser.add_argument("markers", type=int, nargs="+")
    args = parser.parse_args()
    lines = args.source.read_text().split("\n")
    out, k = [], 0
    while not lines[k].startswith("Frame\t"):
        key, *values = lines[k].split("\t")
        if key == "NO_OF_MARKERS":
            values = [str(len(args.markers))]
        elif key in ("MARKER_NAMES", "TRAJECTORY_TYPES"):
            values = [values[m] for m in args.markers]
        elif key == "NO_OF_FRAMES":
            values = [str(args.stop - args.start)]
        out.append("\t".join([key, *values]))
        k += 1

    def pick(fields: list[str]) -> list[str]:
        return fields[:2] + [fields[2 + 3 * m + c] for m in args.markers for c in range(3)]

    out.append("\t".join(pick(lines[k].split("\t"))))
    rows = [l for l in lines[k + 1:] if l.strip()]
    out += ["\t".join(pick(r.split("\t"))) for r in rows[args.start: args.stop]]
    args.target.write_text("\n".join(out) + "\n")


if __name__ == "__main__":
    main()
