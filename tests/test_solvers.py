"""Sparse direct backends of the factor preconditioner: same solutions as a dense solve and as
SuperLU, with breaks, refactors and shared factors; the fallback when none is installed."""
import dataclasses
import json
import math

import numpy as np
import pytest
import scipy.sparse as sp
import torch

import torchcrack as tc
from torchcrack.run import config, rundir
from torchcrack.linalg import precond, solvers
from torchcrack.model.operator import build
from torchcrack.model.stiffness import assemble

BACKENDS = [pytest.param(s, marks=pytest.mark.skipif(not solvers.installed(s), reason=f"{s} not installed"))
            for s in ("cholmod", "cholespy", "superlu")]


@pytest.fixture(scope="module")
def op():
    return build(tc.make_lattice("random", 12, 6.0, 0.5, 3))


def _break(P, op, alive, layer, tris):
    for m in tris:
        alive[layer, m] = False
        P.broke(torch.tensor([layer]), torch.tensor([m]), alive)


@pytest.mark.parametrize("solver", BACKENDS)
def test_factor_solves_equal_dense_and_superlu_through_breaks(op, solver):
    """Three layers, two sharing mu: 40 breaks in layer 0 (past max_rank = 32, so the Woodbury
    backends refactor), 5 in layer 2, none in layer 1, which shares layer 0's base factor and
    must still solve the unbroken K (a downdate of a shared factor would show here)."""
    mu = torch.tensor([1.0, 1.0, 0.3], dtype=torch.float64)
    P = precond.FactorPreconditioner(op, mu, solver=solver)
    ref = precond.FactorPreconditioner(op, mu, solver="superlu")
    assert P.solver == solver
    g = np.random.default_rng(2)
    tris0 = g.permutation(op.n_triangles)[:40].tolist()
    tris2 = g.permutation(op.n_triangles)[:5].tolist()
    alive = torch.ones(3, op.n_triangles, dtype=torch.bool)
    alive_ref = alive.clone()
    for p, a in ((P, alive), (ref, alive_ref)):
        _break(p, op, a, 0, tris0)
        _break(p, op, a, 2, tris2)
    if solver == "cholmod":
        assert P.downdates == 45 and P.refreshes == 0
    else:
        assert P.refreshes == 1
    R = torch.from_numpy(g.standard_normal((op.n_unknowns, 3)))
    Z, Zref = P(R, torch.arange(3)), ref(R, torch.arange(3))
    for b in range(3):
        K = op.dense(float(mu[b]), alive[b].numpy())
        x = torch.linalg.solve(K, R[:, b])
        torch.testing.assert_close(Z[:, b], x, rtol=1e-10, atol=1e-12)
        torch.testing.assert_close(Z[:, b], Zref[:, b], rtol=1e-10, atol=1e-12)
    # a column's result does not depend on which other columns are solved with it
    for b in range(3):
        assert torch.equal(P(R[:, b:b + 1], torch.tensor([b]))[:, 0], Z[:, b])


def test_cholmod_downdate_takes_unpermuted_columns(op):
    """scikit-sparse permutes C itself: a downdate by G^T D^1/2 in K's numbering equals a fresh
    factor of K - C C^T (a C permuted by the fill-reducing order would not)."""
    if not solvers.installed("cholmod"):
        pytest.skip("cholmod not installed")
    K = assemble(op, 1.0)
    m = 17
    w = float(op.tri_area[m]) * np.array([1.0, 1.0, 1.0])
    C = np.zeros((op.n_unknowns, 3))
    np.add.at(C, op.tri_dofs[m].numpy(), (op.tri_coef[m].numpy() * np.sqrt(w)[:, None]).T)
    F = solvers.Cholmod(K)
    F.downdate(sp.csc_matrix(C))
    b = np.random.default_rng(0).standard_normal(op.n_unknowns)
    alive = np.ones(op.n_triangles, bool)
    alive[m] = False
    x = np.linalg.solve(assemble(op, 1.0, alive).toarray(), b)
    np.testing.assert_allclose(F.solve(b), x, rtol=1e-10, atol=1e-12)
    assert np.abs(K.toarray() - C @ C.T - assemble(op, 1.0, alive).toarray()).max() < 1e-12


