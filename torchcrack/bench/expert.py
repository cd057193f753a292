"""An expert's single-layer script of the 2D model: the baseline of the whole-run comparison (issue 10).

One layer of SPEC §§2-5 as a careful scientist would write it without torchcrack: plain
numpy around one CHOLMOD factor (scikit-sparse). Only the lattice (``make_lattice``), and for
``factor="splu-symmetric"`` the SuperLU backend's factor, are shared with torchcrack; the strain matrix and K are assembled here from the lattice's
points, triangles and areas, and none of torchcrack's stepping, relaxation, slip or
breaking code is used, so that the comparison (and :func:`tests.test_expert`) checks two
independent implementations against each other.

- K = S^T diag(T [kappa, mu, mu]) S + diag(k2 V): factored once (simplicial LL^T, CHOLMOD's
  fill-reducing ordering; a supernodal factor is converted to simplicial by the first
  downdate anyway); a broken triangle m is the rank-3 downdate K -= G_m^T D_m G_m
  (``update_inplace(subtract=True)``), G_m its three strain rows. ``factor="splu"`` instead
  factors with scipy's ``splu`` (its defaults; ``"splu-symmetric"``: the options of torchcrack's
  SuperLU backend) and refactors at each break: the plain scipy step that issue 10's calm targets
  are stated against (``torchcrack.bench.calm``).
- One trial: C += dt; U = K^-1 (k2 V W - C g) (one solve); slip of W (closed form of the
  rule: |U - W| >= Cs sqrt(kappa/k2) moves W along U - W to the threshold); u, w relax
  by the explicit (euler) factor dt/tau; e1 from u at the new C.
- Step control, the rules of :func:`torchcrack.simulate`'s defaults: dt starts at dt_max
  (capped at tau), at most one removal per accepted step: with several candidates the
  trial is rejected and retried at the dt between the first two linearly interpolated
  crossings of e1 (``locate="interpolation"``, at most 0.9 dt, dt/2 when that does not
  separate them; ``"bisection"``: dt/2), down to dt_min, where the strongest candidate is
  removed; after an accepted step dt doubles up to the cap. C_end is hit exactly.
Units of SPEC §1 (kappa = k2 = 1, threshold e1 = 1/2). tau > 0 only (no cascade).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from ..linalg.solvers import SuperLU

THRESHOLD = 0.5     # kappa Cb^2 / 2 in scaled units


@dataclass(frozen=True)
class Model:
    """The layer's fixed matrices. S (3M, 2N) CSR strain modes (a, b, c) = (exx + eyy, exx - eyy, 2 exy);
    dofs (M, 6), coef (M, 3, 6): per triangle its unknowns and strain rows; T (M,), V (N,) areas."""

    S: sp.csr_matrix
    dofs: np.ndarray
    coef: np.ndarray
    T: np.ndarray
    V: np.ndarray

    def triangle_columns(self, m: int, mu: float) -> sp.csc_matrix:
        """C (2N, 3) with C C^T = G_m^T D_m G_m, the stiffness triangle m adds: G_m^T sqrt(T_m [kappa, mu, mu])."""
        w = self.T[m] * np.array([1.0, mu, mu])
        return sp.csc_matrix(((self.coef[m] * np.sqrt(w)[:, None]).T.ravel(),
                              (np.repeat(self.dofs[m], 3), np.tile(np.arange(3), 6))), shape=(2 * len(self.V), 3))

    def stiffness(self, mu: float) -> sp.csc_matrix:
        """K of the unbroken layer (2N, 2N)."""
        w = np.concatenate([self.T, mu * self.T, mu * self.T])
        return (self.S.T @ sp.diags(w) @ self.S + sp.diags(np.repeat(self.V, 2))).tocsc()


def model(points: np.ndarray, triangles: np.ndarray, tri_area: np.ndarray, site_area: np.ndarray) -> Model:
    """Strain matrix of linear triangles: grad N_i = (y_j - y_k, x_k - x_j) / 2T."""
    p = points[triangles]                                    # (M, 3, 2)
    j, k = [1, 2, 0], [2, 0, 1]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    twoT = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]         # counter-clockwise: > 0
    gx = (p[:, j, 1] - p[:, k, 1]) / twoT[:, None]           # dN_i/dx (M, 3)
    gy = (p[:, k, 0] - p[:, j, 0]) / twoT[:, None]
    M, N = len(triangles), len(points)
    dofs = np.stack([2 * triangles, 2 * triangles + 1], -1).reshape(M, 6)
    # rows of (a, b, c) on (ux0, uy0, ux1, uy1, ux2, uy2)
    coef = np.stack([np.stack([gx, gy], -1).reshape(M, 6), np.stack([gx, -gy], -1).reshape(M, 6),
                     np.stack([gy, gx], -1).reshape(M, 6)], 1)
    rows = (np.arange(3)[None, :, None] * M + np.arange(M)[:, None, None]) + np.zeros((1, 1, 6), int)
    cols = np.broadcast_to(dofs[:, None, :], (M, 3, 6))
    S = sp.csr_matrix((coef.ravel(), (rows.ravel(), cols.ravel())), shape=(3 * M, 2 * N))
    return Model(S=S, dofs=dofs, coef=coef, T=np.asarray(tri_area, float), V=np.asarray(site_area, float))


@dataclass(frozen=True)
class Run:
    """Outcome of :func:`simulate`. series: per accepted step C, dt, energy, n_broken, n_slip, rejected (arrays).
    U, u, W, w (N, 2) and alive (M,) at the end; removed: triangle indices in the order they broke."""

    series: dict
    first_break_C: float
    n_broken: int
    solves: int
    steps: int
    removed: np.ndarray
    U: np.ndarray
    u: np.ndarray
    W: np.ndarray
    w: np.ndarray
    alive: np.ndarray
    cpu_s: float
    wall_s: float


def _retry(e1_old, e1_new, cand, dt_try, dt_min, locate):
    """dt of the retry of a trial with several candidates (indices ``cand``)."""
    half = max(dt_try / 2, dt_min)
    if locate == "bisection":
        return half
    rise = e1_new[cand] - e1_old[cand]
    up = rise > 0
    frac = np.full(len(cand), np.inf)
    frac[up] = np.maximum((THRESHOLD - e1_old[cand][up]) / rise[up], 0.0)
    f0, f1 = np.partition(frac, 1)[:2]
    mid = 0.5 * (f0 + f1)
    if not (np.isfinite(mid) and f1 > f0):
        return half
    return max(min(mid * dt_try, 0.9 * dt_try), dt_min)


class _Splu:
    """K^-1 by scipy's ``splu``, in the factor interface the loop uses. ``symmetric``: False, scipy's
    defaults (COLAMD, partial pivoting), a plain scipy user's solver; True, the options of
    torchcrack's SuperLU backend (minimum degree on K + K^T, diagonal pivots, symmetric mode), about
    half its fill here. No updates: a downdate refactors K - C C^T."""

    def __init__(self, K: sp.csc_matrix, symmetric: bool = False):
        # the backend's own factor, so that "its options" stays true: a solver, not model code
        self._lu = (lambda K: SuperLU(K).lu) if symmetric else splu
        self.K = K
        self.lu = self._lu(K)

    def solve_A(self, b: np.ndarray) -> np.ndarray:
        return self.lu.solve(b)

    def update_inplace(self, C: sp.csc_matrix, subtract: bool) -> None:
        self.K = (self.K - C @ C.T if subtract else self.K + C @ C.T).tocsc()
        self.lu = self._lu(self.K)


def _factor(K: sp.csc_matrix, name: str):
    if name.startswith("splu"):
        return _Splu(K, symmetric=name == "splu-symmetric")
    from sksparse.cholmod import cholesky
    return cholesky(K, mode="simplicial")


FACTORS = ("cholmod", "splu", "splu-symmetric")


def simulate(lattice, mu: float = 1.0, tau: float = 0.01, Cs: float = 0.5, C_end: float = 10.0, *,
             dt_max: float = 1e-3, dt_min: float = 1e-6, dt_growth: float = 2.0,
             locate: str = "interpolation", factor: str = "cholmod") -> Run:
    """One layer from C = 0 (undeformed) to C_end. ``lattice``: a :class:`torchcrack.Lattice`
    (only its points, triangles, tri_area and site_area are read). ``factor``: ``"cholmod"``
    (the expert's: one factor, a rank-3 downdate per break), ``"splu"`` (scipy's ``splu`` with
    its defaults, refactored at each break: the "plain numpy/scipy step" of issue 10's calm
    targets) or ``"splu-symmetric"`` (``splu`` with the options of torchcrack's SuperLU backend)."""
    if factor not in FACTORS:
        raise ValueError(f"expert.simulate: factor must be one of {', '.join(FACTORS)}, got {factor!r}")
    if not tau > 0:
        raise ValueError(f"expert.simulate: tau must be > 0 (no quasi-static cascade here), got {tau!r}")
    for name, v in (("mu", mu), ("Cs", Cs), ("C_end", C_end)):
        if not v > 0:                  # NaN fails too
            raise ValueError(f"expert.simulate: {name} must be > 0, got {v!r}")
    if locate not in ("interpolation", "bisection"):
        raise ValueError(f"expert.simulate: locate must be 'interpolation' or 'bisection', got {locate!r}")
    t0, c0 = time.perf_counter(), time.process_time()
    md = model(lattice.points, lattice.triangles, lattice.tri_area, lattice.site_area)
    S, T, V = md.S, md.T, md.V
    M, N = len(T), len(V)
    F = _factor(md.stiffness(mu), factor)
    g = S[:M].T @ T                       # f = V W - C g: the shrinkage load of the live triangles
    V2 = np.repeat(V, 2)
    limit = Cs                                                # Cs sqrt(kappa / k2)
    slips = bool(np.isfinite(Cs))                             # Cs = inf: W, w stay 0
    cap = min(dt_max, tau)                                    # explicit relaxation: dt <= tau
    dt_min = min(dt_min, cap)
    C, dt = 0.0, cap
    u = np.zeros((N, 2)); w = np.zeros((N, 2)); W = np.zeros((N, 2)); U = np.zeros((N, 2))
    e1 = np.zeros(M)
    alive = np.ones(M, bool)
    removed, rows = [], []
    first = np.nan
    solves = rejected = 0
    while C < C_end:
        C_try = min(C + dt, C_end)
        dt_try = C_try - C
        U_t = F.solve_A(V2 * W.ravel() - C_try * g).reshape(N, 2)
        solves += 1
        d = U_t - W
        r = np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2)
        slip = r >= limit
        W_t = W
        if slip.any():
            W_t = W.copy()
            W_t[slip] = U_t[slip] - d[slip] * (limit / r[slip])[:, None]
        phi = dt_try / tau
        u_t = u + phi * (U_t - u)
        w_t = w + phi * (W_t - w) if slips else w
        a, b, c = (S @ u_t.ravel()).reshape(3, M)
        e1_t = 0.5 * (a + C_try) ** 2 + 0.5 * mu * (b * b + c * c)
        cand = np.flatnonzero(alive & (e1_t >= THRESHOLD))
        if len(cand) > 1 and dt > dt_min and dt_try > dt_min:
            dt = _retry(e1, e1_t, cand, dt_try, dt_min, locate)
            rejected += 1
            continue
        if len(cand):                      # remove the strongest (lowest index on ties)
            m = int(cand[np.argmax(e1_t[cand])])
            alive[m] = False
            removed.append(m)
            if np.isnan(first):
                first = C_try
            F.update_inplace(md.triangle_columns(m, mu), subtract=True)
            g[md.dofs[m]] -= T[m] * md.coef[m, 0]
        C, U, W, u, w, e1 = C_try, U_t, W_t, u_t, w_t, e1_t
        energy = float(np.dot(T[alive], e1[alive]) + 0.5 * np.dot(V, ((u - w) ** 2).sum(1)))
        rows.append((C, dt_try, energy, len(removed), int(slip.sum()), rejected))
        rejected = 0
        dt = min(dt * dt_growth, cap)
    ser = np.array(rows, float).reshape(-1, 6)
    series = dict(zip(("C", "dt", "energy", "n_broken", "n_slip", "rejected"), ser.T))
    return Run(series=series, first_break_C=float(first), n_broken=len(removed), solves=solves, steps=len(rows),
               removed=np.array(removed, int), U=U, u=u, W=W, w=w, alive=alive,
               cpu_s=time.process_time() - c0, wall_s=time.perf_counter() - t0)
