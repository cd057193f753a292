"""The time loop: one removal per step, no healing, batch invariance, cascades, snapshots."""
import math
import warnings

import numpy as np
import pytest
import torch

import torchcrack as tc

# dt_max twice the default: half the steps, every property below still exercised (each layer cracks)
SETTINGS = tc.Settings(C_end=1.4, snapshots=(0.5, 1.2, 1.4), dt_max=2e-3)


@pytest.fixture(scope="module")
def lat():
    return tc.make_lattice("random", 14, 8.0, 0.5, 3)


@pytest.fixture(scope="module")
def batch(lat):
    layers = tc.Layers.of([1.0, 0.3, 1.0, 1.0], [0.01, 0.05, 0.0, 0.01], [0.5, 0.3, 0.5, math.inf])
    return tc.simulate(lat, layers, SETTINGS)


def _member(series, m):
    sel = series["member"] == m
    return {k: v[sel] for k, v in series.items()}


def test_runs_complete_and_crack(batch):
    assert batch.status == ["complete"] * 4
    assert (batch.n_broken > 0).all()
    assert np.isfinite(batch.first_break_C).all()
    assert (batch.first_break_C > 0.8).all() and (batch.first_break_C < 1.5).all()


def test_at_most_one_removal_per_step_and_no_healing(batch):
    for m in (0, 1, 3):       # tau > 0: one per accepted step
        s = _member(batch.series, m)
        d = np.diff(np.concatenate([[0], s["n_broken"]]))
        assert d.min() >= 0 and d.max() <= 1
    s = _member(batch.series, 2)  # tau = 0: one per step too, the cascade is made of dt = 0 steps
    d = np.diff(np.concatenate([[0], s["n_broken"]]))
    assert d.min() >= 0 and d.max() <= 1
    assert (s["dt"][1:][d[1:] > 0] == 0).any()        # removals inside a cascade at fixed C
    snaps = batch.snapshots
    for m in range(4):
        broken = snaps[m]["broken"]
        assert (broken[1:] >= broken[:-1]).all()        # a broken triangle stays broken


def test_energies_finite_and_C_monotone(batch):
    s = batch.series
    assert np.isfinite(s["energy"]).all()
    for m in range(4):
        c = _member(s, m)["C"]
        assert (np.diff(c) >= 0).all()
        assert c[-1] == SETTINGS.C_end
        assert (np.diff(_member(s, m)["step"]) == 1).all()


def test_snapshots_hit_exactly(batch):
    for m in range(4):
        assert batch.snapshots[m]["C"].tolist() == [0.5, 1.2, 1.4]
        assert batch.snapshots[m]["u"].shape == (3, batch.state.u.shape[1], 2)


def test_no_slip_without_friction_threshold(batch):
    assert (_member(batch.series, 3)["n_slip"] == 0).all()
    assert (batch.state.W[3] == 0).all() and (batch.state.w[3] == 0).all()
    assert (_member(batch.series, 0)["n_slip"] > 0).any()


PARAMS = [(1.0, 0.01, 0.5), (0.3, 0.05, 0.3), (1.0, 0.0, 0.5), (1.0, 0.01, math.inf)]


def _same_run(alone, batch, m):
    a, b = _member(alone.series, 0), _member(batch.series, m)
    for k in SERIES_KEYS:
        assert np.array_equal(a[k], b[k]), (m, k)
    for f in ("alive", "u", "w", "U", "W", "C"):
        assert torch.equal(getattr(alone.state, f)[0], getattr(batch.state, f)[m]), (m, f)


SERIES_KEYS = ("step", "C", "dt", "energy", "n_broken", "n_slip", "cg_iters", "rejected")


def test_batch_invariance(lat, batch):
    """Every layer alone gives the same run, bit for bit, as inside the batch of other mu, tau, Cs."""
    for m, p in enumerate(PARAMS):
        _same_run(tc.simulate(lat, tc.Layers.of(*p), SETTINGS), batch, m)


