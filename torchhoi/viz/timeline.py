"""A scene's contact timeline as a figure: one row per ball, a marker per event at its time, the
story before an edit (hollow, grey) under the story after it (filled), the kinds told apart by shape."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

__all__ = ["contact_timeline"]

_MARKERS = {"plane": "v", "collider": "o", "ball": "D", "catch": "s", "release": "^", "rest": "_"}


def contact_timeline(path: str | os.PathLike, balls: Sequence[str], after: Sequence, before: Sequence = (), *,
                     horizon: tuple[float, float] | None = None, title: str = "") -> Path:
    """Write the timeline of the events ``after`` (and ``before``; each with ``time``, ``kind``,
    ``ball``, ``other``: :class:`~torchhoi.sim.DetectedEvent` or :class:`~torchhoi.sim.Event`) of
    ``balls`` to ``path`` (PNG, 1280 px wide). Returns the path."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def time_of(e) -> float:
        t = e.time
        return float(t.detach()) if hasattr(t, "detach") else float(t)

    rows = {b: k for k, b in enumerate(balls)}
    fig, ax = plt.subplots(figsize=(12.8, 1.2 + 0.55 * max(len(rows), 1)), dpi=100)
    for events, filled, shift in ((before, False, 0.18), (after, True, -0.18)):
        for e in events:
            if e.ball not in rows:
                continue
            kind = str(e.kind)
            y = rows[e.ball] + (shift if before else 0.0)
            ax.scatter([time_of(e)], [y], marker=_MARKERS.get(kind, "x"), s=60,
                       facecolors=f"C{rows[e.ball] % 10}" if filled else "none",
                       edgecolors=f"C{rows[e.ball] % 10}" if filled else "0.55", zorder=3)
    ax.set_yticks(range(len(rows)), list(rows))
    ax.set_ylim(-0.6, len(rows) - 0.4)
    if horizon is not None:
        ax.set_xlim(*horizon)
    ax.set_xlabel("time (s)")
    ax.grid(axis="x", alpha=0.3)
    handles = [plt.Line2D([], [], marker=m, linestyle="", color="0.3", label=k) for k, m in _MARKERS.items()]
    if before:
        handles.append(plt.Line2D([], [], marker="o", linestyle="", markerfacecolor="none", color="0.55",
                                  label="before the edit"))
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.35 if len(rows) < 3 else -0.2),
              ncol=len(handles), frameon=False, fontsize=8)
    ax.set_title(title or "contacts", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path
