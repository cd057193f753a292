"""What a run will cost before it starts: memory and work, from the config alone.

:func:`estimate` needs no lattice (building one is what must not happen for a run that
cannot fit): the sites follow from ``n`` (the rows and columns of SPEC §2's lattice), the
layers from the sweep's sizes. :func:`check` refuses with one line a run whose estimated
peak exceeds this machine's memory (its cgroup limit where one is set), and one of more
layers than :data:`MAX_LAYERS`, whatever the machine.

The per-site constants were measured here (peak RSS, one process, torch 2.13 CPU, CHOLMOD;
``benchmarks/memory_per_site.py`` prints them): importing torch and the package costs about
260 MB per process; a lattice 0.86-0.92 kB per site (n = 200 to 400); one relaxing layer with
its operator and factor 6.1-6.8 kB per site (n = 200 to 400). Each more layer of a batch cost
0.25 kB per site before any break (n = 200, four layers against one), but a layer that breaks
keeps its own downdated factor (nnz(L) = 1.06 M at n = 100, 12 bytes each: about 1.1 kB per
site), so it is counted at 1.5 kB. The estimate is a guide to within a factor of about two,
not a promise: it is meant to stop what cannot fit, not to pack a machine to the last megabyte.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

from ..base import rules

PROCESS_BYTES = 260e6         # torch and torchcrack imported
LATTICE_BYTES = 900.0         # per site: points, triangles, areas, the Delaunay's tables
LAYER_BYTES = 6500.0          # per site, the first layer of a chunk: operator, factor, fields
MORE_LAYER_BYTES = 1500.0     # per site, each further layer of the chunk
MEMBER_BYTES = 2000.0         # per layer, in the driver: its member dict, result, table rows
MAX_LAYERS = rules.SAMPLES_MAX   # a members table of ~500 MB and a design of minutes before any step
LARGE_WORK = 10_000_000       # layers x sites x C_end from which the run's estimate is printed first


class BudgetError(ValueError):
    """The run cannot fit this machine (or any): one line with the estimate and the limit."""


def sites_of(n: int) -> int:
    """Sites of SPEC §2's lattice of ``n`` points per unit side: n + 1 columns of rows a sqrt(3)/2 apart
    (before the hull's trim, which removes a few)."""
    return (n + 1) * (int(2 * n / math.sqrt(3)) + 1)


def layers_of(sweep) -> int:
    """The members a ``[sweep]`` table makes, without making them."""
    if sweep.samples >= 1:
        return int(sweep.samples)
    count = 1
    for key in ("mu", "tau", "Cs", "seed"):
        values = getattr(sweep, key)
        count *= max(1, len(values) if isinstance(values, tuple) else 1)
    return count


@dataclass(frozen=True)
class Estimate:
    """A run's cost. ``bytes``: estimated peak memory of all its processes; ``work``: layers x
    sites x C_end (the unit :func:`torchcrack.run.executor.auto_workers` weighs)."""

    layers: int
    sites: int
    C_end: float
    processes: int
    batch: int
    bytes: float

    @property
    def work(self) -> float:
        return self.layers * self.sites * self.C_end

    def line(self) -> str:
        return (f"{self.layers:,} layer{'s' if self.layers > 1 else ''} of about {self.sites:,} sites to C = {self.C_end:g} "
                f"({self.work:.3g} layer-site-C of work), about {_size(self.bytes)} peak memory in "
                f"{self.processes} process{'es' if self.processes > 1 else ''} of {self.batch} layer"
                f"{'s' if self.batch > 1 else ''} at a time")


def _size(b: float) -> str:
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if b >= scale:
            return f"{b / scale:.3g} {unit}"
    return f"{b / 1e3:.3g} kB"


def estimate(cfg) -> Estimate:
    """The cost of running ``cfg`` (a :class:`torchcrack.run.config.Config`), from its keys alone:
    ``workers`` and ``batch_size`` at 0 (auto) are taken as their largest automatic values."""
    from . import chunk, executor
    layers, sites = layers_of(cfg.sweep), sites_of(cfg.lattice.n)
    batch = min(layers, cfg.run.batch_size or chunk.auto_batch(sites))
    processes = min(layers, cfg.run.workers or executor.auto_workers(layers, sites, cfg.run.C_end))
    chunk_bytes = sites * (LATTICE_BYTES + LAYER_BYTES + MORE_LAYER_BYTES * (batch - 1))
    driver = PROCESS_BYTES + sites * LATTICE_BYTES + layers * MEMBER_BYTES
    workers = processes * (PROCESS_BYTES + chunk_bytes) if processes > 1 else chunk_bytes
    return Estimate(layers, sites, float(cfg.run.C_end), processes, batch, driver + workers)


def memory_limit() -> float | None:
    """Bytes this process may use: the machine's memory, or its cgroup's limit where lower; None if unknown."""
    limits = []
    try:
        limits.append(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        pass
    for p in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            text = Path(p).read_text().strip()
        except OSError:
            continue
        if text.isdigit() and int(text) < 2 ** 60:
            limits.append(int(text))
    return float(min(limits)) if limits else None


def check(cfg, limit: float | None = None) -> Estimate:
    """Raise :class:`BudgetError` for a run of more than :data:`MAX_LAYERS` layers or one whose
    :func:`estimate` exceeds ``limit`` bytes (default :func:`memory_limit`); return the estimate."""
    layers = layers_of(cfg.sweep)
    if layers > MAX_LAYERS:
        raise BudgetError(f"[sweep] makes {layers:,} layers, more than the {MAX_LAYERS:,} a run may have; "
                          f"split the sweep into several runs")
    est = estimate(cfg)
    limit = memory_limit() if limit is None else limit
    if limit is not None and est.bytes > limit:
        raise BudgetError(f"the run would need {est.line()}, more than this machine's {_size(limit)}; "
                          f"lower [lattice] n, [run] batch_size or [run] workers")
    return est
