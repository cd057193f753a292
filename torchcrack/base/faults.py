"""Named fault points, for the tests of what a killed run leaves behind.

``TORCHCRACK_FAULT=NAME:K`` makes the K-th (1-based) passage through :func:`point` NAME
SIGKILL its own process: a kill at a known moment (between a checkpoint's temporary
file and its rename, between a segment's rows and its checkpoint, ...), which a kill
from outside can hit only by chance; :func:`hold` likewise parks a segment at a known pass
until a signal's stop token comes. Unset (always, outside tests) a point costs a dict look-up.
"""
from __future__ import annotations

import os
import signal
import time
from pathlib import Path
from typing import Callable

ENV = "TORCHCRACK_FAULT"
_seen: dict[str, int] = {}


def point(name: str) -> None:
    """Pass fault point ``name``; SIGKILL this process if ``TORCHCRACK_FAULT`` names this passage."""
    spec = os.environ.get(ENV)
    if not spec:
        return
    want, _, k = spec.partition(":")
    if want != name:
        return
    _seen[name] = _seen.get(name, 0) + 1
    if _seen[name] == int(k or 1):
        once = os.environ.get(ENV + "_ONCE")
        if once:
            try:
                os.close(os.open(once, os.O_CREAT | os.O_EXCL))
            except FileExistsError:
                return
        os.kill(os.getpid(), signal.SIGKILL)


SEGMENT_ENV = "TORCHCRACK_SEGMENT_PASSES"


def segment_passes() -> int | None:
    """``TORCHCRACK_SEGMENT_PASSES=N``: end every segment after N passes of the loop instead of
    after ``checkpoint_seconds``, so that a test's kill points fall at the same place of the
    run on a fast machine and a slow one (unset outside tests: segments are timed)."""
    spec = os.environ.get(SEGMENT_ENV)
    return int(spec) if spec else None


HOLD_ENV = "TORCHCRACK_HOLD"


def hold(name: str, until: Callable[[], bool], limit: float = 120.0) -> None:
    """``TORCHCRACK_HOLD=NAME:K:DIR``: the K-th passage through hold point NAME of each process
    writes ``DIR/<pid>`` and waits there until ``until()`` (the stop token) or ``limit`` s.

    So a test signals a run at a known pass of a segment in flight (one a pool or Dask
    worker runs) and the segment cannot finish on its own first, on a fast machine or a slow
    one. Unset (always, outside tests) a hold costs a dict look-up."""
    spec = os.environ.get(HOLD_ENV)
    if not spec:
        return
    want, k, where = spec.split(":", 2)
    if want != name:
        return
    key = "hold:" + name
    _seen[key] = _seen.get(key, 0) + 1
    if _seen[key] != int(k):
        return
    Path(where, str(os.getpid())).touch()
    deadline = time.monotonic() + limit
    while not until() and time.monotonic() < deadline:
        time.sleep(0.05)
