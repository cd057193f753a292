"""Chunks of a sweep and one segment of a chunk's run: the unit an executor runs.

A sweep's members are grouped by lattice seed, each group split into chunks of at most
``batch_size`` layers (fewer when ``workers`` would otherwise sit idle); a chunk is one
batched :func:`~torchcrack.simulate`. It runs in segments: :func:`advance` continues a
chunk from its checkpoint (None: from the start) for about ``seconds`` and returns the new
checkpoint with the series rows and snapshots produced on the way, as plain data. The
segment runs wherever the executor puts it (this process, a pool process, a Dask worker);
only the driver writes the run directory. A segment continued from a checkpoint is the
run that never stopped, bit for bit (see :func:`torchcrack.simulate`'s ``stop``), so a
chunk gives the same outputs however it was cut into segments, or resumed after a kill.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import torch

from . import checkpoint
from ..base import faults
from ..model.lattice import Lattice, make_lattice
from ..model.operator import StrainOperator, build
from ..model.state import Layers
from ..loop.settings import Status
from ..loop.stepping import MemoryRecorder, simulate


@dataclass(frozen=True)
class Chunk:
    """Layers of one seed run as one batch. ``members``: the global member dicts."""

    index: int
    seed: int
    members: tuple[dict, ...]


LAYOUTS = ("pooled", "strided", "contiguous")
LAYOUT = LAYOUTS[0]          # new runs' (rundir records it in the manifest)


# ``[run] batch_size = 0``: the chunk size from the lattice. A batch pays through the products and
# the per-pass work it shares, but each layer keeps its own downdated factor and (N, 2) fields,
# which past a few MB per layer no longer stay in the cache. Whole runs to C = 1.5, batch against
# the same layers one at a time, CPU per layer (bench.backends.batch_vs_alone; docs/performance.md,
# "Batch size and the cache"): n = 40 (1,880 sites) batch 8 0.50-0.51x; n = 60 (4,200) batch 4
# 0.86-0.88x; n = 80 (7,440) batch 2 1.08-1.11x; n = 100 (11,600) batch 2 and 4 1.36-1.47x
BATCH_SITES = 20_000         # sites per chunk, for layers small enough to gain from a batch
ALONE_SITES = 6_000          # a layer with more sites runs alone
BATCH_MAX = 16


def auto_batch(sites: int) -> int:
    """Layers per chunk for ``[run] batch_size = 0`` on a lattice of ``sites`` sites: 1 above
    :data:`ALONE_SITES`, else about :data:`BATCH_SITES` sites per chunk, at most :data:`BATCH_MAX`."""
    if sites > ALONE_SITES:
        return 1
    return max(1, min(BATCH_MAX, BATCH_SITES // max(1, sites)))


def plan(members: list[dict], batch_size: int, workers: int = 1, layout: str = LAYOUT) -> list[Chunk]:
    """Chunks of at most ``batch_size`` layers of one seed each, every member once.

    ``layout``: how many chunks a seed gets and how its members are dealt to them.
    ``"pooled"`` (the default): a seed gets as few chunks as ``batch_size`` allows, more only while
    the run has fewer than ``workers`` chunks in all (the seed whose chunks are largest is split
    further), so the workers run the largest batches that keep them all busy (a batch of 8 layers
    at n = 40 costs 0.79x the CPU per layer of two batches of 4: docs/performance.md, "Workers and
    threads"); its members are dealt strided: chunk j takes members j, j + k, j + 2k, ..., so a
    sweep in design order (Cs rising, where the cost of a layer rises with Cs) gives each chunk a
    like share of cheap and costly layers. ``"strided"``: the same dealing, every seed split into
    at least ``workers`` chunks, and ``"contiguous"``: consecutive runs of members in chunks of
    that size; the plans of run directories made before (rundir keeps a run's plan: a checkpoint
    belongs to its chunk)."""
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
    groups = [[m for m in members if m["seed"] == seed] for seed in dict.fromkeys(m["seed"] for m in members)]
    if layout == "pooled":
        sizes = [min(batch_size, len(g)) for g in groups]
        while sum(-(-len(g) // z) for g, z in zip(groups, sizes)) < workers and max(sizes) > 1:
            sizes[sizes.index(max(sizes))] -= 1          # the largest chunks, the first seed on a tie
    else:
        sizes = [min(batch_size, -(-len(g) // min(workers, len(g)))) for g in groups]
    out: list[Chunk] = []
    for group, size in zip(groups, sizes):
        k = -(-len(group) // size)
        parts = [group[i:i + size] for i in range(0, len(group), size)] if layout == "contiguous" else \
            [group[j::k] for j in range(k)]
        for part in parts:
            out.append(Chunk(len(out), group[0]["seed"], tuple(part)))
    return out


# a worker process's memory of its last work, so that a chunk's next segment in the same process
# skips what it would rebuild: the lattice, its operator, the relaxation a stopped segment handed off
_cache: dict = {}
_lattices: dict = {}
_handoffs: dict = {}


def lattice_of(la, seed: int) -> Lattice:
    """The lattice of ``[lattice]`` table ``la`` with seed ``seed``. The last one built is kept,
    so that the run directory's writers and the chunks of one process (the same seed, one
    after the other) share it instead of building it each (memory stays flat: one lattice)."""
    key = (la, seed)
    if key not in _lattices:
        _lattices.clear()
        _lattices[key] = make_lattice(la.kind, la.n, la.L, la.jitter, seed, la.site_area, la.hull_quality)
    return _lattices[key]


def _operator(cfg, seed: int) -> StrainOperator:
    """The strain operator of seed's lattice; only the last one is kept (memory stays flat)."""
    key = (cfg.lattice, seed, cfg.run.dtype)
    if key not in _cache:
        _cache.clear()
        _cache[key] = build(lattice_of(cfg.lattice, seed), cfg.run.settings().torch_dtype)
    return _cache[key]


