"""The files of a run directory and how each is written (the layout: torchcrack.run.rundir).

Only the driver (rundir) calls these: a run directory has one writer.
"""
from __future__ import annotations

import contextlib
import csv
import heapq
import json
import os
import threading
import time
from pathlib import Path
from typing import Callable

import numpy as np

from ..base import atomic, paths, tables
from . import config as config_mod
from ..data import writer as dataset, render
from .chunk import Chunk, lattice_of
from ..model.lattice import Lattice
from ..loop.recorder import SERIES_COLUMNS

MEMBER_COLUMNS = ("member", "mu", "tau", "Cs", "seed", "status", "first_break_C", "n_broken_final")


def lattice_sizes(out: Path, seed: int, first_seed: int) -> tuple[int | None, int | None]:
    """(sites, triangles) of seed's lattice as the run wrote it; (None, None) where its file is
    missing or unreadable (a run killed before writing it has no checkpoint either)."""
    try:
        with np.load(paths.lattice(out, seed, first_seed)) as z:
            return int(z["points"].shape[0]), int(z["triangles"].shape[0])
    except (OSError, KeyError, ValueError, EOFError):
        return None, None


def save_lattice(path: Path, lat: Lattice) -> None:
    with atomic.replace(path, "wb") as f:
        np.savez(f, points=lat.points, triangles=lat.triangles, tri_area=lat.tri_area,
                 site_area=lat.site_area, min_quality=lat.min_quality)


class Manifest:
    """manifest.json, written whole under a mutex (the heartbeat thread writes it too).

    ``guard`` (the writer's :meth:`runlock.Lock.check`) runs before each write is renamed into
    place: a writer that lost its lock writes no manifest. ``wall_seconds`` is kept current by
    every write, the time of earlier writers (``wall_seconds`` when this one took over) plus this
    writer's own, so a writer killed without a last word still counts to within a heartbeat."""

    def __init__(self, out: Path, data: dict, guard: Callable[[], None] | None = None):
        self.out, self.data, self.mutex, self.guard = out, data, threading.Lock(), guard
        self.before = float(data.get("wall_seconds") or 0.0)
        self.t0 = time.perf_counter()

    def elapsed(self) -> float:
        """Wall seconds of every writer of the run so far, this one's included."""
        return round(self.before + time.perf_counter() - self.t0, 3)

    def update(self, **changes) -> None:
        with self.mutex:
            self.data.update(changes)
            self.data["wall_seconds"] = self.elapsed()
            with atomic.replace(paths.manifest(self.out), before_rename=self.guard) as f:
                json.dump(self.data, f, indent=2)

    def note(self, **what) -> None:
        """Append a note (what the run did about a damaged file, a restart) to the manifest's ``notes``."""
        self.update(notes=self.data.get("notes", []) + [what])

    def beat(self) -> None:
        self.update(heartbeat=time.time())


class Snapshots:
    """Writes snapshot j of a member: snapshots/m{member}.npz (the first j read back, this one added) and its PNG."""

    def __init__(self, out: Path, cfg: config_mod.Config):
        self.out, self.cfg = out, cfg
        self.order = sorted(float(s) for s in cfg.run.snapshots)
        self.lattices: dict[int, Lattice] = {}
        self.writers: dict[int, dataset.Writer] = {}
        self.data = dataset.wanted(cfg)
        self.splits: dict[int, str] | None = None       # member -> split (torchcrack.data.splits), when first needed

    def lattice(self, seed: int) -> Lattice:
        """Seed's lattice, built here once while it is the last seed asked for."""
        if seed not in self.lattices:             # one seed at a time: memory stays flat
            self.lattices.clear()
            self.writers.clear()
            self.lattices[seed] = lattice_of(self.cfg.lattice, seed)
        return self.lattices[seed]

    def _writer(self, seed: int) -> dataset.Writer:
        lat = self.lattice(seed)
        if seed not in self.writers:
            ds = self.cfg.dataset
            if self.splits is None:
                from ..data.splits import of_config
                self.splits = of_config(self.cfg)       # from root_seed, index and parameters alone
            self.writers[seed] = dataset.Writer(paths.dataset(self.out), lat, ds.resolution, ds.fields,
                                                ds.min_triangles, len(self.cfg.run.snapshots),
                                                split_of=lambda m: self.splits[m["member"]])
        return self.writers[seed]

    def write(self, m: dict, data: dict) -> None:
        j = self.order.index(float(data["C"]))     # which snapshot: a resumed run rewrites from here
        path = paths.snapshot(self.out, m['member'])
        before = []
        if j and path.exists():
            with np.load(path) as old:
                before = [{k: old[k][i] for k in old.files} for i in range(min(j, len(old["C"])))]
        stacked = {k: np.stack([s[k] for s in before] + [data[k]]) for k in data}
        with atomic.replace(path, "wb") as f:
            np.savez_compressed(f, **stacked)
        if self.cfg.run.images:
            lat = self.lattice(m["seed"])
            C = float(data["C"])
            title = (f"member {m['member']}: C = {C:.3f}   mu = {m['mu']:g}, tau = {m['tau']:g}, "
                     f"Cs = {m['Cs']:g}, L = {lat.params['L']:.4g}, n = {lat.params['n']}, "
                     f"broken = {int(data['broken'].sum())}")
            with atomic.replace(paths.image(self.out, m['member'], C), "wb") as f:
                render.snapshot_figure(lat.points, lat.triangles, data["broken"], data["e1"],
                                       data["slipping"], title).savefig(f, format="png")
        if self.data:                   # sample j of the member: a resumed run writes it again, the same
            self._writer(m["seed"]).add(m, j, data)


