"""Time per accepted layer-step against batch size and lattice size, beside scipy baselines.

Scene: Fig. 7's (L = 10 sqrt(2), mu = 1, tau = 0.01, Cs = 0.5, seed 0) at several n.
Per n, one layer is advanced to just before its first break (coarse steps to C = 0.85,
where nothing breaks, then default steps until the pass before the first removal); each
measurement window continues that state for a fixed number of accepted steps per layer with
the default settings, so it contains the first cracks (the expensive phase: a removal in most
steps, rejected trials, factor updates).

Methods per (n, B), per layer and accepted step (rejected trials included in the cost):
- ``torchcrack batched``: B copies of the state, their tau and Cs spread by +-5 % (so the
  layers desynchronize as in a sweep), in one :func:`torchcrack.simulate` call;
- ``torchcrack one at a time``: the same layers (up to ``SAMPLE`` of them, evenly spread)
  each in its own call; the per-layer time is their total over their steps;
- ``scipy CG (Jacobi, warm)`` and ``scipy splu (reused)``: the systems of layer 0's window,
  replayed one at a time: the K, right-hand side and initial guess of each accepted
  trial, ``scipy.sparse.linalg.cg`` with rtol = cg_tol warm-started from the previous U,
  or one ``splu`` factor per K (refactored when a triangle breaks; the factor of the
  window's first K is made before the timer), times solves per step.
  CHOLMOD (scikit-sparse) is used too when ``sksparse`` imports.
Timed: the loop of ``simulate`` (``Result.wall_seconds``: setup of operator and factors
excluded, it is paid once per run) and, for the baselines, solves and factorizations.

Also: rows for the shortcuts (Cs = inf skips slip; tau = 0 is a quasi-static cascade;
the calm phase before any slip or break, where U is extrapolated exactly and CG needs
0-1 iterations), and the memory traffic of the sparse products against the stream
bandwidth of a large numpy copy. Issue 10's calm pass against a plain step measured beside it
(:mod:`torchcrack.bench.calm`, splu's plain steps and, where CHOLMOD imports, CHOLMOD's: calm.csv
and a section; n = 10 and 40 in the full mode, a small case in the quick one).

Output: ``speed.csv`` (:data:`COLUMNS`) and ``speed.md`` in ``out_dir``.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import scipy.sparse.linalg as spla
import torch

from .. import Layers, MemoryRecorder, Settings, State, make_lattice, simulate
from ..linalg import solvers
from ..model.operator import build
from ..model.stiffness import Stiffness, assemble
from . import backends, report
from . import calm as calm_pass      # the module; `calm` is a State in run()

COLUMNS = ["section", "n", "unknowns", "method", "batch", "C0", "C1", "layer_steps", "ms_per_layer_step",
           "layer_steps_per_s", "solves_per_step", "cg_iters_per_solve", "breaks_per_step", "rejected_per_step"]
from .window import (CALM_C, FULL, PRE_C, QUICK, SAMPLE, SPREAD, Plan, _Stop,  # noqa: F401 (re-exported: speed.FULL ...)
                     repeat, restart, spread_layers, warm_states, window)


def _row(section, lat, method, batch, w: dict) -> dict:
    steps = max(w["steps"], 1)
    return dict(section=section, n=lat.params["n"], unknowns=2 * lat.n_sites, method=method, batch=batch,
                C0=w["C0"], C1=w["C1"], layer_steps=w["steps"], ms_per_layer_step=1e3 * w["wall"] / steps,
                layer_steps_per_s=w["steps"] / w["wall"] if w["wall"] > 0 else math.nan,
                solves_per_step=w["solves"] / steps, cg_iters_per_solve=w["iters"] / max(w["solves"], 1),
                breaks_per_step=w["breaks"] / steps, rejected_per_step=w["rejected"] / steps)


def one_at_a_time(op, layers: Layers, st: State, p: Plan) -> dict:
    """Up to SAMPLE of the layers, evenly spread, each in its own simulate call; summed."""
    idx = np.unique(np.linspace(0, layers.batch - 1, min(SAMPLE, layers.batch)).round().astype(int))
    parts = [window(op, Layers.of(layers.mu[j], layers.tau[j], layers.Cs[j]), st, p) for j in idx]
    tot = {k: sum(w[k] for w in parts) for k in ("wall", "steps", "solves", "iters", "breaks", "rejected")}
    return dict(tot, C0=parts[0]["C0"], C1=parts[0]["C1"], sampled=len(idx))


def record_systems(op, st: State, p: Plan) -> tuple[list, dict]:
    """Layer 0's first p.replay_steps accepted trials from st: (C, W before, alive before, U before) each."""
    layer = Layers.of(p.mu, p.tau, p.Cs)
    seen = [st]
    systems = []
    rec = MemoryRecorder()

    def hook(s: State) -> None:
        prev = seen[0]
        if int(s.steps[0]) > int(prev.steps[0]):      # an accepted pass
            systems.append((float(s.C[0]), prev.W[0].reshape(-1).numpy().copy(),
                            prev.alive[0].numpy().copy(), prev.U[0].reshape(-1).numpy().copy()))
        seen[0] = s
        if len(systems) >= p.replay_steps:
            raise _Stop

    try:
        simulate(op, layer, Settings(C_end=float(st.C[0]) + 1.0, cg_tol=p.cg_tol), state=restart(st),
                 recorder=rec, progress=hook)
    except _Stop:
        pass
    rejected = int(rec.arrivals()["rejected"].sum())
    return systems, dict(solves_per_step=1 + rejected / max(len(systems), 1))


