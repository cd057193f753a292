"""Batched preconditioned conjugate gradient on column blocks.

Batch convention: the system of column j is ``A_j x_j = b_j`` with ``A_j`` symmetric
positive definite, given as a function ``matvec(X, cols)`` applying every ``A_j`` of the
columns ``cols`` to the matching columns of ``X (n, len(cols))``. Columns never interact:
each has its own step lengths, its own stopping test, and leaves the iteration when it
converges (the remaining columns are compacted, so a converged column costs nothing).

Stopping rule, per column: ``norm(b - A x) <= tol * norm(b)`` (rule ``"rhs"``, an all-zero
``b`` gives ``x = 0`` at once) or ``norm(b - A x) <= tol * norm(b - A x0)`` (rule ``"initial"``). A column still above it after ``max_iter`` iterations is returned
with ``converged = False``; the caller decides whether that is an error.

:func:`direct` is the same interface for an exact inverse (a direct factor of each A_j):
the initial guess is tested by the same rule, and a column it does not satisfy gets
x = M^-1 b from one solve, without the iteration's products with A.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch

from ..base import rules
from ..model.reduction import rowsum


def coldot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Per-column dot products of (n, k) blocks -> (k,), batch-invariant (:mod:`torchcrack.model.reduction`)."""
    return rowsum((a * b).T)


def colnorm(a: torch.Tensor) -> torch.Tensor:
    """Per-column 2-norms of an (n, k) block, batch-invariant like :func:`coldot`."""
    return coldot(a, a).sqrt()


def _finite_rhs(who: str, bnorm: torch.Tensor) -> None:
    """Raise on a right-hand side column with a non-finite entry, from its norm (k,): a NaN or
    inf entry makes the norm non-finite (so does an entry beyond ~1e154, whose square
    overflows), at the cost of a (k,) test instead of a pass over the whole block."""
    if not bool(torch.isfinite(bnorm).all()):
        raise FloatingPointError(f"{who}: the right-hand side has a non-finite (or overflowing) entry")


# name -> the norm a column's residual is measured against, from (norm(b), r0 = b - A x0)
RULES: dict[str, Callable[[torch.Tensor, torch.Tensor], torch.Tensor]] = {
    "rhs": lambda bnorm, r0: bnorm,
    "initial": lambda bnorm, r0: colnorm(r0),
}
RULE = rules.one_of("cg_rule", RULES)


@dataclass(frozen=True)
class CGResult:
    """Outcome of :func:`solve`.

    Attributes:
        x: (n, B) solution.
        iterations: (B,) int64 iterations used per column.
        converged: (B,) bool, relative residual reached ``tol``.
        relres: (B,) final ``norm(b - A x)`` (recurrence residual) over the rule's reference norm
            (``norm(b)`` for ``"rhs"``, ``norm(b - A x0)`` for ``"initial"``).
    """

    x: torch.Tensor
    iterations: torch.Tensor
    converged: torch.Tensor
    relres: torch.Tensor


def _start(who: str, b: torch.Tensor, x0: torch.Tensor | None, active: torch.Tensor | None, rule,
           copy: bool = True):
    """What :func:`solve` and :func:`direct` begin with: the rule looked up, the
    result tensors (x a copy of x0, or with ``copy=False`` x0 itself, never to be written),
    the active column ids and whether they are all of them (then no column is gathered or scattered)."""
    B = b.shape[1]
    if not callable(rule):
        RULE.check(rule)
        rule = RULES[rule]
    x = torch.zeros_like(b) if x0 is None else x0.clone() if copy else x0
    iters = torch.zeros(B, dtype=torch.int64, device=b.device)
    relres = torch.zeros(B, dtype=b.dtype, device=b.device)
    converged = torch.ones(B, dtype=torch.bool, device=b.device)
    cols = torch.arange(B, device=b.device)
    every = active is None or bool(active.all())
    if not every:
        cols = cols[active]
    return rule, x, iters, relres, converged, cols, every


