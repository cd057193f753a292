"""Stability at the extremes of every parameter (issue 4 item 5) and the shortcuts (item 6).

Each run must finish, keep every value finite, and behave
as documented: a warning and a clamp, or a clear error, never a hang.
"""
import math
import warnings

import numpy as np
import pytest
import torch

import torchcrack as tc


@pytest.fixture(scope="module")
def lat():
    return tc.make_lattice("random", 10, 7.0, 0.5, 5)


def check_sane(res):
    st = res.state
    for name in ("C", "u", "w", "U", "W", "e1"):
        assert torch.isfinite(getattr(st, name)).all(), name
    s = res.series
    assert np.isfinite(s["energy"]).all()
    assert np.isfinite(s["C"]).all() and (np.diff(s["C"][s["member"] == 0]) >= 0).all()


def quiet(fn):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return fn()


@pytest.mark.parametrize("tau", [0.0, 1e-6, 10.0])
def test_tau_extremes(lat, tau):
    res = quiet(lambda: tc.simulate(lat, tc.Layers.of(1.0, tau, 0.5),
                                    tc.Settings(C_end=1.6, integrator="exact")))
    check_sane(res)
    assert res.status == ["complete"]
    if tau == 10.0:            # u lags U by ~tau: at C = 1.6 the layer has barely relaxed
        assert torch.linalg.vector_norm(res.state.u) < 0.5 * torch.linalg.vector_norm(res.state.U)
    else:
        assert res.n_broken[0] > 0


def test_small_tau_with_euler_warns_and_clamps(lat):
    """tau = 5e-5 (above EULER_EXACT_BELOW x dt_max): euler, dt capped at tau, with a warning."""
    with pytest.warns(tc.TorchcrackWarning, match="capped at tau"):
        res = tc.simulate(lat, tc.Layers.of(1.0, 5e-5, 0.5), tc.Settings(C_end=2e-3))
    check_sane(res)
    assert res.series["dt"].max() <= 5e-5 * (1 + 1e-9)
    assert len(res.series["C"]) == pytest.approx(40, abs=2)


def test_tiny_tau_with_euler_takes_the_exact_factor(lat):
    """tau = 1e-6 with the default euler: the cap would take 1e6 steps per unit of C; the layer
    relaxes with the exact factor at dt_max instead (a warning says so), and gives the run with
    integrator = "exact" bit for bit, while a batch mate with a larger tau stays euler."""
    with pytest.warns(tc.TorchcrackWarning, match="exact factor"):
        res = tc.simulate(lat, tc.Layers.of([1.0, 1.0], [1e-6, 0.01], [0.5, 0.5]), tc.Settings(C_end=1.6))
    check_sane(res)
    s0 = res.series["member"] == 0
    assert res.series["dt"][s0].max() == pytest.approx(1e-3) and res.n_broken[0] > 0
    ex = quiet(lambda: tc.simulate(lat, tc.Layers.of(1.0, 1e-6, 0.5), tc.Settings(C_end=1.6, integrator="exact")))
    assert torch.equal(ex.state.u[0], res.state.u[0]) and torch.equal(ex.state.alive[0], res.state.alive[0])
    eu = quiet(lambda: tc.simulate(lat, tc.Layers.of(1.0, 0.01, 0.5), tc.Settings(C_end=1.6)))
    assert torch.equal(eu.state.u[0], res.state.u[1])


@pytest.mark.parametrize("mu", [1e-3, 100.0])
def test_mu_extremes(lat, mu):
    res = quiet(lambda: tc.simulate(lat, tc.Layers.of(mu, 0.01, 0.5), tc.Settings(C_end=1.6)))
    check_sane(res)
    assert res.status == ["complete"]


@pytest.mark.parametrize("Cs", [1e-4, math.inf])
def test_Cs_extremes(lat, Cs):
    res = quiet(lambda: tc.simulate(lat, tc.Layers.of(1.0, 0.01, Cs), tc.Settings(C_end=1.6)))
    check_sane(res)
    st = res.state
    if Cs == 1e-4:             # almost no friction: the layer slides, |U - W| stays at Cs
        r = torch.linalg.vector_norm(st.U - st.W, dim=-1)
        assert r.max() <= 1e-4 * (1 + 1e-9)
        assert res.n_broken[0] == 0
    else:
        assert (st.W == 0).all()


@pytest.mark.slow
def test_long_run_to_C_100(lat):
    res = quiet(lambda: tc.simulate(lat, tc.Layers.of(1.0, 0.01, 0.5),
                                    tc.Settings(C_end=100.0, dt_max=0.01, integrator="exact")))
    check_sane(res)
    assert res.state.C[0] == 100.0 and res.status == ["complete"]


def test_float32_with_tolerance_below_its_reach(lat):
    with pytest.warns(tc.TorchcrackWarning, match="float32"):
        res = tc.simulate(lat, tc.Layers.of(1.0, 0.01, 0.5),
                          tc.Settings(C_end=1.3, dtype="float32", cg_tol=1e-10, snapshots=(0.1, 0.25, 1.3)))
    check_sane(res)
    assert res.status == ["complete"] and res.state.u.dtype == torch.float32
    # 0.1 is not a float32 number: the snapshot is still taken, under the requested C
    assert res.snapshots[0]["C"].tolist() == [0.1, 0.25, 1.3]


