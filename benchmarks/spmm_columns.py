"""The product with the strain matrix S at B columns: scipy's multi-column csr_matvecs (what
``operator.spmm`` does) against one csr_matvec per column on the (B, 2N) rows, ms per product (best
of 3 x 30) and whether the two agree bit for bit.

    OMP_NUM_THREADS=1 python benchmarks/spmm_columns.py 40,100 1,2,4,16

Results: docs/performance.md, "Batch size and the cache" (where a batch of 2 at n = 100 loses).
"""
import math, sys, time

import numpy as np
import scipy.sparse as sp
from scipy.sparse import _sparsetools

from torchcrack import make_lattice
from torchcrack.operator import build


def best_ms(f, k: int = 30) -> float:
    best = math.inf
    for _ in range(3):
        t = time.perf_counter()
        for _ in range(k):
            f()
        best = min(best, (time.perf_counter() - t) / k)
    return 1e3 * best


for n in [int(x) for x in sys.argv[1].split(",")]:
    A = build(make_lattice("random", n, 10 * math.sqrt(2), 0.5, 0)).S
    S = sp.csr_matrix((A.values().numpy(), A.col_indices().numpy(), A.crow_indices().numpy()), shape=tuple(A.shape))
    r, c = S.shape
    for B in [int(x) for x in sys.argv[2].split(",")]:
        X = np.random.default_rng(0).random((c, B))           # (2N, B), the loop's layout
        rows = np.ascontiguousarray(X.T)                        # (B, 2N)

        def per_column():
            Y = np.zeros((B, r))
            for b in range(B):
                _sparsetools.csr_matvec(r, c, S.indptr, S.indices, S.data, rows[b], Y[b])
            return Y
        same = np.array_equal(S @ X, per_column().T)
        print(f"n = {n}, B = {B}: csr_matvecs {best_ms(lambda: S @ X):.3f} ms, "
              f"per-column csr_matvec {best_ms(per_column):.3f} ms, bit for bit {same}", flush=True)