def append_rows(path: Path, chunk: Chunk, t: dict) -> int:
    """Append a segment's series rows (SERIES_COLUMNS, (R,) each; local member index) to the
    chunk's part; return its new length."""
    with open(path, "a", newline="") as f:
        w = csv.writer(f)
        for r in range(len(t["member"])):
            w.writerow([chunk.members[int(t["member"][r])]["member"], int(t["step"][r]), repr(float(t["C"][r])),
                        repr(float(t["dt"][r])), repr(float(t["energy"][r])), int(t["n_broken"][r]),
                        int(t["n_slip"][r]), int(t["cg_iters"][r]), int(t["rejected"][r])])
        f.flush()
        os.fsync(f.fileno())
        return f.tell()


def _key(r: list[str]) -> tuple[int, int]:
    return int(r[0]), int(r[1])


def merge_series(parts: list[Path], target: Path) -> None:
    """Write the rows of ``parts`` to target, sorted by (member, step), under the header.

    The rows already in ``target`` stay (a grown design's earlier layers; a merge whose parts a
    kill left behind), and each (member, step) is written once: merging again is harmless.
    Memory stays flat in the rows: each part (one chunk's layers) is sorted on its own into a
    temporary file, and the sorted files and ``target`` are merged as streams."""
    n = len(SERIES_COLUMNS)
    sorted_parts = []
    try:
        for i, p in enumerate(p for p in parts if p != target):
            rows = sorted((r for r in tables.read_rows(p, n) if r and r[0] != SERIES_COLUMNS[0]), key=_key)
            tmp = target.with_name(f".{target.name}.sorted{i}.tmp")       # removed by a resume if killed
            with open(tmp, "w", newline="") as f:
                csv.writer(f).writerows(rows)
            sorted_parts.append(tmp)
        with contextlib.ExitStack() as files:
            streams = [csv.reader(files.enter_context(open(p, newline=""))) for p in sorted_parts]
            if target.exists():
                old = csv.reader(files.enter_context(open(target, newline="")))
                next(old, None)                                      # its header
                streams.append(old)
            with atomic.replace(target, "w", newline="") as f:
                w = csv.writer(f)
                w.writerow(SERIES_COLUMNS)
                last = None
                for r in heapq.merge(*streams, key=_key):
                    if _key(r) != last:
                        w.writerow(r)
                        last = _key(r)
    finally:
        for tmp in sorted_parts:
            tmp.unlink(missing_ok=True)
    for p in parts:
        if p != target:
            p.unlink()


def read_results(out: Path) -> dict[int, dict]:
    """The finished layers of members.csv (status not ``pending``): member -> status,
    first_break_C, n_broken_final, as :func:`write_members` wrote them; {} without a readable table."""
    try:
        with open(paths.members(out), newline="") as f:
            return {int(r["member"]): dict(status=r["status"], first_break_C=float(r["first_break_C"]),
                                           n_broken_final=int(r["n_broken_final"]))
                    for r in csv.DictReader(f) if r["status"] != "pending"}
    except (OSError, KeyError, ValueError, TypeError, csv.Error):
        return {}


def write_members(out: Path, members: list[dict], results: dict[int, dict]) -> None:
    with atomic.replace(paths.members(out)) as f:
        w = csv.writer(f)
        w.writerow(MEMBER_COLUMNS)
        for m in members:
            r = results.get(m["member"], dict(status="pending", first_break_C="", n_broken_final=""))
            w.writerow([m["member"], m["mu"], m["tau"], m["Cs"], m["seed"], r["status"],
                        r["first_break_C"], r["n_broken_final"]])


def write_removals(out: Path, chunk: Chunk, removed: dict, n_broken: np.ndarray) -> None:
    """removals/m{member}.npz of the chunk's layers that broke in this segment: triangle (R,), C (R,).

    ``removed``: the segment's removals in order, member (local index), triangle, C, (R,) each;
    ``n_broken`` (B,): removals per layer after the segment. A layer's file keeps its first
    ``n_broken - new`` rows (those before the segment: a resumed run cuts off what came after its
    checkpoint) and gets the new ones appended."""
    local, tri, C = removed["member"], removed["triangle"], removed["C"]
    if not len(local):
        return
    for b in np.unique(local).tolist():
        mine = local == b
        keep = int(n_broken[b]) - int(mine.sum())
        path = paths.removals(out, chunk.members[b]['member'])
        t0, c0 = np.zeros(0, np.int64), np.zeros(0, np.float64)
        if keep and path.exists():
            with np.load(path) as old:
                t0, c0 = old["triangle"][:keep], old["C"][:keep]
        with atomic.replace(path, "wb") as f:
            np.savez(f, triangle=np.concatenate([t0, tri[mine]]).astype(np.int64),
                     C=np.concatenate([c0, C[mine]]).astype(np.float64))
