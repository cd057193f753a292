"""torch against numpy for the elementwise kernels of a trial at layer size, and slip.project hot in the cache.

    OMP_NUM_THREADS=1 python benchmarks/kernels.py [N]      # N sites, default 11,600 (n = 100); 2N entries per array

Prints microseconds per call, best of 7 repeats of 200 calls, one torch thread:
- a comparison with a threshold, ``any``, ``isfinite`` and a count on 2N entries, in torch and in numpy;
- a product, a ``where`` and a contiguous copy of a (1, N, 2) array with a factor broadcast along the
  short last axis, against the same with a (1, N, 2) factor;
- :func:`torchcrack.model.slip.project` per layer at B = 1 and 16 (about a third of the sites slipping), with
  the arrays hot, its per-site factors repeated by numpy (``slip._pair``) and by torch's broadcast copy;
- the loop's finite test of u at B = 8 (every entry finite; u contiguous, as the direct solve leaves it,
  and in a row-major solver block's transposed layout): the entrywise ``isfinite(u).flatten(1).all(-1)``
  against :func:`torchcrack.model.masks.finite_rows`.
Results: docs/performance.md, "The trial's mask tests and slip copies".
"""
import sys
import timeit

import numpy as np
import torch

from torchcrack.model import masks, slip


def us(f) -> float:
    return min(timeit.repeat(f, number=200, repeat=7)) / 200 * 1e6


def main(argv: list[str]) -> None:
    torch.set_num_threads(1)
    N = int(argv[1]) if len(argv) > 1 else 11_600
    g = torch.Generator().manual_seed(0)
    x = torch.rand(1, 2 * N, generator=g, dtype=torch.float64)
    m = x > 0.5
    xn, mn = x.numpy(), m.numpy()
    rows = [("x >= 0.5", lambda: x >= 0.5, lambda: xn >= 0.5),
            ("any(mask)", lambda: bool(m.any()), lambda: bool(mn.any())),
            ("isfinite(x)", lambda: torch.isfinite(x), lambda: np.isfinite(xn)),
            ("count(mask) per row", lambda: m.sum(-1), lambda: np.count_nonzero(mn, axis=-1))]
    print(f"{2 * N} entries            torch us   numpy us")
    for name, t, n in rows:
        print(f"  {name:22s} {us(t):8.1f}   {us(n):8.1f}")
    d = torch.rand(1, N, 2, generator=g, dtype=torch.float64)
    W = torch.rand(1, N, 2, generator=g, dtype=torch.float64)
    f1 = torch.rand(1, N, 1, generator=g, dtype=torch.float64)
    f2 = f1.expand(1, N, 2).contiguous()
    b1 = f1 > 0.5
    b2 = b1.expand(1, N, 2).contiguous()
    print(f"(1, {N}, 2) arrays       broadcast (1, N, 1)   same shape (1, N, 2)")
    for name, a, b in [("product", lambda: d * f1, lambda: d * f2),
                       ("where", lambda: torch.where(b1, d, W), lambda: torch.where(b2, d, W)),
                       ("contiguous copy", lambda: f1.expand(1, N, 2).contiguous(), lambda: f2.clone())]:
        print(f"  {name:22s} {us(a):8.1f}   {us(b):8.1f}")
    V = torch.rand(N, generator=g, dtype=torch.float64) + 0.5
    numpy_pair = slip._pair
    torch_pair = lambda v: v[..., None].expand(*v.shape, 2).contiguous()
    for B in (1, 16):
        U = (torch.randn(2 * N, B, generator=g, dtype=torch.float64) * 0.3).T.reshape(B, N, 2)   # the solver's layout
        Wb = torch.rand(B, N, 2, generator=g, dtype=torch.float64) * 0.3
        Cs = torch.full((B,), 0.5, dtype=torch.float64)
        moved = int(slip.project(U, Wb, Cs, V)[1].sum())
        times = {}
        for name, pair in (("numpy's repeat", numpy_pair), ("torch's broadcast copy", torch_pair)):
            slip._pair = pair
            times[name] = us(lambda: slip.project(U, Wb, Cs, V)) / B
        slip._pair = numpy_pair
        print(f"slip.project, B = {B}, {moved} of {B * N} sites slipping, us per layer: "
              + ", ".join(f"{t:.0f} with {k}" for k, t in times.items()))

    for layout, u in (("contiguous", torch.randn(8, N, 2, generator=g, dtype=torch.float64)),
                      ("transposed", torch.randn(2 * N, 8, generator=g, dtype=torch.float64).T.reshape(8, N, 2))):
        print(f"finite test of u (8, {N}, 2), {layout}, us per call: "
              f"{us(lambda: torch.isfinite(u).flatten(1).all(-1)):.1f} entrywise, "
              f"{us(lambda: masks.finite_rows(u)):.1f} by row sums (masks.finite_rows)")


if __name__ == "__main__":
    main(sys.argv)
