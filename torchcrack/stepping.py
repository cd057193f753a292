"""The time loop of SPEC §4, batched: every layer has its own C, dt and state.

One pass of the loop makes one trial step for every running layer at once:
  1. C <- C + dt (cut to hit the next snapshot / C_end exactly; dt = 0 in a cascade);
  2. U <- argmin E~ by one batched CG over all running layers; u relaxes towards U;
  3. slip projection of W at every site; w relaxes towards W;
  4. e1 from u at the new C; candidates e1 >= 1/2.
A layer accepts its trial when it has at most one candidate, or when its dt cannot
shrink further (dt_min, or a tau = 0 cascade at fixed C) in which case only the
strongest candidate is removed. Otherwise it rejects and retries with dt/2. After an
accepted step dt grows by ``dt_growth`` up to the cap (dt_max, and tau for euler).
With tau = 0 a removal starts a cascade: the layer is re-solved at the same C until no
candidate is left. Layers never interact: each CG column stops on its own, and every
other operation is elementwise per layer.
"""
from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np
import torch

from . import breaking, cg, energy, precond, relaxation, slip
from .stiffness import Stiffness
from .lattice import Lattice
from .operator import StrainOperator, build
from .state import Layers, State
from .warnings import TorchcrackWarning

SERIES_COLUMNS = ("member", "step", "C", "dt", "energy", "n_broken", "n_slip", "cg_iters", "rejected")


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
        integrator: ``"euler"`` (paper) or ``"exact"``, see :mod:`torchcrack.relaxation`.
        dtype: ``"float64"`` or ``"float32"``.
        preconditioner: ``"factor"`` or ``"jacobi"``, see :mod:`torchcrack.precond`.
        refactor_iters: with ``"factor"``, a layer whose solve took more CG iterations
            than this gets a fresh factor of its current K.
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
    refactor_iters: int = 20
    snapshots: tuple[float, ...] = ()

    @property
    def torch_dtype(self) -> torch.dtype:
        return {"float64": torch.float64, "float32": torch.float32}[self.dtype]

    def targets(self) -> list[float]:
        """Sorted C values the stepper must hit: the snapshots and C_end."""
        return sorted(set(float(s) for s in self.snapshots) | {float(self.C_end)})


class Recorder(Protocol):
    """Receives the outputs of :func:`simulate` as they are produced."""

    def rows(self, table: dict[str, np.ndarray]) -> None:
        """One row per layer that accepted a step; columns SERIES_COLUMNS."""

    def snapshot(self, member: int, data: dict[str, np.ndarray]) -> None:
        """Snapshot of one layer: C, broken (M,), e1 (M,), slipping (N,), u (N,2), w (N,2)."""


@dataclass
class MemoryRecorder:
    """Keeps series rows and snapshots in memory (the default of :func:`simulate`)."""

    chunks: list = field(default_factory=list)
    snaps: dict = field(default_factory=dict)

    def rows(self, table):
        self.chunks.append(table)

    def snapshot(self, member, data):
        self.snaps.setdefault(member, []).append(data)

    def series(self) -> dict[str, np.ndarray]:
        """Rows sorted by (member, step)."""
        if not self.chunks:
            return {k: np.zeros(0) for k in SERIES_COLUMNS}
        cat = {k: np.concatenate([c[k] for c in self.chunks]) for k in SERIES_COLUMNS}
        order = np.lexsort((cat["step"], cat["member"]))
        return {k: v[order] for k, v in cat.items()}

    def snapshots(self) -> dict[int, dict[str, np.ndarray]]:
        """Per member, every snapshot field stacked along a leading (S,) axis."""
        return {m: {k: np.stack([s[k] for s in lst]) for k in lst[0]} for m, lst in self.snaps.items()}


@dataclass(frozen=True)
class Result:
    """Outcome of :func:`simulate`.

    Attributes:
        state: final :class:`State`.
        status: per layer ``"complete"`` or ``"failed: <reason>"``.
        series: per accepted step (see SERIES_COLUMNS), or None when a custom recorder was given.
        snapshots: per member, stacked snapshot fields, or None with a custom recorder.
        wall_seconds: time spent in the loop.
        solves: CG column-solves performed (accepted and rejected trials).
    """

    state: State
    status: list[str]
    series: dict | None
    snapshots: dict | None
    wall_seconds: float
    solves: int

    @property
    def first_break_C(self) -> np.ndarray:
        return self.state.first_break.cpu().numpy()

    @property
    def n_broken(self) -> np.ndarray:
        return self.state.n_broken.cpu().numpy()


