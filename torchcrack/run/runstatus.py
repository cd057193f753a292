"""What a run directory is doing, from its manifest, lock, members table and checkpoints.

States: ``complete`` (every layer finished), ``failed`` (every chunk finished, some layer
failed; or an error stopped the run), ``running`` (a writer holds the lock and its
heartbeat is fresh), ``interrupted`` (the run stopped or its writer is gone before the end:
``torchcrack run --resume`` continues it). The library call behind ``torchcrack status``.
"""
from __future__ import annotations

import csv
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..base import paths
from . import runlock
from .reader import read_members
from ..loop.settings import Status


@dataclass(frozen=True)
class RunStatus:
    """Attributes: state; chunks_done / chunks of the sweep; layers_done / layers (members.csv);
    failed: (member, reason) per failed layer; writer: pid, host and heartbeat age (s) of the
    last writer; reason: why the state is what it is (the error, a gone writer)."""

    state: str
    chunks_done: int
    chunks: int
    layers_done: int
    layers: int
    failed: list[tuple[int, str]] = field(default_factory=list)
    writer: dict = field(default_factory=dict)
    reason: str = ""

    def lines(self) -> list[str]:
        head = (f"{self.state}: chunks {self.chunks_done}/{self.chunks} done, "
                f"layers {self.layers_done}/{self.layers} finished, {len(self.failed)} failed")
        out = [head]
        if self.writer:
            out.append(f"writer: pid {self.writer.get('pid')} on {self.writer.get('host')}, "
                       f"heartbeat {self.writer.get('age', float('nan')):.0f} s ago")
        if self.reason:
            out.append(f"reason: {self.reason}")
        out += [f"member {m}: {r}" for m, r in self.failed]
        return out


def read(run_dir: str | Path, stale_after: float | None = None) -> RunStatus:
    """The status of ``run_dir``; raises FileNotFoundError when it has no manifest, ValueError
    (one line) when its manifest or members table is not a run's."""
    run_dir = Path(run_dir)
    try:
        man = json.loads(paths.manifest(run_dir).read_bytes())
    except (ValueError, UnicodeDecodeError, IsADirectoryError) as e:
        raise ValueError(f"its manifest.json is unreadable ({type(e).__name__})") from None
    if not isinstance(man, dict):
        raise ValueError("its manifest.json is not a run's (not a JSON object)")
    chunks = man.get("chunks") if isinstance(man.get("chunks"), dict) else {}
    done_layers, failed = 0, []
    if paths.members(run_dir).exists():
        try:
            for r in read_members(run_dir, typed=False):
                status = Status.parse(r["status"])
                if status.kind != Status.PENDING:
                    done_layers += 1
                if status.failed:
                    failed.append((int(r["member"]), r["status"]))
        except (KeyError, ValueError, TypeError, AttributeError, UnicodeDecodeError, csv.Error) as e:
            raise ValueError(f"its members.csv is not a run's ({type(e).__name__}: {e})") from None
    lock = runlock.read(run_dir)
    try:
        beat = float((lock or {}).get("heartbeat", man.get("heartbeat") or 0.0))
    except (TypeError, ValueError):
        beat = 0.0
    last = man.get("writer") if isinstance(man.get("writer"), dict) else {}
    writer = dict(last, age=time.time() - beat) if (lock or last) else {}
    state, reason = str(man.get("status", "running")), str(man.get("error") or "")
    if state == "running":
        if lock is None:
            state, reason = "interrupted", "no writer holds the lock (killed before it could say so)"
        else:
            stale = runlock.stale_reason(lock, stale_after)
            if stale is not None:
                state, reason = "interrupted", stale
            elif time.time() - beat > runlock.stale_limit():
                reason = (f"the writer is alive but its heartbeat is {time.time() - beat:.0f} s old "
                          f"(stopped: Ctrl-Z, a suspended machine?)")
    try:
        counts = int(chunks.get("done", 0)), int(chunks.get("total", 0)), int(man.get("layers", 0))
    except (TypeError, ValueError):
        raise ValueError("its manifest.json is not a run's (chunks or layers are not numbers)") from None
    return RunStatus(state=state, chunks_done=counts[0], chunks=counts[1],
                     layers_done=done_layers, layers=counts[2], failed=failed,
                     writer=writer, reason=reason)
