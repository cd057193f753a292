"""Tests on boolean masks and comparisons against a threshold, through numpy on CPU, and the finite
test of a layer's fields through its sums (:func:`finite_rows`).

At the sizes of a layer (10^4 sites, 2 x 10^4 triangles) torch's kernels for a comparison or an
``any`` cost 6-18x numpy's on the same memory (``t >= 0.5`` 20-44 against 3-5 us, ``m.any()`` 24-51
against 1.5-3 us at 23,200 entries, one thread: ``benchmarks/kernels.py``; a count costs the same in
both, and stays in torch). A comparison and a test on booleans are exact, so either library gives
the same result; tensors off the CPU stay in torch.
"""
from __future__ import annotations

import numpy as np
import torch


def any_(mask: torch.Tensor) -> bool:
    """Whether any entry of the bool tensor ``mask`` is True."""
    if mask.device.type != "cpu":
        return bool(mask.any())
    return bool(mask.numpy().any())


def finite_rows(x: torch.Tensor) -> torch.Tensor:
    """Per layer of x (B, ...), at least 2-D: whether every entry is finite. -> (B,) bool.

    Through each row's sum: a sum is finite unless an entry is NaN or infinite or the finite entries
    overflow it, so a finite sum passes its row at once and only the rows whose sum is not (a failing
    layer, or entries near the float's range) get the entrywise test. The result is the entrywise
    test's. The sum reads x once, without a boolean block: on u at B = 8, contiguous or transposed,
    18-21 against 102-167 us at n = 40 and 41-56 against 552-849 us at n = 100 (``benchmarks/kernels.py``)."""
    ok = torch.isfinite(x.sum(tuple(range(1, x.dim()))))
    if not bool(ok.all()):
        bad = torch.nonzero(~ok).flatten()
        ok[bad] = torch.isfinite(x[bad]).flatten(1).all(-1)
    return ok


def at_least(x: torch.Tensor, threshold: float, where: torch.Tensor) -> torch.Tensor:
    """``where & (x >= threshold)``, elementwise; x float, where bool, broadcastable against each other
    (as torch's operators broadcast). -> bool tensor (a NaN is below the threshold)."""
    if x.device.type != "cpu":
        return where & (x >= threshold)
    return torch.from_numpy(np.greater_equal(x.numpy(), threshold) & where.numpy())


def argmax_where(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Per row of (B, n): the index of the largest x among the True entries of mask, the first on
    ties, -1 in a row without one (the argmax of x masked to -inf, without a pass over every entry). -> (B,) int64."""
    if x.device.type != "cpu":
        some = mask.any(-1)
        idx = torch.argmax(torch.where(mask, x, torch.full_like(x, -torch.inf)), dim=-1)
        return torch.where(some, idx, torch.full_like(idx, -1))
    out = np.full(mask.shape[0], -1, dtype=np.int64)
    m = mask.numpy()
    if m.any():                 # flatnonzero of the contiguous block: 2-D nonzero costs 10x more
        rows, cols = np.divmod(np.flatnonzero(m), m.shape[1])
        # by row, then the largest value, then the lowest index: the first of each row wins
        order = np.lexsort((cols, -x.numpy()[rows, cols], rows))
        rows, cols = rows[order], cols[order]
        first = np.ones(rows.size, dtype=bool)
        first[1:] = rows[1:] != rows[:-1]
        out[rows[first]] = cols[first]
    return torch.from_numpy(out)
