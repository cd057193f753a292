"""The expert baseline (torchcrack.bench.expert) against torchcrack: two independent implementations
of one layer (its own K, slip, relaxation, breaking and step control; only the lattice shared)."""
import numpy as np
import pytest
import torch

import torchcrack as tc
from torchcrack.linalg import solvers
from torchcrack.bench import expert
from torchcrack.model.operator import build
from torchcrack.model.stiffness import assemble

needs_cholmod = pytest.mark.skipif(not solvers.installed("cholmod"), reason="scikit-sparse (CHOLMOD) not installed")


@pytest.fixture(scope="module")
def lat():
    return tc.make_lattice("random", 12, 8.0, 0.5, 3)


def test_expert_stiffness_equals_torchcrack_assembly(lat):
    """Two assemblies of K (expert: from points and areas; torchcrack: its strain operator)."""
    for mu in (1.0, 0.02):
        Ke = expert.model(lat.points, lat.triangles, lat.tri_area, lat.site_area).stiffness(mu)
        Kt = assemble(build(lat), mu)
        assert abs(Ke - Kt).max() <= 1e-12 * abs(Kt).max()


@needs_cholmod
def test_expert_first_solve_equals_torchcrack(lat):
    """One step from C = 0: U = K^-1 f and u = (dt/tau) U agree to rounding."""
    e = expert.simulate(lat, 0.5, 0.02, 0.3, C_end=1e-3)
    r = tc.simulate(lat, tc.Layers.of(0.5, 0.02, 0.3), tc.Settings(C_end=1e-3, solver="cholmod", cg_tol=1e-13))
    U = r.state.U[0].numpy()
    assert np.abs(U).max() > 1e-5                         # something to compare
    np.testing.assert_allclose(e.U, U, rtol=0, atol=1e-10 * np.abs(U).max())
    np.testing.assert_allclose(e.u, r.state.u[0].numpy(), rtol=0, atol=1e-10 * np.abs(U).max())
    assert e.steps == 1 and e.solves == 1


@pytest.mark.parametrize("locate, Cs, factor", [
    pytest.param("interpolation", 0.5, "cholmod", marks=needs_cholmod),
    pytest.param("bisection", float("inf"), "cholmod", marks=needs_cholmod),
    ("interpolation", 0.5, "splu"), ("bisection", 0.5, "splu-symmetric")])
