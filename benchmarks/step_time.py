"""Time of one accepted step per layer at n = 100, batch 1, 4, 16, against scipy one layer at a time.

The scene is Fig. 7's (L = 10 sqrt(2), mu = 1, tau = 0.01, Cs = 0.5). One layer is first run to
C = C0 (in the cracking phase, where steps are expensive); the benchmark then continues B copies
of that state for a window of C and divides the wall time by the accepted layer-steps (rejected
trials included in the cost). Baselines solve the systems of the same window one layer at a time
with scipy at the same tolerance: (a) Jacobi-preconditioned CG warm-started from the previous U,
(b) a sparse direct factorization (splu) reused between breaks, refactored at each break.
Writes benchmarks/step_time.md (the table and the machine).

    python benchmarks/step_time.py [--quick]
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import os
import platform
import time
from pathlib import Path

import numpy as np
import scipy
import scipy.sparse.linalg as spla
import torch

import torchcrack as tc
from torchcrack import operator, stiffness


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="n = 40 and a short window")
    ap.add_argument("--out", default=str(Path(__file__).with_suffix(".md")))
    args = ap.parse_args()
    n, L = (40, 10 * math.sqrt(2) * 0.4) if args.quick else (100, 10 * math.sqrt(2))
    C0, window = (1.2, 0.005) if args.quick else (1.03, 0.005)
    lat = tc.make_lattice("random", n, L, 0.5, 0)
    params = dict(mu=1.0, tau=0.01, Cs=0.5)
    settings = tc.Settings(C_end=C0)
    t = time.perf_counter()
    warm = tc.simulate(lat, tc.Layers.of(**params), settings)
    print(f"lattice n={n}: {lat.n_sites} sites, {lat.n_triangles} triangles; warm-up to C={C0} "
          f"({int(warm.n_broken[0])} broken) took {time.perf_counter() - t:.1f} s", flush=True)
    rows = []
    for B in (1, 4, 16):
        st = tc.State(**{f.name: getattr(warm.state, f.name).repeat(B, *([1] * (getattr(warm.state, f.name).dim() - 1)))
                         for f in dataclasses.fields(warm.state)})
        st = st.set(next_target=torch.zeros(B, dtype=torch.int64))
        layers = tc.Layers.of(**{k: [v] * B for k, v in params.items()})
        s = dataclasses.replace(settings, C_end=C0 + window)
        t = time.perf_counter()
        res = tc.simulate(lat, layers, s, state=st)
        wall = time.perf_counter() - t
        steps = len(res.series["C"])
        rows.append(("torchcrack batched CG (factor precond.)", B, wall / steps * 1e3, steps / B,
                     res.solves / steps, float(np.mean(res.series["cg_iters"]))))
        print(rows[-1], flush=True)
    # scipy baselines on the systems of the same window, layer 0, one layer at a time
    one = tc.simulate(lat, tc.Layers.of(**params), dataclasses.replace(settings, C_end=C0 + window),
                      state=warm.state.set(next_target=torch.zeros(1, dtype=torch.int64)))
    op = operator.build(lat)
    alive0 = warm.state.alive[0].numpy()
    K = stiffness.assemble(op, 1.0, alive0).tocsc()
    W = warm.state.W[0].reshape(-1).numpy()
    U = warm.state.U[0].reshape(-1).numpy()
    mu = torch.tensor([1.0], dtype=torch.float64)
    C_values = one.series["C"]
    load = op.shrink_load(torch.as_tensor(alive0)[:, None])

    def rhs(C):
        return op.rhs(torch.tensor([C], dtype=torch.float64), torch.as_tensor(W)[:, None], load)[:, 0].numpy()

    Minv = 1.0 / K.diagonal()
    M = spla.LinearOperator(K.shape, matvec=lambda x: Minv * x)
    t = time.perf_counter()
    x, iters = U.copy(), []
    for C in C_values:
        count = [0]
        x, info = spla.cg(K, rhs(C), x0=x, rtol=1e-6, M=M, maxiter=10000,
                          callback=lambda _: count.__setitem__(0, count[0] + 1))
        iters.append(count[0])
    cg_solve = (time.perf_counter() - t) / len(C_values)
    t = time.perf_counter()
    lu = spla.splu(K, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
    factor = time.perf_counter() - t
    t = time.perf_counter()
    for C in C_values:
        lu.solve(rhs(C))
    lu_solve = (time.perf_counter() - t) / len(C_values)
    solves_per_step = one.solves / len(one.series["C"])
    breaks_per_step = (one.n_broken[0] - warm.n_broken[0]) / len(one.series["C"])
    rows.append(("scipy CG, Jacobi, warm start", 1, cg_solve * solves_per_step * 1e3, len(C_values),
                 solves_per_step, float(np.mean(iters))))
    rows.append(("scipy splu, refactored per break", 1, (lu_solve * solves_per_step + factor * breaks_per_step) * 1e3,
                 len(C_values), solves_per_step, 0.0))
    lines = [f"# Time per accepted step per layer, n = {n} ({lat.n_sites} sites, {2 * lat.n_sites} unknowns)",
             "", f"Window C = {C0} ... {C0 + window} of the Fig. 7 scene (mu = 1, tau = 0.01, Cs = 0.5), "
             f"cg_tol = 1e-6, float64. Baselines re-solve the same window's systems one layer at a time "
             f"(scipy CG: {np.mean(iters):.0f} iterations per solve; splu: factor {factor * 1e3:.0f} ms, "
             f"solve {lu_solve * 1e3:.1f} ms; {solves_per_step:.2f} solves and {breaks_per_step:.2f} breaks per "
             f"accepted step).", "",
             f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch "
             f"{torch.__version__} ({torch.get_num_threads()} threads), scipy {scipy.__version__}, "
             f"{time.strftime('%Y-%m-%d')}", "",
             "| method | batch | ms per layer-step | accepted steps per layer | solves per step | CG iterations per solve |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {m} | {b} | {t:.2f} | {s:.0f} | {sp:.2f} | {it:.1f} |" for m, b, t, s, sp, it in rows]
    text = "\n".join(lines) + "\n"
    print(text)
    if not args.quick:
        Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
