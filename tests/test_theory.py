"""Crack-speed closed form of Sec. IV (SPEC §7) against independent routes and its limits."""
import numpy as np
import pytest
from scipy.optimize import brentq

from torchcrack.paper import theory


def test_f_plus0_reduces_to_its_scaled_form():
    # kappa = k2 = 1: lambda + 2 mu = 1 + mu, lambda + mu = 1, alpha = (1 + mu)^(-1/2),
    # so F+(0)^2 = 2 mu / (1 + mu)^(3/2), worked by hand from the definitions
    mu = np.array([0.02, 0.1, 0.5, 1.0])
    assert np.allclose(theory.f_plus0(mu) ** 2, 2 * mu / (1 + mu) ** 1.5, rtol=1e-14)
    assert np.allclose(theory.alpha(mu), (1 + mu) ** -0.5)


@pytest.mark.parametrize("mu,tau,C,C_th", [(1.0, 0.01, 0.9, 1.0), (0.02, 0.2, 0.5, 1.2), (0.1, 0.001, 1.0, 1.05)])
def test_speed_solves_the_tip_condition(mu, tau, C, C_th):
    # eq. `sigma yy 0` at the tip, kappa C (F+(0)/sqrt(tau v) + 1) = kappa C_th, solved for v numerically
    F = float(theory.f_plus0(mu))
    v = brentq(lambda v: C * (F / np.sqrt(tau * v) + 1) - C_th, 1e-12, 1e12, xtol=1e-14, rtol=1e-13)
    assert theory.speed(C, C_th, tau, mu) == pytest.approx(v, rel=1e-9)


def test_general_moduli_match_the_tip_condition():
    # kappa, k2 != 1 and H != 1: the tip condition in the paper's unscaled form
    kappa, k2, mu, H, tau, C, C_th = 2.0, 0.5, 0.7, 3.0, 0.05, 0.6, 0.8
    lam = kappa - mu
    F = np.sqrt(2 * mu * (lam + mu) / (np.sqrt(k2 / (lam + 2 * mu)) * (lam + 2 * mu) ** 2))
    v = brentq(lambda v: C * (F / np.sqrt(tau * v / H) + 1) - C_th, 1e-12, 1e12, xtol=1e-14, rtol=1e-13)
    assert theory.speed(C, C_th, tau, mu, H=H, kappa=kappa, k2=k2) == pytest.approx(v, rel=1e-9)


def test_power_laws():
    # fitted log-log slopes: v ~ 1/tau, v ~ C^2 as C -> 0, v ~ (C_th - C)^-2 as C -> C_th,
    # F+(0)^2 ~ 2 mu as mu -> 0
    tau = np.logspace(-3, -0.5, 8)
    assert np.polyfit(np.log(tau), np.log(theory.speed(0.9, 1.0, tau, 1.0)), 1)[0] == pytest.approx(-1, abs=1e-12)
    C = np.logspace(-6, -4, 6)
    assert np.polyfit(np.log(C), np.log(theory.speed(C, 1.0, 0.01, 1.0)), 1)[0] == pytest.approx(2, abs=1e-3)
    gap = np.logspace(-6, -4, 6)
    assert np.polyfit(np.log(gap), np.log(theory.speed(1 - gap, 1.0, 0.01, 1.0)), 1)[0] == pytest.approx(-2, abs=1e-3)
    mu = np.logspace(-7, -5, 5)
    assert np.allclose(theory.f_plus0(mu) ** 2 / (2 * mu), 1, atol=1e-4)


def test_speed_falls_with_mu_and_is_nan_past_threshold():
    r = theory.speed_ratio_mu(np.array([0.02, 0.1, 1.0]))
    assert r[2] == 1.0 and r[0] < r[1] < r[2]
    assert r[0] == pytest.approx((0.04 / 1.02 ** 1.5) / (2 / 2 ** 1.5))
    assert np.isnan(theory.speed(1.0, 1.0, 0.01, 1.0)) and np.isnan(theory.speed(1.2, 1.0, 0.01, 1.0))
