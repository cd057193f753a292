"""Model pieces against closed forms and identities: free edge, slip, relaxation."""
import math

import numpy as np
import pytest
import torch

from torchcrack.linalg import cg
from torchcrack import make_lattice
from torchcrack.model import operator, relaxation, slip, stiffness

f64 = torch.float64


@pytest.mark.parametrize("mu", [1.0, 0.2])
def test_free_edge_profile(mu):
    """Sticky bottom, C below breaking: u normal to a straight free edge is A exp(-alpha x),
    alpha = sqrt(k2/(kappa+mu)), A = kappa C/((kappa+mu) alpha) (SPEC §3, free-edge profile)."""
    lat = make_lattice("regular", 60, 12.0)
    op = operator.build(lat)
    C = 0.7
    muT = torch.tensor([mu], dtype=f64)
    alive = torch.ones(1, op.n_triangles, dtype=torch.bool)
    wts = op.weights(muT, alive.T)
    b = op.rhs(torch.tensor([C], dtype=f64), torch.zeros(op.n_unknowns, 1, dtype=f64), op.shrink_load(alive.T))
    res = cg.solve(stiffness.Stiffness(op, muT).bind(alive), b, precond=1 / op.diagonal(wts), tol=1e-10)
    assert res.converged.all()
    U = res.x[:, 0].reshape(-1, 2).numpy()
    alpha = math.sqrt(1.0 / (1.0 + mu))
    A = C / ((1.0 + mu) * alpha)
    p = lat.points
    middle = np.abs(p[:, 0] - 6.0) < 1.5           # far from the left/right edges
    for y0 in (0.0, 0.4, 1.0, 2.0):
        row = middle & (np.abs(p[:, 1] - y0) < 0.11)
        got = U[row, 1].mean()
        want = (A * np.exp(-alpha * p[row, 1])).mean()
        assert got == pytest.approx(want, rel=0.03), (y0, got, want)
    # and the profile decays at rate alpha: fit log u_y against y in the first decay lengths
    near = middle & (p[:, 1] < 3.0)
    slope = np.polyfit(p[near, 1], np.log(U[near, 1]), 1)[0]
    assert slope == pytest.approx(-alpha, rel=0.03)


def test_slip_force_from_autograd_equals_spring_force():
    g = torch.Generator().manual_seed(0)
    U, W = torch.randn(3, 50, 2, generator=g, dtype=f64), torch.randn(3, 50, 2, generator=g, dtype=f64)
    V = torch.rand(50, generator=g, dtype=f64) + 0.1
    F = slip.force(U, W, V)
    assert torch.allclose(F, V[None, :, None] * (U - W), rtol=1e-14, atol=1e-15)


@pytest.mark.parametrize("dtype", [f64, torch.float32])
def test_slip_pull_equals_the_autograd_force_bit_for_bit(dtype):
    """slip.project runs on the closed-form pull; it must be autograd's force / (k2 V) exactly,
    over magnitudes from rounding noise to large and site areas that are not powers of two."""
    g = torch.Generator().manual_seed(2)
    scale = torch.logspace(-12, 3, 400, dtype=f64)[None, :, None]
    U = (torch.randn(4, 400, 2, generator=g, dtype=f64) * scale).to(dtype)
    W = (torch.randn(4, 400, 2, generator=g, dtype=f64) * scale).to(dtype)
    V = (torch.rand(400, generator=g, dtype=f64) * 3 + 0.01).to(dtype)
    U = U.reshape(4, -1).T.contiguous().T.reshape(4, 400, 2)   # the solver's transposed layout
    want = slip.force(U, W, V) / (operator.K2 * V)[None, :, None]
    got = slip.pull(U, W, V)
    assert torch.equal(got, want)
    # and so is its norm, whose rounding depends on the memory layout
    assert torch.equal(torch.linalg.vector_norm(got, dim=-1), torch.linalg.vector_norm(want, dim=-1))
    assert not torch.equal(want, U - W)        # the rounding of V (U - W) / V is really there


def test_slip_projection_lands_on_threshold_and_is_idempotent():
    g = torch.Generator().manual_seed(1)
    U, W = torch.randn(2, 200, 2, generator=g, dtype=f64), torch.zeros(2, 200, 2, dtype=f64)
    V = torch.rand(200, generator=g, dtype=f64) + 0.1
    Cs = torch.tensor([0.8, math.inf], dtype=f64)
    W1, slipping = slip.project(U, W, Cs, V)
    r0 = torch.linalg.vector_norm(U - W, dim=-1)
    r1 = torch.linalg.vector_norm(U - W1, dim=-1)
    assert torch.equal(slipping[0], r0[0] >= 0.8) and not slipping[1].any()
    assert torch.allclose(r1[0][slipping[0]], torch.full_like(r1[0][slipping[0]], 0.8), rtol=1e-14)
    assert torch.equal(W1[0][~slipping[0]], W[0][~slipping[0]]) and torch.equal(W1[1], W[1])
    # moved along the force: U - W1 parallel to U - W
    d0, d1 = (U - W)[0][slipping[0]], (U - W1)[0][slipping[0]]
    assert torch.allclose(d0[:, 0] * d1[:, 1] - d0[:, 1] * d1[:, 0], torch.zeros(len(d0), dtype=f64), atol=1e-14)
    W2, _ = slip.project(U, W1, Cs, V)
    assert torch.allclose(W2, W1, rtol=0, atol=1e-15)


def test_relaxation_factors():
    dt, tau = torch.tensor([1e-3, 1e-3, 1e-3]), torch.tensor([0.01, 0.0, 1e-5])
    eu = relaxation.factor(dt, tau, "euler")
    ex = relaxation.factor(dt, tau, "exact")
    assert eu[0] == pytest.approx(0.1) and ex[0] == pytest.approx(1 - math.exp(-0.1))
    assert eu[1] == 1 and ex[1] == 1                       # tau = 0: u = U
    assert 0 < ex[2] <= 1                                  # exact: never overshoots
    cap = relaxation.dt_cap(1e-3, tau, "euler")
    assert cap.tolist() == pytest.approx([1e-3, 1e-3, 1e-5])
    assert relaxation.dt_cap(1e-3, tau, "exact").tolist() == pytest.approx([1e-3] * 3)
    with pytest.raises(ValueError, match="integrator"):
        relaxation.factor(dt, tau, "rk4")


def test_exact_relaxation_is_first_order_accurate_for_euler():
    # u' = (U - u)/tau with U fixed: exact factor integrates it exactly; Euler converges at order 1
    tau, T, U = 0.05, 0.2, 1.0
    errs, dts = [], [0.01, 0.005, 0.0025, 0.00125]
    for dt in dts:
        u = torch.zeros(1, 1, 2, dtype=f64)
        for _ in range(round(T / dt)):
            u = relaxation.relax(u, torch.full_like(u, U), relaxation.factor(torch.tensor([dt], dtype=f64),
                                                                            torch.tensor([tau], dtype=f64), "euler"))
        errs.append(abs(float(u[0, 0, 0]) - (1 - math.exp(-T / tau))))
    slope = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert slope == pytest.approx(1.0, abs=0.1)