def scipy_baselines(op, st: State, p: Plan) -> list[tuple[str, dict]]:
    """Per-solve cost of scipy CG (Jacobi, warm) and of reused direct factors on layer 0's systems."""
    systems, info = record_systems(op, st, p)
    rhs = []
    for C, W, alive, _ in systems:
        load = op.shrink_load(torch.as_tensor(alive)[:, None])
        rhs.append(op.rhs(torch.tensor([C], dtype=torch.float64), torch.as_tensor(W)[:, None], load)[:, 0].numpy())
    Ks, keys = {}, []
    for _, _, alive, _ in systems:
        key = alive.tobytes()
        if key not in Ks:
            Ks[key] = assemble(op, p.mu, alive).tocsc()   # assembly not timed: a scipy code updates K
        keys.append(key)
    per_step = info["solves_per_step"]
    out = []
    # (b) Jacobi CG, warm-started from the U before the step
    iters, t = 0, time.perf_counter()
    for (C, W, alive, U0), b, key in zip(systems, rhs, keys):
        K = Ks[key]
        Minv = 1.0 / K.diagonal()
        count = [0]
        spla.cg(K, b, x0=U0, rtol=p.cg_tol, maxiter=20000, M=spla.LinearOperator(K.shape, matvec=lambda x: Minv * x),
                callback=lambda _: count.__setitem__(0, count[0] + 1))
        iters += count[0]
    wall = time.perf_counter() - t
    k = len(systems)
    breaks = len(set(keys)) - 1
    span = (float(st.C[0]), systems[-1][0])
    out.append(("scipy CG (Jacobi, warm)", _scaled(wall, 0.0, k, per_step, iters, breaks, span)))
    # (c) direct factors, one per distinct K (a break = a refactorization), reused otherwise
    solvers = [("scipy splu (reused)", lambda K: spla.splu(K, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                                                           options=dict(SymmetricMode=True)).solve)]
    try:
        from sksparse.cholmod import cholesky
        solvers.append(("CHOLMOD (reused)", lambda K: cholesky(K)))
    except ImportError:
        pass
    for name, factor in solvers:
        # the window's first K was factored before it (once per run, amortized over ~1000 calm
        # steps); only the refactorizations after breaks are charged to the window
        made = {keys[0]: factor(Ks[keys[0]])}
        t_solve = t_factor = 0.0
        for b, key in zip(rhs, keys):
            if key not in made:
                t = time.perf_counter()
                made[key] = factor(Ks[key])
                t_factor += time.perf_counter() - t
            t = time.perf_counter()
            made[key](b)
            t_solve += time.perf_counter() - t
        out.append((name, _scaled(t_solve, t_factor, k, per_step, 0, breaks, span)))
    return out


def _scaled(t_solve: float, t_factor: float, k: int, per_step: float, iters: float, breaks: int, C: tuple) -> dict:
    """k replayed accepted trials -> their estimated cost with torchcrack's solves per accepted step
    (rejected trials cost one more solve each; factorizations are paid once per break)."""
    return dict(wall=t_solve * per_step + t_factor, steps=k, solves=k * per_step, iters=iters * per_step,
                breaks=breaks, rejected=k * (per_step - 1), C0=C[0], C1=C[1])