def test_resolve_names_and_errors(monkeypatch):
    best = solvers.resolve("auto")
    assert best == next(s for s in ("cholmod", "cholespy", "superlu") if solvers.installed(s))
    with pytest.raises(ValueError, match="solver must be one of"):
        solvers.resolve("mumps")
    with pytest.raises(ValueError, match="solver must be one of"):
        tc.Settings(solver="mumps").check()
    monkeypatch.setattr(solvers, "installed", lambda name: name == "superlu")
    assert solvers.resolve("auto") == "superlu"
    with pytest.raises(ValueError, match=r"solver must be a backend installed here \(cholmod: pip install.*got 'cholmod'"):
        tc.Settings(solver="cholmod").check()
    tc.Settings(solver="cholmod", preconditioner="jacobi").check()   # no factor: the backend is unused
    with pytest.raises(config.ConfigError, match=r"\[run\] solver must be a backend installed here"):
        config.from_dict({"run": {"solver": "cholmod"}})


PARAMS = [(1.0, 0.01, 0.5), (1.0, 0.01, math.inf), (0.3, 0.05, math.inf)]   # two share a base factor
RUN = tc.Settings(C_end=1.25, cg_tol=1e-9)


@pytest.fixture(scope="module")
def lat():
    return tc.make_lattice("random", 10, 8.0, 0.5, 3)


@pytest.fixture(scope="module")
def runs(lat):
    """Batch runs per backend, made once."""
    cache = {}

    def get(solver):
        if solver not in cache:
            layers = tc.Layers.of(*map(list, zip(*PARAMS)))
            cache[solver] = tc.simulate(lat, layers, dataclasses.replace(RUN, solver=solver))
        return cache[solver]
    return get


def test_fallback_when_nothing_else_is_installed(lat, runs, monkeypatch):
    """Forced to the fallback (no cholmod, no cholespy), "auto" runs on SuperLU: the same run
    bit for bit as solver = "superlu"."""
    monkeypatch.setattr(solvers, "installed", lambda name: name == "superlu")
    fall = tc.simulate(lat, tc.Layers.of(*map(list, zip(*PARAMS))), RUN)
    ref = runs("superlu")
    assert (ref.n_broken > 0).all()
    assert torch.equal(fall.state.U, ref.state.U) and torch.equal(fall.state.alive, ref.state.alive)


@pytest.mark.parametrize("solver", BACKENDS)
def test_backend_runs_agree_and_keep_batch_invariance(lat, runs, solver):
    """Each backend: the run equals SuperLU's to the CG tolerance (same breaks, U within 1e-6),
    and a layer alone is bit for bit the layer inside a batch (per-column solves, factors per layer)."""
    both, ref = runs(solver), runs("superlu")
    assert (both.n_broken > 0).all()
    assert torch.equal(both.state.alive, ref.state.alive)
    torch.testing.assert_close(both.state.U, ref.state.U, rtol=1e-6, atol=1e-8)
    alone = tc.simulate(lat, tc.Layers.of(*PARAMS[0]), dataclasses.replace(RUN, solver=solver))
    assert torch.equal(alone.state.U[0], both.state.U[0]) and torch.equal(alone.state.alive[0], both.state.alive[0])
    sel = both.series["member"] == 0
    for k in alone.series:
        if k != "member":
            assert np.array_equal(alone.series[k], both.series[k][sel]), k


def test_manifest_records_the_backend(tmp_path):
    cfg = config.from_dict({"lattice": {"n": 8, "L": 6.0}, "run": {"C_end": 0.05, "images": False}})
    rundir.run(cfg, tmp_path / "r")
    man = json.loads((tmp_path / "r" / "manifest.json").read_text())
    assert man["solver"] == solvers.resolve("auto") and man["notes"] == []
    cfg = config.from_dict({"lattice": {"n": 8, "L": 6.0}, "model": {"tau": 1e-6},
                            "run": {"C_end": 0.05, "images": False, "solver": "superlu"}})
    with pytest.warns(tc.TorchcrackWarning, match="exact factor"):
        rundir.run(cfg, tmp_path / "s")
    man = json.loads((tmp_path / "s" / "manifest.json").read_text())
    assert man["solver"] == "superlu" and "exact factor" in man["notes"][0]


