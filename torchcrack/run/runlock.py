"""One writer per run directory: a lock file with the writer's identity and heartbeat.

``run.lock`` (JSON: pid, host, started, proc_start, heartbeat) appears whole or not at all:
it is written to a temporary file and hard-linked to its name, which fails when the name
exists, so two writers cannot both take it and no reader sees it empty. The writer
refreshes the heartbeat every ``beat_seconds`` from a thread.

Who is alive (:func:`stale_reason`):
  - On this host the process decides, never the heartbeat: a lock whose pid runs here (and
    is the process that took it: its start time, where the platform tells it, matches) is
    live however old its heartbeat (a writer stopped by Ctrl-Z, a suspended VM, heavy
    swapping); one whose pid is gone or reused is stale.
  - On another host (a shared filesystem) only the heartbeat can tell: a lock whose heartbeat
    is older than ``stale_after`` seconds is stale.
  - A lock that is empty or not a writer's JSON (a full disk, a kill, an older version,
    a hand edit) is stale by rule: no writer of this version leaves one.
A stale lock is taken over by an atomic rename (of two writers taking over at once, one
wins) and the takeover is reported (``Lock.taken_over``).

A writer that was stopped long enough for another host to take its lock over must not write
again: :meth:`Lock.check` raises :class:`LostError` once the lock on disk is no longer its
own, and the run directory calls it before every commit (rows, checkpoint, manifest).

Test hooks (environment, unset outside tests): ``TORCHCRACK_LOCK_HOST`` names the host a
process writes in its lock (so one machine can play a writer on another host), and
``TORCHCRACK_LOCK_STALE`` / ``TORCHCRACK_LOCK_BEAT`` replace :data:`STALE_AFTER` /
:data:`BEAT_SECONDS`.
"""
from __future__ import annotations

import json
import os
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from ..base import atomic, paths

NAME = paths.LOCK
BEAT_SECONDS = 10.0
STALE_AFTER = 120.0
IDENTITY = ("pid", "host", "started")        # what tells one writer's lock from another's


class LockedError(RuntimeError):
    """The run directory has a live writer."""


class LostError(RuntimeError):
    """This writer's lock was taken over (it was stopped past the stale limit): it must stop writing."""


def host() -> str:
    return os.environ.get("TORCHCRACK_LOCK_HOST") or socket.gethostname()


def stale_limit() -> float:
    return float(os.environ.get("TORCHCRACK_LOCK_STALE") or STALE_AFTER)


def beat_interval() -> float:
    return float(os.environ.get("TORCHCRACK_LOCK_BEAT") or BEAT_SECONDS)


def read(run_dir: str | Path) -> dict | None:
    """The lock's content; None when there is no lock file; ``{}`` when there is one that is
    empty or not a writer's lock (which :func:`stale_reason` calls stale)."""
    return _read(Path(run_dir) / NAME)


def _read(path: Path) -> dict | None:
    try:
        text = path.read_bytes()
    except (FileNotFoundError, NotADirectoryError):
        return None
    except OSError:
        return {}
    try:
        info = json.loads(text)
        if not (isinstance(info, dict) and isinstance(info.get("pid"), int)
                and isinstance(info.get("host"), str)):
            return {}
        float(info.get("heartbeat", 0.0))
    except (ValueError, TypeError, UnicodeDecodeError):
        return {}
    return info


def pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OverflowError:
        return False
    # a zombie (exited, not yet reaped by its parent) writes nothing more
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat.rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True


def process_start(pid: int) -> int | None:
    """The start time of process ``pid`` (clock ticks since boot, Linux's /proc), or None where unknown.
    With the pid it names one process: a pid reused by another process has another start."""
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19])
    except (OSError, IndexError, ValueError):
        return None


def stale_reason(info: dict, stale_after: float | None = None, now: float | None = None) -> str | None:
    """Why the lock ``info`` (as :func:`read` gives it) is stale, or None while its writer looks alive."""
    if not info:
        return "the lock file is empty or unreadable (no writer leaves one)"
    pid, where = info["pid"], info["host"]
    if where == host():
        if not pid_alive(pid):
            return f"writer pid {pid} on {where} is gone"
        start = process_start(pid)
        if info.get("proc_start") is not None and start is not None and start != info["proc_start"]:
            return f"writer pid {pid} on {where} is gone (its pid now names another process)"
        return None                  # alive here: stopped or slow, never stale
    stale_after = stale_limit() if stale_after is None else stale_after
    now = time.time() if now is None else now
    age = now - float(info.get("heartbeat", 0.0))
    if age > stale_after:
        return f"heartbeat of pid {pid} on {where} is {age:.0f} s old (> {stale_after:g} s)"
    return None