def test_smallest_lattice():
    lat3 = tc.make_lattice("random", 3, 2.0, 0.5, 0)
    assert lat3.n_triangles > 0
    res = quiet(lambda: tc.simulate(lat3, tc.Layers.of(1.0, 0.01, 0.5), tc.Settings(C_end=2.0)))
    check_sane(res)


def test_near_degenerate_sites():
    # the seed whose jitter brings two sites closest together among the first 40
    def closest(seed):
        p = tc.model.lattice.sites("random", 12, 6.0, 0.5, seed)
        d = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(len(p)) * 1e9
        return d.min()
    seed = min(range(40), key=closest)
    lat = tc.make_lattice("random", 12, 6.0, 0.5, seed)
    assert (lat.tri_area > 0).all() and (lat.site_area > 0).all()
    res = quiet(lambda: tc.simulate(lat, tc.Layers.of(1.0, 0.01, 0.5), tc.Settings(C_end=1.6)))
    check_sane(res)


@pytest.mark.parametrize("locate", ["bisection", "interpolation"])
def test_step_floor_is_reached_despite_rounding(lat, locate):
    """Every triangle a candidate at once, from a C where C + dt_min - C rounds above dt_min:
    each trial at the floor must remove one triangle, not be rejected again (that hung a sweep)."""
    C0, dt_min = 2.512660551592249, 1e-6
    assert (C0 + dt_min) - C0 > dt_min          # the trap this test sets
    N, M = lat.points.shape[0], lat.triangles.shape[0]
    st = tc.State.initial(1, N, M, dt_min).set(C=torch.tensor([C0], dtype=torch.float64))
    passes = [0]

    def count(_):
        passes[0] += 1
        if passes[0] > 50 * M:
            raise RuntimeError(f"no progress after {passes[0]} passes")

    # tau = 10: u stays ~0, so e1 ~ C^2/2 > 1/2 in every triangle
    settings = tc.Settings(C_end=C0 + 2e-5, dt_min=dt_min, locate=locate)
    res = tc.simulate(lat, tc.Layers.of(1.0, 10.0, math.inf), settings, state=st, progress=count)
    assert res.status == ["complete"]
    s = res.series
    assert (np.diff(s["n_broken"]) <= 1).all() and s["n_broken"][-1] >= 10
    check_sane(res)


def test_bad_settings_raise_clear_errors(lat):
    L = tc.Layers.of(1.0, 0.01, 0.5)
    for kw, key in [(dict(integrator="rk4"), "integrator"), (dict(locate="newton"), "locate"),
                    (dict(dt_min=1.0), "dt_min"), (dict(cg_tol=0.0), "cg_tol"),
                    (dict(snapshots=(20.0,)), "snapshots"), (dict(C_end=math.inf), "C_end"),
                    (dict(dt_growth=0.0), "dt_growth"), (dict(cg_max_iter=0), "cg_max_iter"),
                    (dict(refactor_iters=0), "refactor_iters")]:
        with pytest.raises(ValueError, match=key):
            tc.simulate(lat, L, tc.Settings(**kw))
    for kw, key in [(dict(mu=0.0), "mu"), (dict(tau=-1.0), "tau"), (dict(Cs=math.nan), "Cs")]:
        with pytest.raises(ValueError, match=key):
            tc.Layers.of(**{**dict(mu=1.0, tau=0.01, Cs=0.5), **kw})


# ---- shortcuts: the reduced path equals the full path where the skipped part is inactive

def test_sticky_bottom_skips_slip_with_the_same_result(lat):
    a = tc.simulate(lat, tc.Layers.of(1.0, 0.01, math.inf), tc.Settings(C_end=1.5))
    b = tc.simulate(lat, tc.Layers.of(1.0, 0.01, 1e12), tc.Settings(C_end=1.5))   # slip runs, never acts
    for k in a.series:
        assert np.array_equal(a.series[k], b.series[k]), k
    assert torch.equal(a.state.u, b.state.u)


def test_quiet_stretch_costs_no_iterations(lat):
    res = tc.simulate(lat, tc.Layers.of(1.0, 0.01, 0.5), tc.Settings(C_end=0.3))
    s = res.series
    assert (s["n_slip"] == 0).all()        # no slip yet at C = 0.3 with Cs = 0.5
    # U is linear in C while nothing slips or breaks: the extrapolated guess is exact
    assert (s["cg_iters"][2:] == 0).all()


def test_quasi_static_path_equals_relaxation_with_a_vanishing_lag(lat):
    """tau = 0 (no relaxation state) against the full Kelvin path with tau = dt_max / 30 and the
    exact factor (1 - phi = e^-30): the same trajectory while nothing breaks, slip included."""
    s = tc.Settings(C_end=0.95, integrator="exact")
    qs = tc.simulate(lat, tc.Layers.of(1.0, 0.0, 0.3), s)
    kv = tc.simulate(lat, tc.Layers.of(1.0, s.dt_max / 30, 0.3), s)
    assert int(qs.state.n_broken[0]) == 0 == int(kv.state.n_broken[0])
    assert qs.series["n_slip"][-1] > 0                       # slip is active, not a trivial case
    assert np.array_equal(qs.series["C"], kv.series["C"])
    np.testing.assert_allclose(kv.series["energy"], qs.series["energy"], rtol=1e-9)
    torch.testing.assert_close(kv.state.u, qs.state.u, rtol=0, atol=1e-9)
    torch.testing.assert_close(kv.state.w, qs.state.w, rtol=0, atol=1e-9)