def test_solve_method_is_checked_recorded_and_kept_by_old_runs(tmp_path, lat):
    """run.solve: "auto" is direct with the factor and CG with Jacobi; "direct" with Jacobi is a
    one-line error naming the key; the manifest records the method, and a run directory made
    before the key existed (no "solve" in its manifest) reads back, resumes and is reused as CG."""
    assert tc.Settings().linear == "direct" and tc.Settings(preconditioner="jacobi").linear == "cg"
    assert tc.Settings(solve="cg").linear == "cg"
    with pytest.raises(ValueError, match="solve"):
        tc.Settings(solve="direct", preconditioner="jacobi").check()
    with pytest.raises(ValueError, match="solve"):
        tc.Settings(solve="lu").check()
    cfg = config.from_dict({"lattice": {"n": 8, "L": 6.0}, "run": {"C_end": 0.05, "images": False}})
    rundir.run(cfg, tmp_path / "r")
    man = json.loads((tmp_path / "r" / "manifest.json").read_text())
    stored = config.load(tmp_path / "r" / "config.toml")
    with_solve = lambda v: config.from_dict({"lattice": {"n": 8, "L": 6.0},
                                             "run": {"C_end": 0.05, "images": False, "solve": v}})
    assert man["solve"] == "direct"
    assert rundir.config_diff(stored, with_solve("direct"), man) == []          # "auto" is direct here
    assert rundir.config_diff(stored, with_solve("cg"), man) == ["run.solve"]
    del man["solve"]                                   # as written before run.solve existed
    assert rundir.solve_method(stored, man) == "cg"
    assert rundir.config_diff(stored, with_solve("cg"), man) == []
    assert rundir.config_diff(stored, with_solve("direct"), man) == ["run.solve"]
    # direct and CG are the same run to rounding where the tolerance leaves nothing to the guess
    layers = tc.Layers.of(*map(list, zip(*PARAMS)))
    a = tc.simulate(lat, layers, dataclasses.replace(RUN, cg_tol=1e-12, solve="cg"))
    b = tc.simulate(lat, layers, dataclasses.replace(RUN, cg_tol=1e-12, solve="direct"))
    assert (a.n_broken > 0).all() and torch.equal(a.state.alive, b.state.alive)
    assert np.array_equal(a.series["n_broken"], b.series["n_broken"])
    torch.testing.assert_close(a.state.U, b.state.U, rtol=1e-9, atol=1e-12)
    assert not torch.equal(a.state.U, b.state.U)       # the method did change: not the same bits


@pytest.mark.parametrize("solver", BACKENDS)
def test_factor_stays_exact_through_over_a_hundred_breaks(op, solver):
    """The direct solve has no residual check, so the factor must not drift: after breaking 40 %
    of the triangles one by one (each a downdate, or Woodbury terms with a refactor every 32),
    K^-1 r from the factor still has a relative residual at rounding level against the
    assembled K (measured 2-4e-15 on every backend; the bound leaves 25x for other machines)."""
    mu = torch.tensor([1.0], dtype=torch.float64)
    P = precond.FactorPreconditioner(op, mu, solver=solver)
    alive = torch.ones(1, op.n_triangles, dtype=torch.bool)
    tris = np.random.default_rng(5).permutation(op.n_triangles)[:int(0.4 * op.n_triangles)].tolist()
    assert len(tris) > 100
    _break(P, op, alive, 0, tris)
    K = assemble(op, 1.0, alive[0].numpy())
    r = np.random.default_rng(6).standard_normal(op.n_unknowns)
    z = P(torch.from_numpy(r)[:, None], torch.tensor([0]))[:, 0].numpy()
    assert np.linalg.norm(r - K @ z) <= 1e-13 * np.linalg.norm(r)