def advance(cfg, chunk: Chunk, ckpt: dict | None, seconds: float, stop=None,
            report: Callable[[tuple], None] | None = None) -> dict:
    """Run ``chunk`` from checkpoint ``ckpt`` for about ``seconds`` (at least one pass of the loop).

    Returns a checkpoint dict: ``chunk`` (index), ``state`` (State fields, tensors),
    ``status`` (per layer: complete, failed: reason, incomplete), ``done`` (no layer
    incomplete), ``segment`` (count), plus ``rows`` (series tables, local member index)
    ``snapshots`` ([(local, data)]) and ``removals`` ([(local, triangle, C)] per pass) of this
    segment, which the driver writes and
    strips before saving. ``stop.is_set()`` True ends the segment at the next pass (a
    signal). ``report`` gets a :func:`progress_of` tuple after every pass; a
    KeyboardInterrupt it raises ends the segment too and comes back as ``interrupt``.
    """
    if cfg.run.threads:
        torch.set_num_threads(cfg.run.threads)
    settings = cfg.run.settings()
    layers = Layers.of([m["mu"] for m in chunk.members], [m["tau"] for m in chunk.members],
                       [m["Cs"] for m in chunk.members], dtype=settings.torch_dtype)
    state = checkpoint.state_from(ckpt["state"]) if ckpt is not None else None
    end = time.monotonic() + seconds
    n_targets = len(settings.targets())
    passes = [0]

    interrupt: list = []

    def tell(st) -> None:
        if report is None:
            return
        try:
            report(progress_of(st, n_targets))
        except KeyboardInterrupt as e:   # raised by a progress callback: checkpoint first
            interrupt.append(e)

    limit = faults.segment_passes()

    def stopped() -> bool:
        return stop is not None and stop.is_set()

    def halt(st) -> bool:
        passes[0] += 1
        faults.hold("pass", stopped)
        due = passes[0] > limit if limit else time.monotonic() >= end
        return bool(interrupt) or (passes[0] > 1 and (due or stopped()))

    rec = MemoryRecorder()
    faults.point("segment")
    # a segment run in the process that ran the chunk's last one takes its relaxation over (the
    # same arithmetic as the replay a fresh process makes from the checkpoint, without refactoring)
    handoff = _handoffs.pop(chunk.index, None)
    _handoffs.clear()                # one chunk's factors at a time (memory stays flat)
    res = simulate(_operator(cfg, chunk.seed), layers, settings, state=state, recorder=rec,
                   progress=tell, stop=halt, handoff=handoff)
    if res.handoff is not None:
        _handoffs[chunk.index] = res.handoff
    before = ckpt["status"] if ckpt is not None else [None] * len(chunk.members)
    # a layer failed in an earlier segment keeps that segment's reason (files hold plain strings)
    status = [b if b is not None and Status.parse(b).failed else str(s) for b, s in zip(before, res.status)]
    return dict(chunk=chunk.index, state=checkpoint.state_dict(res.state), status=status,
                done=all(Status.parse(s).kind != Status.INCOMPLETE for s in status),
                segment=(ckpt["segment"] + 1) if ckpt is not None else 1,
                rows=rec.arrivals(), snapshots=[(int(m), d) for m, d in rec.snapshot_list()],
                removals=rec.removal_table(),
                **(dict(interrupt=interrupt[0]) if interrupt else {}))


def progress_of(st, n_targets: int) -> tuple[float, int, int]:
    """(sum of C, broken triangles, finished or failed layers) of a chunk's State, for progress."""
    return float(st.C.sum()), int(st.n_broken.sum()), int((st.failed | (st.next_target >= n_targets)).sum())


def results(chunk: Chunk, ckpt: dict) -> dict[int, dict]:
    """Per global member: status, first_break_C, n_broken_final (the members.csv columns)."""
    st = ckpt["state"]
    fb = st["first_break"].numpy()
    nb = (~st["alive"]).sum(-1).numpy()
    return {m["member"]: dict(status=ckpt["status"][i], first_break_C=float(fb[i]),
                              n_broken_final=int(nb[i])) for i, m in enumerate(chunk.members)}


