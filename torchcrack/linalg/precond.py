"""Preconditioners for the batched CG of the relaxation step.

- ``"jacobi"``: inverse diagonal of each layer's K (cheap, ~200-900 iterations at n = 100).
- ``"factor"``: the exact inverse of each layer's current K from a sparse direct factor
  (:mod:`torchcrack.linalg.solvers`: CHOLMOD, cholespy or SuperLU), kept up to date cheaply.
  K changes only where a triangle breaks, by a rank-3 term: K_b = K_f - U D U^T with
  U = [G_m^T] (the strain rows of the triangles broken since the factor K_f was made)
  and D = diag(T_m [kappa, mu, mu]). Two ways to follow it:
  * :class:`Downdated` (CHOLMOD): each break is a rank-3 downdate of the layer's own
    Cholesky factor, L L^T <- L L^T - (U D^1/2)(U D^1/2)^T; exact, nothing to refactor.
  * :class:`Woodbury` (backends without updates): with y = K_f^-1 r and Z = K_f^-1 U,
        K_b^-1 r = y + Z (D^-1 - U^T Z)^-1 U^T y,
    one solve, 3 solves per break (to extend Z) and a small dense (3k x 3k) system;
    after ``max_rank`` breaks the layer's K is refactored.
  Every layer starts from the factor of the unbroken K of its mu (shared by the layers
  with that mu; a downdated layer takes its own copy at its first break). With this
  preconditioner CG converges in one iteration, and the default `run.solve = "direct"`
  skips CG and solves with it alone (:func:`torchcrack.linalg.cg.direct`).
Jacobi is applied to all columns of a block at once, the factors column by column.

Both follow one interface (:class:`Preconditioner`), and :data:`PRECONDITIONERS` maps the
``run.preconditioner`` setting to its constructor: a new preconditioner is one more entry.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np
import scipy.sparse as sp
import torch

from ..base import rules
from . import solvers
from ..model.operator import StrainOperator, mode_weights
from ..model.stiffness import assemble


class Preconditioner(Protocol):
    """What the stepper needs of a preconditioner, built as ``cls(op, mu, solver=...)`` (mu: (B,))."""

    def apply(self, alive: torch.Tensor) -> torch.Tensor | Callable:
        """The ``precond`` argument of :func:`torchcrack.linalg.cg.solve` for the layers' alive masks (B, M)."""

    def broke(self, layers: torch.Tensor, triangles: torch.Tensor, alive: torch.Tensor) -> None:
        """Triangle ``triangles[i]`` of layer ``layers[i]`` was removed; alive (B, M) is after the removals."""

    def refresh(self, layers: torch.Tensor, alive: torch.Tensor) -> None:
        """Rebuild the preconditioner of ``layers`` (int64) from their alive masks (B, M)."""


class JacobiPreconditioner:
    """The inverse diagonal of each layer's current K: nothing to keep up to date."""

    solver = "jacobi"

    def __init__(self, op: StrainOperator, mu: torch.Tensor, solver: str = "auto"):
        self.op, self.mu = op, mu          # solver: unused (no factor)
        self._last = None

    def apply(self, alive: torch.Tensor) -> torch.Tensor:
        """(2N, B) 1 / diag K_b; kept while the same alive tensor comes back unmodified
        (the passes without a removal), as :meth:`torchcrack.model.stiffness.Stiffness.bind` keeps its matvec."""
        last = self._last
        if last is not None and last[0] is alive and last[1] == alive._version:
            return last[2]
        inv = 1.0 / self.op.diagonal(self.op.weights(self.mu, alive.T))
        self._last = (alive, alive._version, inv)
        return inv

    def broke(self, layers, triangles, alive) -> None:
        pass

    def refresh(self, layers, alive) -> None:
        pass


def FactorPreconditioner(op: StrainOperator, mu: torch.Tensor, max_rank: int = 32, solver: str = "auto"):
    """The ``"factor"`` preconditioner on backend ``solver`` (``"auto"``: the best installed).

    Returns a :class:`Downdated` where the backend's factor downdates in place (``can_downdate``:
    CHOLMOD), else a :class:`Woodbury` (cholespy, superlu); both have ``refresh``, ``broke``,
    ``__call__(R, cols)`` and ``solver`` (the backend's name)."""
    name = solvers.resolve(solver)
    if solvers.FACTOR[name].can_downdate:
        return Downdated(op, mu, solver=name)
    return Woodbury(op, mu, max_rank=max_rank, solver=name)