def test_direct_solve_tests_the_guess_only_where_it_can_pass(lat, monkeypatch):
    """solve = "direct": a layer tests its extrapolated U (one product with K) after a trial that kept
    its guess and removed nothing, on the first step and every Tuning.guess_every steps; otherwise it
    solves at once. Recorded per solve on two cracking layers (one slipping, one sticky, whose
    guesses pass until a removal): the products with K are the tested guesses, every kept guess
    was a tested one, no trial after a removal tests but on the periodic recheck, and few trials
    that did not keep their guess tested it. With guess_every = 1 every trial tests. (The loop's
    own trials: the calm steps that torchcrack.loop.ahead takes several at a time test their guesses
    outside cg.direct, tests/test_ahead.py.)"""
    from torchcrack.linalg import cg
    from torchcrack.loop import settings as settings_mod
    from torchcrack.model import stiffness
    from torchcrack.loop.settings import Tuning
    loop_only = Tuning(ahead_steps=0)
    calls, seen = [], []
    bind = stiffness.Stiffness.bind

    def counting(self, alive):
        mv = bind(self, alive)
        return lambda X, cols: (calls.append(len(cols)), mv(X, cols))[1]

    def recording(*a, check=None, active=None, **kw):
        res = cg.direct(*a, check=check, active=active, **kw)
        seen.append((check & active, active, active & (res.iterations == 0)))
        return res
    monkeypatch.setattr(stiffness.Stiffness, "bind", counting)
    monkeypatch.setitem(settings_mod.LINEAR, "direct", recording)
    layers, settings = tc.Layers.of([1.0, 1.0], [0.01, 0.01], [0.5, math.inf]), tc.Settings(C_end=1.3, solve="direct")
    states = []
    run = tc.simulate(lat, layers, settings, tuning=loop_only,
                      progress=lambda st: states.append((st.broke.clone(), st.guess.clone(), st.steps.clone())))
    tested = sum(int(t.sum()) for t, _, _ in seen)
    kept = sum(int(k.sum()) for _, _, k in seen)
    assert (run.n_broken > 0).all() and sum(calls) == tested
    assert all(bool((k <= t).all()) for t, _, k in seen)            # kept => tested
    assert int((run.series["cg_iters"] == 0).sum()) > 100           # the calm stretch keeps its guesses
    # of the trials that did not keep their guess, few tested it (the rechecks): without the rule, all
    assert tested - kept < (run.solves - kept) / 4, (tested, kept, run.solves)
    # the trial after an accepted removal does not test (its extrapolation crosses the removal),
    # but on the periodic recheck
    broke = torch.stack([b for b, _, _ in states])
    guess = torch.stack([g for _, g, _ in states])
    steps = torch.stack([n for _, _, n in states])
    assert int(broke.sum()) > 10
    assert torch.equal(guess[broke], steps[broke] % loop_only.guess_every == 0)
    calls.clear()
    again = tc.simulate(lat, layers, settings, tuning=Tuning(ahead_steps=0, guess_every=1))
    assert sum(calls) == again.solves


def test_an_old_run_directory_resumes_with_cg_under_set_and_its_own_config(tmp_path, capsys, monkeypatch):
    """A run directory from before run.solve (no "solve" in its manifest or config.toml) resumes
    with --set of a key that only says how it runs, and with a config file that has no solve key
    either (both mean CG there), and its trials are then solved by CG, not by today's default
    direct solve; asking for another method is a one-line error naming the key."""
    from torchcrack.loop import settings as settings_mod
    from torchcrack.cli import main
    used = []
    for name, f in list(settings_mod.LINEAR.items()):
        monkeypatch.setitem(settings_mod.LINEAR, name, lambda *a, _f=f, _n=name, **k: (used.append(_n), _f(*a, **k))[1])
    text = '[lattice]\nn = 8\nL = 6.0\n[run]\nC_end = 0.05\nimages = false\n'
    (tmp_path / "c.toml").write_text(text)
    out = rundir.run(config.from_dict({"lattice": {"n": 8, "L": 6.0}, "run": {"C_end": 0.05, "images": False}}),
                     tmp_path / "old")
    man = json.loads((out / "manifest.json").read_text())
    del man["solve"]
    man["status"] = "interrupted"
    (out / "config.toml").write_text("\n".join(l for l in (out / "config.toml").read_text().splitlines()
                                               if not l.startswith("solve")))

    from torchcrack.run import runfiles
    members = config.load(out / "config.toml").members()

    def as_old():        # interrupted before its chunk finished: no layer final in members.csv
        (out / "manifest.json").write_text(json.dumps(man))
        runfiles.write_members(out, members, {})
    as_old()
    used.clear()
    assert main(["run", "--resume", str(out), "--set", "run.threads=1", "--quiet"]) == 0
    assert "solve" not in json.loads((out / "manifest.json").read_text())
    assert used and set(used) == {"cg"}
    as_old()
    used.clear()
    assert main(["run", str(tmp_path / "c.toml"), "--resume", str(out), "--quiet"]) == 0
    assert used and set(used) == {"cg"}
    as_old()
    capsys.readouterr()
    assert main(["run", "--resume", str(out), "--set", 'run.solve="direct"', "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "[run] solve" in err and len(err.splitlines()) == 1
