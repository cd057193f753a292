"""The factor backends side by side (issue 10): per-layer trial time, the step's time split, whole runs.

- :func:`backend_rows`: for every installed backend of :mod:`torchcrack.linalg.solvers`, the batched
  cracking window of :mod:`torchcrack.bench.speed` (same states, same passes) per (n, B),
  plus the backend's own single-column solve on that n's unbroken K (the unit of the
  per-trial target).
- :func:`step_split`: one cracking window of B layers with the preconditioner's solves and
  the products with K timed apart: solve / product / rest of the loop, per layer-trial.
- :func:`batch_vs_alone`: B layers of one scene in one ``simulate`` call against some of them
  alone, per layer, in CPU and wall time (the issue's batching target).
- :func:`whole_run`: one scene from C = 0 to C_end, once per backend, in one invocation
  (opt-in: ``torchcrack bench speed --whole-run``; the Fig. 7 scene to C = 10 takes minutes).
Times are wall seconds of ``simulate``'s loop (``Result.wall_seconds``) unless stated.
"""
from __future__ import annotations

import contextlib
import math
import time

import numpy as np

from .. import Layers, Settings, make_lattice, simulate
from ..linalg import precond, solvers
from ..loop import stepping
from . import window
from ..model.stiffness import assemble

WHOLE_FULL = dict(n=100, L=10 * math.sqrt(2), C_end=10.0, snapshots=(0.86, 0.97, 1.46, 10.0))   # configs/fig7.toml
WHOLE_QUICK = dict(n=16, L=10.0, C_end=1.6, snapshots=())


def installed() -> list[str]:
    """Installed backends, best first."""
    return [s for s in solvers.SOLVERS[1:] if solvers.installed(s)]


def solve_ms(op, solver: str, repeats: int = 20) -> float:
    """Median ms of one single-column solve with a factor of the unbroken K (mu = 1)."""
    F = solvers.FACTOR[solver](assemble(op, 1.0))
    b = np.random.default_rng(0).standard_normal(op.n_unknowns)
    F.solve(b)                                  # warm-up
    return _median_ms(lambda: F.solve(b), repeats)


def _median_ms(f, repeats: int) -> float:
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return 1e3 * float(np.median(ts))