class _Factors:
    """What both strategies share: the triangle data, one base factor per distinct mu."""

    def __init__(self, op: StrainOperator, mu: torch.Tensor, solver: str):
        self.op, self.mu, self.solver = op, mu, solver
        self.dtype = op.tri_area.dtype
        self._make = solvers.FACTOR[solver]
        values, group = torch.unique(mu, return_inverse=True)
        self.factors = {i: self._factor(float(m), None) for i, m in enumerate(values.tolist())}
        # numpy and lists, not tensors: the loop over a pass's breaks reads them one layer at a time
        self.owner = group.numpy().copy()
        self._mu = mu.tolist()
        self._next = len(self.factors)
        self.refreshes = 0
        self.folded = torch.zeros(len(mu), dtype=torch.int64)   # removals in each layer's last refactor
        self._coef = op.tri_coef.double().numpy()
        self._dofs = op.tri_dofs.numpy()
        self._area = op.tri_area.double().numpy()

    def _factor(self, mu: float, alive: np.ndarray | None):
        return self._make(assemble(self.op, mu, alive))

    def apply(self, alive: torch.Tensor) -> "_Factors":
        """Itself: the factors are kept current by :meth:`broke` and :meth:`refresh`."""
        return self

    def _own(self, b: int, factor) -> None:
        """Layer b gets ``factor`` of its own; factors no layer uses are dropped."""
        old = int(self.owner[b])
        self.factors[self._next] = factor
        self.owner[b] = self._next
        self._next += 1
        if not (self.owner == old).any():
            del self.factors[old]

    def refresh(self, layers: torch.Tensor, alive: torch.Tensor) -> None:
        """Refactor K of each layer in ``layers`` (int64) from its alive mask (B, M)."""
        for b in layers.tolist():
            self._own(b, self._factor(self._mu[b], alive[b].numpy()))
            self._reset(b)
            self.folded[b] = int((~alive[b]).sum())     # stepping replays the removals after it
            self.refreshes += 1

    def _reset(self, b: int) -> None:
        pass

    def _weights(self, m: int, b: int) -> np.ndarray:
        """(3,) T_m [kappa, mu_b, mu_b]."""
        return mode_weights(self._area[m], self._mu[b])

    def _solve(self, b: int, f: int, r: np.ndarray) -> np.ndarray:
        return self.factors[f].solve(r)

    def __call__(self, R: torch.Tensor, cols: torch.Tensor) -> torch.Tensor:
        """R: (2N, k) residuals of columns ``cols`` -> (2N, k)."""
        # one column at a time: multi-column solves round differently with the column
        # count (SuperLU's blocked BLAS, CHOLMOD's 4-column kernels; measured), and a layer
        # must not see its batch mates
        Rn = np.asfortranarray(R.double().numpy())
        Z = np.empty_like(Rn)
        for j, (b, f) in enumerate(zip(cols.tolist(), self.owner[cols.numpy()].tolist())):
            Z[:, j] = self._solve(b, f, Rn[:, j])
        return torch.from_numpy(Z).to(self.dtype)


class Downdated(_Factors):
    """z_j = K_j^-1 r_j from a Cholesky factor downdated by every break of layer j (CHOLMOD).

    Args:
        op: the lattice's strain operator.
        mu: (B,) shear modulus per layer.
    """

    def __init__(self, op: StrainOperator, mu: torch.Tensor, solver: str = "cholmod"):
        super().__init__(op, mu, solver)
        self.shared = set(self.factors)          # base factors: copied before a downdate
        self.downdates = 0
        # each triangle's unknowns in ascending order, and its strain rows in that order: the
        # columns of C in canonical CSC form, as scipy's triplet constructor would sort them
        order = np.argsort(self._dofs, axis=1)
        self._rows = np.take_along_axis(self._dofs, order, 1).astype(np.int32)               # (M, 6)
        self._coef_rows = np.take_along_axis(self._coef, order[:, None, :], 2)              # (M, 3, 6)
        self._tiled = np.tile(self._rows, (1, 3))                                          # (M, 18)
        # sqrt(T_m [kappa, mu, mu]) of every triangle per distinct mu, (M, 3): the same products and
        # roots as _weights of one triangle makes, elementwise
        self._root = {m: np.sqrt(mode_weights(self._area, m)).T.copy() for m in set(self._mu)}
        # C of a break: one CSC matrix whose arrays each break overwrites (building one costs about
        # what the downdate does); its row indices are sorted, as the factor requires
        self._C = sp.csc_matrix((np.zeros(18), self._tiled[0].copy(), np.array([0, 6, 12, 18], dtype=np.int32)),
                                shape=(op.n_unknowns, 3))
        self._C.has_sorted_indices = True

    def broke(self, layers: torch.Tensor, triangles: torch.Tensor, alive: torch.Tensor) -> None:
        """Triangle ``triangles[i]`` of layer ``layers[i]`` was removed; alive (B, M) is after the removals."""
        C = self._C
        for b, m in zip(layers.tolist(), triangles.tolist()):
            f = int(self.owner[b])
            if f in self.shared:
                self._own(b, self.factors[f].copy())
            # K_b -= G_m^T D G_m = C C^T with C = G_m^T D^1/2, (2N, 3) with 6 rows filled
            np.multiply(self._coef_rows[m], self._root[self._mu[b]][m][:, None], out=C.data.reshape(3, 6))
            C.indices[:] = self._tiled[m]
            self.factors[int(self.owner[b])].downdate(C)
            self.downdates += 1


