"""Preconditioners for the batched CG of the relaxation step.

- ``"jacobi"``: inverse diagonal of each layer's K (cheap, ~200-900 iterations at n = 100).
- ``"factor"``: a sparse LU factorization (scipy ``splu``, symmetric mode) of a recent K
  of each layer: first the unbroken K of each distinct mu (shared by the layers with
  that mu), refreshed per layer when its CG needs many iterations. K changes only where
  triangles break (a rank-3 change each), so a slightly stale factor stays a strong
  preconditioner: CG needs a handful of iterations per solve instead of hundreds.
Jacobi is applied to all columns of a block at once, the factors column by column.
"""
from __future__ import annotations

import numpy as np
import torch
from scipy.sparse.linalg import splu

from .operator import StrainOperator
from .stiffness import assemble

PRECONDITIONERS = ("jacobi", "factor")


class FactorPreconditioner:
    """z_j = K_j^-1 r_j with a sparse LU factor of a recent K_j of each layer's own.

    Every layer starts with the factor of the unbroken K of its mu (one factor per
    distinct mu, shared). :meth:`refresh` refactors the current K of chosen layers, which
    the stepper does when a layer's CG needed more than ``refactor_iters`` iterations,
    so each factor is at most a few breaks stale.
    """

    def __init__(self, op: StrainOperator, mu: torch.Tensor):
        self.op, self.mu = op, mu
        self.dtype = op.tri_area.dtype
        values, group = torch.unique(mu, return_inverse=True)
        self.factors = {i: self._factor(float(m), None) for i, m in enumerate(values.tolist())}
        self.owner = group.clone()
        self._next = len(self.factors)
        self.refreshes = 0

    def _factor(self, mu: float, alive: np.ndarray | None):
        return splu(assemble(self.op, mu, alive).tocsc(), permc_spec="MMD_AT_PLUS_A",
                    diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))

    def refresh(self, layers: torch.Tensor, alive: torch.Tensor) -> None:
        """Refactor K of each layer in ``layers`` (int64) from its alive mask (B, M)."""
        for b in layers.tolist():
            self.factors[self._next] = self._factor(float(self.mu[b]), alive[b].numpy())
            self.owner[b] = self._next
            self._next += 1
            self.refreshes += 1
        used = set(self.owner.tolist())
        for k in [k for k in self.factors if k not in used]:
            del self.factors[k]

    def __call__(self, R: torch.Tensor, cols: torch.Tensor) -> torch.Tensor:
        """R: (2N, k) residuals of columns ``cols`` -> (2N, k)."""
        # one column at a time: SuperLU's multi-column solve goes through blocked BLAS,
        # whose rounding depends on the column count (a layer must not see its batch mates)
        Rn = np.asfortranarray(R.double().numpy())
        Z = np.empty_like(Rn)
        for j, f in enumerate(self.owner[cols].tolist()):
            Z[:, j] = self.factors[f].solve(Rn[:, j])
        return torch.from_numpy(Z).to(self.dtype)
