"""Sums whose rounding does not depend on the batch.

torch's reductions pick their summation order by the tensor's shape, so the sum of one
layer's row changes in the last bits with the number of rows beside it. Summing each
row in contiguous blocks of a fixed length, then the block sums, then the remainder,
fixes the order by the row length alone: a layer's sums are bit-for-bit the same alone
or in any batch.
"""
from __future__ import annotations

import torch

BLOCK = 1024


def rowsum(x: torch.Tensor) -> torch.Tensor:
    """Sum over the last axis of a (B, n) tensor in an order fixed by n. -> (B,)."""
    x = x.contiguous()
    n = x.shape[-1]
    full = n - n % BLOCK
    if full == 0:        # one partial block: 0 + its sum, as below (+ 0.0 keeps a -0.0 sum's sign as it was)
        return x.sum(-1) + 0.0
    out = x[:, :full].reshape(x.shape[0], -1, BLOCK).sum(-1).sum(-1)
    return out + x[:, full:].sum(-1) if full < n else out
