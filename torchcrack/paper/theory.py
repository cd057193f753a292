"""Crack-tip speed of the 2D model, Sec. IV of the paper (SPEC §7).

Near a straight crack tip moving at speed v through a layer with Kelvin relaxation time
tau, the stress without the dissipative force is bounded at the tip by
kappa C (F+(0)/sqrt(tau v) + 1) (eq. `sigma yy 0`); setting it to the tip threshold
kappa C_th gives (eq. `crack velocity`)

    v = F+(0)^2 (C / (C_th - C))^2 H / tau,

with lambda = kappa - mu (2D), alpha = sqrt(k2 / (lambda + 2 mu)) and
F+(0) = sqrt(2 mu (lambda + mu) / (alpha (lambda + 2 mu)^2)).

Units: the scaled units of eq. `scaling` (kappa = k2 = 1 by default, lengths in
sqrt(kappa/k2) H, so H = sqrt(k2/kappa) = 1 there, time with C == t). Every function
takes floats or numpy arrays and broadcasts.
"""
from __future__ import annotations

import numpy as np


def lame_lambda(mu, kappa=1.0):
    """First Lame constant of the 2D layer, lambda = kappa - mu."""
    return kappa - np.asarray(mu, float)


def alpha(mu, kappa=1.0, k2=1.0):
    """Inverse screening length alpha = sqrt(k2 / (lambda + 2 mu)) = sqrt(k2 / (kappa + mu))."""
    mu = np.asarray(mu, float)
    return np.sqrt(k2 / (lame_lambda(mu, kappa) + 2 * mu))


def f_plus0(mu, kappa=1.0, k2=1.0):
    """F+(0) = sqrt(2 mu (lambda + mu) / (alpha (lambda + 2 mu)^2)), the tip-stress amplitude."""
    mu = np.asarray(mu, float)
    lam = lame_lambda(mu, kappa)
    return np.sqrt(2 * mu * (lam + mu) / (alpha(mu, kappa, k2) * (lam + 2 * mu) ** 2))


def speed(C, C_th, tau, mu, H=1.0, kappa=1.0, k2=1.0):
    """Steady crack-tip speed v = F+(0)^2 (C / (C_th - C))^2 H / tau, for 0 <= C < C_th, tau > 0.

    Returns nan where C >= C_th (no steady crack: the tip condition holds at any speed).
    """
    C, C_th, tau = (np.asarray(x, float) for x in (C, C_th, tau))
    gap = C_th - C
    ratio = np.where(gap > 0, C / np.where(gap > 0, gap, 1.0), np.nan)
    return f_plus0(mu, kappa, k2) ** 2 * ratio ** 2 * H / tau


def speed_ratio_mu(mu, mu_ref=1.0, kappa=1.0, k2=1.0):
    """v(mu) / v(mu_ref) at the same C, C_th, tau and H: (F+(0)(mu) / F+(0)(mu_ref))^2."""
    return (f_plus0(mu, kappa, k2) / f_plus0(mu_ref, kappa, k2)) ** 2
