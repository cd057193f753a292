"""Breaking of triangles (eq. `2d crack condition`).

A live triangle whose e1, computed from the true displacement u, reaches kappa Cb^2/2
(= 1/2 in scaled units) is a candidate. At most one triangle is removed per accepted
step; with several candidates the stepper retries a smaller dt, and once it cannot
(dt at dt_min, or a quasi-static cascade at fixed C) the candidate with the largest e1
is removed (ties: lowest index).
"""
from __future__ import annotations

import torch

from . import masks
from .operator import KAPPA

CB = 1.0                           # critical shrinking rate, scaled to 1
THRESHOLD = 0.5 * KAPPA * CB ** 2  # e1 at which a triangle breaks


def candidates(e1: torch.Tensor, alive: torch.Tensor) -> torch.Tensor:
    """(B, M) bool: live triangles at or above the threshold."""
    return masks.at_least(e1, THRESHOLD, alive)


def strongest(e1: torch.Tensor, cand: torch.Tensor) -> torch.Tensor:
    """(B,) index of the candidate with the largest e1, first index on ties (-1: none)."""
    return masks.argmax_where(e1, cand)