def solve(matvec: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], b: torch.Tensor,
          x0: torch.Tensor | None = None, *, precond: torch.Tensor | None = None,
          tol: float = 1e-6, max_iter: int = 5000,
          active: torch.Tensor | None = None, rule: str | Callable = "rhs",
          check: torch.Tensor | None = None) -> CGResult:
    """Solve ``A_j x_j = b_j`` for every active column j.

    Args:
        matvec: ``matvec(X, cols) -> A X`` for X of shape (n, k), cols (k,) int64 column ids.
        b: (n, B) right-hand sides.
        x0: (n, B) initial guess (not modified); zeros if None.
        precond: (n, B) inverse of a diagonal preconditioner (Jacobi: 1/diag A), or a
            function ``precond(R, cols) -> M^-1 R`` for R (n, k), or None.
        tol: relative residual tolerance.
        max_iter: iteration cap per column.
        active: (B,) bool, columns to solve; inactive ones return x0 with 0 iterations.
        rule: ``"rhs"`` or ``"initial"`` (see the module docstring), or an entry of :data:`RULES`.
        check: unused (CG tests every column's initial guess; the argument of :func:`direct`).

    Shape: all of x, iterations, converged, relres follow b's column count B.

    Raises FloatingPointError when an active column of b has a non-finite entry, detected from
    its norm, so an entry whose square overflows (beyond ~1e154 in float64, ~1e19 in float32)
    counts as one; inactive columns are not looked at.
    """
    n, B = b.shape
    rule, x, iters, relres, converged, cols, every = _start("cg.solve", b, x0, active, rule)
    if cols.numel() == 0:
        return CGResult(x, iters, converged, relres)

    bb = b if every else b[:, cols]
    xx = x if every else x[:, cols]
    bnorm = colnorm(bb)
    _finite_rhs("cg.solve", bnorm)
    zero = bnorm == 0
    if zero.any():
        x[:, cols[zero]] = 0.0
        keep = ~zero
        cols, bb, xx, bnorm = cols[keep], bb[:, keep], xx[:, keep], bnorm[keep]
    if callable(precond):
        apply = precond
    elif precond is None:
        apply = lambda R, c: R
    else:
        apply = lambda R, c: precond[:, c] * R
    r = bb - matvec(xx, cols)
    bnorm = rule(bnorm, r)
    p = rz = None
    k = 0
    while True:
        # the residual is tested before the preconditioner is applied, so a column whose
        # initial guess is already converged (an exact extrapolation) costs one product
        rnorm = colnorm(r)
        done = rnorm <= tol * bnorm
        if k >= max_iter:
            done = torch.ones_like(done)
        if done.any():
            # write finished columns back and compact the rest
            if len(cols) == B and bool(done.all()):   # all columns, all finished: no gathers
                if xx is not x:
                    x = xx.contiguous()     # x's layout, as the scatter into it gave
                iters.fill_(k)
                relres = rnorm / bnorm
                converged = rnorm <= tol * bnorm
                break
            c = cols[done]
            x[:, c] = xx[:, done]
            iters[c] = k
            relres[c] = rnorm[done] / bnorm[done]
            converged[c] = rnorm[done] <= tol * bnorm[done]
            keep = ~done
            if not keep.any():
                break
            cols, xx, r, bnorm = cols[keep], xx[:, keep], r[:, keep], bnorm[keep]
            if p is not None:
                p, rz = p[:, keep], rz[keep]
        z = apply(r, cols)
        rz_new = coldot(r, z)
        if p is None:
            p = z
        else:
            beta = torch.where(rz != 0, rz_new / rz, 0.0)
            p = z + beta * p
        rz = rz_new
        Ap = matvec(p, cols)
        pAp = coldot(p, Ap)
        if not torch.isfinite(pAp).all():
            raise FloatingPointError("cg.solve: the operator produced a non-finite value")
        # pAp <= 0 only when p has shrunk to rounding noise (a stalled low-precision
        # column): freeze it; it leaves unconverged at max_iter or when its residual drops
        alpha = torch.where(pAp > 0, rz / pAp.clamp_min(torch.finfo(pAp.dtype).tiny), 0.0)
        xx = xx + alpha * p
        r = r - alpha * Ap
        k += 1
    return CGResult(x, iters, converged, relres)


