"""What a run is asked to do and what it chose: the numerical settings, the algorithms they name, why a layer failed.

:class:`Settings` is the ``[run]`` table's numerical part (the config's edge checks it with the
rules below, :data:`SETTINGS_RULES`); :meth:`Settings.choices` looks up the algorithms it names
once (:class:`Choices`); :class:`Tuning` holds the loop's internal limits, which only tests and
benchmarks change; :class:`Failure` is why a layer stopped.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch

from . import ahead
from ..linalg import cg, precond, solvers
from ..model import relaxation
from ..base import rules
from .locate import LOCATE

EULER_EXACT_BELOW = 0.01  # euler layers with tau < this x dt_max relax with the exact factor (see auto_exact)
FLOAT32_TOL_FLOOR = 1e-5   # ~100 float32 epsilons: the smallest relative residual float32 CG reliably reaches


@dataclass(frozen=True)
class Settings:
    """Numerical settings of a run (the ``[run]`` table, less its output keys).

    Attributes:
        C_end: final shrinking rate, > 0.
        dt_max: largest step in C, > 0 (paper: 1e-4 ... 1e-3).
        dt_min: smallest step the bisection goes down to, (0, dt_max].
        dt_growth: factor dt grows by after an accepted step, >= 1.
        cg_tol: relative residual tolerance of each solve (paper 1e-6).
        cg_max_iter: CG iteration cap; a layer that hits it fails.
        integrator: ``"euler"`` (paper) or ``"exact"``, see :mod:`torchcrack.model.relaxation`.
        dtype: ``"float64"`` or ``"float32"``.
        preconditioner: ``"factor"`` or ``"jacobi"``, see :mod:`torchcrack.linalg.precond`.
        solver: sparse direct backend of ``"factor"``: ``"auto"`` (the best installed),
            ``"cholmod"``, ``"cholespy"`` or ``"superlu"``, see :mod:`torchcrack.linalg.solvers`.
        refactor_iters: with ``"factor"`` and CG, a layer whose solve took more CG iterations
            than this gets a fresh factor of its current K (a safeguard: the factor with
            its low-rank update is exact, one iteration per solve).
        cg_rule: CG stopping rule, ``"rhs"`` (|r| <= cg_tol |b|, the paper's tolerance) or
            ``"initial"`` (|r| <= cg_tol |r0|, stricter after a good initial guess).
        solve: how U is solved for: ``"direct"`` (x = K^-1 b from the factor, where the
            extrapolated guess does not already meet cg_tol by cg_rule; :func:`torchcrack.linalg.cg.direct`),
            ``"cg"`` (CG preconditioned by the factor or Jacobi) or ``"auto"`` (direct with
            the factor preconditioner, CG with Jacobi).
        locate: how a trial with several candidates is retried: ``"bisection"`` (dt/2) or
            ``"interpolation"`` (dt cut between the first two linearly interpolated
            crossing times of e1; falls back to halving when that does not single one out).
        slip_iters: extra (solve U, project W) rounds per step, making U and W consistent
            at the end of the step (0: the paper's single pass).
        snapshots: C values (0, C_end] at which snapshots are taken, hit exactly.
    """

    C_end: float = 10.0
    dt_max: float = 1e-3
    dt_min: float = 1e-6
    dt_growth: float = 2.0
    cg_tol: float = 1e-6
    cg_max_iter: int = 5000
    integrator: str = "euler"
    dtype: str = "float64"
    preconditioner: str = "factor"
    solver: str = "auto"
    refactor_iters: int = 20
    cg_rule: str = "rhs"
    locate: str = "interpolation"
    slip_iters: int = 0
    snapshots: tuple[float, ...] = ()
    solve: str = "auto"

    @property
    def torch_dtype(self) -> torch.dtype:
        return {"float64": torch.float64, "float32": torch.float32}[self.dtype]

    def check(self) -> None:
        """Raise ValueError naming the first setting out of range (the rules of :mod:`torchcrack.base.rules`)."""
        rules.check_all(SETTINGS_RULES, self)

    def choices(self) -> "Choices":
        """Check the settings and look up the algorithms they name, once."""
        self.check()
        direct = self.linear == "direct"
        return Choices(integrator=relaxation.get(self.integrator),
                       preconditioner=precond.PRECONDITIONERS[self.preconditioner],
                       cg_rule=cg.RULES[self.cg_rule], locate=LOCATE[self.locate],
                       linear=LINEAR[self.linear], direct=direct, guess_decides=direct and self.cg_rule == "rhs")

    @property
    def factored(self) -> bool:
        """Whether the run factors K (``preconditioner = "factor"``; else Jacobi)."""
        return self.preconditioner == "factor"

    @property
    def linear(self) -> str:
        """The solve method in use, ``"direct"`` or ``"cg"`` (``solve`` with ``"auto"`` resolved)."""
        if self.solve != "auto":
            return self.solve
        return "direct" if self.factored else "cg"

    def targets(self) -> list[float]:
        """Sorted C values the stepper must hit: the snapshots and C_end."""
        return sorted(set(float(s) for s in self.snapshots) | {float(self.C_end)})


@dataclass(frozen=True)
class Choices:
    """The algorithms a :class:`Settings` names, looked up once (:meth:`Settings.choices`)."""

    integrator: relaxation.Integrator
    preconditioner: type
    cg_rule: Callable
    locate: Callable
    linear: Callable
    direct: bool         # U = K^-1 b from the factor (cg.direct), else CG iterations (cg.solve)
    guess_decides: bool  # a direct solve under the "rhs" rule: a calm step's guess test alone decides it,
                         # so calm steps may run ahead (torchcrack.loop.ahead)


@dataclass(frozen=True)
class Failure:
    """Why a layer stopped: a stable ``code``, the ``message`` and a ``hint`` of what to try.

    ``str(failure)`` is the layer's status string, ``"failed: <message>"`` (members.csv).
    """

    code: str
    message: str
    hint: str

    def __str__(self) -> str:
        return f"failed: {self.message}"


class Status(str):
    """A layer's status, typed: ``"complete"``, ``"incomplete"`` or ``"failed: <message>"`` (and in
    members.csv ``"pending"``: not run yet).

    It is the string members.csv and the checkpoints hold (``str(status)`` gives a plain one), with
    its kind and, for a failed layer, its :class:`Failure` (None when only the text is known, as
    for a status read back from a file: :meth:`parse`)."""

    COMPLETE, INCOMPLETE, FAILED, PENDING = "complete", "incomplete", "failed", "pending"
    kind: str
    failure: "Failure | None"

    def __new__(cls, kind: str, failure: "Failure | None" = None, text: str | None = None):
        if kind not in (cls.COMPLETE, cls.INCOMPLETE, cls.FAILED, cls.PENDING):
            raise ValueError(f"unknown layer status {kind!r}")
        self = super().__new__(cls, text if text is not None else str(failure) if failure is not None else kind)
        self.kind, self.failure = kind, failure
        return self

    @classmethod
    def parse(cls, text: str) -> "Status":
        """The status a file holds (``"failed: ..."`` keeps its text, without a Failure)."""
        if text.startswith(cls.FAILED):
            return cls(cls.FAILED, text=text)
        return cls(text)

    @property
    def failed(self) -> bool:
        return self.kind == self.FAILED

    @property
    def complete(self) -> bool:
        return self.kind == self.COMPLETE

    def __reduce__(self):           # pickled (pool workers, checkpoints) as the plain string it reads as
        return (str, (str(self),))


def failure(settings: Settings, C: float, finite: bool, relres: float) -> Failure:
    """Why a layer failed at trial C: its state went non-finite, or its CG did not converge."""
    if not finite:
        return Failure("non_finite", f"the state is not finite at C = {C:.6g} (NaN or inf in u or w)",
                       "a damaged checkpoint or an overflow: rerun the layer from its start")
    return Failure("cg_not_converged", f"CG did not converge in {settings.cg_max_iter} iterations at "
                   f"C = {C:.6g} (relative residual {relres:.3g})",
                   "raise run.cg_max_iter, or use run.preconditioner = 'factor' (one iteration per solve)")


def auto_exact(settings: Settings, tau: torch.Tensor) -> torch.Tensor:
    """(B,) bool: layers that relax with the exact factor although the integrator caps dt at tau (euler).

    Euler is capped at dt <= tau; for tau < EULER_EXACT_BELOW x dt_max that cap makes steps
    tiny (tau = 1e-6: a million steps per unit of C), while the relaxation is then
    quasi-static to within e^-(dt/tau): at dt = tau Euler's phi is 1 (u = U) and so is the
    exact phi = 1 - e^-(dt/tau) at any dt >> tau. Those layers take the exact factor and
    the uncapped dt; per layer, from its own tau (a layer does not see its batch mates)."""
    if not relaxation.get(settings.integrator).caps_at_tau:
        return torch.zeros_like(tau, dtype=torch.bool)
    return (tau > 0) & (tau < EULER_EXACT_BELOW * settings.dt_max)


def run_notes(settings: Settings, tau: list[float]) -> dict:
    """Manifest entries on what the run chose by itself: the solver backend, the solve method, automatic integrators."""
    exact = auto_exact(settings, torch.tensor(tau, dtype=torch.float64))
    notes = [] if not bool(exact.any()) else [
        f"{settings.integrator} integrator: {int(exact.sum())} layer(s) with tau < {EULER_EXACT_BELOW:g} dt_max "
        "relax with the exact factor at the uncapped dt (quasi-static to within e^-(dt/tau))"]
    return dict(solver=solvers.resolve(settings.solver) if settings.factored else "jacobi",
                solve=settings.linear, notes=notes)


@dataclass(frozen=True)
class Tuning:
    """The time loop's internal limits: they change how fast a run goes. The ``ahead_*`` limits never
    change its result (a step taken ahead is the loop's step, bit for bit: ``tests/test_ahead.py``);
    ``guess_every`` decides which trials test their extrapolated guess, and a guess that passes is
    kept as that step's U (its residual at most ``cg_tol`` times the right-hand side's), so it changes
    a step's U within the solve's tolerance, and a run's details with it (the step a triangle breaks at).

    Only tests and benchmarks set them (``simulate(..., tuning=Tuning(ahead_steps=0))``).

    Attributes:
        guess_every: with ``solve = "direct"``, a layer whose extrapolated guess failed its test
            tests it again after this many steps (between, it solves at once).
        ahead_steps: the most calm steps one call of :func:`torchcrack.loop.ahead.run_ahead` takes
            (0: the loop never runs ahead, and takes every step itself).
        ahead_slip_width: a layer's max(M, 2N) above which its slipping steps stay the loop's.
        ahead_max_width: layers x max(M, 2N) of a pass above which nobody runs ahead.
    """

    guess_every: int = 16
    ahead_steps: int = ahead.H_MAX
    ahead_slip_width: int = ahead.SLIP_WIDTH
    ahead_max_width: int = ahead.MAX_WIDTH


# name -> the linear solve of a trial (the run.solve setting; "auto" resolved by Settings.linear)
LINEAR = {"direct": cg.direct, "cg": cg.solve}
SOLVE_RULE = rules.one_of("solve", ("auto", *LINEAR))
DIRECT_RULE = rules.Rule("solve", lambda v, s: v != "direct" or s.preconditioner == "factor",
                         '"direct" only with preconditioner = "factor" (Jacobi is no inverse to solve with)')

# the [run] settings' rules, in the order Settings.check applies them
SETTINGS_RULES = (rules.C_END, rules.DT_MAX, rules.DT_MIN, rules.DT_GROWTH, rules.CG_TOL, rules.CG_MAX_ITER,
                  rules.REFACTOR_ITERS, rules.SLIP_ITERS, rules.SNAPSHOTS, relaxation.RULE, rules.DTYPE,
                  precond.RULE, cg.RULE, rules.one_of("locate", LOCATE), solvers.RULE, solvers.INSTALLED_RULE,
                  SOLVE_RULE, DIRECT_RULE)
