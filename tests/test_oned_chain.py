"""The spring chain against the closed forms as a -> 0 (fitted log-log convergence slopes) and invariants."""
import numpy as np
import pytest
import torch

from torchcrack.oned import chain as C, theory as T, tridiag
from torchcrack.oned.report import front_at

INF = float("inf")


def _slope(h, err):
    return np.polyfit(np.log(h), np.log(err), 1)[0]


def test_first_break_fixed_bottom_second_order():
    L, N = 1.0, np.array([5, 10, 20, 40])
    p = C.make_params(L, L / N, 1.0, INF, s_bv=INF)
    s = C.simulate(p, 50.0, stop_at_first_break=True).first_break()
    err = np.abs(s[0].numpy() / T.first_break_rate_fixed(L, 1.0) - 1)
    assert np.all(s[1].numpy() == 0.0)  # at the centre spring
    assert _slope(L / N, err) == pytest.approx(2.0, abs=0.15)
    assert err[-1] < 1e-4


def test_vertical_spring_breaks_first_on_fixed_bottom():
    """`crack condition 2` at the edge, e2(L) = k1 s^2 tanh^2(qL)/2, comes before the centre (sec. III A)."""
    h = np.array([0.04, 0.02, 0.01])
    r = C.simulate(C.make_params(1.5, h, 1.0, INF), 50.0, stop_at_first_break=True)
    s_v = r.first_event_s(C.BREAK_V).numpy()
    err = np.abs(s_v / (1.0 / np.tanh(1.5)) - 1)
    assert np.all(s_v < T.first_break_rate_fixed(1.5, 1.0))
    assert _slope(h, err) == pytest.approx(1.0, abs=0.15)  # outermost node sits at L - h/2


def test_slip_onset_and_front_converge():
    L, h = 3.0, np.array([0.1, 0.05, 0.025])
    p = C.make_params(L, h, 1e9, 0.2, s_bv=INF)
    r = C.simulate(p, 1.2)
    err_raw = np.abs(r.first_slip_s().numpy() / T.slip_onset_rate(L, 0.2) - 1)
    assert _slope(h, err_raw) == pytest.approx(1.0, abs=0.15)
    err = []
    for b in range(3):
        s_ev, x_ev = r.slip_front(b)
        err.append([abs(front_at(s_ev.numpy(), x_ev.numpy(), s) / T.slip_front(s, L, 0.2) - 1) for s in (0.5, 1.0)])
    err = np.array(err)
    assert np.all(_slope(h, err) > 1.7) and err[-1].max() < 1e-3


def test_first_break_with_slip_and_sticky_region():
    h = np.array([0.1, 0.05, 0.025])
    r = C.simulate(C.make_params(6.0, h, 1.0, 0.2, s_bv=INF), 50.0, stop_at_first_break=True)
    s, x, _ = r.first_break()
    err = np.abs(s.numpy() / T.first_break_rate_slip(6.0, 1.0, 0.2) - 1)
    assert _slope(h, err) > 1.5 and err[-1] < 1e-4
    xs = [front_at(*[v.numpy() for v in r.slip_front(b)], float(s[b])) for b in range(3)]
    err_x = np.abs(np.array(xs) / T.sticky_size_at_break(s.numpy(), 1.0, 0.2) - 1)
    assert err_x[-1] < 1e-3 and err_x[-1] < err_x[0]


def test_full_desiccation_cells_bounded_by_final_size():
    """After a cascade every cell is below the first-break size at s_end and above half of it (halving)."""
    s_end, h = 3.0, 0.05
    r = C.simulate(C.make_params(np.array([13.0, 17.0, 23.0]), h, 1.0, 0.2, s_bv=INF), s_end)
    lc = T.first_break_size_slip(s_end, 1.0, 0.2)
    for b in range(3):
        sizes = r.cell_half_sizes(b).numpy()
        assert sizes.sum() == pytest.approx(float(r.params.L[b]), rel=1e-12)  # lengths conserved
        assert np.all(sizes < lc + h) and np.all(sizes > lc / 2 - h)
        sticky = r.sticky_half_sizes(b).numpy()
        assert np.all(sticky > 0) and np.all(sticky < 2 * T.final_sticky_size(s_end, 1.0, 0.2))