@dataclass
class _LowRank:
    """Breaks since a layer's factor: Woodbury terms."""

    dofs: list = field(default_factory=list)     # (6,) unknowns per broken triangle
    coef: list = field(default_factory=list)     # (3, 6) strain rows
    wt: list = field(default_factory=list)       # (3,) T [kappa, mu, mu]
    Z: np.ndarray | None = None                  # (2N, 3k) K_f^-1 U
    cap_inv: np.ndarray | None = None            # (3k, 3k) (D^-1 - U^T Z)^-1

    def Ut(self, y: np.ndarray) -> np.ndarray:
        """U^T y for y (2N,) or (2N, c) -> (3k,) or (3k, c)."""
        return np.concatenate([c @ y[d] for c, d in zip(self.coef, self.dofs)])


class Woodbury(_Factors):
    """z_j = K_j^-1 r_j per layer j, from a factor of a recent K_j and a low-rank update.

    Args:
        op: the lattice's strain operator.
        mu: (B,) shear modulus per layer.
        max_rank: breaks kept in the low-rank update before the layer is refactored.
        solver: ``"superlu"`` or ``"cholespy"`` (:mod:`torchcrack.linalg.solvers`).
    """

    def __init__(self, op: StrainOperator, mu: torch.Tensor, max_rank: int = 32, solver: str = "superlu"):
        super().__init__(op, mu, solver)
        self.max_rank = max_rank
        self.low = [_LowRank() for _ in range(len(mu))]

    def _reset(self, b: int) -> None:
        self.low[b] = _LowRank()

    def broke(self, layers: torch.Tensor, triangles: torch.Tensor, alive: torch.Tensor) -> None:
        """Triangle ``triangles[i]`` of layer ``layers[i]`` was removed; alive (B, M) is after the removals."""
        for b, m in zip(layers.tolist(), triangles.tolist()):
            lr = self.low[b]
            if len(lr.dofs) >= self.max_rank:
                self.refresh(torch.tensor([b]), alive)
                continue
            dofs, coef = self._dofs[m], self._coef[m]
            U = np.zeros((self.op.n_unknowns, 3))
            np.add.at(U, dofs, coef.T)
            Zm = self.factors[int(self.owner[b])].solve(U)
            lr.dofs.append(dofs)
            lr.coef.append(coef)
            lr.wt.append(self._weights(m, b))
            lr.Z = Zm if lr.Z is None else np.concatenate([lr.Z, Zm], axis=1)
            cap = np.diag(1.0 / np.concatenate(lr.wt)) - lr.Ut(lr.Z)
            lr.cap_inv = np.linalg.inv(cap)

    def _solve(self, b: int, f: int, r: np.ndarray) -> np.ndarray:
        y = self.factors[f].solve(r)
        lr = self.low[b]
        if lr.Z is not None:
            y = y + lr.Z @ (lr.cap_inv @ lr.Ut(y))
        return y


# name -> preconditioner constructor (the run.preconditioner setting)
PRECONDITIONERS: dict[str, Callable] = {"jacobi": JacobiPreconditioner, "factor": FactorPreconditioner}
RULE = rules.one_of("preconditioner", PRECONDITIONERS)