def _identity(info: dict | None) -> tuple:
    return tuple((info or {}).get(k) for k in IDENTITY)


@dataclass
class Lock:
    """A held lock; :meth:`release` (or the context manager) gives it up."""

    path: Path
    info: dict
    taken_over: str | None = None            # why the previous (stale) lock was taken over
    _stop: threading.Event | None = None
    _thread: threading.Thread | None = None
    lost: str | None = None                  # set once check() found the lock another writer's

    def check(self) -> None:
        """Raise :class:`LostError` unless the lock on disk is still this writer's."""
        if self.lost is None:
            now = read(self.path.parent)
            if _identity(now) == _identity(self.info):
                return
            self.lost = (f"pid {now.get('pid')} on {now.get('host')}" if now else
                         "nobody (the lock is gone)")
        raise LostError(f"this writer (pid {self.info['pid']} on {self.info['host']}) lost the lock of "
                        f"{str(self.path.parent)!r} to {self.lost} while it was stopped; it wrote nothing "
                        f"more and the other writer's files stand")

    def beat(self) -> None:
        self.check()
        self.info["heartbeat"] = time.time()
        with atomic.replace(self.path, before_rename=self.check) as f:
            json.dump(self.info, f)

    def start(self, beat_seconds: float | None = None, also: Callable[[], None] | None = None) -> None:
        """Refresh the heartbeat every ``beat_seconds`` in a daemon thread (and call ``also``);
        the thread stops once the lock is lost."""
        self._stop = threading.Event()
        every = beat_interval() if beat_seconds is None else beat_seconds

        def loop():
            while not self._stop.wait(every):
                try:
                    self.beat()
                    if also is not None:
                        also()
                except LostError:
                    return
                except OSError:
                    pass              # a full disk: the run itself reports it
        self._thread = threading.Thread(target=loop, name="torchcrack-heartbeat", daemon=True)
        self._thread.start()

    def release(self) -> None:
        if self._stop is not None:
            self._stop.set()
            self._thread.join()
        if self.lost is None and _identity(read(self.path.parent)) == _identity(self.info):
            self.path.unlink(missing_ok=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()


def _create(path: Path, info: dict) -> bool:
    """Write ``info`` as the lock at ``path`` unless a lock is there; True when it was written."""
    tmp = path.with_name(f".{NAME}.{os.getpid()}.{time.time_ns()}.tmp")
    try:
        with open(tmp, "w") as f:
            json.dump(info, f)
            f.flush()
            os.fsync(f.fileno())
        os.link(tmp, path)                   # fails if the name exists: the exclusive, whole create
        atomic.fsync_dir(path.parent)
        return True
    except FileExistsError:
        return False
    finally:
        tmp.unlink(missing_ok=True)


def acquire(run_dir: str | Path, stale_after: float | None = None) -> Lock:
    """Take the lock of ``run_dir``; raise LockedError naming the live writer."""
    path = Path(run_dir) / NAME
    taken_over = None
    for _ in range(3):
        now = time.time()
        info = dict(pid=os.getpid(), host=host(), started=now, proc_start=process_start(os.getpid()),
                    heartbeat=now)
        if _create(path, info):
            return Lock(path, info, taken_over)
        old = read(run_dir)
        if old is None:                      # released this instant
            continue
        reason = stale_reason(old, stale_after)
        if reason is None:
            raise LockedError(f"run directory {str(run_dir)!r} has a live writer: pid {old.get('pid')} "
                              f"on {old.get('host')} (heartbeat {time.time() - float(old.get('heartbeat', 0.0)):.0f} s ago)")
        aside = path.with_name(f".{NAME}.stale.{os.getpid()}")
        try:                                 # take over: only one rename of the stale file succeeds
            os.replace(path, aside)
        except FileNotFoundError:
            continue
        moved = _read(aside) or {}
        if _identity(moved) != _identity(old):   # another writer took it over first: give it back
            os.replace(aside, path)
            raise LockedError(f"run directory {str(run_dir)!r} was just taken by pid {moved.get('pid')} "
                              f"on {moved.get('host')}")
        aside.unlink()
        taken_over = reason
    raise LockedError(f"run directory {str(run_dir)!r}: could not take its lock (another writer is starting)")