def stream_bandwidth(mb: int = 256, repeats: int = 5) -> float:
    """Bytes per second of a large numpy copy (read + write counted), best of ``repeats``."""
    src = np.ones(mb * 2**20 // 8)
    dst = np.empty_like(src)
    best = math.inf
    for _ in range(repeats):
        t = time.perf_counter()
        np.copyto(dst, src)
        best = min(best, time.perf_counter() - t)
    return 2 * src.nbytes / best


def product_traffic(lat, op, batches, repeats: int = 20) -> list[dict]:
    """Time and estimated bytes of one K X product (shared unbroken K, torch CSR via scipy) per batch size.

    Bytes per product: the CSR matrix read once (nnz values + column indices, row pointers)
    plus X read and K X written, (2N, B) float64 each; the broken-triangle correction is
    left out (no triangle is broken here).
    """
    stiff = Stiffness(op, torch.ones(max(batches), dtype=torch.float64))
    K = stiff.K0[0]
    nnz, n2 = int(K.values().numel()), op.n_unknowns
    mat_bytes = nnz * (K.values().element_size() + K.col_indices().element_size()) + \
        (n2 + 1) * K.crow_indices().element_size()
    rows = []
    for B in batches:
        alive = torch.ones(B, op.n_triangles, dtype=torch.bool)
        mv = Stiffness(op, torch.ones(B, dtype=torch.float64)).bind(alive)
        X = torch.randn(n2, B, dtype=torch.float64)
        cols = torch.arange(B)
        mv(X, cols)
        best = math.inf
        for _ in range(repeats):
            t = time.perf_counter()
            mv(X, cols)
            best = min(best, time.perf_counter() - t)
        moved = mat_bytes + 2 * n2 * B * 8
        rows.append(dict(n=lat.params["n"], nnz=nnz, batch=B, us_per_product=best * 1e6,
                         us_per_layer=best * 1e6 / B, MB_per_layer=moved / B / 1e6,
                         GB_s=moved / best / 1e9))
    return rows


def run(out_dir: str | Path, *, quick: bool = False, progress: bool = True, whole_run: bool = False) -> dict:
    """Measure every (n, B) and the shortcut rows; write speed.csv and speed.md; return a summary.

    Also the factor backends side by side (:mod:`torchcrack.bench.backends`: backends.csv,
    split.csv) and, with ``whole_run``, a whole scene per backend (whole.csv) and whole runs of a
    batch against its layers alone (batch_runs.csv)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    say = report.Progress(progress, "bench speed")
    p = QUICK if quick else FULL
    t_all = time.perf_counter()
    rows, traffic, states, back = [], [], {}, []
    bandwidth = stream_bandwidth(64 if quick else 256)
    say(f"stream bandwidth (numpy copy) {bandwidth / 1e9:.1f} GB/s")
    for n in p.ns:
        lat = make_lattice("random", n, p.L, 0.5, 0)
        op = build(lat)
        calm, crack = warm_states(lat, op, p)
        states[n] = (lat, op, calm, crack)
        say(f"n = {n}: {lat.n_sites} sites; first break follows C = {float(crack.C[0]):.4f}")
        for B in p.batches:
            layers = spread_layers(p, B)
            st = repeat(crack, B)
            w = window(op, layers, st, p)
            rows.append(_row("batch", lat, "torchcrack batched", B, w))
            if B > 1:
                a = one_at_a_time(op, layers, crack, p)
                rows.append(_row("batch", lat, f"torchcrack one at a time ({a['sampled']} of {B})", B, a))
            say(f"n = {n}, B = {B}: {rows[-1 if B == 1 else -2]['ms_per_layer_step']:.2f} ms/layer-step batched"
                + (f", {rows[-1]['ms_per_layer_step']:.2f} one at a time" if B > 1 else ""))
        for name, w in scipy_baselines(op, crack, p):
            rows.append(_row("batch", lat, name, 1, w))
            say(f"n = {n}: {name} {rows[-1]['ms_per_layer_step']:.2f} ms/layer-step")
        traffic += product_traffic(lat, op, p.batches)
        back += backends.backend_rows(n, lat, op, crack, p, p.batches, window, spread_layers, repeat)
    # shortcuts, one layer at shortcut_n
    lat, op, calm, crack = states[p.shortcut_n]
    base = Layers.of(p.mu, p.tau, p.Cs)
    for label, layers, st in [("cracking window, Cs = 0.5, tau = 0.01", base, crack),
                              ("cracking window, Cs = inf (slip skipped)", Layers.of(p.mu, p.tau, math.inf), crack),
                              ("cracking window, tau = 0 (quasi-static cascade)", Layers.of(p.mu, 0.0, p.Cs), crack),
                              (f"calm window at C = {CALM_C} (no slip, no break)", base, calm)]:
        rows.append(_row("shortcut", lat, label, 1, window(op, layers, st, p)))
        say(f"shortcut {label}: {rows[-1]['ms_per_layer_step']:.2f} ms/layer-step")
    B = _target_batch(p)
    rows.append(_row("shortcut", lat, f"calm window at C = {CALM_C}, batched", B,
                     window(op, spread_layers(p, B), repeat(calm, B), p)))
    say(f"shortcut calm window, B = {B}: {rows[-1]['ms_per_layer_step']:.2f} ms/layer-step")
    split, factors, whole, batches = _backend_extras(p, states, say, whole_run, quick)
    # issue 10's calm-pass targets against the plain step (splu; CHOLMOD's beside it where it
    # imports; a small case in the quick mode)
    small = dict(ns=(10,), batches=(1, 4), reps=1, steps=200) if quick else {}
    calm_rows = calm_pass.calm_vs_plain(say=say, **small)
    total = time.perf_counter() - t_all
    report.write_csv(out / "speed.csv", rows, COLUMNS)
    report.write_csv(out / "backends.csv", back, list(back[0]))
    report.write_csv(out / "split.csv", split, list(split[0]))
    if whole:
        report.write_csv(out / "whole.csv", whole, list(whole[0]))
    if batches:
        report.write_csv(out / "batch_runs.csv", batches, list(batches[0]))
    report.write_csv(out / "calm.csv", calm_rows, list(calm_rows[0]))
    report.write_text(out / "speed.md", _markdown(p, rows, traffic, bandwidth, total, quick, whole, calm_rows)
                      + "\n".join(backends.markdown(back, split, whole, report.md_table, factors, batches)) + "\n"
                      + _calm_markdown(calm_rows))
    report.write_csv(out / "factors.csv", factors, list(factors[0]))
    summary = dict(rows=len(rows), seconds=round(total, 1), stream_GB_s=round(bandwidth / 1e9, 1))
    tgt = _targets(p, rows)
    summary.update({k: v for k, v in tgt.items() if k in ("batched_ms", "splu_ms", "cg_ms")})
    summary["files"] = "speed.csv speed.md backends.csv split.csv factors.csv calm.csv" + (
        " whole.csv batch_runs.csv" if whole else "")
    from . import dataset_cost                  # the dataset's section: its own dataset.csv / dataset.md
    summary.update(dataset_cost.run(out, quick=quick, progress=progress, with_scene=not quick))
    summary["files"] += " dataset.csv dataset.md"
    return summary


def _backend_extras(p: Plan, states: dict, say, whole_run: bool, quick: bool):
    """The step's time split at shortcut_n (B = 1 and the target batch), and the opt-in whole runs
    (one per backend, and batches against layers alone: :func:`backends.batch_runs`)."""
    lat, op, _, crack = states[p.shortcut_n]
    split, factors = [], backends.factor_table(op)
    for f in factors:
        say(f"factor n = {p.shortcut_n}, {f['solver']}: factor {f['factor_ms']:.1f} ms, solve {f['solve_ms_k1']:.2f} ms")
    for B in sorted({1, _target_batch(p)}):
        split += backends.step_split(lat, op, crack, p, B, window, spread_layers, repeat)
        for r in split[-len(backends.installed()):]:
            say(f"split n = {r['n']}, B = {B}, {r['solver']}: {r['ms_per_layer_trial']:.2f} ms/layer-trial = solve "
                f"{r['solve_ms']:.2f} + product {r['product_ms']:.2f} + rest {r['rest_ms']:.2f}")
    if not whole_run:
        return split, factors, None, None
    return split, factors, backends.whole_run(quick, say), backends.batch_runs(quick, say)


def _pick(rows, n, method, batch=None):
    return next((r for r in rows if r["n"] == n and r["method"].startswith(method)
                 and (batch is None or r["batch"] == batch)), None)


def _target_batch(p: Plan) -> int:
    return 16 if 16 in p.batches else max(p.batches)


def _targets(p: Plan, rows: list[dict]) -> dict:
    """Numbers for the targets: n = shortcut_n (100 in the full mode) and batch 16 (or the largest)."""
    n = p.shortcut_n
    B = _target_batch(p)
    bt, lu, cg = (_pick(rows, n, "torchcrack batched", B), _pick(rows, n, "scipy splu"),
                  _pick(rows, n, "scipy CG"))
    calm = next((r for r in rows if r["section"] == "shortcut" and r["method"].startswith("calm")
                 and r["batch"] == B), None)
    return dict(n=n, B=B, batched_ms=round(bt["ms_per_layer_step"], 3), splu_ms=round(lu["ms_per_layer_step"], 3),
                cg_ms=round(cg["ms_per_layer_step"], 3), calm_ms=calm["ms_per_layer_step"] if calm else math.nan,
                steps_per_run=10.0 / 1e-3)   # accepted steps at dt = dt_max: a lower bound


def _fig7_target(whole: list[dict] | None, quick: bool) -> str:
    """The target line of the Fig. 7 scene to C = 10, from the whole runs when this invocation made them."""
    head = "- `configs/fig7.toml` to C = 10 in under 5 minutes on 2 cores: "
    if not whole:
        return head + "not run without `--whole-run` (or time `torchcrack run configs/fig7.toml`)."
    if quick:
        return head + "not measured in the quick mode (its whole runs are a small scene)."
    best = solvers.resolve("auto")
    r = next((w for w in whole if w["solver"] == best), whole[0])
    ok = r["wall_s"] < 300
    return (head + f"{r['wall_s']:.1f} s with {r['solver']}, the backend a run picks here "
            f"({'met' if ok else 'NOT met'}; the scene without its snapshots, \"Whole run per backend\" below).")


def _calm_markdown(calm_rows: list[dict]) -> str:
    """The section of the calm pass against a plain step."""
    lines = ["", "## Calm pass against a plain step (issue 10)", "",
             "torchcrack's calm window (steps from C = 0.05, nothing slips or breaks, most of them taken ahead by "
             "`torchcrack.loop.ahead`; the best of the repeats, "
             "wall ms per layer-trial) against the plain step the issue states its targets by: the expert's "
             "script on the same lattice with scipy's `splu` (its defaults), one solve per step; beside it the "
             "same script with `splu` in torchcrack's symmetric-mode options and with one CHOLMOD factor, stricter "
             "bars with no verdict (NaN where scikit-sparse does not import). A plain step is the median of the "
             "repeats' differences of two runs; alternating "
             "(`torchcrack.bench.calm`; 3 repeats in the full mode, 1 in the quick one).", ""]
    lines += report.md_table(calm_rows, [("n", "n"), ("sites", "sites"), ("batch", "B"), ("calm_ms", "torchcrack ms"),
                                         ("plain_ms", "plain step (splu) ms"), ("ratio", "ratio"),
                                         ("bound", "target (at most)"), ("met", "met"),
                                         ("symmetric_ms", "plain step (splu, symmetric) ms"),
                                         ("symmetric_ratio", "ratio"),
                                         ("cholmod_ms", "plain step (CHOLMOD) ms"), ("cholmod_ratio", "ratio")])
    return "\n".join(lines) + "\n"


def _markdown(p: Plan, rows, traffic, bandwidth, total, quick, whole: list[dict] | None = None,
              calm_rows: list[dict] = ()) -> str:
    t = _targets(p, rows)
    cols = [("n", "n"), ("unknowns", "unknowns"), ("method", "method"), ("batch", "B"), ("C0", "C from", 5),
            ("C1", "C to", 5), ("layer_steps", "layer-steps"), ("ms_per_layer_step", "ms / layer-step"),
            ("layer_steps_per_s", "layer-steps / s"), ("solves_per_step", "solves / step"),
            ("cg_iters_per_solve", "CG it / solve"), ("breaks_per_step", "breaks / step"),
            ("rejected_per_step", "rejected / step")]
    try:
        import sksparse  # noqa: F401
        chol = "CHOLMOD (scikit-sparse) imported and is in the table."
    except ImportError:
        chol = "CHOLMOD: `sksparse` does not import on this machine, so only scipy `splu` is measured."
    # minutes = ms per layer-step x 1e-3 x 16 layers x accepted steps per layer / 60
    sweep_lo = t["calm_ms"] * 1e-3 * 16 * t["steps_per_run"] / 60
    sweep_hi = t["batched_ms"] * 1e-3 * 16 * t["steps_per_run"] / 60
    lines = [f"# Speed per accepted layer-step{' (quick)' if quick else ''}", "",
             f"Machine: {report.machine()}.", f"Whole benchmark: {total:.0f} s.", "",
             f"Scene: Fig. 7 (L = {p.L:.6g}, mu = {p.mu}, tau = {p.tau}, Cs = {p.Cs}, seed 0), default Settings "
             f"(cg_tol {p.cg_tol:g}, factor preconditioner, float64). Each window is {p.passes} accepted steps per layer "
             f"(B x {p.passes} layer-steps; a first, untimed pass of the loop before) from the pass before the layer's first break, "
             f"so it contains the first cracks (a removal in most steps). Batched layers have tau and Cs "
             f"spread by +-{SPREAD * 50:.0f} % to desynchronize. 'one at a time' runs up to {SAMPLE} of the batch's "
             f"layers (evenly spread), each alone. scipy rows replay layer 0's first {p.replay_steps} accepted "
             f"systems of the same window one at a time (K, rhs and warm start of each trial; K assembly untimed), "
             f"scaled by torchcrack's solves per accepted step; splu factors once per distinct K (the first before the timer; refactored after each "
             f"break). {chol} Times: the simulate loop (setup excluded) and the scipy solves/factorizations. "
             f"The machine is shared: read ratios, not absolutes.", "",
             "## Per layer and accepted step", ""]
    lines += report.md_table([r for r in rows if r["section"] == "batch"], cols)
    lines += ["", f"## Shortcuts (n = {p.shortcut_n}; B = 1 unless stated)", ""]
    lines += report.md_table([r for r in rows if r["section"] == "shortcut"], cols)
    lines += ["", "## Memory traffic of one K X product", "",
              f"Stream bandwidth (large numpy copy, read + write): {bandwidth / 1e9:.1f} GB/s. Bytes per product = "
              "CSR matrix (values + column indices + row pointers, int64 indices) read once for all B columns, plus X "
              "read and K X written ((2N, B) float64 each). Fraction = achieved / stream bandwidth.", ""]
    for r in traffic:
        r["fraction"] = r["GB_s"] * 1e9 / bandwidth
    lines += report.md_table(traffic, [("n", "n"), ("nnz", "nnz(K)"), ("batch", "B"), ("us_per_product", "us / product"),
                                       ("us_per_layer", "us / layer"), ("MB_per_layer", "MB / layer"),
                                       ("GB_s", "GB/s achieved"), ("fraction", "of stream")])
    ok_c = t["batched_ms"] <= t["splu_ms"]
    ok_b = t["cg_ms"] >= 20 * t["batched_ms"]
    lines += ["", "## Targets (benchmarks, not tests)", "",
              f"- n = {t['n']}, batch {t['B']}: torchcrack {t['batched_ms']:.2f} ms per layer-step; scipy splu reused "
              f"{t['splu_ms']:.2f} ms ({'met' if ok_c else 'NOT met'}: at most splu); scipy Jacobi CG {t['cg_ms']:.2f} "
              f"ms = {t['cg_ms'] / t['batched_ms']:.1f}x ({'met' if ok_b else 'NOT met'}: at least 20x).",
              _fig7_target(whole, quick),
              f"- 16-layer sweep at n = {t['n']} to C = 10 in under 30 minutes: ESTIMATE {sweep_lo:.1f}-{sweep_hi:.1f} "
              f"min = 16 layers x {t['steps_per_run']:.0f} accepted steps (C_end / dt_max; cracking adds rejected "
              f"trials and shorter steps, priced into the per-step times) x {t['calm_ms']:.2f} ms (calm window, "
              f"batch {t['B']}) ... {t['batched_ms']:.2f} ms (cracking window, batch {t['B']}) per layer-step. "
              f"An estimate, not a measured run: the calm phase (C < ~1) is about a tenth of the run, the rest is "
              f"the post-crack phase, whose step cost lies between these two."]
    lines += calm_pass.target_lines(list(calm_rows))
    return "\n".join(lines) + "\n"
