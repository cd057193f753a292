"""The strain operator and the stiffness K of SPEC §3, as torch sparse tensors.

Unknowns are ordered site-major: ``U.reshape(B, 2N)`` with entry ``2n + c`` the component
c (0 = x, 1 = y) of site n. Internally the solver works on column blocks ``X (2N, B)``.

Per triangle m the constant strain of eq. `tilde e1` is written in the three modes
    a = eps_xx + eps_yy,   b = eps_xx - eps_yy,   c = 2 eps_xy,
so that  e1 = kappa/2 (a + C)^2 + mu/2 (b^2 + c^2)  is diagonal in them. The strain
operator S maps a displacement column to the modes, row ``r*M + m`` for mode r of
triangle m, shape (3M, 2N). The elastic energy of a layer is then
    E~ = 1/2 X^T K X - f^T X + const,
    K = S^T diag(w) S + diag(k2 V (x) 1_2),   w = T_m alive_m [kappa, mu, mu],
    f = k2 V W - C g,   g = S_a^T (kappa T alive),
so per-layer mu and broken triangles are per-layer weights ``w (3M, B)`` on one shared
S, never a per-layer copy of the lattice (products with K itself: :mod:`torchcrack.model.stiffness`). S is assembled once as a COO tensor; products
run on its CSR form (torch's COO product on CPU is about 70x slower, MEASUREMENTS.md).

Products: :func:`spmm`. On CPU it runs scipy's CSR kernel on the very same buffers (no
copy): that kernel accumulates every column in the same order whatever the number of
columns, so a layer's result is bit-for-bit the same alone or in a batch (torch's CPU
CSR kernel is not: its sums differ by rounding with the column count, and CG amplifies
that to ~1e-10). For a tensor on another device it falls back to torch's own CSR
product; only CPU tensors are tested (:func:`torchcrack.simulate` runs on the CPU).
"""
from __future__ import annotations

import warnings
import weakref
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import torch

from .lattice import Lattice

KAPPA = 1.0   # bulk modulus, scaled to 1 (eq. `scaling`)
K2 = 1.0      # bottom spring constant, scaled to 1


def mode_weights(T, mu):
    """Weights ``[kappa T, mu T, mu T]`` of the strain modes (a, b, c) in e1 (eq. `tilde e1`).

    T (triangle areas, times the alive mask where triangles are broken) and mu broadcast
    against each other; numpy arrays or torch tensors. Returns (3, *shape), mode first.
    """
    if isinstance(T, torch.Tensor):
        T, mu = torch.broadcast_tensors(T, torch.as_tensor(mu, dtype=T.dtype))
        return torch.stack([KAPPA * T, mu * T, mu * T])
    T, mu = np.broadcast_arrays(np.asarray(T, float), np.asarray(mu, float))
    return np.stack([KAPPA * T, mu * T, mu * T])


