"""Python's cyclic garbage collector paused over a block of work that makes and keeps many small
objects and almost no reference cycles (an edit step, a ``simulate``, on a large story)."""
from __future__ import annotations

import gc
from contextlib import contextmanager
from typing import Iterator

__all__ = ["collector_paused"]


@contextmanager
def collector_paused() -> Iterator[None]:
    """The collector paused for the block, then as it was (still off where the caller had it off).

    An edit step on a 64-ball box (850 events) makes and keeps tens of thousands of small
    objects, so the collector's full pass over every object of the process (~250,000 with torch
    loaded: 0.15-0.27 s) fell in every second or third step; the step leaves ~50 objects in
    cycles, which the collector takes after it as before. ``simulate`` of a 64- and a 256-ball box:
    0.93x and 0.90x."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()
