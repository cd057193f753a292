"""Issue 24, item 6: a random design on one shared lattice (batched) against one lattice per member.

Runs one random design (N layers over Cs, tau and mu; the same draws both times) twice through
:func:`torchcrack.run.rundir.run`, in this process, one after the other (the order alternates with
each pair): ``shared``, the default, where every member takes the ``[lattice] seed`` lattice and
the members run in chunks of ``[run] batch_size = auto``; and ``per member``, ``[sweep] seed =
[0, 1, ..., N - 1]``, where every member has its own lattice and so its own chunk of one. One
worker, one thread, no images; the dataset is written (its cost is part of a sample's). Prints a
table: wall and CPU seconds of each run and per sample (a sample = one snapshot of one layer).

    python benchmarks/shared_lattice.py                    # n = 40, 16 layers, C_end = 1.5, 1 pair
    python benchmarks/shared_lattice.py --layers 40 --pairs 2
"""
from __future__ import annotations

import argparse
import tempfile
import time
import tomllib
from pathlib import Path

from torchcrack.run import chunk, config, rundir

DESIGN = """
[lattice]
n = {n}
L = 10.0
[run]
name = "shared_lattice"
C_end = {C_end}
snapshots = [{snap}, {C_end}]
images = false
workers = 1
threads = 1
[sweep]
samples = {layers}
root_seed = 11
Cs = {{min = 0.4, max = 1.0}}
tau = {{min = 0.005, max = 0.2, log = true}}
mu = {{min = 0.5, max = 2.0}}
{seeds}
[dataset]
resolution = 128
"""


def configs(n: int, layers: int, C_end: float) -> dict[str, config.Config]:
    base = dict(n=n, layers=layers, C_end=C_end, snap=round(0.8 * C_end, 3))
    out = {"shared": DESIGN.format(**base, seeds=""),
           "per member": DESIGN.format(**base, seeds=f"seed = {list(range(layers))}")}
    return {k: config.from_dict(tomllib.loads(v)) for k, v in out.items()}


def timed_run(cfg: config.Config, out: Path) -> dict:
    t, c = time.perf_counter(), time.process_time()
    rundir.run(cfg, out)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    cfg = rundir.resolved(cfg)
    samples = len(cfg.members()) * len(cfg.run.snapshots)
    chunks = chunk.plan(cfg.members(), cfg.run.batch_size, cfg.run.workers)
    return dict(wall=wall, cpu=cpu, samples=samples, chunks=len(chunks), batch=cfg.run.batch_size)


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument("--layers", type=int, default=16)
    ap.add_argument("--C-end", type=float, default=1.5)
    ap.add_argument("--pairs", type=int, default=1)
    a = ap.parse_args(argv)
    cfgs = configs(a.n, a.layers, a.C_end)
    same = [{k: m[k] for k in ("mu", "tau", "Cs")} for m in cfgs["shared"].members()] == \
        [{k: m[k] for k in ("mu", "tau", "Cs")} for m in cfgs["per member"].members()]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for p in range(a.pairs):
            order = ["shared", "per member"] if p % 2 == 0 else ["per member", "shared"]
            for what in order:
                r = timed_run(cfgs[what], Path(tmp) / f"{what.replace(' ', '_')}{p}")
                rows.append(dict(pair=p + 1, lattice=what, **r))
    print(f"n = {a.n}, {a.layers} layers (random design over Cs, tau, mu; the same draws both ways: {same}), "
          f"C_end = {a.C_end}, 2 snapshots, one worker, one thread")
    print("| pair | lattice | chunks (batch) | wall s | CPU s | wall s / sample | CPU s / sample |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['pair']} | {r['lattice']} | {r['chunks']} ({r['batch']}) | {r['wall']:.1f} | {r['cpu']:.1f} | "
              f"{r['wall'] / r['samples']:.3f} | {r['cpu'] / r['samples']:.3f} |")
    for p in range(1, a.pairs + 1):
        s, m = (next(r for r in rows if r["pair"] == p and r["lattice"] == k) for k in ("shared", "per member"))
        print(f"pair {p}: CPU per sample shared / per member = {s['cpu'] / m['cpu']:.2f}")
    return rows


if __name__ == "__main__":
    main()