def _columns(x: torch.Tensor) -> torch.Tensor:
    """(B, N, 2) -> (2N, B) contiguous."""
    return x.reshape(x.shape[0], -1).T.contiguous()


def _sites(X: torch.Tensor) -> torch.Tensor:
    """(2N, B) -> (B, N, 2)."""
    return X.T.reshape(X.shape[1], -1, 2)


def simulate(lattice: Lattice | StrainOperator, layers: Layers, settings: Settings = Settings(), *,
             state: State | None = None, recorder: Recorder | None = None,
             progress: Callable[[State], None] | None = None) -> Result:
    """Run B layers from their state (default: undeformed at C = 0) to C_end.

    Args:
        lattice: the shared lattice, or its operator already built in the run's dtype.
        layers: per-layer parameters, (B,) each.
        settings: numerical settings.
        state: state to continue from (e.g. a checkpoint); must match the lattice and B.
        recorder: receives series rows and snapshots; a :class:`MemoryRecorder` if None.
        progress: called with the state after every pass of the loop.
    Returns:
        :class:`Result`. A layer whose CG fails to converge stops with status
        ``"failed: ..."``; the others run on unaffected.
    """
    dtype = settings.torch_dtype
    op = lattice if isinstance(lattice, StrainOperator) else build(lattice, dtype)
    layers = Layers.of(layers.mu, layers.tau, layers.Cs, dtype=dtype)
    B, N, M = layers.batch, op.n_unknowns // 2, op.n_triangles
    targets_list = settings.targets()
    snap_set = {float(s) for s in settings.snapshots}
    targets = torch.tensor(targets_list + [math.inf], dtype=dtype)
    cap = relaxation.dt_cap(settings.dt_max, layers.tau, settings.integrator)
    if settings.integrator == "euler" and bool((cap < settings.dt_max).any()):
        warnings.warn(f"euler integrator: dt capped at tau for layers with tau < dt_max = "
                      f"{settings.dt_max:g} (explicit relaxation is unstable for dt > 2 tau); "
                      "use run.integrator = 'exact' to step further", TorchcrackWarning, stacklevel=2)
    dt_min = torch.minimum(torch.full_like(cap, settings.dt_min), cap)
    st = state if state is not None else State.initial(B, N, M, float(settings.dt_max), dtype)
    st = st.set(dt=torch.minimum(st.dt, cap))
    mem = MemoryRecorder() if recorder is None else None
    rec = recorder if recorder is not None else mem
    any_slip = bool(torch.isfinite(layers.Cs).any())
    if settings.preconditioner not in precond.PRECONDITIONERS:
        raise ValueError(f"run.preconditioner must be one of {precond.PRECONDITIONERS}, "
                         f"got {settings.preconditioner!r}")
    factor = precond.FactorPreconditioner(op, layers.mu) if settings.preconditioner == "factor" else None
    stiff = Stiffness(op, layers.mu)
    failures: dict[int, str] = {}
    solves = 0
    t0 = time.perf_counter()

    while True:
        target = targets[st.next_target]
        running = ~st.failed & torch.isfinite(target)
        if not running.any():
            break
        # 1. trial C, cut to hit the next target exactly
        C_try = torch.where(st.C + st.dt >= target, target, st.C + st.dt)
        C_try = torch.where(st.cascade | ~running, st.C, C_try)
        dt_try = C_try - st.C
        # 2. equilibrium U for the trial C and current W
        wts = op.weights(layers.mu, st.alive.T)
        W_cols = _columns(st.W)
        rhs = op.rhs(C_try, W_cols, wts)
        x0 = _columns(st.U + dt_try[:, None, None] * st.dUdC)
        matvec = stiff.bind(st.alive)
        sol = cg.solve(matvec, rhs, x0, precond=factor or 1.0 / op.diagonal(wts), tol=settings.cg_tol,
                       max_iter=settings.cg_max_iter, active=running)
        solves += int(running.sum())
        failed_now = running & ~sol.converged
        U_new = _sites(sol.x)
        phi = relaxation.factor(dt_try, layers.tau, settings.integrator)
        u_new = relaxation.relax(st.u, U_new, phi)
        # 3. slip
        if any_slip:
            W_new, slipping = slip.project(U_new, st.W, layers.Cs, op.site_area)
            w_new = relaxation.relax(st.w, W_new, phi)
        else:
            W_new, w_new = st.W, st.w
            slipping = torch.zeros(B, N, dtype=torch.bool)
        # 4. breaking
        e1 = energy.e1(op.strain(_columns(u_new)), C_try, layers.mu)
        cand = breaking.candidates(e1, st.alive)
        n_cand = cand.sum(-1)
        can_shrink = ~st.cascade & (dt_try > dt_min)
        ok = running & ~failed_now
        reject = ok & (n_cand > 1) & can_shrink
        accept = ok & ~reject
        victim = breaking.strongest(e1, cand)
        remove = accept & (victim >= 0)
        alive_new = st.alive.clone()
        rows = torch.nonzero(remove).flatten()
        alive_new[rows, victim[rows]] = False
        reached = accept & (C_try == target)
        cascade_new = remove & (layers.tau == 0)
        grow = torch.minimum(st.dt * settings.dt_growth, cap)
        dUdC = torch.where((dt_try > 0)[:, None, None],
                           (U_new - st.U) / torch.where(dt_try > 0, dt_try, 1.0)[:, None, None], st.dUdC)
        new = State(
            C=C_try, u=u_new, w=w_new, U=U_new, W=W_new, dUdC=dUdC, alive=alive_new,
            dt=torch.where(st.cascade, st.dt, grow), cascade=cascade_new,
            next_target=st.next_target + (reached & ~cascade_new).long(),
            steps=st.steps + 1, rejected=torch.zeros_like(st.rejected),
            first_break=torch.where(remove & torch.isnan(st.first_break), C_try, st.first_break),
            failed=st.failed)
        energy_now = energy.total(op, e1, alive_new, u_new, w_new)
        rejected_before = st.rejected
        st = st.select(accept, new)
        st = st.set(dt=torch.where(reject, torch.maximum(dt_try / 2, dt_min), st.dt),
                    rejected=torch.where(reject, st.rejected + 1, st.rejected),
                    failed=st.failed | failed_now)
        for b in torch.nonzero(failed_now).flatten().tolist():
            failures[b] = (f"CG did not converge in {settings.cg_max_iter} iterations at "
                           f"C = {float(C_try[b]):.6g} (relative residual {float(sol.relres[b]):.3g})")
        if accept.any():
            idx = torch.nonzero(accept).flatten()
            rec.rows({
                "member": idx.numpy(), "step": st.steps[idx].numpy(), "C": C_try[idx].numpy(),
                "dt": dt_try[idx].numpy(), "energy": energy_now[idx].numpy(),
                "n_broken": st.n_broken[idx].numpy(), "n_slip": slipping[idx].sum(-1).numpy(),
                "cg_iters": sol.iterations[idx].numpy(), "rejected": rejected_before[idx].numpy()})
            snap = reached & ~cascade_new
            for b in torch.nonzero(snap).flatten().tolist():
                if float(C_try[b]) in snap_set:
                    rec.snapshot(b, {"C": np.float64(C_try[b]), "broken": (~alive_new[b]).numpy(),
                                     "e1": e1[b].numpy(), "slipping": slipping[b].numpy(),
                                     "u": u_new[b].numpy(), "w": w_new[b].numpy()})
        if factor is not None:
            stale = accept & (sol.iterations > settings.refactor_iters)
            if stale.any():
                factor.refresh(torch.nonzero(stale).flatten(), st.alive)
        if progress is not None:
            progress(st)

    status = ["failed: " + failures[b] if b in failures else "complete" for b in range(B)]
    return Result(state=st, status=status, series=mem.series() if mem else None,
                  snapshots=mem.snapshots() if mem else None,
                  wall_seconds=time.perf_counter() - t0, solves=solves)
