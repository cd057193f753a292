"""Kelvin-type relaxation of u towards U and w towards W (eqs. `U->u`, `W->w`).

``u <- u + phi (U - u)`` with
- ``"euler"``: phi = dt/tau, the paper's explicit update. It overshoots for dt > tau and
  is unstable for dt > 2 tau, so the stepper caps dt at tau for this integrator (a
  warning says so when dt_max is larger);
- ``"exact"``: phi = 1 - exp(-dt/tau), the exact solution for U held fixed over the
  step, stable for every dt.
tau = 0 gives phi = 1 (u = U, the quasi-static limit).
"""
from __future__ import annotations

import torch

INTEGRATORS = ("euler", "exact")


def factor(dt: torch.Tensor, tau: torch.Tensor, integrator: str) -> torch.Tensor:
    """phi per layer. dt, tau: (B,) -> (B,)."""
    if integrator not in INTEGRATORS:
        raise ValueError(f"run.integrator must be one of {INTEGRATORS}, got {integrator!r}")
    quasi_static = tau == 0
    safe_tau = torch.where(quasi_static, torch.ones_like(tau), tau)
    phi = dt / safe_tau if integrator == "euler" else -torch.expm1(-dt / safe_tau)
    return torch.where(quasi_static, torch.ones_like(phi), phi)


def dt_cap(dt_max: float, tau: torch.Tensor, integrator: str) -> torch.Tensor:
    """Largest dt each layer may take: dt_max, and at most tau for euler with tau > 0. -> (B,)."""
    cap = torch.full_like(tau, dt_max)
    if integrator == "euler":
        cap = torch.where(tau > 0, torch.minimum(cap, tau), cap)
    return cap


def relax(x: torch.Tensor, target: torch.Tensor, phi: torch.Tensor) -> torch.Tensor:
    """x + phi (target - x); exactly target where phi == 1. x, target: (B, N, 2); phi: (B,)."""
    return torch.where((phi == 1)[:, None, None], target, x + phi[:, None, None] * (target - x))
