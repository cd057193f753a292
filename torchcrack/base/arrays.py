"""The few operations whose spelling differs between torch tensors and numpy arrays, so that the
arithmetic of a step is written once for the loop (torch, :mod:`torchcrack.loop.stepping`) and the
calm chain (numpy, :mod:`torchcrack.loop.ahead`). An elementwise +, -, * or / rounds the same in
either library, so one formula gives the same bits on both."""
from __future__ import annotations

import numpy as np
import torch


def lib(x):
    """torch for a tensor, numpy for an array: the namespace whose add, subtract, multiply, divide,
    minimum and where (with ``out=``) the shared formulas call."""
    return torch if isinstance(x, torch.Tensor) else np


def at_least(x, tiny: float):
    """max(x, tiny), elementwise."""
    return x.clamp_min(tiny) if isinstance(x, torch.Tensor) else np.maximum(x, tiny)


def exactly(mask, value, x):
    """``value`` where ``mask``, else ``x`` (numpy: in place in ``x``); mask broadcasts against x."""
    if isinstance(x, torch.Tensor):
        return torch.where(mask, value, x)
    np.copyto(x, value, where=np.broadcast_to(mask, x.shape))
    return x


def any_(mask) -> bool:
    return bool(mask.any())