def direct(matvec: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], b: torch.Tensor,
           x0: torch.Tensor | None = None, *, precond: Callable, tol: float = 1e-6,
           active: torch.Tensor | None = None, rule: str | Callable = "rhs",
           check: torch.Tensor | None = None, max_iter: int | None = None) -> CGResult:
    """Solve ``A_j x_j = b_j`` for every active column j with ``precond`` = the exact A_j^-1.

    Same arguments and result as :func:`solve` (``max_iter`` is accepted and unused), with
    ``precond(R, cols) -> A^-1 R`` a direct factor's solve. Per column: if the initial guess
    meets the stopping rule it is kept (``iterations`` 0, ``relres`` its residual, what
    :func:`solve` does at k = 0); otherwise ``x = A^-1 b`` from b itself (``iterations`` 1,
    ``relres`` NaN: the residual of a direct solve is not computed, which is what saves
    CG's two products with A and its reductions). Each column's arithmetic depends on that
    column alone, as in :func:`solve`. ``check`` (B,) bool, optional: only those columns test
    their guess (one product with A for them); the others are solved at once.

    Shape: x (n, B), iterations / converged / relres (B,). With every column solved, x is the
    tensor ``precond`` returned (the factors' own, column-major for B > 1) unless that shares b's
    storage; x0 and b are never written. Raises FloatingPointError as :func:`solve` does, and
    when the factor's solution has a non-finite (or overflowing) entry.
    """
    # x0 itself until a column of it is written: a batch whose every column is solved
    # returns the solutions as they come, without a copy of x0 to overwrite
    rule, x, iters, relres, converged, cols, every = _start("cg.direct", b, x0, active, rule, copy=False)
    if cols.numel() == 0:
        return CGResult(x.clone() if x0 is not None else x, iters, converged, relres)
    bb = b if every else b[:, cols]
    bnorm = colnorm(bb)
    _finite_rhs("cg.direct", bnorm)
    zero = bnorm == 0
    kept = zero.clone()
    test = ~zero if check is None else ~zero & check[cols]
    if bool(test.any()):
        t = cols[test]
        whole = bool(test.all())
        xt = (x if every else x[:, cols]) if whole else x[:, t]
        bt = bb if whole else bb[:, test]
        r = bt - matvec(xt, t)
        ref = rule(bnorm[test], r)
        rnorm = colnorm(r)
        ok = rnorm <= tol * ref
        relres[t] = rnorm / torch.where(ref > 0, ref, 1.0)
        kept[test] = ok
    todo = ~kept
    solved_all = every and bool(todo.all())
    if not solved_all and x0 is not None:
        x = x.clone()
    if bool(zero.any()):
        x[:, cols[zero]] = 0.0
    if bool(todo.any()):
        c = cols[todo]
        z = precond(bb[:, todo] if not bool(todo.all()) else bb, c).to(b.dtype)
        # per-column sums: a NaN or inf entry makes its column's sum non-finite (as would an
        # overflowing one), one pass over z without a boolean block
        if not bool(torch.isfinite(z.sum(0)).all()):
            raise FloatingPointError("cg.direct: the factor solve produced a non-finite value")
        if solved_all:      # the factor's own tensor (any layout), unless it is b's storage
            x = z.clone() if z.untyped_storage().data_ptr() == b.untyped_storage().data_ptr() else z
        else:
            x[:, c] = z
        iters[c] = 1
        relres[c] = float("nan")
    return CGResult(x, iters, converged, relres)
