"""Atomic file writes shared by every writer of the package (BVH, sessions, exports).

``atomic_write(path, write)`` calls ``write(tmp)`` on a temporary file beside ``path``, flushes it
to disk (``fsync``), gives it the permissions a plain ``open(path, "w")`` would (``0o666`` less
the process's umask: ``0644`` typically; ``mkstemp`` makes ``0600``), then moves it over ``path``
(``os.replace``; the folder is synced too). A crash never leaves a half-written file; the
temporary file is removed on any failure, and those of earlier writers that were killed (their
process gone) are removed by the next write.
"""
from __future__ import annotations

import glob
import os
import tempfile
import threading
from pathlib import Path
from typing import Callable

__all__ = ["atomic_write", "creation_mode"]

_umask_lock = threading.Lock()


def creation_mode() -> int:
    """The permission bits a new file gets here: ``0o666 & ~umask``. (The umask can only be read by
    setting it; the lock keeps two threads of this package from racing on that.)"""
    with _umask_lock:
        mask = os.umask(0o022)
        os.umask(mask)
    return 0o666 & ~mask


def atomic_write(path: str | os.PathLike, write: Callable[[str], None]) -> None:
    """``write(tmp)`` to a temporary file, then move it over ``path`` (see the module docstring)."""
    path = Path(path)
    _remove_stale_temporaries(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, creation_mode())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    try:  # the rename itself, on file systems that sync folders
        folder = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(folder)
    except OSError:
        pass
    finally:
        os.close(folder)


def _remove_stale_temporaries(path: Path) -> None:
    """Temporary files of ``path`` left by writers that no longer run (``.name.<pid>.*.tmp``)."""
    for tmp in path.parent.glob(f".{glob.escape(path.name)}.*.tmp"):
        pid = tmp.name[len(path.name) + 2:].split(".", 1)[0]
        if pid.isdigit() and not _alive(int(pid)):
            tmp.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # (another user's process, or no permission to ask: leave its file)
        return True
    return True
