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

from dataclasses import dataclass
from typing import Callable

import torch

from ..base import arrays, rules


@dataclass(frozen=True)
class Integrator:
    """One update rule of the Kelvin relaxation.

    Attributes:
        name: the ``run.integrator`` setting.
        phi: ``phi(dt, tau) -> (B,)`` for tau > 0.
        caps_at_tau: dt is limited to tau (the explicit update is unstable for dt > 2 tau).
    """

    name: str
    phi: Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
    caps_at_tau: bool


# name -> integrator (the run.integrator setting)
INTEGRATORS = {
    "euler": Integrator("euler", lambda dt, tau: dt / tau, caps_at_tau=True),
    "exact": Integrator("exact", lambda dt, tau: -torch.expm1(-dt / tau), caps_at_tau=False),
}
RULE = rules.one_of("integrator", INTEGRATORS)
EXACT = INTEGRATORS["exact"]     # the integrator of layers that auto_exact picks, whatever the setting


def get(integrator: str | Integrator) -> Integrator:
    """The integrator named ``integrator`` (ValueError naming the setting otherwise)."""
    if isinstance(integrator, Integrator):
        return integrator
    RULE.check(integrator)
    return INTEGRATORS[integrator]


def factor(dt: torch.Tensor, tau: torch.Tensor, integrator: str | Integrator) -> torch.Tensor:
    """phi per layer. dt, tau: (B,) -> (B,)."""
    integ = get(integrator)
    quasi_static = tau == 0
    safe_tau = torch.where(quasi_static, torch.ones_like(tau), tau)
    phi = integ.phi(dt, safe_tau)
    return torch.where(quasi_static, torch.ones_like(phi), phi)


def dt_cap(dt_max: float, tau: torch.Tensor, integrator: str | Integrator) -> torch.Tensor:
    """Largest dt each layer may take: dt_max, and at most tau for euler with tau > 0. -> (B,)."""
    cap = torch.full_like(tau, dt_max)
    if get(integrator).caps_at_tau:
        cap = torch.where(tau > 0, torch.minimum(cap, tau), cap)
    return cap


def relax(x, target, phi, one=None):
    """x + phi (target - x); exactly target where phi == 1 (``one``, computed if not given).

    The one formula of the loop (torch: x, target (B, N, 2), phi (B, 1, 1)) and of the calm chain of
    :mod:`torchcrack.loop.ahead` (numpy: x, target (2N, e), phi (e,)): phi comes broadcast per layer."""
    blend = x + phi * (target - x)
    one = phi == 1 if one is None else one
    return arrays.exactly(one, target, blend) if arrays.any_(one) else blend
