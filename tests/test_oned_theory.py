"""Closed forms of Secs. II-III: identities between them, limits quoted by the paper, domains."""
import numpy as np
import pytest
import torch

from torchcrack.oned import theory as T


def test_fixed_bottom_inverse_pair():
    qL = np.geomspace(0.05, 10, 50)
    s = T.first_break_rate_fixed(qL, 1.3)
    np.testing.assert_allclose(T.first_break_size_fixed(s, 1.3), qL, rtol=1e-10)


def test_first_break_with_slip_inverse_and_limits():
    qL = np.array([5.5, 6.0, 10.0, 15.0])  # larger qL: s - s_b below rounding of s
    s = T.first_break_rate_slip(qL, 1.0, 0.2)
    np.testing.assert_allclose(T.first_break_size_slip(s, 1.0, 0.2), qL, rtol=1e-10)
    # decreasing in s towards the asymptote s_b/s_s of eq. `final cell size`
    ss = np.geomspace(1.01, 1e4, 200)
    size = T.first_break_size_slip(ss, 1.0, 0.2)
    assert np.all(np.diff(size) < 0)
    assert abs(size[-1] - T.final_cell_size(1.0, 0.2)) < 1e-3


def test_slip_front_limits():
    # at x_s = L eq. `x_s` reduces to `slip contraction`
    s_on = T.slip_onset_rate(2.0, 0.3)
    assert T.slip_front(s_on * (1 + 1e-12), 2.0, 0.3) == pytest.approx(2.0, rel=1e-6)
    # q x_s >> 1: L - x_s ~ (s - s_s)/(q s_s); q x_s << 1: q x_s ~ 1/(s/s_s - qL)
    assert 30 - T.slip_front(1.0, 30.0, 0.2) == pytest.approx((1.0 - 0.2) / 0.2, rel=1e-6)
    y = T.slip_front(100.0, 1.0, 0.2)
    assert y == pytest.approx(1 / (100.0 / 0.2 - 1.0), rel=1e-3)
    # residual of eq. `x_s` vanishes
    s = np.array([0.5, 1.0, 3.0])
    y = T.slip_front(s, 3.0, 0.2)
    np.testing.assert_allclose(3.0 - y, s / 0.2 - 1 / np.tanh(y), rtol=1e-10)


def test_sticky_size_at_break_consistent_with_x_s():
    """Eliminating x_s between eqs. `x_s` and `crack condition for s and x_s` gives `crack contraction`."""
    s = np.array([1.1, 1.5, 3.0])
    qL = T.first_break_size_slip(s, 1.0, 0.2)
    np.testing.assert_allclose(T.slip_front(s, qL, 0.2), T.sticky_size_at_break(s, 1.0, 0.2), rtol=1e-9)
    assert T.sticky_size_at_break(1e3, 1.0, 0.2) == pytest.approx(T.final_sticky_size(1e3, 1.0, 0.2), rel=1e-5)


def test_griffith_fixed_energy_and_limits():
    qL = np.array([0.3, 1.0, 4.0])
    # Delta E~ = q (E(L) - 2E(L/2)) / (k1 s^2) from the energy of a whole cell
    dE = (T.fixed_bottom_energy(qL, 2.0) - 2 * T.fixed_bottom_energy(qL / 2, 2.0)) / 4.0
    np.testing.assert_allclose(T.griffith_release_fixed(qL), dE, rtol=1e-12)
    assert T.griffith_release_fixed(1e-2) == pytest.approx(1e-6 / 4, rel=1e-3)
    assert T.griffith_release_fixed(40.0) == pytest.approx(1.0, rel=1e-12)
    s = T.griffith_rate_fixed(qL, 0.7)
    np.testing.assert_allclose(T.griffith_size_fixed(s, 0.7), qL, rtol=1e-9)


def test_griffith_slip_energies_limits():
    # energy before the break at slip onset equals the fixed-bottom energy
    qL, ss = 3.0, 0.1
    s_on = T.slip_onset_rate(qL, ss)
    assert T.slip_energy_initial(qL, s_on, ss) == pytest.approx(T.fixed_bottom_energy(qL, s_on), rel=1e-9)
    yr = T.griffith_slip_front(np.array([3.0, 10.0]))
    np.testing.assert_allclose(np.array([3.0, 10.0]) - 2 * yr, 2 * np.tanh(np.array([3.0, 10.0]) - yr), rtol=1e-10)
    # Delta E_s ~ (k1 s_s^2/6q)(qL)^3 for qL >> 1, s/s_s -> inf
    big = T.griffith_release_slip(40.0, 1e3, 0.05) / 0.05 ** 2
    assert big == pytest.approx(40.0 ** 3 / 6, rel=0.05)
    # the implicit size approaches 6^(1/3) (s_G/s_s)^(2/3) as s_G/s_s grows
    r = [T.griffith_slip_size(50.0, 0.05, g) / T.griffith_slip_scaling(g, 0.05) for g in (0.4, 3.2)]
    assert abs(1 - r[1]) < abs(1 - r[0]) and abs(1 - r[1]) < 0.05


def test_torch_in_torch_out():
    out = T.first_break_rate_fixed(torch.tensor([1.0, 2.0]), 1.0)
    assert isinstance(out, torch.Tensor) and out.dtype == torch.float64
    assert isinstance(T.first_break_rate_fixed(1.0, 1.0), float)


@pytest.mark.parametrize("call, name", [
    (lambda: T.first_break_size_fixed(0.9, 1.0), "s"),
    (lambda: T.first_break_size_slip(1.0, 1.0, 0.2), "s"),
    (lambda: T.first_break_rate_slip(4.0, 1.0, 0.2), "qL"),
    (lambda: T.slip_onset_size(0.1, 0.2), "s"),
    (lambda: T.griffith_size_fixed(0.5, 1.0), "s"),
    (lambda: T.griffith_slip_front(1.5), "qL"),
    (lambda: T.slip_onset_rate(-1.0, 0.2), "qL"),
])
def test_domain_errors(call, name):
    with pytest.raises(ValueError, match=f"^{name} out of range"):
        call()