def test_griffith_release_fixed_bottom_second_order():
    L, N = 1.0, np.array([5, 10, 20, 40])
    p = C.make_params(L, L / N, 1e9, INF, s_bv=INF)
    r = C.simulate(p, 1.5)
    rel = C.release(p, r.state)[2][:, 0].numpy() / 1.5 ** 2
    err = np.abs(rel / T.griffith_release_fixed(L) - 1)
    assert _slope(L / N, err) == pytest.approx(2.0, abs=0.15)


def test_griffith_slip_energies():
    """E_s(2L) and Delta E_s of the chain against eqs. `initial energy ...`, `final energy ...`, `dissipation ...`."""
    L, s, ss = 5.0, 2.0, 0.05
    p = C.make_params(L, 0.025, 1e9, ss, s_bv=INF)
    r = C.simulate(p, s)
    ch = C._Chain(p)
    eh, ev = ch.energy_density(r.state, r.state.u)
    assert float(eh.sum() + ev.sum()) == pytest.approx(T.slip_energy_initial(L, s, ss), rel=1e-4)
    rel = float(C.release(p, r.state)[2][0, 0])
    assert rel == pytest.approx(T.griffith_release_slip(L, s, ss), rel=1e-3)


def test_griffith_first_break_and_batch_independence():
    sg = 0.9
    Ls = np.array([1.0, 2.0])
    p = C.make_params(Ls, 0.05, 1e9, INF, s_bv=INF, s_gamma=sg, criterion="griffith")
    r = C.simulate(p, 6.0, ds_max=0.01, stop_at_first_break=True)
    s_theory = T.griffith_rate_fixed(Ls, sg)
    assert np.all(r.first_break()[0].numpy() >= s_theory - 1e-3)
    assert np.all(r.first_break()[0].numpy() < s_theory + 0.011 + 2e-3)  # checked every ds_max
    single = C.simulate(C.make_params(Ls[1:], 0.05, 1e9, INF, s_bv=INF, s_gamma=sg, criterion="griffith"),
                        6.0, ds_max=0.01, stop_at_first_break=True)
    assert float(single.first_break()[0][0]) == float(r.first_break()[0][1])


def test_batch_equals_single_runs():
    L = np.array([2.0, 6.0, 9.0])
    p = C.make_params(L, 0.05, 1.0, np.array([0.2, 0.3, 0.25]), s_bv=INF)
    rb = C.simulate(p, 2.5)
    for b in range(3):
        r1 = C.simulate(C.make_params(L[b], 0.05, 1.0, float(p.s_s[b]), s_bv=INF), 2.5)
        np.testing.assert_allclose(rb.breaks(b)[0].numpy(), r1.breaks(0)[0].numpy(), rtol=1e-10)
        np.testing.assert_array_equal(rb.cell_half_sizes(b).numpy(), r1.cell_half_sizes(0).numpy())


def test_tridiagonal_pcr_matches_lapack():
    g = torch.Generator().manual_seed(0)
    B, M = 3, 37
    off = -torch.rand(B, M - 1, generator=g, dtype=torch.float64)
    diag = 2.0 + torch.rand(B, M, generator=g, dtype=torch.float64)
    rhs = torch.randn(B, M, 2, generator=g, dtype=torch.float64)
    x1, x2 = tridiag.solve(diag, off, rhs), tridiag.solve(diag, off, rhs, method="pcr")
    torch.testing.assert_close(x1, x2, rtol=1e-12, atol=1e-12)
    A = torch.diag_embed(diag) + torch.diag_embed(off, 1) + torch.diag_embed(off, -1)
    torch.testing.assert_close(A @ x1, rhs, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("kw, name", [(dict(L=-1.0, h=0.1, s_b=1.0), "L"), (dict(L=1.0, h=2.0, s_b=1.0), "h"),
                                      (dict(L=1.0, h=0.1, s_b=0.0), "s_b")])
def test_make_params_errors(kw, name):
    with pytest.raises(ValueError, match=f"^{name} out of range"):
        C.make_params(**kw)
