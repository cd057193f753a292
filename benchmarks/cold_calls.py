"""A small per-layer function in the loop, in situ against hot: what one call costs after a factor solve.

    OMP_NUM_THREADS=1 python benchmarks/cold_calls.py torch|numpy [N]      # default N = 100

Times :func:`torchcrack.relaxation.factor` (phi per layer: some six operations on (B,) tensors) on
every call of the bench's cracking window (one layer of the Fig. 7 scene at n = N, 100 accepted steps),
then the same call 1000 times in a row outside the loop. ``numpy`` swaps in the same arithmetic on the
tensors' numpy views (euler only: dt / tau, 1 where tau = 0; bit for bit the same values) to see
whether a lighter library call helps where the caches are cold.
Results: docs/performance.md, "The Fig. 7 target side by side with the code the issue was filed against".
"""
import sys
import time
import timeit
import warnings

import numpy as np
import torch

from torchcrack import relaxation
from trial_window import cracking, window

original = relaxation.factor


def numpy_factor(dt, tau, integrator):
    if relaxation.get(integrator).name != "euler":
        return original(dt, tau, integrator)
    d, t = dt.numpy(), tau.numpy()
    quasi_static = t == 0
    return torch.from_numpy(np.where(quasi_static, 1.0, d / np.where(quasi_static, 1.0, t)))


def main(argv: list[str]) -> None:
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    which = argv[1] if len(argv) > 1 else "torch"
    n = int(argv[2]) if len(argv) > 2 else 100
    f = {"torch": original, "numpy": numpy_factor}[which]
    spent = [0.0, 0]

    def timed(*a):
        t = time.perf_counter()
        try:
            return f(*a)
        finally:
            spent[0] += time.perf_counter() - t
            spent[1] += 1

    relaxation.factor = timed
    op, crack, p = cracking(n, 100)
    spent[:] = [0.0, 0]
    w = window(op, crack, p, 1)
    dt, tau = torch.tensor([1e-3], dtype=torch.float64), torch.tensor([0.01], dtype=torch.float64)
    hot = min(timeit.repeat(lambda: f(dt, tau, "euler"), number=1000, repeat=5)) * 1e3
    print(f"{which}: {spent[0] / spent[1] * 1e6:.1f} us per call in the window ({spent[1]} calls, "
          f"{w['wall'] * 1e3 / w['solves']:.2f} ms per trial), {hot:.1f} us per call hot")


if __name__ == "__main__":
    main(sys.argv)