def test_batch_invariance_float32(lat):
    # dt_max twice the default: half the steps, the same invariance to check (three layers still crack)
    s = tc.Settings(C_end=1.2, dtype="float32", cg_tol=1e-5, dt_max=2e-3)
    both = tc.simulate(lat, tc.Layers.of(*zip(*PARAMS)), s)
    assert (both.n_broken > 0).sum() >= 3 and both.state.u.dtype == torch.float32
    for m, p in enumerate(PARAMS):
        _same_run(tc.simulate(lat, tc.Layers.of(*p), s), both, m)


def test_same_inputs_same_outputs(lat, batch):
    again = tc.simulate(lat, tc.Layers.of([1.0, 0.3, 1.0, 1.0], [0.01, 0.05, 0.0, 0.01],
                                          [0.5, 0.3, 0.5, math.inf]), SETTINGS)
    for k in batch.series:
        assert np.array_equal(again.series[k], batch.series[k])


def test_preconditioners_agree(lat):
    """Factor and Jacobi CG give the same cracks and fields through the first 47 breaks.

    Both continue one state of the calm stretch (C = 1.1, nothing broken yet: first break at
    1.176): before it the solves are of a smooth, uncracked field, and Jacobi's many iterations
    there took most of this test's time."""
    layers = tc.Layers.of(1.0, 0.01, 0.5)
    calm = tc.simulate(lat, layers, tc.Settings(C_end=1.1, cg_tol=1e-9)).state
    assert int(calm.n_broken[0]) == 0
    a = tc.simulate(lat, layers, tc.Settings(C_end=1.25, preconditioner="factor", cg_tol=1e-9), state=calm)
    b = tc.simulate(lat, layers, tc.Settings(C_end=1.25, preconditioner="jacobi", cg_tol=1e-9), state=calm)
    assert int(a.n_broken[0]) >= 40 and np.median(b.series["cg_iters"]) > 10     # Jacobi did iterate
    assert torch.equal(a.state.alive, b.state.alive)
    torch.testing.assert_close(a.state.u, b.state.u, rtol=1e-6, atol=1e-8)


def test_euler_caps_dt_at_tau_with_a_warning(lat):
    with pytest.warns(tc.TorchcrackWarning, match="capped"):
        r = tc.simulate(lat, tc.Layers.of(1.0, 1e-4, 0.5), tc.Settings(C_end=0.05, dt_max=1e-3))
    assert r.series["dt"].max() <= 1e-4 * (1 + 1e-12)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r2 = tc.simulate(lat, tc.Layers.of(1.0, 1e-4, 0.5),
                         tc.Settings(C_end=0.05, dt_max=1e-3, integrator="exact"))
    assert r2.series["dt"].max() == pytest.approx(1e-3)


def test_cg_failure_is_reported_per_layer(lat):
    r = tc.simulate(lat, tc.Layers.of([1.0, 1.0], [0.01, 0.01], [0.5, 0.5]),
                    tc.Settings(C_end=0.2, cg_max_iter=1, preconditioner="jacobi"))
    assert all(s.startswith("failed: CG did not converge") for s in r.status)
    # mu = 100 needs ~190 Jacobi iterations on this lattice, mu = 1 ~60: a cap of 120 fails
    # the stiff layer alone, and its batch mate runs on exactly as it would alone
    settings = tc.Settings(C_end=0.2, cg_max_iter=120, preconditioner="jacobi")
    both = tc.simulate(lat, tc.Layers.of([1.0, 100.0], [0.01, 0.01], [0.5, 0.5]), settings)
    alone = tc.simulate(lat, tc.Layers.of(1.0, 0.01, 0.5), settings)
    assert both.status[0] == "complete" and both.status[1].startswith("failed: CG did not converge in 120")
    assert "relative residual" in both.status[1] and bool(both.state.failed[1]) and float(both.state.C[1]) < 0.2
    fail = both.failures[1]
    assert fail.code == "cg_not_converged" and "cg_max_iter" in fail.hint and str(fail) == both.status[1]
    assert list(both.failures) == [1]
    assert torch.equal(both.state.u[0], alone.state.u[0]) and float(both.state.C[0]) == 0.2


