"""Atomic file writes: a reader never sees a half-written output file."""
from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Callable


def _umask() -> int:
    """This process's umask, read without changing it where Linux tells it (/proc), else by the
    set-and-restore that os.umask offers (at import, before any writer thread runs)."""
    try:
        for line in open("/proc/self/status"):
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


# what open() gives a new file: 0o666 less the umask (mkstemp's files are 0o600, whatever the umask)
FILE_MODE = 0o666 & ~_umask()


def fsync_dir(path: str | Path) -> None:
    """Make a rename in directory ``path`` durable (no-op where directories cannot be opened)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextmanager
def replace(path: str | Path, mode: str = "w", newline: str | None = None, *,
            previous: str | Path | None = None, before_rename: Callable[[], None] | None = None):
    """Open a temporary file beside ``path``; on success fsync it and rename it to ``path``.

    The file gets the mode a plain ``open`` would give it (0o666 less the umask).

    ``newline`` is passed to ``open`` for text modes (``""`` for the csv module). With
    ``previous``, the file being replaced is kept there (a hard link made before the
    rename), so the old version stays whole until the new one is. ``before_rename`` runs
    between the two (a test's fault point).
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, FILE_MODE)         # readable as the umask allows, like any file the user writes
        with os.fdopen(fd, mode, **({} if "b" in mode else dict(newline=newline))) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        if previous is not None and path.exists():
            link = f"{tmp}.prev"
            os.link(path, link)
            os.replace(link, previous)
        if before_rename is not None:
            before_rename()
        os.replace(tmp, path)
        if previous is not None:
            fsync_dir(path.parent)
    except BaseException:
        for p in (tmp, f"{tmp}.prev"):
            if os.path.exists(p):
                os.unlink(p)
        raise


def remove_stale_temporaries(folder: str | Path) -> list[Path]:
    """Delete the temporary files :func:`replace` leaves when its process is killed; return them."""
    gone = []
    for p in Path(folder).glob(".*.tmp*"):
        if p.is_file():
            p.unlink()
            gone.append(p)
    return gone
