"""What the dataset costs: rasterization, statistics and writing, beside the run they come with.

Rows (per lattice size n, resolution R = 256; best of ``repeats`` timings):
- ``pixel map``: :func:`torchcrack.data.raster.lattice_map`, once per lattice and run;
- ``mask``: one crack mask from the map (a gather), and ``mask + PNG``: with the PNG written;
- ``statistics``: :func:`torchcrack.statistics.snapshot` (cells, network, junctions);
- ``writer add``: one sample as a run writes it (mask, PNG, fields e1 + slip, statistics, row);
- ``finalize``: metadata, series, overview and card of the scene's samples.
The pattern is a synthetic crack network with Fig. 7's density: triangles whose centroid is
within half a lattice spacing of a Voronoi edge of random seeds, one seed per 4 x 4 area.

Side by side (``scene``): the Fig. 7 scene (``quick``: the quick scene) run twice by
:func:`torchcrack.run.rundir.run`, ``[dataset] write`` on and off, same process, one after the
other; the overhead is the wall-time ratio minus 1.
Output: ``dataset.csv`` and ``dataset.md`` in ``out_dir``.
"""
from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

import numpy as np

from ..run import config as config_mod
from ..data import writer as dataset, raster, statistics
from .. import make_lattice
from ..loop.recorder import SERIES_COLUMNS
from . import report

COLUMNS = ["what", "n", "resolution", "triangles", "ms"]
FIG7 = dict(n=100, L=10 * math.sqrt(2), C_end=10.0, snapshots=[0.86, 0.97, 1.46, 10.0])
QUICK = dict(n=24, L=10.0, C_end=2.0, snapshots=[1.1, 1.3, 2.0])


def synthetic_pattern(lat, cell: float = 4.0, seed: int = 0) -> np.ndarray:
    """Broken mask (M,): triangles within half a spacing of the Voronoi edges of random seeds."""
    L = lat.params["L"]
    rng = np.random.default_rng(seed)
    seeds = rng.uniform(0, L, size=(max(2, int((L / cell) ** 2)), 2))
    c = lat.points[lat.triangles].mean(1)
    d = np.sort(np.linalg.norm(c[:, None] - seeds[None], axis=-1), axis=1)
    return (d[:, 1] - d[:, 0]) < L / lat.params["n"]


def _best(f, repeats: int) -> float:
    best = math.inf
    for _ in range(repeats):
        t = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t)
    return best * 1e3


def pieces(n: int, L: float, R: int = 256, repeats: int = 5, snapshots: int = 4) -> list[dict]:
    """Timings (ms) of each piece of the dataset at lattice size n, resolution R."""
    lat = make_lattice("random", n, L, 0.5, 0)
    broken = synthetic_pattern(lat)
    rng = np.random.default_rng(1)
    snap = dict(C=np.float64(1.46), broken=broken, e1=rng.random(lat.n_triangles) * 0.5,
                slipping=rng.random(lat.n_sites) < 0.5, w=rng.normal(size=(lat.n_sites, 2)))
    row = lambda what, ms: dict(what=what, n=n, resolution=R, triangles=lat.n_triangles, ms=ms)
    out = [row("pixel map", _best(lambda: raster.lattice_map(lat, R), repeats))]
    pm = raster.lattice_map(lat, R)
    out.append(row("mask", _best(lambda: raster.mask(pm, broken), repeats)))
    with tempfile.TemporaryDirectory() as tmp:
        out.append(row("mask + PNG", _best(lambda: dataset.write_png(Path(tmp) / "m.png", raster.mask(pm, broken)),
                                             repeats)))
        out.append(row("statistics", _best(lambda: statistics.snapshot(lat, broken, snap["slipping"]), repeats)))
        w = dataset.Writer(Path(tmp) / "dataset", lat, R, ("e1", "slip"), 5, snapshots)
        member = dict(member=0, mu=1.0, tau=0.01, Cs=0.5, seed=0)
        k = iter(range(10 ** 6))
        out.append(row("writer add (fields e1, slip)", _best(lambda: w.add(member, next(k) % snapshots, snap), repeats)))
        cfg = _config(n, L, 10.0, [1.0] * snapshots, True)
        run = Path(tmp)
        with open(run / "series.csv", "w") as f:
            f.write(",".join(SERIES_COLUMNS) + "\n")
            f.writelines(f"0,{i},{i * 1e-3},0.001,1.0,0,0,1,0\n" for i in range(10000))
        out.append(row(f"finalize ({snapshots} samples, 10k series rows)",
                       _best(lambda: dataset.finalize(run, cfg, cfg.members(), {}, True), max(1, repeats // 2))))
    return out


def _config(n, L, C_end, snapshots, write: bool):
    return config_mod.from_dict(dict(lattice=dict(n=n, L=L), model=dict(mu=1.0, tau=0.01, Cs=0.5),
                                     run=dict(name="bench", C_end=C_end, snapshots=sorted(set(snapshots)),
                                              images=True),
                                     dataset=dict(write=write)))


def scene(scene: dict) -> dict:
    """Wall seconds of one scene run with the dataset and without, one after the other."""
    from ..run import rundir
    walls = {}
    with tempfile.TemporaryDirectory() as tmp:
        for write in (False, True):
            cfg = _config(scene["n"], scene["L"], scene["C_end"], scene["snapshots"], write)
            t = time.perf_counter()
            rundir.run(cfg, Path(tmp) / f"write_{write}")
            walls[write] = time.perf_counter() - t
    return dict(without=walls[False], with_dataset=walls[True], overhead=walls[True] / walls[False] - 1)


def run(out_dir: str | Path, *, quick: bool = False, progress: bool = True, with_scene: bool = True) -> dict:
    """Measure the pieces at n = 100 (quick: 24) and, side by side, the scene; write dataset.csv / .md."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    say = report.Progress(progress, "bench dataset")
    sc = QUICK if quick else FIG7
    rows = pieces(sc["n"], sc["L"], repeats=3 if quick else 5, snapshots=len(sc["snapshots"]))
    for r in rows:
        say(f"n = {r['n']}, R = {r['resolution']}: {r['what']} {r['ms']:.2f} ms")
    lines = ["# Dataset cost", "", report.machine(), "",
             *report.md_table(rows, [("what", "piece"), ("n", "n"), ("triangles", "triangles"),
                                     ("resolution", "R"), ("ms", "ms")])]
    summary = {"_".join(r["what"].split(" (")[0].replace("+", " ").split()) + "_ms": round(r["ms"], 2) for r in rows}
    if with_scene:
        s = scene(sc)
        say(f"scene n = {sc['n']}: {s['without']:.1f} s without the dataset, {s['with_dataset']:.1f} s with "
            f"({100 * s['overhead']:+.1f} %)")
        rows.append(dict(what="scene without dataset (s)", n=sc["n"], resolution=256, triangles="", ms=s["without"] * 1e3))
        rows.append(dict(what="scene with dataset (s)", n=sc["n"], resolution=256, triangles="", ms=s["with_dataset"] * 1e3))
        lines += ["", f"Scene n = {sc['n']}, {len(sc['snapshots'])} snapshots, to C = {sc['C_end']:g}, side by side: "
                  f"{s['without']:.1f} s without the dataset, {s['with_dataset']:.1f} s with it: "
                  f"overhead {100 * s['overhead']:+.1f} %."]
        summary["scene_overhead_pct"] = round(100 * s["overhead"], 1)
    report.write_csv(out / "dataset.csv", rows, COLUMNS)
    report.write_text(out / "dataset.md", "\n".join(lines) + "\n")
    return summary