def test_expert_run_follows_torchcrack_break_for_break(locate, Cs, factor):
    """n = 16 through the first cracks (slip, rejected trials, retries, downdates or, with splu,
    refactors): the same steps, the same triangles removed in the same order, the same first-break
    C and energy series. torchcrack solves to cg_tol = 1e-13 here (CHOLMOD against the expert's
    CHOLMOD, SuperLU against its splu): at its default 1e-6 its U differs from the exact
    solve by up to that residual, enough to move a retry dt by ~1e-7 and branch the pattern."""
    lat = tc.make_lattice("random", 16, 10.0, 0.5, 0)
    e = expert.simulate(lat, 1.0, 0.01, Cs, C_end=1.3, locate=locate, factor=factor)
    rec = tc.MemoryRecorder()
    solver = "superlu" if factor.startswith("splu") else factor
    r = tc.simulate(lat, tc.Layers.of(1.0, 0.01, Cs),
                    tc.Settings(C_end=1.3, solver=solver, cg_tol=1e-13, locate=locate), recorder=rec)
    s = rec.series()
    assert e.n_broken > 20 and s["rejected"].sum() > 0          # cracks, and trials retried
    assert e.steps == len(s["C"]) and e.solves == r.solves
    np.testing.assert_array_equal(e.removed, rec.removal_table()["triangle"])
    assert abs(e.first_break_C - float(r.first_break_C[0])) < 1e-9
    np.testing.assert_allclose(e.series["C"], s["C"], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(e.series["n_broken"], s["n_broken"])
    np.testing.assert_array_equal(e.series["n_slip"], s["n_slip"])
    np.testing.assert_allclose(e.series["energy"], s["energy"], rtol=1e-8)
    np.testing.assert_allclose(e.w, r.state.w[0].numpy(), rtol=0, atol=1e-9)


def test_expert_rejects_an_unknown_factor(lat):
    with pytest.raises(ValueError, match="factor must be one of cholmod, splu, splu-symmetric, got 'lu'"):
        expert.simulate(lat, C_end=0.01, factor="lu")


def test_expert_rejects_tau_zero(lat):
    with pytest.raises(ValueError, match="tau must be > 0"):
        expert.simulate(lat, tau=0.0, C_end=0.01)


@pytest.mark.parametrize("key", ["mu", "Cs", "C_end"])
def test_expert_rejects_non_positive_parameters(lat, key):
    with pytest.raises(ValueError, match=f"{key} must be > 0"):
        expert.simulate(lat, **{key: 0.0})


@needs_cholmod
def test_agreement_reports_no_branch_when_both_codes_agree_and_a_branch_when_they_do_not():
    """versus.agreement, whose numbers docs/performance.md quotes: at a tight CG tolerance the two
    codes are the same run (no branch step, equal counts); at a loose one they part somewhere."""
    from torchcrack.bench import versus
    same = versus.agreement(12, 1.1, cg_tol=1e-13)
    assert same["branch_step"] is None and same["steps"][0] == same["steps"][1]
    assert all(a == b for a, b in same["broken"].values()) and same["broken"][1.1][0] > 0
    assert abs(same["first_break_C"][0] - same["first_break_C"][1]) < 1e-9
    loose = versus.agreement(12, 1.1, cg_tol=1e-2)
    assert loose["branch_step"] is not None and loose["branch_step"] < loose["steps"][0]


@needs_cholmod
@pytest.mark.slow      # end to end, long: in .ci/run's slow phase (the default suite stays short)
def test_batch_vs_alone_checks_each_sampled_layer_against_its_batch_row(monkeypatch):
    """backends.batch_vs_alone's 'bit for bit' column: True for the real batch, False once a
    sampled layer alone is run with another tau than its batch row."""
    from torchcrack.bench import backends
    kw = dict(n=10, B=2, C_end=1.05, sample=2, pairs=1, say=lambda s: None)
    assert backends.batch_vs_alone(**kw)[0]["bitwise"] is True
    of = tc.Layers.of
    monkeypatch.setattr(backends, "Layers", type("L", (), {"of": staticmethod(lambda mu, tau, Cs: of(mu, tau * 1.5, Cs))}))
    assert backends.batch_vs_alone(**kw)[0]["bitwise"] is False


def test_bench_expert_pairs_is_checked(capsys):
    """--pairs belongs to 'bench expert' and must be >= 1 (exit 2 with that one-line error, nothing run)."""
    from torchcrack import cli
    assert cli.main(["bench", "speed", "--pairs", "2", "--out", "/nonexistent/x"]) == 2
    assert "an option of 'bench expert' only" in capsys.readouterr().err
    assert cli.main(["bench", "expert", "--pairs", "0", "--out", "/nonexistent/x"]) == 2
    assert "--pairs must be an integer >= 1, got 0" in capsys.readouterr().err


@needs_cholmod
@pytest.mark.slow
def test_bench_expert_quick_end_to_end(tmp_path):
    """`torchcrack bench expert --quick`: both codes run the n = 20 scene to C = 2 in subprocesses and
    agree (first break to 1e-6; broken counts within 5 %: default cg_tol, so not bit for bit)."""
    import csv
    from torchcrack.bench import versus
    summary = versus.run(tmp_path, quick=True, progress=False)
    rows = {r["code"]: r for r in csv.DictReader(open(tmp_path / "expert.csv"))}
    tc_, ex = rows["torchcrack"], rows["expert"]
    assert abs(float(tc_["first_break_C"]) - float(ex["first_break_C"])) < 1e-6
    assert abs(int(tc_["broken"]) - int(ex["broken"])) <= 0.05 * int(ex["broken"]) and int(ex["broken"]) > 100
    assert summary["best_cpu_ratio"] == pytest.approx(float(tc_["cpu_s"]) / float(ex["cpu_s"]), rel=1e-4)
    assert "Target: CPU ratio at most 0.6" in (tmp_path / "expert.md").read_text()


@needs_cholmod
def test_split_counts_what_it_times():
    """versus.split: the torchcrack run's factor solves and products with K are counted (a trial
    that kept its guess makes no solve, so solves < trials; a kept guess needs a product) and so are
    the downdates; the expert solves once per trial and makes no product with K."""
    from torchcrack.bench import versus
    d = versus.split("torchcrack", 12, 1.3)
    assert 0 < d["factor_solves"] < d["trials"] and d["K_products"] > 0
    assert d["downdates"] > 0
    e = versus.split("expert", 12, 1.3)
    assert e["factor_solves"] == e["trials"] and e["K_products"] == 0 and e["downdates"] > 0
