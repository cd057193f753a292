"""CHOLMOD's fill-reducing orderings on this mesh: fill, factor, solve (hot and cold) and rank-3 downdate.

Issue 10 asks for the ordering "the backend does best on this mesh". For each n and each ordering
scikit-sparse offers here, one simplicial factor of the unbroken K (mu = 1) of the speed bench's
lattice, then:
- nnz(L), and the factor's time (best of 3);
- one single-column solve, hot (repeated back to back; the factor stays in cache) and cold (after a
  64 MB pass over other memory, as inside a run, where the loop's other work evicts the factor
  between solves); median of 15;
- a rank-3 downdate (a broken triangle, ``update_inplace(subtract=True)``), mean over ``DOWN``
  distinct triangles, then the cold solve again with those triangles gone.
The orderings alternate within each repeat, so a slow moment of the machine hits them alike.

    OMP_NUM_THREADS=1 python benchmarks/orderings.py [NS] [REPS]      # NS default 50,100,200

Results: docs/performance.md, "The factor's ordering".
"""
import sys
import time

import numpy as np
from sksparse.cholmod import cholesky

from torchcrack import make_lattice
from torchcrack.bench import expert, speed

ORDERINGS = ("amd", "metis", "nesdis")
DOWN = 100
ns = [int(x) for x in (sys.argv[1] if len(sys.argv) > 1 else "50,100,200").split(",")]
reps = int(sys.argv[2]) if len(sys.argv) > 2 else 2
junk = np.random.default_rng(1).random(8_000_000)        # 64 MB: more than this machine's L3


def solve_ms(F, b, cold: bool) -> float:
    ts = []
    for _ in range(15):
        if cold:
            junk.sum()
        t0 = time.perf_counter()
        F.solve_A(b)
        ts.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(ts))


print("| n | unknowns | ordering | nnz(L) | factor ms | solve hot ms | solve cold ms | downdate ms | "
      f"cold solve after {DOWN} downdates ms |")
print("|---|---|---|---|---|---|---|---|---|")
for n in ns:
    lat = make_lattice("random", n, speed.FULL.L, 0.5, 0)
    md = expert.model(lat.points, lat.triangles, lat.tri_area, lat.site_area)
    K = md.stiffness(1.0).tocsc()
    b = np.random.default_rng(0).random(K.shape[0])
    tris = np.random.default_rng(2).choice(len(md.T), DOWN, replace=False)
    cols = [md.triangle_columns(int(m), 1.0) for m in tris]
    res = {o: dict(fac=[], hot=[], cold=[], down=[], after=[]) for o in ORDERINGS}
    nnz = {}
    for _ in range(reps):
        for o in ORDERINGS:
            r = res[o]
            for _ in range(3):
                t0 = time.perf_counter()
                F = cholesky(K, mode="simplicial", ordering_method=o)
                r["fac"].append(1e3 * (time.perf_counter() - t0))
            nnz[o] = F.L().nnz
            r["hot"].append(solve_ms(F, b, False))
            r["cold"].append(solve_ms(F, b, True))
            t0 = time.perf_counter()
            for C in cols:
                F.update_inplace(C, subtract=True)
            r["down"].append(1e3 * (time.perf_counter() - t0) / DOWN)
            r["after"].append(solve_ms(F, b, True))
    for o in ORDERINGS:
        r = res[o]
        print(f"| {n} | {K.shape[0]} | {o} | {nnz[o]:,} | {min(r['fac']):.1f} | {min(r['hot']):.2f} | "
              f"{min(r['cold']):.2f} | {min(r['down']):.3f} | {min(r['after']):.2f} |", flush=True)