@dataclass(frozen=True, eq=False)
class StrainOperator:
    """Shared sparse operators of one lattice, on one dtype (CPU tensors; see the module docstring).

    Attributes:
        coo: (3M, 2N) strain operator S as a coalesced sparse COO tensor.
        S: the same in CSR, for products.
        St: (2N, 3M) transpose of S in CSR.
        S2t: (2N, 3M) elementwise square of S, transposed, CSR (for diag K).
        tri_dofs: (M, 6) int64 unknowns of each triangle (x0, y0, x1, y1, x2, y2).
        tri_coef: (M, 3, 6) the rows of S restricted to those unknowns.
        tri_area: (M,) T_m.
        site_area: (N,) V_n.
        spring: (2N, 1) k2 V_n per unknown.
    """

    coo: torch.Tensor
    S: torch.Tensor
    St: torch.Tensor
    S2t: torch.Tensor
    tri_area: torch.Tensor
    site_area: torch.Tensor
    spring: torch.Tensor
    tri_dofs: torch.Tensor
    tri_coef: torch.Tensor

    @property
    def n_triangles(self) -> int:
        return int(self.tri_area.shape[0])

    @property
    def n_unknowns(self) -> int:
        return int(self.spring.shape[0])

    def strain(self, X: torch.Tensor) -> torch.Tensor:
        """Modes (a, b, c) of every triangle. X: (2N, B) -> (3, M, B)."""
        return spmm(self.S, X).reshape(3, self.n_triangles, -1)

    def weights(self, mu: torch.Tensor, alive: torch.Tensor) -> torch.Tensor:
        """Per-layer mode weights T alive [kappa, mu, mu]. mu: (B,), alive: (M, B) bool -> (3M, B)."""
        ta = self.tri_area[:, None] * alive.to(self.tri_area.dtype)
        return mode_weights(ta, mu[None, :]).reshape(3 * self.n_triangles, -1)

    def diagonal(self, w: torch.Tensor) -> torch.Tensor:
        """diag K per column, (2N, B), for the Jacobi preconditioner."""
        return spmm(self.S2t, w) + self.spring

    def shrink_load(self, alive: torch.Tensor) -> torch.Tensor:
        """g = S_a^T (kappa T alive), the load per unit C: f = k2 V W - C g. alive (M, B) -> (2N, B)."""
        M = self.n_triangles
        load = torch.zeros(3 * M, alive.shape[1], dtype=self.tri_area.dtype)
        load[:M] = KAPPA * self.tri_area[:, None] * alive.to(load.dtype)
        return spmm(self.St, load)

    def rhs(self, C: torch.Tensor, W: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        """f = k2 V W - C g. C: (B,), W: (2N, B), g: (2N, B) from :meth:`shrink_load` -> (2N, B)."""
        return rhs_of(self.spring, W, C[None, :], g)

    def dense(self, mu: float, alive: np.ndarray | None = None) -> torch.Tensor:
        """Dense K of one layer (2N, 2N), for tests and small problems."""
        alive_t = torch.ones(self.n_triangles, 1, dtype=torch.bool) if alive is None \
            else torch.as_tensor(alive, dtype=torch.bool).reshape(-1, 1)
        w = self.weights(torch.tensor([mu], dtype=self.tri_area.dtype), alive_t)[:, 0]
        Sd = self.coo.to_dense()
        return Sd.T @ (w[:, None] * Sd) + torch.diag(self.spring[:, 0])


def columns(x: torch.Tensor) -> torch.Tensor:
    """Sites to a solver block: (B, N, 2) -> (2N, B), contiguous."""
    return x.reshape(x.shape[0], -1).T.contiguous()


def site_columns(x: torch.Tensor) -> torch.Tensor:
    """Sites to a solver block as a view where it can be: (B, N, 2) -> (2N, B), column-major for a
    contiguous x (the same values as :func:`columns`, in the transposed layout)."""
    return x.reshape(x.shape[0], -1).T


def sites(X: torch.Tensor) -> torch.Tensor:
    """A solver block to sites: (2N, B) -> (B, N, 2), a view."""
    return X.T.reshape(X.shape[1], -1, 2)


_scipy_views: dict[int, tuple[weakref.ref, sp.csr_matrix]] = {}


def spmm(A: torch.Tensor, X: torch.Tensor) -> torch.Tensor:
    """A @ X for a torch sparse CSR A (r, c) and a dense X (c, k), column-order independent on CPU."""
    if X.device.type != "cpu":
        return A @ X
    key = id(A)
    hit = _scipy_views.get(key)
    if hit is None or hit[0]() is not A:
        view = sp.csr_matrix((A.values().numpy(), A.col_indices().numpy(), A.crow_indices().numpy()),
                             shape=tuple(A.shape))
        # the cache holds A weakly and forgets its view with it: a sweep builds an operator
        # (and stiffness matrices) per chunk, which must not stay alive for the whole run
        _scipy_views[key] = hit = (weakref.ref(A), view)
        weakref.finalize(A, _scipy_views.pop, key, None)
    return torch.from_numpy(hit[1] @ X.contiguous().numpy())


def shape_gradients(points: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """dN_i/dx and dN_i/dy of the linear shape functions. Shapes (M, 3) each."""
    p = points[triangles]
    area2 = ((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1])
             - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0]))
    bx = np.empty((len(triangles), 3))
    by = np.empty((len(triangles), 3))
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        bx[:, i] = (p[:, j, 1] - p[:, k, 1]) / area2
        by[:, i] = (p[:, k, 0] - p[:, j, 0]) / area2
    return bx, by


