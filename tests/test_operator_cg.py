import numpy as np
import pytest
import scipy.sparse.linalg as spla
import torch

from torchcrack.linalg import cg, precond, solvers
from torchcrack.model import energy, operator, stiffness
from torchcrack.model.energy import e1

f64 = torch.float64


def strain_rows(lat, m):
    """(3, 6) rows exx, eyy, 2exy of triangle m on its unknowns, from the paper's formulas."""
    tri = lat.triangles[m]
    x, y = lat.points[tri, 0], lat.points[tri, 1]
    T2 = (x[1] - x[0]) * (y[2] - y[0]) - (x[2] - x[0]) * (y[1] - y[0])
    # U_xx = sum_k (y_i - y_j) U_x^k / T2 over cyclic (i, j, k) ...
    G = np.zeros((3, 6))
    for k in range(3):
        i, j = (k + 1) % 3, (k + 2) % 3
        G[0, 2 * k] = (y[i] - y[j]) / T2
        G[1, 2 * k + 1] = (x[j] - x[i]) / T2
        G[2, 2 * k] = (x[j] - x[i]) / T2
        G[2, 2 * k + 1] = (y[i] - y[j]) / T2
    return G, np.ravel([[2 * v, 2 * v + 1] for v in tri])


def dense_K(lat, mu, alive):
    """Independent dense assembly of K from the paper's strain formulas (after eq. `tilde e2`)."""
    N = lat.n_sites
    K = np.zeros((2 * N, 2 * N))
    for m in np.nonzero(alive)[0]:
        G, dofs = strain_rows(lat, m)
        # e1 quadratic form: kappa/2 (exx+eyy)^2 + mu [(exx-eyy)^2/2 + (2exy)^2/2]
        Q = 0.5 * np.array([[1 + mu, 1 - mu, 0], [1 - mu, 1 + mu, 0], [0, 0, mu]]) * 2
        K[np.ix_(dofs, dofs)] += lat.tri_area[m] * G.T @ Q @ G
    K += np.diag(np.repeat(lat.site_area, 2))
    return K


@pytest.mark.parametrize("mu", [1.0, 0.02])
def test_sparse_stiffness_equals_dense_assembly(small_lattice, mu):
    op = operator.build(small_lattice)
    alive = np.random.default_rng(0).random(small_lattice.n_triangles) > 0.1
    Kd = dense_K(small_lattice, mu, alive)
    Ko = op.dense(mu, alive).numpy()
    assert np.allclose(Ko, Kd, rtol=1e-12, atol=1e-12 * np.abs(Kd).max())
    Ks = stiffness.assemble(op, mu, alive).toarray()
    assert np.allclose(Ks, Kd, rtol=1e-12, atol=1e-12 * np.abs(Kd).max())


@pytest.mark.parametrize("broken_share", [0.0, 0.1, 0.9])
def test_package_K_is_symmetric_positive_definite(small_lattice, broken_share):
    """The package's own K (scipy assembly, dense form and the batched operator CG uses) is SPD,
    however many triangles are broken: the bottom springs anchor every site."""
    op = operator.build(small_lattice)
    rng = np.random.default_rng(1)
    alive = rng.random(small_lattice.n_triangles) >= broken_share
    for mu in (1.0, 0.02):
        for K in (stiffness.assemble(op, mu, alive).toarray(), op.dense(mu, alive).numpy()):
            assert np.abs(K - K.T).max() <= 1e-14 * np.abs(K).max()
            lam = np.linalg.eigvalsh(0.5 * (K + K.T))
            # the springs alone give k2 V_n: the smallest eigenvalue is at least min V_n
            assert lam.min() >= small_lattice.site_area.min() * (1 - 1e-9)
        # the matrix-free operator of the stepper: <x, K y> == <K x, y> and <x, K x> > 0
        matvec = stiffness.Stiffness(op, torch.tensor([mu, mu], dtype=f64)).bind(
            torch.as_tensor(np.stack([alive, alive])))
        X = torch.as_tensor(rng.standard_normal((op.n_unknowns, 2)))
        KX = matvec(X, torch.arange(2))
        assert float(X[:, 0] @ KX[:, 1]) == pytest.approx(float(X[:, 1] @ KX[:, 0]), rel=1e-12)
        assert float(X[:, 0] @ KX[:, 0]) > 0


