"""Where :func:`torchcrack.simulate` puts its outputs as it goes: the Recorder protocol and the in-memory default.

A pass of the loop hands over one small table of rows (one row per layer that accepted a
step) and, when layers break, one small removal table. The in-memory recorder copies them
into columns that grow by doubling, so that a long run holds one array per column rather
than one small array per column per pass. Kept as handed over, those small arrays (each
holding a torch storage, allocated between the loop's large temporaries) pinned glibc's heap:
8 layers at n = 100 to C = 1.3 peaked at 2.6-2.9 GB of RSS with them, 0.5 GB without
(``benchmarks/recorder_memory.py``).
"""
from __future__ import annotations

from typing import Protocol

import numpy as np

SERIES_COLUMNS = ("member", "step", "C", "dt", "energy", "n_broken", "n_slip", "cg_iters", "rejected")
REMOVAL_COLUMNS = ("member", "triangle", "C")


class Recorder(Protocol):
    """Receives the outputs of :func:`simulate` as they are produced.

    The arrays handed over may be views of the loop's tensors: a recorder that keeps them
    past the call copies them."""

    def rows(self, table: dict[str, np.ndarray]) -> None:
        """One row per layer that accepted a step; columns SERIES_COLUMNS, (k,) each."""

    def snapshot(self, member: int, data: dict[str, np.ndarray]) -> None:
        """Snapshot of one layer: C, broken (M,), e1 (M,), slipping (N,), u (N,2), w (N,2)."""

    # optional: ``removals(member (R,), triangle (R,), C (R,))``, one entry per removed
    # triangle in the order of removal; called only when the recorder defines it


class Columns:
    """A table that rows are appended to: one array per column, grown by doubling.

    A column's dtype is that of its first rows, promoted (as ``np.concatenate`` would) when
    later rows need more: a float64 call after a float32 one into the same recorder."""

    def __init__(self, names: tuple[str, ...]):
        self.names = names
        self._cols: dict[str, np.ndarray] = {}
        self._n = 0

    def __len__(self) -> int:
        return self._n

    def append(self, table: dict[str, np.ndarray]) -> None:
        """Append k rows: table[name] (k,) for every name."""
        k = len(table[self.names[0]])
        if not self._cols:
            self._cols = {c: np.empty(max(1024, k), np.asarray(table[c]).dtype) for c in self.names}
        cap = len(self._cols[self.names[0]])
        grown = max(2 * cap, self._n + k) if self._n + k > cap else cap
        for c, a in self._cols.items():
            dtype = np.result_type(a.dtype, np.asarray(table[c]).dtype)
            if grown != cap or dtype != a.dtype:
                b = np.empty(grown, dtype)
                b[:self._n] = a[:self._n]
                self._cols[c] = b
        for c in self.names:
            self._cols[c][self._n:self._n + k] = table[c]
        self._n += k

    def table(self, start: int = 0) -> dict[str, np.ndarray]:
        """Rows start.. in the order appended, copied: name -> (rows,). Empty (float64) columns
        when nothing was appended."""
        if not self._cols:
            return {c: np.zeros(0) for c in self.names}
        return {c: a[start:self._n].copy() for c, a in self._cols.items()}


class MemoryRecorder:
    """Keeps series rows, removals and snapshots in memory (the default of :func:`simulate`).

    Everything handed over is copied (rows and removals into :class:`Columns`, snapshot
    fields into arrays of their own), so what it keeps never shares memory with the loop's
    tensors: the tables it gives back (copies, without the columns' spare capacity) travel
    from a pool process to the driver as they are."""

    def __init__(self):
        self._rows = Columns(SERIES_COLUMNS)
        self._removed = Columns(REMOVAL_COLUMNS)
        self._snaps: dict[int, list[dict[str, np.ndarray]]] = {}

    def rows(self, table):
        self._rows.append(table)

    def snapshot(self, member, data):
        self._snaps.setdefault(member, []).append({k: np.array(v, copy=True) for k, v in data.items()})

    def removals(self, member, triangle, C):
        self._removed.append(dict(member=member, triangle=triangle, C=C))

    @property
    def n_rows(self) -> int:
        """Rows received so far."""
        return len(self._rows)

    def arrivals(self, start: int = 0) -> dict[str, np.ndarray]:
        """Rows start.. in the order received (per pass, then by layer)."""
        return self._rows.table(start)

    def series(self) -> dict[str, np.ndarray]:
        """Rows sorted by (member, step)."""
        cat = self._rows.table()
        order = np.lexsort((cat["step"], cat["member"]))
        return {k: v[order] for k, v in cat.items()}

    def removal_table(self) -> dict[str, np.ndarray]:
        """Every removal in the order the passes made them: member (R,), triangle (R,), C (R,).

        Each member's in its own order; across members, the passes' (a layer in a calm stretch
        takes many steps in one pass, :mod:`torchcrack.loop.ahead`, so the members do not keep pace)."""
        if not len(self._removed):
            return {"member": np.zeros(0, int), "triangle": np.zeros(0, int), "C": np.zeros(0)}
        return self._removed.table()

    def snapshot_list(self) -> list[tuple[int, dict[str, np.ndarray]]]:
        """Every snapshot as (member, fields), per member in the order taken."""
        return [(m, d) for m, shots in self._snaps.items() for d in shots]

    def snapshots(self) -> dict[int, dict[str, np.ndarray]]:
        """Per member, every snapshot field stacked along a leading (S,) axis."""
        return {m: {k: np.stack([s[k] for s in lst]) for k in lst[0]} for m, lst in self._snaps.items()}


def record_removals(rec, rows, victim, C) -> None:
    """Pass the removals of one pass of the loop (torch tensors: rows (R,) the layers that
    removed, victim (B,), C (B,)) to ``rec.removals`` if the recorder has one."""
    if rows.numel() and hasattr(rec, "removals"):
        rec.removals(rows.numpy(), victim[rows].numpy(), C[rows].numpy())
