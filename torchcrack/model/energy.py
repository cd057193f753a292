"""Energy densities of SPEC §3: e1 per triangle (eq. `tilde e1`), e2 per site (eq. `tilde e2`)."""
from __future__ import annotations

import torch

from .operator import K2, KAPPA, StrainOperator
from .reduction import rowsum


def e1(modes: torch.Tensor, C: torch.Tensor, mu: torch.Tensor) -> torch.Tensor:
    """Elastic energy density per triangle from the strain modes.

    Args:
        modes: (3, M, B) strain modes (a, b, c) = (eps_xx + eps_yy, eps_xx - eps_yy, 2 eps_xy).
        C: (B,) shrinking rate.
        mu: (B,) shear modulus (mu-hat).
    Returns:
        (B, M) e1 = kappa/2 (a + C)^2 + mu/2 (b^2 + c^2), in units of kappa.
    """
    a, b, c = modes
    # the operations of kappa/2 (a + C)^2 + (mu/2) (b b + c c) in that order (x ** 2 is x * x in
    # torch), in place where the shape and dtype cannot change: the same rounding, fewer temporaries
    vol = a + C
    vol.mul_(vol).mul_(0.5 * KAPPA)
    shear = b * b
    shear.add_(c * c)
    # rows made contiguous once: every later use reduces or masks along the triangles of a layer
    return (vol + 0.5 * mu * shear).T.contiguous()


def e2(u: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Bottom-spring energy density per site, k2/2 |u - w|^2. u, w: (B, N, 2) -> (B, N)."""
    d = u - w
    dx, dy = d[..., 0], d[..., 1]
    # the two squares added directly: the same rounding as a sum over the axis of length 2
    # (0 + a + b = a + b), without torch's reduction over a short inner axis (about 8x slower)
    return 0.5 * K2 * (dx * dx + dy * dy)


def total(op: StrainOperator, e1_tri: torch.Tensor, alive: torch.Tensor,
          u: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Total energy E = sum' T_m e1_m + sum V_n e2_n (eq. `2d discrete elastic energy`). -> (B,)."""
    return rowsum(e1_tri * alive * op.tri_area) + rowsum(e2(u, w) * op.site_area)