def test_energy_total_is_the_quadratic_form_of_K(small_lattice):
    """energy.total(u, w) == 1/2 X^T K X - f^T X + const (SPEC §3) on a random state, with K the
    package's assembled K and f, const computed here from the paper's formulas:
    f = k2 V W - C g, g_i = sum over live m of kappa T_m d(eps_xx + eps_yy)/dX_i,
    const = kappa C^2/2 sum' T_m + k2/2 sum V_n |W_n|^2."""
    lat = small_lattice
    op = operator.build(lat)
    rng = np.random.default_rng(7)
    mu, C = 0.3, 1.7
    alive = rng.random(lat.n_triangles) > 0.2
    X = rng.standard_normal(op.n_unknowns) * 0.3
    W = rng.standard_normal(op.n_unknowns) * 0.1
    K = stiffness.assemble(op, mu, alive).toarray()
    g = np.zeros(op.n_unknowns)
    for m in np.nonzero(alive)[0]:
        G, dofs = strain_rows(lat, m)
        g[dofs] += lat.tri_area[m] * (G[0] + G[1])
    V2 = np.repeat(lat.site_area, 2)
    f = V2 * W - C * g
    const = 0.5 * C ** 2 * lat.tri_area[alive].sum() + 0.5 * (V2 * W * W).sum()
    want = 0.5 * X @ K @ X - f @ X + const
    u, w = torch.as_tensor(X).reshape(1, -1, 2), torch.as_tensor(W).reshape(1, -1, 2)
    e = e1(op.strain(torch.as_tensor(X)[:, None]), torch.tensor([C], dtype=f64), torch.tensor([mu], dtype=f64))
    got = energy.total(op, e, torch.as_tensor(alive)[None], u, w)
    assert float(got[0]) == pytest.approx(want, rel=1e-12)


def test_batched_matvec_matches_each_layer(small_lattice):
    op = operator.build(small_lattice)
    B = 4
    mu = torch.tensor([1.0, 0.1, 1.0, 3.0], dtype=f64)
    alive = torch.rand(B, op.n_triangles, generator=torch.Generator().manual_seed(1)) > 0.2
    X = torch.randn(op.n_unknowns, B, dtype=f64, generator=torch.Generator().manual_seed(2))
    Y = stiffness.Stiffness(op, mu).bind(alive)(X, torch.arange(B))
    for b in range(B):
        Kd = op.dense(float(mu[b]), alive[b].numpy())
        assert torch.allclose(Y[:, b], Kd @ X[:, b], rtol=1e-12, atol=1e-11)


