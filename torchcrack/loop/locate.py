"""Where a trial with several candidates retries: the ``run.locate`` rules of SPEC §4's step 4.

A trial in which more than one triangle reaches the threshold is rejected and retried with a
smaller dt, so that the first to break is found alone. Each rule maps the trial's e1 before and
after (B, M), its candidates (B, M) and its dt (B,) to the retry's dt (B,), per layer.
"""
from __future__ import annotations

import math

import torch

from ..model import breaking


def halve(e1_old, e1_new, cand, dt_try, dt_min) -> torch.Tensor:
    """Retry dt of ``locate = "bisection"``: dt/2, not below dt_min. (B,)."""
    return torch.maximum(dt_try / 2, dt_min)


def interpolate(e1_old: torch.Tensor, e1_new: torch.Tensor, cand: torch.Tensor,
                 dt_try: torch.Tensor, dt_min: torch.Tensor) -> torch.Tensor:
    """Retry dt of ``locate = "interpolation"``: between the first two crossing times of e1.

    e1 is taken linear over the step; each candidate crosses the threshold at the fraction
    frac = (threshold - e1_old) / (e1_new - e1_old) of dt_try. The retry is the midpoint of
    the two smallest fractions (at most 0.9 dt_try, at least dt_min), or dt/2 when they do
    not single one candidate out. e1, cand (B, M); the rest (B,).
    """
    half = halve(e1_old, e1_new, cand, dt_try, dt_min)
    rise = e1_new - e1_old
    frac = torch.where(cand & (rise > 0), (breaking.THRESHOLD - e1_old) / torch.where(rise > 0, rise, 1.0),
                       torch.full_like(e1_new, math.inf)).clamp(min=0.0)
    two = torch.topk(frac, k=min(2, frac.shape[-1]), dim=-1, largest=False).values
    if two.shape[-1] < 2:
        return half
    mid = 0.5 * (two[:, 0] + two[:, 1])
    good = torch.isfinite(mid) & (two[:, 1] > two[:, 0])
    cut = torch.clamp(mid * dt_try, max=0.9 * dt_try)
    return torch.where(good, torch.maximum(cut, dt_min), half)


# name -> retry rule of a trial with several candidates (the run.locate setting)
LOCATE = {"bisection": halve, "interpolation": interpolate}
