"""Sparse direct solvers for the SPD stiffness K: which are installed, and one factor of each.

Backends (``[run] solver``, :attr:`Settings.solver`):
- ``"cholmod"``: CHOLMOD through scikit-sparse (``pip install "torchcrack[cholmod]"``, which
  needs SuiteSparse from the system, e.g. Debian's ``libsuitesparse-dev``). Simplicial
  LL^T with CHOLMOD's fill-reducing ordering; a broken triangle is a rank-3 *downdate* of
  the factor itself (``update_inplace``), so the factor stays exact with no refactoring.
- ``"cholespy"``: CHOLMOD bundled in cholespy's wheels, a base dependency of the package where
  they exist (Linux x86_64 with glibc, macOS, Windows x64; ``"torchcrack[cholespy]"`` elsewhere):
  factor and solve only, no updates, so breaks go through the Woodbury identity.
- ``"superlu"``: scipy's ``splu`` in symmetric mode, always there (the fallback).
``"auto"`` takes the first installed in that order (the measured order of speed,
docs/performance.md). Every backend solves one column at a time: their multi-column solves
round differently with the column count (measured), and a layer must not see its batch mates.
"""
from __future__ import annotations

import importlib.util

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from ..base import rules

SOLVERS = ("auto", "cholmod", "cholespy", "superlu")
_MODULE = {"cholmod": "sksparse.cholmod", "cholespy": "cholespy", "superlu": "scipy.sparse.linalg"}
_HOW = {"cholmod": 'pip install "torchcrack[cholmod]" (needs SuiteSparse: apt-get install libsuitesparse-dev)',
        "cholespy": 'pip install "torchcrack[cholespy]"'}


def installed(name: str) -> bool:
    """Whether backend ``name`` imports here (False for an unknown name)."""
    mod = _MODULE.get(name)
    if mod is None:
        return False
    try:
        if importlib.util.find_spec(mod.split(".")[0]) is None:
            return False
        importlib.import_module(mod)
        return True
    except ImportError:
        return False


def resolve(name: str) -> str:
    """The backend ``name`` stands for here: ``"auto"`` -> the best installed one.

    Raises ValueError naming the key when ``name`` is unknown or not installed."""
    RULE.check(name)
    if name == "auto":
        return next(s for s in SOLVERS[1:] if installed(s))
    INSTALLED_RULE.check(name)
    return name


RULE = rules.one_of("solver", SOLVERS)
# a named backend must import here, when the factor preconditioner is to use it
INSTALLED_RULE = rules.Rule(
    "solver", lambda v, s: v == "auto" or getattr(s, "preconditioner", "factor") != "factor" or installed(v),
    "a backend installed here (" + "; ".join(f"{k}: {v}" for k, v in _HOW.items()) + "; superlu always is)")


class SuperLU:
    """LU of K (scipy ``splu``, symmetric mode, minimum degree on K + K^T)."""

    can_downdate = False     # factors K - C C^T in place (else: a low-rank correction, precond.Woodbury)

    def __init__(self, K: sp.csr_matrix):
        self.lu = splu(K.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                       options=dict(SymmetricMode=True))

    def solve(self, b: np.ndarray) -> np.ndarray:
        """K^-1 b for b (2N,) or (2N, c) -> same shape."""
        return self.lu.solve(b)


class Cholespy:
    """Cholesky factor of K from cholespy (CHOLMOD inside, its own ordering)."""

    can_downdate = False     # factors K - C C^T in place (else: a low-rank correction, precond.Woodbury)

    def __init__(self, K: sp.csr_matrix):
        import cholespy
        K = K.tocsr()
        self.n = K.shape[0]
        self.f = cholespy.CholeskySolverD(self.n, K.indptr.astype(np.int32), K.indices.astype(np.int32),
                                          np.ascontiguousarray(K.data, dtype=np.float64),
                                          cholespy.MatrixType.CSR)

    def solve(self, b: np.ndarray) -> np.ndarray:
        b = np.ascontiguousarray(b, dtype=np.float64)
        x = np.empty_like(b)
        self.f.solve(b, x)
        return x


class Cholmod:
    """CHOLMOD simplicial LL^T of K (scikit-sparse), with rank-k downdates in place.

    Simplicial, not supernodal: on this mesh (n = 100) its solve is about 2x faster and a
    downdate works on it directly (a supernodal factor is converted first), docs/performance.md.
    """

    can_downdate = True     # factors K - C C^T in place (else: a low-rank correction, precond.Woodbury)

    def __init__(self, K: sp.csr_matrix | None = None, *, factor=None):
        if factor is None:
            from sksparse.cholmod import cholesky
            factor = cholesky(K.tocsc(), mode="simplicial")
        self.f = factor

    def copy(self) -> "Cholmod":
        return Cholmod(factor=self.f.copy())

    def solve(self, b: np.ndarray) -> np.ndarray:
        return self.f.solve_A(b)

    def downdate(self, C: sp.csc_matrix) -> None:
        """K <- K - C C^T. C: (2N, k) sparse, in K's own (unpermuted) numbering:
        scikit-sparse applies the fill-reducing permutation itself (checked by the tests)."""
        self.f.update_inplace(C, subtract=True)


FACTOR = {"superlu": SuperLU, "cholespy": Cholespy, "cholmod": Cholmod}