def test_inputs_not_mutated(lat):
    st = tc.State.initial(1, lat.n_sites, lat.n_triangles, 1e-3)
    copy = {k: v.clone() for k, v in st.__dict__.items()}
    tc.simulate(lat, tc.Layers.of(1.0, 0.01, 0.5), tc.Settings(C_end=0.1), state=st)
    for k, v in copy.items():
        torch.testing.assert_close(getattr(st, k), v, rtol=0, atol=0, equal_nan=True)


def test_resume_from_a_state_equals_one_run(lat):
    """Stopping at C = 1.25 and continuing from the state gives the same run (checkpoint/resume).

    The whole run has a snapshot at 1.25 so that both cut a step there."""
    layers = tc.Layers.of([1.0, 0.3], [0.01, 0.05], [0.5, 0.3])
    whole = tc.simulate(lat, layers, tc.Settings(C_end=1.4, snapshots=(1.25,)))
    first = tc.simulate(lat, layers, tc.Settings(C_end=1.25))
    assert (first.n_broken > 0).any()
    rest = tc.simulate(lat, layers, tc.Settings(C_end=1.4), state=first.state)
    assert torch.equal(rest.state.alive, whole.state.alive)
    torch.testing.assert_close(rest.state.u, whole.state.u, rtol=1e-9, atol=1e-11)
    tail = whole.series["C"] > 1.25
    for k in ("C", "n_broken", "n_slip"):
        assert np.array_equal(rest.series[k], whole.series[k][tail]), k
    assert (rest.series["cg_iters"] <= 1).all()      # the factor was rebuilt for the cracked layers


@pytest.mark.parametrize("solver", ["superlu", "cholespy", "cholmod"])
def test_incremental_load_and_factor_match_a_fresh_assembly(lat, solver):
    """The shrink load and the preconditioner are updated per removal; both must equal a rebuild
    (per backend: Woodbury with refactors for superlu/cholespy, downdates for cholmod)."""
    from torchcrack.model import operator
    from torchcrack.linalg import solvers
    from torchcrack.loop import stepping
    if not solvers.installed(solver):
        pytest.skip(f"{solver} is not installed")
    op = operator.build(lat)
    layers = tc.Layers.of([1.0, 0.2], [0.01, 0.01], [0.5, 0.5])
    alive = torch.ones(2, op.n_triangles, dtype=torch.bool)
    relax = stepping._Relaxation(op, layers, tc.Settings(solver=solver), alive)
    assert relax.precond.solver == solver
    g = torch.Generator().manual_seed(4)
    for _ in range(40):
        victim = torch.randint(op.n_triangles, (2,), generator=g)
        remove = alive[torch.arange(2), victim]
        alive = alive.clone()
        alive[torch.arange(2)[remove], victim[remove]] = False
        relax.update(torch.ones(2, dtype=torch.bool), torch.zeros(2, dtype=torch.int64), remove, victim, alive)
    torch.testing.assert_close(relax.load, op.shrink_load(alive.T), rtol=1e-12, atol=1e-12)
    R = torch.randn(op.n_unknowns, 2, dtype=torch.float64, generator=g)
    Z = relax.precond(R, torch.arange(2))
    for b in range(2):
        K = op.dense(float(layers.mu[b]), alive[b].numpy())
        torch.testing.assert_close(K @ Z[:, b], R[:, b], rtol=1e-9, atol=1e-9)
    if solver == "cholmod":                     # every break downdated, nothing refactored
        assert relax.precond.downdates == int((~alive).sum()) and relax.precond.refreshes == 0
    else:
        assert relax.precond.refreshes >= 2      # 40 breaks > max_rank = 32: refactored once each
