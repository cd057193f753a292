"""The whole run side by side: torchcrack against the expert script (``torchcrack bench expert``).

Issue 10's bar: the Fig. 7 scene (n = 100, L = 10 sqrt 2, mu = 1, tau = 0.01, Cs = 0.5, seed 0)
from C = 0 to 10 in at most 0.6x the time of an expert's single-layer CHOLMOD script
(:mod:`torchcrack.bench.expert`). Both run the same lattice in separate subprocesses, one
torch/BLAS thread each, alternately (pair k: torchcrack, expert, torchcrack-cg for even k, the
reverse for odd k, so a drift of the machine's load falls on all); torchcrack with ``solver = "cholmod"``
and otherwise default settings (``solve = "direct"``), and in the same rotation torchcrack with
``solve = "cg"`` (CG around the factor, the default before), whose ratio to the default shows
what the direct solve buys. Timed inside each child around the simulate call (setup of
operator and factor included, the lattice and the imports not): CPU (process) time, the
number to read on a shared machine, and wall time; with them the load average (/proc/loadavg)
at the start and end of each child. Quick mode: n = 20 to C = 2, one pair.

Output: ``expert.csv`` (:data:`COLUMNS`) and ``expert.md`` in ``out_dir``.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

from . import report

FULL = dict(n=100, L=10 * math.sqrt(2), C_end=10.0, pairs=2)
QUICK = dict(n=20, L=10 * math.sqrt(2), C_end=2.0, pairs=1)
SCENE = dict(mu=1.0, tau=0.01, Cs=0.5)
CHILD_TIMEOUT_S = 3600           # one whole run in a subprocess; a hung child fails the bench instead of hanging it
TARGET = 0.6          # torchcrack / expert, CPU time
CODES = ("torchcrack", "expert", "torchcrack-cg")
COLUMNS = ["pair", "code", "n", "C_end", "cpu_s", "wall_s", "load_start", "load_end", "steps", "solves",
           "broken", "first_break_C"]
_THREADS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _load() -> float:
    try:
        return float(Path("/proc/loadavg").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return math.nan


def one(code: str, n: int, L: float, C_end: float) -> dict:
    """Run one layer of the scene with ``code`` ("torchcrack" or "expert") in this process."""
    import torch
    from .. import Layers, Settings, make_lattice, simulate
    from . import expert
    torch.set_num_threads(1)
    lat = make_lattice("random", n, L, 0.5, 0)
    load = _load()
    t, c = time.perf_counter(), time.process_time()
    if code in ("torchcrack", "torchcrack-cg"):
        r = simulate(lat, Layers.of(SCENE["mu"], SCENE["tau"], SCENE["Cs"]),
                     Settings(C_end=C_end, solver="cholmod", solve="direct" if code == "torchcrack" else "cg"))
        out = dict(steps=len(r.series["C"]), solves=r.solves, broken=int(r.n_broken[0]),
                   first_break_C=float(r.first_break_C[0]))
    elif code == "expert":
        e = expert.simulate(lat, SCENE["mu"], SCENE["tau"], SCENE["Cs"], C_end)
        out = dict(steps=e.steps, solves=e.solves, broken=e.n_broken, first_break_C=e.first_break_C)
    else:
        raise ValueError(f"code must be one of {CODES}, got {code!r}")
    cpu, wall = time.process_time() - c, time.perf_counter() - t
    return dict(code=code, n=n, C_end=C_end, cpu_s=cpu, wall_s=wall, load_start=load, load_end=_load(), **out)


def split(code: str, n: int = 100, C_end: float = 1.5) -> dict:
    """CPU seconds of one run of ``code`` in this process split into its factor solves, downdates and
    sparse products (torchcrack: the products with the unbroken K of CG, without their
    broken-triangle correction, and with the strain operator, S u for e1; the expert's one
    product S u per trial is part of its rest). The pieces are timed by wrapping those calls with process-time
    accumulators (a few us per call on top); ``rest`` is everything else."""
    import contextlib
    import torch
    from .. import Layers, Settings, make_lattice, simulate
    from ..model import operator, stiffness
    from ..linalg import solvers
    from . import expert
    torch.set_num_threads(1)
    lat = make_lattice("random", n, FULL["L"], 0.5, 0)
    acc = dict(solve=0.0, downdate=0.0, K_product=0.0, strain_product=0.0)
    calls = dict.fromkeys(acc, 0)

    def timed(f, key):
        def g(*a, **k):
            c = time.process_time()
            out = f(*a, **k)
            acc[key] += time.process_time() - c
            calls[key] += 1
            return out
        return g

    with contextlib.ExitStack() as undo:
        def patch(obj, name, new):
            old = getattr(obj, name)
            setattr(obj, name, new)
            undo.callback(setattr, obj, name, old)

        c = time.process_time()
        if code == "torchcrack":
            patch(solvers.Cholmod, "solve", timed(solvers.Cholmod.solve, "solve"))
            patch(solvers.Cholmod, "downdate", timed(solvers.Cholmod.downdate, "downdate"))
            patch(stiffness, "spmm", timed(stiffness.spmm, "K_product"))
            patch(operator, "spmm", timed(operator.spmm, "strain_product"))
            r = simulate(lat, Layers.of(SCENE["mu"], SCENE["tau"], SCENE["Cs"]), Settings(C_end=C_end, solver="cholmod"))
            trials = r.solves
        else:
            import sksparse.cholmod as chm

            class Timed:
                def __init__(self, F):
                    self.F = F
                    self.solve_A = timed(F.solve_A, "solve")
                    self.update_inplace = timed(F.update_inplace, "downdate")

            make = chm.cholesky
            patch(chm, "cholesky", lambda K, mode: Timed(make(K, mode=mode)))
            trials = expert.simulate(lat, SCENE["mu"], SCENE["tau"], SCENE["Cs"], C_end).solves
        total = time.process_time() - c
    return dict(code=code, n=n, C_end=C_end, trials=trials, factor_solves=calls["solve"],
                K_products=calls["K_product"], downdates=calls["downdate"], total_s=total,
                rest_s=total - sum(acc.values()), **{f"{k}_s": v for k, v in acc.items()})


def agreement(n: int, C_end: float, cg_tol: float = 1e-6, at=(1.05, 1.1, 1.2, 1.5, 2.0)) -> dict:
    """torchcrack (cholmod, ``cg_tol``) and the expert on one layer of the scene at n, in this process:
    first-break C, steps, solves, the accepted step where the C sequences first differ by > 1e-9
    (``branch_step``, None if never), broken counts and energies at the C values ``at`` (the last
    accepted step at or below each), and the largest relative energy difference before the branch."""
    import numpy as np
    import torch
    from .. import Layers, Settings, make_lattice, simulate
    from . import expert
    torch.set_num_threads(1)
    lat = make_lattice("random", n, FULL["L"], 0.5, 0)
    r = simulate(lat, Layers.of(SCENE["mu"], SCENE["tau"], SCENE["Cs"]),
                 Settings(C_end=C_end, solver="cholmod", cg_tol=cg_tol))
    e = expert.simulate(lat, SCENE["mu"], SCENE["tau"], SCENE["Cs"], C_end)
    s, x = r.series, e.series
    m = min(len(s["C"]), len(x["C"]))
    off = np.flatnonzero(np.abs(s["C"][:m] - x["C"][:m]) > 1e-9)
    branch = int(off[0]) if len(off) else (None if len(s["C"]) == len(x["C"]) else m)
    upto = m if branch is None else branch
    pick = lambda ser, c, k: ser[k][np.searchsorted(ser["C"], c, side="right") - 1]
    return dict(n=n, C_end=C_end, cg_tol=cg_tol,
                first_break_C=(float(r.first_break_C[0]), e.first_break_C),
                steps=(len(s["C"]), e.steps), solves=(r.solves, e.solves), branch_step=branch,
                energy_rel_before_branch=float(np.max(np.abs(s["energy"][:upto] - x["energy"][:upto])
                                                      / np.abs(x["energy"][:upto]))) if upto else 0.0,
                broken={c: (int(pick(s, c, "n_broken")), int(pick(x, c, "n_broken"))) for c in at if c <= C_end},
                energy={c: (float(pick(s, c, "energy")), float(pick(x, c, "energy"))) for c in at if c <= C_end})


def _child(code: str, sc: dict) -> dict:
    env = dict(os.environ, **{k: "1" for k in _THREADS})
    root = str(Path(__file__).resolve().parents[2])      # this checkout's torchcrack, whatever the cwd
    env["PYTHONPATH"] = os.pathsep.join([root] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    proc = subprocess.run([sys.executable, "-m", "torchcrack.bench.versus", code, str(sc["n"]), repr(sc["L"]),
                           repr(sc["C_end"])], env=env, capture_output=True, text=True, timeout=CHILD_TIMEOUT_S)
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise RuntimeError(f"bench expert: the {code} run failed (exit {proc.returncode}): {last}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def check_pairs(pairs) -> None:
    """Raise ValueError unless ``pairs`` (torchcrack/expert pairs of whole runs) is an integer >= 1."""
    if isinstance(pairs, bool) or not isinstance(pairs, int) or pairs < 1:
        raise ValueError(f"pairs must be an integer >= 1, got {pairs!r}")


class MissingBackend(ImportError):
    """An optional package the benchmark needs is not installed (the CLI: one line, exit 2)."""


def run(out_dir: str | Path, *, quick: bool = False, progress: bool = True, pairs: int | None = None) -> dict:
    """Run the pairs, write expert.csv and expert.md in ``out_dir``; return a summary."""
    from . import expert                                  # noqa: F401 (fail here, not in a child)
    try:
        import sksparse.cholmod  # noqa: F401
    except ImportError as e:
        raise MissingBackend("bench expert needs scikit-sparse (CHOLMOD): "
                          'pip install "torchcrack[cholmod]" (needs apt-get install libsuitesparse-dev)') from e
    sc = dict(QUICK if quick else FULL)
    if pairs is not None:
        check_pairs(pairs)
        sc["pairs"] = pairs
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    say = report.Progress(progress, "bench expert")
    t0 = time.perf_counter()
    rows = []
    for k in range(sc["pairs"]):
        for code in (CODES if k % 2 == 0 else CODES[::-1]):
            r = dict(pair=k + 1, **_child(code, sc))
            rows.append(r)
            say(f"pair {k + 1} {code}: {r['cpu_s']:.1f} s CPU, {r['wall_s']:.1f} s wall, {r['solves']} solves, "
                f"{r['broken']} broken (load {r['load_start']:.1f} -> {r['load_end']:.1f})")
    ratios = []
    for k in range(sc["pairs"]):
        tc, ex, old = (next(r for r in rows if r["pair"] == k + 1 and r["code"] == c) for c in CODES)
        ratios.append(dict(pair=k + 1, cpu_ratio=tc["cpu_s"] / ex["cpu_s"], wall_ratio=tc["wall_s"] / ex["wall_s"],
                           solves_ratio=tc["solves"] / ex["solves"], direct_vs_cg=tc["cpu_s"] / old["cpu_s"]))
    report.write_csv(out / "expert.csv", rows, COLUMNS)
    best = min(r["cpu_ratio"] for r in ratios)
    text = "\n".join([
        "# The whole run: torchcrack against an expert's CHOLMOD script", "", report.machine(), "",
        f"Scene: n = {sc['n']}, L = {sc['L']:.6g}, mu = {SCENE['mu']}, tau = {SCENE['tau']}, Cs = {SCENE['Cs']}, "
        f"seed 0, one layer from C = 0 to {sc['C_end']:g}. torchcrack: `simulate` with `Settings(C_end, "
        "solver='cholmod')` (solve = 'direct'), torchcrack-cg the same with solve = 'cg'; expert: `torchcrack.bench.expert.simulate` (numpy + one CHOLMOD factor, a rank-3 "
        "downdate per break, one solve per trial). Separate subprocesses, one thread each, alternating; "
        "times inside the child around the call (setup included); load = 1-minute load average at start / end.",
        "", *report.md_table(rows, [("pair", "pair"), ("code", "code"), ("cpu_s", "CPU s"), ("wall_s", "wall s"),
                                    ("load_start", "load start"), ("load_end", "load end"), ("steps", "steps"),
                                    ("solves", "solves"), ("broken", f"broken at C = {sc['C_end']:g}"),
                                    ("first_break_C", "first break C", 8)]),
        "", *report.md_table(ratios, [("pair", "pair"), ("cpu_ratio", "CPU torchcrack / expert"),
                                      ("wall_ratio", "wall torchcrack / expert"),
                                      ("solves_ratio", "solves torchcrack / expert"),
                                      ("direct_vs_cg", "CPU torchcrack / torchcrack-cg")]),
        "", f"Target: CPU ratio at most {TARGET} ({'met' if best <= TARGET else 'NOT met'}: best pair {best:.2f}).",
        f"Whole benchmark: {time.perf_counter() - t0:.0f} s.", ""])
    report.write_text(out / "expert.md", text)
    return dict(n=sc["n"], C_end=sc["C_end"], pairs=sc["pairs"],
                cpu_ratio={f"pair{r['pair']}": r["cpu_ratio"] for r in ratios},
                direct_vs_cg={f"pair{r['pair']}": r["direct_vs_cg"] for r in ratios},
                best_cpu_ratio=best, target=TARGET)


if __name__ == "__main__":          # one child: CODE N L C_END -> one JSON line
    print(json.dumps(one(sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4]))))