def factor_table(op, columns=(1, 4, 16, 64), repeats: int = 5) -> list[dict]:
    """Per installed backend on this lattice's unbroken K (mu = 1): factor ms; ms per column of
    one multi-column solve call with k columns, and whether its first column equals the
    single-column solve bit for bit; ms of a rank-3 downdate (CHOLMOD only)."""
    K = assemble(op, 1.0)
    rng = np.random.default_rng(0)
    rows = []
    for s in installed():
        make = solvers.FACTOR[s]
        row = dict(n_unknowns=op.n_unknowns, solver=s, factor_ms=_median_ms(lambda: make(K), max(2, repeats // 2)))
        F = make(K)
        for k in columns:
            R = rng.standard_normal((op.n_unknowns, k)) if k > 1 else rng.standard_normal(op.n_unknowns)
            R = np.ascontiguousarray(R) if s == "cholespy" else np.asfortranarray(R)
            row[f"solve_ms_k{k}"] = _median_ms(lambda: F.solve(R), repeats) / k
            if k > 1:
                row[f"bitwise_k{k}"] = bool(np.array_equal(F.solve(R)[:, 0], F.solve(np.ascontiguousarray(R[:, 0]))))
        if s == "cholmod":
            import scipy.sparse as sp
            ms = []
            for m in rng.choice(op.n_triangles, 20, replace=False):
                w = float(op.tri_area[m]) * np.array([1.0, 1.0, 1.0])
                vals = (op.tri_coef[m].double().numpy() * np.sqrt(w)[:, None]).T
                C = sp.csc_matrix((vals.ravel(), (np.repeat(op.tri_dofs[m].numpy(), 3), np.tile(np.arange(3), 6))),
                                  shape=(op.n_unknowns, 3))
                t = time.perf_counter()
                F.downdate(C)
                ms.append(1e3 * (time.perf_counter() - t))
            row["downdate_ms"] = float(np.median(ms))
        rows.append(row)
    return rows


def backend_rows(n, lat, op, crack, p, batches, window, spread_layers, repeat) -> list[dict]:
    """Per installed backend and B: ms per layer-trial of the batched cracking window.

    ``window``, ``spread_layers`` and ``repeat`` are :mod:`torchcrack.bench.speed`'s, passed in
    so the windows are the very ones of its table."""
    rows = []
    for s in installed():
        one = solve_ms(op, s)
        for B in batches:
            w = window(op, spread_layers(p, B), repeat(crack, B), p, solver=s)
            trials = max(w["solves"], 1)
            rows.append(dict(n=n, unknowns=op.n_unknowns, solver=s, batch=B, trials=w["solves"],
                             ms_per_layer_trial=1e3 * w["wall"] / trials,
                             ms_per_layer_step=1e3 * w["wall"] / max(w["steps"], 1),
                             solve_ms=one, trial_over_solve=1e3 * w["wall"] / trials / one))
    return rows


@contextlib.contextmanager
def _timed(clock: dict):
    """Time the factor preconditioner's applications and the K products of simulate (bench only)."""
    registry = precond.PRECONDITIONERS
    make_pc, bind = registry["factor"], stepping.Stiffness.bind

    def timed(f, key):
        def g(*a, **k):
            t = time.perf_counter()
            out = f(*a, **k)
            clock[key] += time.perf_counter() - t
            return out
        return g

    def pc(*a, **k):
        P = make_pc(*a, **k)
        return _Proxy(P, timed(type(P).__call__, "solve"))

    def bound(self, alive):
        return timed(bind(self, alive), "product")

    registry["factor"], stepping.Stiffness.bind = pc, bound
    try:
        yield clock
    finally:
        registry["factor"], stepping.Stiffness.bind = make_pc, bind


class _Proxy:
    """A preconditioner whose calls go through ``call(P, R, cols)``; everything else is P's."""

    def __init__(self, P, call):
        object.__setattr__(self, "_P", P)
        object.__setattr__(self, "_call", call)

    def __call__(self, R, cols):
        return self._call(self._P, R, cols)

    def apply(self, alive):
        """The proxy itself (a factor preconditioner's ``apply`` returns itself), so CG's calls are timed."""
        self._P.apply(alive)
        return self

    def __getattr__(self, k):
        return getattr(self._P, k)


def step_split(lat, op, crack, p, B, window, spread_layers, repeat) -> list[dict]:
    """Per installed backend: ms per layer-trial of the window split into solve / product / rest."""
    rows = []
    for s in installed():
        clock = dict(solve=0.0, product=0.0)
        with _timed(clock):
            w = window(op, spread_layers(p, B), repeat(crack, B), p, solver=s)
        # the window's first pass is untimed; its share of the clocks is one pass in 1 + timed passes
        share = w["passes"] / (w["passes"] + 1)
        trials = max(w["solves"], 1)
        solve, prod = 1e3 * clock["solve"] * share / trials, 1e3 * clock["product"] * share / trials
        total = 1e3 * w["wall"] / trials
        rows.append(dict(n=lat.params["n"], solver=s, batch=B, ms_per_layer_trial=total, solve_ms=solve,
                         product_ms=prod, rest_ms=max(total - solve - prod, 0.0)))
    return rows


def batch_vs_alone(n: int = 40, B: int = 16, C_end: float = 1.3, sample: int = 4, pairs: int = 2,
                   say=print, lattice=None) -> list[dict]:
    """Per layer, B layers of the Fig. 7 scene at n in one batch against ``sample`` of them alone.

    The layers are :func:`torchcrack.bench.window.spread_layers`' (tau and Cs spread by +-5 %),
    default settings to C_end; one process, the simulate calls timed by process time (CPU) and
    wall clock, setup included. Pair k runs the batch first for even k, the single layers first
    for odd k. Each row: the pair's per-layer times, their ratios batch / alone, and whether every
    sampled layer alone equals its batch row bit for bit (series and final u). ``lattice``: the
    scene's lattice at n, if the caller has it already."""
    p = window.FULL
    lat = lattice if lattice is not None else make_lattice("random", n, p.L, 0.5, 0)
    layers = window.spread_layers(p, B)
    picks = np.unique(np.linspace(0, B - 1, sample).round().astype(int)).tolist()
    settings = Settings(C_end=C_end)

    def timed(lay):
        t, c = time.perf_counter(), time.process_time()
        r = simulate(lat, lay, settings)
        return r, time.process_time() - c, time.perf_counter() - t

    rows = []
    for k in range(pairs):
        out = {}
        for what in (("batch", "alone") if k % 2 == 0 else ("alone", "batch")):
            if what == "batch":
                out["batch"] = timed(layers)
            else:
                out["alone"] = [timed(Layers.of(float(layers.mu[b]), float(layers.tau[b]), float(layers.Cs[b])))
                                for b in picks]
        rb, cpu_b, wall_b = out["batch"]
        same = all(np.array_equal(ra.series["n_broken"], rb.series["n_broken"][rb.series["member"] == b])
                   and np.array_equal(ra.series["energy"], rb.series["energy"][rb.series["member"] == b])
                   and bool((ra.state.u[0] == rb.state.u[b]).all()) for (ra, _, _), b in zip(out["alone"], picks))
        cpu_a = sum(c for _, c, _ in out["alone"]) / len(picks)
        wall_a = sum(w for _, _, w in out["alone"]) / len(picks)
        rows.append(dict(pair=k + 1, n=n, batch=B, C_end=C_end, cpu_per_layer_batch=cpu_b / B, cpu_alone=cpu_a,
                         cpu_ratio=cpu_b / B / cpu_a, wall_per_layer_batch=wall_b / B, wall_alone=wall_a,
                         wall_ratio=wall_b / B / wall_a, bitwise=same))
        say(f"pair {k + 1}: per layer CPU {cpu_b / B:.2f} s in the batch vs {cpu_a:.2f} s alone "
            f"({rows[-1]['cpu_ratio']:.2f}), wall {rows[-1]['wall_ratio']:.2f}; bit for bit: {same}")
    return rows


# (n, C_end, pairs) of the whole-run batch rows: the lattices either side of chunk.ALONE_SITES
BATCH_RUNS_FULL = dict(ns=(40, 60, 100), C_end=1.5, pairs=2)
BATCH_RUNS_QUICK = dict(ns=(16,), C_end=1.2, pairs=1)


def batch_runs(quick: bool, say=print) -> list[dict]:
    """Whole runs (C = 0 to C_end) of a batch against its layers alone, at each n of the plan, with the
    batch ``[run] batch_size = 0`` resolves to there (:func:`torchcrack.run.chunk.auto_batch`), or 2 where
    that is 1 (to show what a batch would cost); :func:`batch_vs_alone`'s rows, each with ``auto``."""
    from ..run import chunk
    plan = BATCH_RUNS_QUICK if quick else BATCH_RUNS_FULL
    rows = []
    for n in plan["ns"]:
        lat = make_lattice("random", n, window.FULL.L, 0.5, 0)
        sites = lat.n_sites
        auto = chunk.auto_batch(sites)
        B = auto if auto > 1 else 2
        say(f"whole-run batch n = {n} ({sites} sites, auto batch {auto}): batch of {B} against alone, "
            f"to C = {plan['C_end']:g}")
        for r in batch_vs_alone(n, B, C_end=plan["C_end"], sample=min(B, 4), pairs=plan["pairs"], say=say,
                                lattice=lat):
            rows.append(dict(r, sites=sites, auto=auto))
    return rows


def whole_run(quick: bool, say=print) -> list[dict]:
    """The scene (Fig. 7's in the full mode) from C = 0 to C_end once per installed backend."""
    sc = WHOLE_QUICK if quick else WHOLE_FULL
    lat = make_lattice("random", sc["n"], sc["L"], 0.5, 0)
    rows = []
    for s in installed():
        t, cpu = time.perf_counter(), time.process_time()
        r = simulate(lat, Layers.of(1.0, 0.01, 0.5), Settings(C_end=sc["C_end"], snapshots=sc["snapshots"], solver=s))
        total, cpu = time.perf_counter() - t, time.process_time() - cpu
        rows.append(dict(n=sc["n"], C_end=sc["C_end"], solver=s, wall_s=total, cpu_s=cpu, loop_s=r.wall_seconds,
                         solves=r.solves, broken=int(r.n_broken[0]), first_break_C=float(r.first_break_C[0])))
        say(f"whole run n = {sc['n']} to C = {sc['C_end']:g}, {s}: {total:.1f} s wall, {cpu:.1f} s cpu, "
            f"{int(r.n_broken[0])} broken")
    base = next((r for r in rows if r["solver"] == "superlu"), None)
    for r in rows:
        r["vs_superlu"] = r["wall_s"] / base["wall_s"] if base else math.nan
        r["cpu_vs_superlu"] = r["cpu_s"] / base["cpu_s"] if base else math.nan
    return rows


def markdown(rows: list[dict], split: list[dict], whole: list[dict] | None, md_table,
             factors: list[dict] = (), batches: list[dict] | None = None) -> list[str]:
    """The backend sections of window.md."""
    lines = ["", "## Factor backends (issue 10)", ""]
    if factors:
        cols = [("n_unknowns", "unknowns"), ("solver", "solver"), ("factor_ms", "factor ms")]
        cols += [(k, k.replace("solve_ms_k", "solve ms/col, k = ")) for k in factors[0] if k.startswith("solve_ms_k")]
        cols += [(k, k.replace("bitwise_k", "k = ") + " col 0 bitwise") for k in factors[0] if k.startswith("bitwise_k")]
        cols += [("downdate_ms", "rank-3 downdate ms")]
        lines += ["The unbroken K (mu = 1): factor, one solve call with k columns (ms per column), whether "
                  "its first column equals a single-column solve bit for bit, and CHOLMOD's rank-3 downdate "
                  "(one broken triangle; medians).", ""]
        lines += md_table(factors, cols) + [""]
    lines += [
             "Per layer and trial (accepted and rejected) in the batched cracking window of the table above, "
             "per installed backend (`[run] solver`); `solve ms` is one single-column solve of that backend "
             "with the factor of the unbroken K, `trial / solve` the ratio of the two.", ""]
    lines += md_table(rows, [("n", "n"), ("solver", "solver"), ("batch", "B"), ("trials", "layer-trials"),
                             ("ms_per_layer_trial", "ms / layer-trial"), ("ms_per_layer_step", "ms / layer-step"),
                             ("solve_ms", "solve ms"), ("trial_over_solve", "trial / solve")])
    lines += ["", "### The step's time split", "",
              "The same window with the preconditioner's solves and the products with K (CG's, two per "
              "one-iteration solve) timed apart; rest = everything else of the loop.", ""]
    lines += md_table(split, [("n", "n"), ("solver", "solver"), ("batch", "B"), ("ms_per_layer_trial", "ms / layer-trial"),
                              ("solve_ms", "solve"), ("product_ms", "product"), ("rest_ms", "rest")])
    if whole:
        lines += ["", "### Whole run per backend", "",
                  "One layer of the scene from C = 0 (wall and process cpu seconds of the simulate call, setup "
                  "included), same invocation; on a shared machine the cpu ratio is the steadier one.", ""]
        lines += md_table(whole, [("n", "n"), ("C_end", "C_end"), ("solver", "solver"), ("wall_s", "wall s"),
                                  ("cpu_s", "cpu s"), ("loop_s", "loop s"), ("solves", "solves"),
                                  ("broken", "broken"), ("first_break_C", "first break C"),
                                  ("vs_superlu", "wall / superlu"), ("cpu_vs_superlu", "cpu / superlu")])
    if batches:
        lines += ["", "### Batches over whole runs", "",
                  "Layers of the scene (tau and Cs spread by +-5 %) from C = 0 to C_end in one batch against "
                  "up to 4 of them alone, one process, CPU seconds per layer (setup included); pairs alternate "
                  "which goes first. `auto` is what `[run] batch_size = 0` gives at that n: a batch ratio "
                  "above 1 where auto batches, or below 1 where it runs layers alone, says the default is "
                  "off on this machine. `bitwise`: every layer alone equals its batch row.", ""]
        lines += md_table(batches, [("n", "n"), ("sites", "sites"), ("auto", "auto"), ("batch", "B"),
                                    ("C_end", "C_end"), ("pair", "pair"), ("cpu_per_layer_batch", "batch s / layer"),
                                    ("cpu_alone", "alone s / layer"), ("cpu_ratio", "batch / alone (cpu)"),
                                    ("wall_ratio", "batch / alone (wall)"), ("bitwise", "bitwise")])
    return lines
