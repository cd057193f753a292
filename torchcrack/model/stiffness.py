"""Fast products with the per-layer stiffness K_b = K0(mu_b) - (broken part).

A sweep has a few distinct mu and, per layer, a small set of broken triangles (under
10% of them at C = 10 in the Fig. 7 scene). So K_b is applied as the assembled
*unbroken* stiffness of its mu, one torch CSR matrix shared by every layer with that mu
(its product with a (2N, k) block amortizes over the k columns), minus the
contribution of that layer's broken triangles, gathered triangle by triangle:
    K_b X_b = K0(mu_b) X_b - sum_{m broken in b} G_m^T diag(w_mb) G_m X_b,
with G_m the (3, 6) strain rows of triangle m (StrainOperator.tri_coef). The cost of the
correction grows with the number of broken triangles, not with the lattice.
"""
from __future__ import annotations

import copy

import numpy as np
import scipy.sparse as sp
import torch

from .operator import StrainOperator, mode_weights, spmm


def scipy_csr(t: torch.Tensor) -> sp.csr_matrix:
    """torch sparse CSR (2D) -> scipy CSR, float64."""
    return sp.csr_matrix((t.values().double().numpy(), t.col_indices().numpy(), t.crow_indices().numpy()),
                         shape=tuple(t.shape))


def assemble(op: StrainOperator, mu: float, alive: np.ndarray | None = None) -> sp.csr_matrix:
    """K of one layer (2N, 2N) as scipy CSR: shear modulus mu, broken triangles ~alive."""
    S = scipy_csr(op.S)
    T = op.tri_area.double().numpy()
    if alive is not None:
        T = T * alive
    w = mode_weights(T, mu).ravel()
    K = (S.T @ sp.diags(w) @ S + sp.diags(op.spring[:, 0].double().numpy())).tocsr()
    K.sort_indices()
    return K


def _torch_csr(K: sp.csr_matrix, dtype: torch.dtype) -> torch.Tensor:
    return torch.sparse_csr_tensor(torch.from_numpy(K.indptr.astype(np.int64)),
                                   torch.from_numpy(K.indices.astype(np.int64)),
                                   torch.from_numpy(K.data).to(dtype), K.shape)


class Stiffness:
    """K_b for a batch of layers that share one lattice.

    Args:
        op: the lattice's strain operator.
        mu: (B,) shear modulus per layer.
    """

    def __init__(self, op: StrainOperator, mu: torch.Tensor):
        self.op = op
        self.mu = mu
        values, self.group = torch.unique(mu, return_inverse=True)
        self.mu_values = values.tolist()
        self.K0 = [_torch_csr(assemble(op, m), op.tri_area.dtype) for m in self.mu_values]

    def take(self, rows: torch.Tensor) -> "Stiffness":
        """The stiffness of the layers ``rows`` (R,) int64, repeats allowed, sharing this one's
        assembled matrices: column i of its products is layer rows[i]'s."""
        s = copy.copy(self)
        s.mu, s.group = self.mu[rows], self.group[rows]
        s.__dict__.pop("_last", None)        # a bound mask of self's layers, not of these
        return s

    def bind(self, alive: torch.Tensor):
        """Return ``matvec(X, cols)`` applying K_b of the layers ``cols`` for this alive mask (B, M).

        The last bound mask is kept: binding the same tensor again, unmodified (the loop's
        passes without a removal), returns the same ``matvec`` and its per-``cols`` tables."""
        last = getattr(self, "_last", None)
        if last is not None and last[0] is alive and last[1] == alive._version:
            return last[2]
        op = self.op
        lay, tri = torch.nonzero(~alive, as_tuple=True)        # sorted by (layer, triangle)
        coef, dofs = op.tri_coef[tri], op.tri_dofs[tri]          # (P, 3, 6), (P, 6)
        T = op.tri_area[tri]
        wt = mode_weights(T, self.mu[lay]).T.contiguous()                        # (P, 3)
        B = alive.shape[0]
        cache: dict = {}
        # the closures must not hold self: self._last holds them, and a cycle would keep every
        # chunk's stiffness matrices alive until a full garbage collection (tests/test_memory.py)
        K0, group = self.K0, self.group

        def tables(cols: torch.Tensor) -> dict:
            if len(cols) == B:      # every layer (cols are distinct, sorted): no selection to make
                return dict(col=lay, coef=coef, dofs=dofs, wt=wt, all=len(K0) == 1,
                            groups=[(torch.nonzero(group == g).flatten(), K) for g, K in enumerate(K0)])
            pos = torch.full((B,), -1, dtype=torch.int64)
            pos[cols] = torch.arange(len(cols))
            keep = pos[lay] >= 0
            groups = [(torch.nonzero(group[cols] == g).flatten(), K) for g, K in enumerate(K0)]
            groups = [(i, K) for i, K in groups if i.numel()]
            return dict(col=pos[lay][keep], coef=coef[keep], dofs=dofs[keep], wt=wt[keep],
                        all=len(groups) == 1, groups=groups)

        def matvec(X: torch.Tensor, cols: torch.Tensor) -> torch.Tensor:
            # one table per set of columns per bind: the loop's passes without a removal test
            # the same few layers' guesses again and again (a tuple of a handful of ints is cheap)
            key = "full" if len(cols) == B else tuple(cols.tolist())
            c = cache.get(key)
            if c is None:
                if len(cache) >= 8:            # bounded: each holds its columns' broken triangles
                    cache.clear()
                c = cache[key] = tables(cols)
            if c["all"]:
                Y = spmm(c["groups"][0][1], X)
            else:
                Y = torch.empty_like(X)
                for i, K in c["groups"]:
                    if i.numel():
                        Y[:, i] = spmm(K, X[:, i])
            if c["col"].numel():
                col = c["col"][:, None].expand_as(c["dofs"])
                # elementwise products and short sums: per pair, independent of the others
                modes = (c["coef"] * X[c["dofs"], col][:, None, :]).sum(-1)          # (P, 3)
                back = (c["coef"] * (modes * c["wt"])[:, :, None]).sum(1)           # (P, 6)
                Y.index_put_((c["dofs"], col), -back, accumulate=True)
            return Y

        self._last = (alive, alive._version, matvec)
        return matvec
