"""Slip of the bottom elements (eq. `2d slip condition`).

An element slips when its spring energy density reaches the friction threshold,
k2/2 |U - W|^2 >= kappa Cs^2/2, and is then moved along the force to the threshold.
The force on the element, -dE~/dW_n = k2 V_n (U_n - W_n), is defined by autograd of the
bottom-spring energy (:func:`force`, the reference), so the rule follows the energy as
written rather than a hand derivative of it. :func:`project` runs on :func:`pull`, the
same arithmetic written out (autograd's chain rule of e2 is one rounded product, k2 V (U - W),
since its factors 1/2 and 2 are exact): it equals ``force / (k2 V)`` bit for bit, which
``tests/test_physics.py`` checks, and costs three elementwise operations instead of a graph.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from ..base import arrays
from . import masks
from .energy import e2
from .operator import K2, KAPPA


def force(U: torch.Tensor, W: torch.Tensor, site_area: torch.Tensor) -> torch.Tensor:
    """Force on the bottom elements, -dE~/dW. U, W: (B, N, 2), site_area (N,) -> (B, N, 2)."""
    with torch.enable_grad():
        Wg = W.detach().requires_grad_(True)
        energy = (e2(U.detach(), Wg) * site_area).sum()
        (grad,) = torch.autograd.grad(energy, Wg)
    return -grad


def pull(U: torch.Tensor, W: torch.Tensor, site_area: torch.Tensor) -> torch.Tensor:
    """``force(U, W, V) / (k2 V)`` (= U - W up to rounding), bit for bit, without autograd. -> (B, N, 2)."""
    # k2 V per coordinate, (N, 2): torch multiplies by a factor broadcast along the short last axis
    # about 3x slower than by an (N, 2) one (the same products either way; benchmarks/kernels.py)
    kv = _pair(K2 * site_area)
    # contiguous, as autograd's gradient is: vector_norm rounds differently with the layout
    # (U may come in transposed from a solver's (2N, B) block)
    return pulled(U, W, kv).contiguous()


def pulled(U, W, kv):
    """((U - W) k2 V) / (k2 V): :func:`pull` with k2 V given per coordinate, for torch tensors and numpy
    arrays alike (the calm chain of :mod:`torchcrack.loop.ahead` runs it in the solver's layout)."""
    return ((U - W) * kv) / kv


def limit(Cs):
    """The threshold on |U - W| at which an element slips: Cs sqrt(kappa / k2)."""
    return Cs * math.sqrt(KAPPA / K2)


def scale(r, lim, slipping, tiny: float):
    """Per site, the factor that moves a slipping element to the threshold: lim / r where it slips, else 1."""
    return arrays.lib(r).where(slipping, lim / arrays.at_least(r, tiny), 1.0)


def moved(U, d, scale_pairs):
    """W of a slipping element, moved along the force to the threshold: U - d scale."""
    return U - d * scale_pairs


def project(U: torch.Tensor, W: torch.Tensor, Cs: torch.Tensor,
            site_area: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Apply the slip rule at every site.

    Args:
        U: (B, N, 2) equilibrium displacement.
        W: (B, N, 2) current slip displacement.
        Cs: (B,) friction threshold Cs-hat (inf: the bottom never slips).
        site_area: (N,) V_n.
    Returns:
        (W_new, slipping): (B, N, 2) and (B, N) bool. Idempotent: a second call moves nothing.
    """
    lim = limit(Cs)[:, None]
    d = pull(U, W, site_area)                                         # = U - W
    r = torch.linalg.vector_norm(d, dim=-1)
    slipping = r >= lim            # at equality the move below is zero
    if not masks.any_(slipping):   # a calm stretch, Cs = inf: nothing moves
        return W, slipping
    s = scale(r, lim, slipping, torch.finfo(r.dtype).tiny)
    # per site to per coordinate as (B, N, 2) copies: see pull
    W_new = torch.where(_pair(slipping), moved(U, d, _pair(s)), W)
    return W_new, slipping


def _pair(x: torch.Tensor) -> torch.Tensor:
    """(..., N) -> (..., N, 2): each site's value for both coordinates, contiguous, so that the products
    and the selection after it run on same-shape arrays.

    numpy's repeat on CPU: with it ``project`` at n = 100 sizes takes 0.85x the time per layer it takes
    with torch's copy of the broadcast for 16 layers, the same for one (``benchmarks/kernels.py``)."""
    if x.device.type != "cpu":
        return x[..., None].expand(*x.shape, 2).contiguous()
    return torch.from_numpy(np.repeat(x.numpy(), 2, axis=-1).reshape(*x.shape, 2))