def test_rigid_translation_costs_only_spring_energy(small_lattice):
    op = operator.build(small_lattice)
    X = torch.tensor([0.3, -0.7], dtype=f64).repeat(op.n_unknowns // 2)[:, None]
    modes = op.strain(X)
    assert modes.abs().max() < 1e-12
    Kd = op.dense(1.0)
    quad = float(X[:, 0] @ Kd @ X[:, 0])
    assert quad == pytest.approx(float(op.site_area.sum()) * (0.3 ** 2 + 0.7 ** 2), rel=1e-12)


def _system(lat, B=3, seed=0):
    op = operator.build(lat)
    g = torch.Generator().manual_seed(seed)
    mu = torch.tensor([1.0, 0.05, 2.0][:B], dtype=f64)
    alive = torch.rand(B, op.n_triangles, generator=g) > 0.15
    C = torch.tensor([0.5, 1.0, 2.0][:B], dtype=f64)
    W = torch.randn(op.n_unknowns, B, dtype=f64, generator=g) * 0.1
    wts = op.weights(mu, alive.T)
    return op, mu, alive, wts, op.rhs(C, W, op.shrink_load(alive.T))


@pytest.mark.parametrize("pc", ["jacobi", "factor", "none"])
def test_cg_equals_scipy_direct_solve(small_lattice, pc):
    op, mu, alive, wts, b = _system(small_lattice)
    matvec = stiffness.Stiffness(op, mu).bind(alive)
    P = {"jacobi": 1.0 / op.diagonal(wts), "factor": precond.FactorPreconditioner(op, mu), "none": None}[pc]
    x0 = torch.randn_like(b)
    x0_copy = x0.clone()
    res = cg.solve(matvec, b, x0, precond=P, tol=1e-10, max_iter=5000)
    assert torch.equal(x0, x0_copy)                      # initial guess not mutated
    assert res.converged.all()
    for j in range(b.shape[1]):
        K = stiffness.assemble(op, float(mu[j]), alive[j].numpy()).tocsc()
        x = spla.spsolve(K, b[:, j].numpy())
        assert np.linalg.norm(res.x[:, j].numpy() - x) <= 1e-8 * np.linalg.norm(x)
        r = b[:, j].numpy() - K @ res.x[:, j].numpy()
        assert np.linalg.norm(r) <= 1e-10 * np.linalg.norm(b[:, j].numpy()) * 1.01


def test_batched_cg_equals_column_by_column(small_lattice):
    op, mu, alive, wts, b = _system(small_lattice)
    stiff = stiffness.Stiffness(op, mu)
    P = 1.0 / op.diagonal(wts)
    full = cg.solve(stiff.bind(alive), b, precond=P, tol=1e-8)
    for j in range(3):
        one = cg.solve(stiffness.Stiffness(op, mu[j:j + 1]).bind(alive[j:j + 1]), b[:, j:j + 1],
                       precond=P[:, j:j + 1], tol=1e-8)
        assert int(one.iterations[0]) == int(full.iterations[j])
        assert torch.equal(one.x[:, 0], full.x[:, j])   # bit for bit


def test_cg_max_iter_reported_not_hidden(small_lattice):
    op, mu, alive, wts, b = _system(small_lattice)
    res = cg.solve(stiffness.Stiffness(op, mu).bind(alive), b, tol=1e-12, max_iter=3)
    assert (res.iterations == 3).all()
    assert not res.converged.any()
    assert (res.relres > 1e-12).all()


def test_cg_inactive_columns_and_zero_rhs(small_lattice):
    op, mu, alive, wts, b = _system(small_lattice)
    b[:, 1] = 0
    x0 = torch.ones_like(b)
    res = cg.solve(stiffness.Stiffness(op, mu).bind(alive), b, x0, tol=1e-8,
                   active=torch.tensor([True, True, False]))
    assert torch.equal(res.x[:, 2], x0[:, 2]) and int(res.iterations[2]) == 0
    assert torch.equal(res.x[:, 1], torch.zeros_like(b[:, 1]))


def test_cg_rule_initial_stops_at_tol_times_the_initial_residual(small_lattice):
    """rule = "initial": |b - A x| <= tol |b - A x0|, the true residual checked against the package's
    K, the solution against scipy's direct solve; one iteration less is not enough."""
    op, mu, alive, wts, b = _system(small_lattice)
    matvec = stiffness.Stiffness(op, mu).bind(alive)
    P = 1.0 / op.diagonal(wts)
    Ks = [stiffness.assemble(op, float(mu[j]), alive[j].numpy()).tocsc() for j in range(3)]
    exact = np.stack([spla.spsolve(K, b[:, j].numpy()) for j, K in enumerate(Ks)], axis=1)
    # a good initial guess: the solution plus a small error, so |r0| << |b|
    x0 = torch.as_tensor(exact) + 1e-5 * torch.randn(b.shape, dtype=f64, generator=torch.Generator().manual_seed(3))
    tol = 1e-6
    rhs_rule = cg.solve(matvec, b, x0, precond=P, tol=tol, rule="rhs")
    res = cg.solve(matvec, b, x0, precond=P, tol=tol, rule="initial")
    assert res.converged.all()
    assert (res.iterations > rhs_rule.iterations).all()          # stricter after the good guess
    for j, K in enumerate(Ks):
        r0 = np.linalg.norm(b[:, j].numpy() - K @ x0[:, j].numpy())
        assert r0 < 1e-2 * np.linalg.norm(b[:, j].numpy())
        r = np.linalg.norm(b[:, j].numpy() - K @ res.x[:, j].numpy())
        assert r <= tol * r0 * 1.01
        assert float(res.relres[j]) <= tol
        err0, err = np.linalg.norm(x0[:, j].numpy() - exact[:, j]), np.linalg.norm(res.x[:, j].numpy() - exact[:, j])
        assert err < 1e-4 * err0
    short = cg.solve(matvec, b, x0, precond=P, tol=tol, rule="initial", max_iter=int(res.iterations.min()) - 1)
    assert not short.converged.any()
    with pytest.raises(ValueError, match="cg_rule"):
        cg.solve(matvec, b, x0, rule="final")


def test_cg_float32_reaches_float32_tolerance(small_lattice):
    op32 = operator.build(small_lattice, torch.float32)
    mu = torch.tensor([1.0], dtype=torch.float32)
    alive = torch.ones(1, op32.n_triangles, dtype=torch.bool)
    wts = op32.weights(mu, alive.T)
    b = op32.rhs(torch.tensor([1.0]), torch.zeros(op32.n_unknowns, 1), op32.shrink_load(alive.T))
    res = cg.solve(stiffness.Stiffness(op32, mu).bind(alive), b, precond=1 / op32.diagonal(wts), tol=1e-5)
    assert res.x.dtype == torch.float32 and bool(res.converged[0])


def test_e1_of_uniform_isotropic_shrink(small_lattice):
    # u = -C x / 2 (a uniform contraction by C) cancels the shrinking: e1 = 0 everywhere
    op = operator.build(small_lattice)
    C = 0.8
    X = torch.as_tensor(-0.5 * C * small_lattice.points, dtype=f64).reshape(-1, 1)
    val = e1(op.strain(X), torch.tensor([C], dtype=f64), torch.tensor([1.0], dtype=f64))
    assert val.abs().max() < 1e-12
    # zero displacement: e1 = kappa C^2 / 2
    val0 = e1(op.strain(torch.zeros_like(X)), torch.tensor([C], dtype=f64), torch.tensor([1.0], dtype=f64))
    assert torch.allclose(val0, torch.full_like(val0, C * C / 2))


def test_jacobi_diagonal_is_kept_only_while_the_mask_is_unchanged(small_lattice):
    """The kept 1/diag K is that of the mask it is given: the same tensor unmodified gives the
    same tensor back; a new mask, or the same one changed in place, gives the diagonal of
    the dense K assembled for it."""
    op = operator.build(small_lattice)
    mu = torch.tensor([1.0, 0.5], dtype=torch.float64)
    pre = precond.JacobiPreconditioner(op, mu)
    alive = torch.ones(2, small_lattice.n_triangles, dtype=torch.bool)

    def dense_inverse_diagonal(a):
        return torch.stack([1.0 / torch.from_numpy(stiffness.assemble(op, float(mu[b]), a[b].numpy()).diagonal())
                            for b in range(2)], dim=1)

    first = pre.apply(alive)
    assert pre.apply(alive) is first
    assert torch.allclose(first, dense_inverse_diagonal(alive), rtol=1e-12)
    alive[1, :5] = False                                           # in place, as a removal would not be
    changed = pre.apply(alive)
    assert changed is not first and torch.allclose(changed, dense_inverse_diagonal(alive), rtol=1e-12)
    assert not torch.equal(changed[:, 1], first[:, 1]) and torch.equal(changed[:, 0], first[:, 0])
    other = alive.clone()
    other[0, 7] = False
    assert torch.allclose(pre.apply(other), dense_inverse_diagonal(other), rtol=1e-12)


@pytest.mark.parametrize("solver", [pytest.param(s, marks=pytest.mark.skipif(not solvers.installed(s), reason=f"{s} not installed"))
                                    for s in ("cholmod", "cholespy", "superlu")])
def test_direct_solve_equals_scipy_and_keeps_only_a_guess_that_meets_the_rule(small_lattice, solver):
    """cg.direct with the factor preconditioner: x = K^-1 b to rounding (against scipy's spsolve,
    the true residual against the assembled K) for a broken batch; a column whose guess meets
    |b - K x0| <= tol |b| keeps it bit for bit (iterations 0), the others are solved (iterations 1)
    and do not depend on their batch mates (each column alone gives the same bits)."""
    op, mu, alive, wts, b = _system(small_lattice)
    matvec = stiffness.Stiffness(op, mu).bind(alive)
    P = precond.FactorPreconditioner(op, mu, solver=solver)
    P.refresh(torch.arange(3), alive)
    Ks = [stiffness.assemble(op, float(mu[j]), alive[j].numpy()).tocsc() for j in range(3)]
    exact = np.stack([spla.spsolve(K, b[:, j].numpy()) for j, K in enumerate(Ks)], axis=1)
    x0 = torch.as_tensor(exact).clone()
    x0[:, 0] += 1e-3 * torch.randn(b.shape[0], dtype=f64, generator=torch.Generator().manual_seed(1))
    x0[:, 1] *= 1 + 1e-9                                # meets tol = 1e-6: kept
    x0[:, 2] = 0.0
    res = cg.direct(matvec, b, x0, precond=P, tol=1e-6)
    assert res.iterations.tolist() == [1, 0, 1] and bool(res.converged.all())
    assert torch.equal(res.x[:, 1], x0[:, 1]) and float(res.relres[1]) <= 1e-6
    for j in (0, 2):
        assert np.isnan(float(res.relres[j]))
        xj = res.x[:, j].numpy()
        assert np.linalg.norm(xj - exact[:, j]) <= 1e-10 * np.linalg.norm(exact[:, j])
        assert np.linalg.norm(b[:, j].numpy() - Ks[j] @ xj) <= 1e-11 * np.linalg.norm(b[:, j].numpy())
        one = cg.direct(stiffness.Stiffness(op, mu[j:j + 1]).bind(alive[j:j + 1]), b[:, j:j + 1],
                        x0[:, j:j + 1], precond=lambda R, c, j=j: P(R, torch.tensor([j])), tol=1e-6)
        assert torch.equal(one.x[:, 0], res.x[:, j])
    # inactive columns keep x0; a zero right-hand side gives 0
    b0 = b.clone()
    b0[:, 1] = 0
    part = cg.direct(matvec, b0, x0, precond=P, tol=1e-6, active=torch.tensor([False, True, True]))
    assert torch.equal(part.x[:, 0], x0[:, 0]) and int(part.iterations[0]) == 0
    assert torch.equal(part.x[:, 1], torch.zeros_like(b[:, 1]))
    assert torch.equal(part.x[:, 2], res.x[:, 2])


def test_direct_solve_with_a_check_subset_rule_initial_and_float32(small_lattice):
    """cg.direct: only the checked columns test their guess (an unchecked exact guess is solved
    anyway); rule "initial" keeps a guess only if |r| <= tol |r0| (never, for a nonzero r0);
    float32 columns come back float32 and solved to float32 rounding."""
    op, mu, alive, wts, b = _system(small_lattice)
    matvec = stiffness.Stiffness(op, mu).bind(alive)
    P = precond.FactorPreconditioner(op, mu)
    P.refresh(torch.arange(3), alive)
    exact = P(b, torch.arange(3)).double()
    x0 = exact.clone()
    res = cg.direct(matvec, b, x0, precond=P, tol=1e-6, check=torch.tensor([True, False, True]))
    assert res.iterations.tolist() == [0, 1, 0]
    assert torch.equal(res.x[:, 0], x0[:, 0]) and torch.equal(res.x[:, 2], x0[:, 2])
    assert torch.equal(res.x[:, 1], exact[:, 1])
    near = exact * (1 + 1e-9)
    assert cg.direct(matvec, b, near, precond=P, tol=1e-6, rule="initial").iterations.tolist() == [1, 1, 1]
    assert cg.direct(matvec, b, near, precond=P, tol=1e-6, rule="rhs").iterations.tolist() == [0, 0, 0]
    op32 = operator.build(small_lattice, torch.float32)
    b32 = b.float()
    r32 = cg.direct(stiffness.Stiffness(op32, mu.float()).bind(alive), b32, precond=P, tol=1e-5)
    assert r32.x.dtype == torch.float32 and r32.iterations.tolist() == [1, 1, 1]
    torch.testing.assert_close(r32.x.double(), exact, rtol=1e-5, atol=1e-6)


def test_solves_raise_on_a_non_finite_right_hand_side_or_solution(small_lattice):
    """A NaN or inf in an active column of b is a FloatingPointError naming it, for CG and for the
    direct solve (it is caught from the column norms); an inactive column is not the solve's
    business. A factor that returns a non-finite value is an error too."""
    op, mu, alive, wts, b = _system(small_lattice)
    matvec = stiffness.Stiffness(op, mu).bind(alive)
    P = precond.FactorPreconditioner(op, mu)
    P.refresh(torch.arange(3), alive)
    for bad in (float("nan"), float("inf"), -float("inf")):
        bb = b.clone()
        bb[7, 1] = bad
        for f in (cg.solve, cg.direct):
            with pytest.raises(FloatingPointError, match="right-hand side has a non-finite"):
                f(matvec, bb, precond=P, tol=1e-8)
            skip = f(matvec, bb, precond=P, tol=1e-8, active=torch.tensor([True, False, True]))
            assert torch.isfinite(skip.x[:, [0, 2]]).all() and torch.equal(skip.x[:, 1], torch.zeros_like(b[:, 1]))
    nan_factor = lambda R, c: torch.full_like(R, float("nan"))
    with pytest.raises(FloatingPointError, match="factor solve produced a non-finite value"):
        cg.direct(matvec, b, precond=nan_factor, tol=1e-8)


def test_direct_solve_leaves_x0_alone_and_returns_the_solutions_of_a_fully_solved_batch(small_lattice):
    """cg.direct never writes into x0; with every column solved its x is the factor's solutions
    themselves (the same bits as a column-by-column write), with any mix of kept, zero and solved
    columns the kept ones are x0's and the zero ones 0."""
    op, mu, alive, wts, b = _system(small_lattice)
    matvec = stiffness.Stiffness(op, mu).bind(alive)
    P = precond.FactorPreconditioner(op, mu)
    P.refresh(torch.arange(3), alive)
    exact = P(b, torch.arange(3))
    x0 = torch.randn(b.shape, dtype=f64, generator=torch.Generator().manual_seed(3))
    keep = x0.clone()
    b_before = b.clone()
    allsolved = cg.direct(matvec, b, x0, precond=P, tol=1e-8)
    assert allsolved.iterations.tolist() == [1, 1, 1] and torch.equal(allsolved.x, exact)
    assert torch.equal(x0, keep) and allsolved.x.data_ptr() != x0.data_ptr() and torch.equal(b, b_before)
    echo = cg.direct(matvec, b, x0, precond=lambda R, c: R, tol=1e-8)     # a "factor" that returns its input
    assert echo.x.untyped_storage().data_ptr() != b.untyped_storage().data_ptr() and torch.equal(echo.x, b)
    x0[:, 1] = exact[:, 1]
    keep = x0.clone()
    bz = b.clone()
    bz[:, 2] = 0.0
    mixed = cg.direct(matvec, bz, x0, precond=P, tol=1e-8)
    assert mixed.iterations.tolist() == [1, 0, 0]
    assert torch.equal(mixed.x[:, 0], exact[:, 0]) and torch.equal(mixed.x[:, 1], keep[:, 1])
    assert torch.equal(mixed.x[:, 2], torch.zeros_like(b[:, 2]))
    assert torch.equal(x0, keep)                       # x0 itself untouched
    assert mixed.x.data_ptr() != x0.data_ptr()


def test_bound_matvec_is_right_for_every_column_subset_in_any_order(small_lattice):
    """One bind serves any sequence of column subsets (its tables are cached per subset): each
    product equals the dense K of its layers, also when a subset comes back as a new tensor."""
    op = operator.build(small_lattice)
    B = 4
    mu = torch.tensor([1.0, 0.1, 1.0, 3.0], dtype=f64)
    alive = torch.rand(B, op.n_triangles, generator=torch.Generator().manual_seed(4)) > 0.2
    X = torch.randn(op.n_unknowns, B, dtype=f64, generator=torch.Generator().manual_seed(5))
    mv = stiffness.Stiffness(op, mu).bind(alive)
    dense = [op.dense(float(mu[b]), alive[b].numpy()) for b in range(B)]
    for cols in ([0, 2], [1], [0, 2], [3, 1], [0, 1, 2, 3], [2], [0, 2]):
        c = torch.tensor(cols)
        Y = mv(X[:, c], c)
        for i, b in enumerate(cols):
            assert torch.allclose(Y[:, i], dense[b] @ X[:, b], rtol=1e-12, atol=1e-11), (cols, b)


def test_downdate_matrix_is_the_canonical_csc_of_the_triangle(small_lattice):
    """The rank-3 downdate C that Downdated.broke hands to the factor equals, array for array,
    the canonical matrix scipy's triplet constructor gives for G_m^T D^1/2 (sorted rows, no
    duplicates), and C C^T is the triangle's share of K. (broke refills one matrix at every break:
    the spy keeps a copy of what each call was given.)"""
    import scipy.sparse as sp
    if not solvers.installed("cholmod"):
        pytest.skip("CHOLMOD (scikit-sparse) not installed")
    op = operator.build(small_lattice)
    mu = 1.3
    P = precond.Downdated(op, torch.tensor([mu], dtype=f64))
    seen = []
    P.factors[0] = type("Spy", (), {"copy": lambda self: self, "downdate": lambda self, C: seen.append(C.copy())})()
    G = op.coo.to_dense().numpy()
    M = op.n_triangles
    for m in range(M):
        P.broke(torch.tensor([0]), torch.tensor([m]), torch.ones(1, M, dtype=torch.bool))
        rows = G[[m, M + m, 2 * M + m]]                                    # (3, 2N) strain rows of m
        w = op.tri_area[m].item() * np.array([1.0, mu, mu])
        want = sp.csc_matrix(rows.T * np.sqrt(w))
        got = seen[-1]
        assert got.has_sorted_indices and np.array_equal(got.indptr, want.indptr), m
        assert np.array_equal(got.indices, want.indices) and np.allclose(got.data, want.data, rtol=1e-15, atol=0), m
    alive = np.ones(M, bool)
    alive[5] = False
    share = (stiffness.assemble(op, mu) - stiffness.assemble(op, mu, alive)).toarray()
    assert np.allclose((seen[5] @ seen[5].T).toarray(), share, rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("solver", [pytest.param(s, marks=pytest.mark.skipif(not solvers.installed(s), reason=f"{s} not installed"))
                                    for s in ("cholmod", "cholespy", "superlu")])
def test_direct_solve_gives_the_same_bits_from_column_major_blocks(small_lattice, solver):
    """The loop hands cg.direct its blocks in the sites' layout (operator.site_columns: (2N, B)
    column-major views): x, iterations and relres equal those of the row-major blocks bit for bit,
    guesses kept, tested and solved alike, and with every column solved no copy is made of b."""
    op, mu, alive, wts, b = _system(small_lattice)
    matvec = stiffness.Stiffness(op, mu).bind(alive)
    P = precond.FactorPreconditioner(op, mu, solver=solver)
    P.refresh(torch.arange(3), alive)
    exact = P(b, torch.arange(3))
    x0 = exact.clone()
    x0[:, 0] += 1e-3 * torch.randn(b.shape[0], dtype=f64, generator=torch.Generator().manual_seed(2))
    x0[:, 2] *= 1 + 1e-9                                # kept by its test
    sites_b, sites_x0 = operator.sites(b).contiguous(), operator.sites(x0).contiguous()   # (B, N, 2)
    bF, x0F = operator.site_columns(sites_b), operator.site_columns(sites_x0)
    assert bF.stride() == (1, b.shape[0]) and torch.equal(bF, b) and torch.equal(x0F, x0)
    for check in (None, torch.tensor([True, False, True])):
        row = cg.direct(matvec, b, x0, precond=P, tol=1e-6, check=check)
        col = cg.direct(matvec, bF, x0F, precond=P, tol=1e-6, check=check)
        assert torch.equal(row.x, col.x) and torch.equal(row.iterations, col.iterations)
        torch.testing.assert_close(row.relres, col.relres, rtol=0, atol=0, equal_nan=True)
    assert row.iterations.tolist() == [1, 1, 0]
    seen = []
    spy = lambda R, c: seen.append(R) or P(R, c)
    cg.direct(matvec, bF, None, precond=spy, tol=1e-6)
    assert seen[0].data_ptr() == sites_b.data_ptr()     # the solves read b where it lies
