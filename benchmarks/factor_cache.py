"""A CHOLMOD solve (n = 100, mu = 1) with one factor solved again and again, against k distinct
factors solved round robin (k = 2 ... 16): what a batch of layers with their own downdated factors
pays per solve. Needs scikit-sparse. Results: docs/performance.md, "Batch size and the cache".

    OMP_NUM_THREADS=1 python benchmarks/factor_cache.py
"""
import math, time
import numpy as np
import torch
import torchcrack as tc
from torchcrack.model.operator import build
from torchcrack.model.stiffness import assemble
from torchcrack.linalg import solvers

torch.set_num_threads(1)
op = build(tc.make_lattice("random", 100, 10 * math.sqrt(2), 0.5, 0))
rng = np.random.default_rng(0)
b = rng.standard_normal(op.n_unknowns)
factors = []
for _ in range(16):          # 16 different broken layers: 50 triangles each
    alive = np.ones(op.n_triangles, bool)
    alive[rng.choice(op.n_triangles, 50, replace=False)] = False
    factors.append(solvers.Cholmod(assemble(op, 1.0, alive)))
L = factors[0].f.L()
print(f"nnz(L) = {L.nnz}, {(L.data.nbytes + L.indices.nbytes) / 1e6:.1f} MB per factor")
print("| factors round robin | ms per solve |\n|---|---|")
for k in (1, 2, 3, 4, 8, 16):
    for f in factors[:k]:
        f.solve(b)
    t = time.perf_counter()
    for i in range(160):
        factors[i % k].solve(b)
    print(f"| {k} | {1e3 * (time.perf_counter() - t) / 160:.3f} |", flush=True)