def build(lattice: Lattice, dtype: torch.dtype = torch.float64,
          device: torch.device | str = "cpu") -> StrainOperator:
    """Assemble the shared strain operator of ``lattice``."""
    tri = lattice.triangles
    M, N = lattice.n_triangles, lattice.n_sites
    bx, by = shape_gradients(lattice.points, tri)
    m = np.repeat(np.arange(M), 3)
    dof_x, dof_y = (2 * tri).ravel(), (2 * tri + 1).ravel()
    bx, by = bx.ravel(), by.ravel()
    # mode a: ux bx + uy by ; mode b: ux bx - uy by ; mode c: ux by + uy bx
    rows = np.concatenate([m, m, M + m, M + m, 2 * M + m, 2 * M + m])
    cols = np.concatenate([dof_x, dof_y, dof_x, dof_y, dof_x, dof_y])
    vals = np.concatenate([bx, by, bx, -by, by, bx])
    idx = torch.as_tensor(np.stack([rows, cols]), dtype=torch.int64)
    with warnings.catch_warnings():   # torch's notes that sparse CSR is beta / unchecked
        warnings.simplefilter("ignore", UserWarning)
        return _assemble(idx, vals, M, N, dofs_coef(tri, bx, by), lattice, dtype, device)


def dofs_coef(tri: np.ndarray, bx: np.ndarray, by: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per triangle its 6 unknowns and the (3, 6) strain rows on them."""
    M = len(tri)
    dofs = np.stack([2 * tri, 2 * tri + 1], axis=-1).reshape(M, 6)
    bx, by = bx.reshape(M, 3), by.reshape(M, 3)
    inter = lambda cx, cy: np.stack([cx, cy], axis=-1).reshape(M, 6)   # per vertex (x, y)
    return dofs, np.stack([inter(bx, by), inter(bx, -by), inter(by, bx)], axis=1)


def _assemble(idx, vals, M, N, dofs_coef, lattice, dtype, device) -> StrainOperator:
    dofs, coef = dofs_coef
    coo = torch.sparse_coo_tensor(idx, torch.as_tensor(vals, dtype=dtype), (3 * M, 2 * N),
                                  device=device).coalesce()
    coo_t = coo.t().coalesce()
    sq_t = torch.sparse_coo_tensor(coo_t.indices(), coo_t.values() ** 2, coo_t.shape).coalesce()
    site_area = torch.as_tensor(lattice.site_area, dtype=dtype, device=device)
    return StrainOperator(
        tri_dofs=torch.as_tensor(dofs, dtype=torch.int64, device=device),
        tri_coef=torch.as_tensor(coef, dtype=dtype, device=device),
        coo=coo, S=coo.to_sparse_csr(), St=coo_t.to_sparse_csr(), S2t=sq_t.to_sparse_csr(),
        tri_area=torch.as_tensor(lattice.tri_area, dtype=dtype, device=device),
        site_area=site_area,
        spring=(K2 * site_area).repeat_interleave(2)[:, None],
    )


def rhs_of(spring, W, C, g):
    """The right-hand side of the equilibrium, k2 V W - C g, with every operand broadcast by the caller:
    :meth:`StrainOperator.rhs` for a pass, the calm chain of :mod:`torchcrack.loop.ahead` for its block."""
    return spring * W - C * g
