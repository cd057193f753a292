"""The time loop of SPEC §4, batched: every layer has its own C, dt and state.

One pass of the loop makes one trial step for every running layer at once:
  1. C <- C + dt (cut to hit the next snapshot / C_end exactly; dt = 0 in a cascade);
  2. U <- argmin E~ by one batched CG over all running layers; u relaxes towards U;
  3. slip projection of W at every site; w relaxes towards W;
  4. e1 from u at the new C; candidates e1 >= 1/2.
A layer accepts its trial when it has at most one candidate, or when its dt cannot
shrink further (dt_min, or a tau = 0 cascade at fixed C) in which case only the
strongest candidate is removed. Otherwise it rejects and retries with a smaller dt
(halved, or cut at the interpolated crossing times: ``locate``). After an
accepted step dt grows by ``dt_growth`` up to the cap (dt_max, and tau for euler).
With tau = 0 a removal starts a cascade: the layer is re-solved at the same C until no
candidate is left. Layers never interact: each CG column stops on its own, and every
other operation is elementwise per layer.

After a layer's calm step (direct solve, its extrapolated guess kept, no candidate; with
slip_iters > 0 or on a lattice wider than ``Tuning.ahead_slip_width`` also nothing slipping) the same
pass takes its next steps up to h at a time, with the same arithmetic (:mod:`torchcrack.loop.ahead`),
so a pass may advance a layer by many steps.
"""
from __future__ import annotations

import dataclasses
import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import torch

from . import ahead, trial
from ..model import breaking, energy, masks, relaxation, slip
from ..model.lattice import Lattice
from ..model.operator import KAPPA, StrainOperator, build, columns, site_columns, sites
from .recorder import SERIES_COLUMNS, MemoryRecorder, Recorder, record_removals  # noqa: F401 (re-exported)
from .settings import (EULER_EXACT_BELOW, FLOAT32_TOL_FLOOR, SETTINGS_RULES, Choices, Failure,  # noqa: F401
                       Settings, Status, Tuning, auto_exact, failure, run_notes)               # (re-exported)
from ..model.state import Layers, State
from ..model.stiffness import Stiffness
from ..base.warnings import TorchcrackWarning


@dataclass(frozen=True)
class Result:
    """Outcome of :func:`simulate`.

    Attributes:
        state: final :class:`State`.
        status: per layer its :class:`~torchcrack.loop.settings.Status`: a string, ``"complete"``,
            ``"incomplete"`` or ``"failed: <reason>"`` (``str`` of its :class:`Failure`), typed.
        series: per accepted step (see SERIES_COLUMNS), or None when a custom recorder was given.
        snapshots: per member, stacked snapshot fields, or None with a custom recorder.
        wall_seconds: time spent in the loop.
        solves: CG column-solves performed (accepted and rejected trials).
        failures: per failed layer (by index) its :class:`Failure`.
        handoff: when the call ended by ``stop``, what a call that continues it may reuse
            (pass it as ``simulate(..., state=result.state, handoff=result.handoff)``); else None.
    """

    state: State
    status: list[Status]
    series: dict | None
    snapshots: dict | None
    wall_seconds: float
    solves: int
    failures: dict = field(default_factory=dict)
    handoff: "Handoff | None" = None

    @property
    def first_break_C(self) -> np.ndarray:
        return self.state.first_break.cpu().numpy()

    @property
    def n_broken(self) -> np.ndarray:
        return self.state.n_broken.cpu().numpy()


def simulate(lattice: Lattice | StrainOperator, layers: Layers, settings: Settings = Settings(), *,
             state: State | None = None, recorder: Recorder | None = None,
             progress: Callable[[State], None] | None = None,
             stop: Callable[[State], bool] | None = None, handoff: "Handoff | None" = None,
             tuning: Tuning = Tuning()) -> Result:
    """Run B layers from their state (default: undeformed at C = 0) to C_end.

    Args:
        lattice: the shared lattice, or its operator already built in the run's dtype.
        layers: per-layer parameters, (B,) each.
        settings: numerical settings.
        state: state to continue from (e.g. a checkpoint or the ``state`` of an earlier
            Result, with a larger C_end); must match the lattice and B.
        recorder: receives series rows and snapshots; a :class:`MemoryRecorder` if None.
        progress: called with the state after every pass of the loop (a pass takes one trial of
            every running layer, and up to ``tuning.ahead_steps`` steps of a layer that runs ahead in a
            calm stretch, so the layers of a batch do not keep pace in C).
        stop: called with the state before every pass; True ends the call there (layers
            not finished then have status ``"incomplete"``). Continuing from the returned
            state with the same settings gives the run that never stopped, bit for bit:
            the state carries the removal order (``broke_step``) and the factors' last
            refactor (``factor_base``), replayed on entry (a checkpoint).
        handoff: the ``handoff`` of the Result whose ``state`` this call continues: its
            relaxation (factors, shrink load) is taken over instead of replayed from the
            state's removal history (the same arithmetic, without refactoring every layer).
            Ignored unless it matches this call's operator, layers, settings and state.
        tuning: the loop's internal limits (:class:`~torchcrack.loop.settings.Tuning`); they change
            the run's speed, and ``guess_every`` its details within the solve's tolerance.
    Returns:
        :class:`Result`. A layer whose CG fails to converge stops with status
        ``"failed: ..."`` (``"failed: (before this call)"`` for a state that had failed
        already); the others run on unaffected.
    """
    run = _Run(lattice, layers, settings, state, handoff, tuning)
    st, relax, choice, layers = run.state, run.relax, run.choice, run.layers
    mem = MemoryRecorder() if recorder is None else None
    rec = recorder if recorder is not None else mem
    stopped, failures, solves = False, {}, 0
    t0 = time.perf_counter()

    while True:
        target, target_index = run.targets[st.next_target], st.next_target
        running = ~st.failed & torch.isfinite(target)
        if not running.any():
            break
        if stop is not None and stop(st):
            stopped = True
            break
        # 1. trial C, cut to hit the next target exactly (a cascade stays at its C)
        C_try = torch.where(st.C + st.dt >= target, target, st.C + st.dt)
        C_try = torch.where(st.cascade | ~running, st.C, C_try)
        dt_try = C_try - st.C
        # 2.-3. equilibrium, relaxation and slip
        tr = relax.trial(st, C_try, dt_try, running)
        solves += tr.solves
        # a state gone non-finite (a damaged checkpoint, an overflow) fails its layer, never runs on
        finite = masks.finite_rows(tr.u) & masks.finite_rows(tr.w)
        failed_now = running & ~(tr.converged & finite)
        # 4. breaking: at most one candidate, or dt at its floor (then the strongest is removed)
        e1 = energy.e1(run.op.strain(columns(tr.u)), C_try, layers.mu)
        cand = breaking.candidates(e1, st.alive)
        n_cand = cand.sum(-1)
        ok = running & ~failed_now
        # at the floor when the intended step is dt_min: the realized C_try - C can round to
        # just above dt_min (C = 2.51, dt 1e-6: 1.00000000014e-6), which must not reject forever
        at_floor = (st.dt <= run.dt_min) | (dt_try <= run.dt_min)
        reject = ok & (n_cand > 1) & ~st.cascade & ~at_floor
        accept = ok & ~reject
        victim = breaking.strongest(e1, cand)
        remove = accept & (victim >= 0)
        reached = accept & (C_try == target)
        new = run.accepted(st, tr, e1, C_try, dt_try, remove, victim, reached, rec)
        rejected_before = st.rejected
        any_reject = bool(reject.any())
        retry = choice.locate(st.e1, e1, cand, dt_try, run.dt_min) if any_reject else None
        all_accept = bool(accept.all())
        st = st.select(accept, new)      # the new state itself where every layer accepts (the common case)
        if any_reject:
            st = st.set(dt=torch.where(reject, retry, st.dt),
                        rejected=torch.where(reject, st.rejected + 1, st.rejected))
        if bool(failed_now.any()):
            st = st.set(failed=st.failed | failed_now)
            for b in torch.nonzero(failed_now).flatten().tolist():
                failures[b] = failure(run.settings, float(C_try[b]), bool(finite[b]), float(tr.relres[b]))
        if all_accept or accept.any():
            run.record(rec, st, new, tr, accept, all_accept, C_try, dt_try, rejected_before, reached, target_index)
        relax.update(accept, tr.iterations, remove, victim, st.alive)
        st = run.track_refactors(st)
        st, taken = run.ahead(st, tr, accept, n_cand, rec)
        solves += taken
        if progress is not None:
            progress(st)
    return run.result(st, stopped, failures, solves, time.perf_counter() - t0, mem)


class _Run:
    """What one :func:`simulate` call sets up once, and the parts of its pass that are bookkeeping:
    the accepted state, the recorder's rows and snapshots, the factors' refactors, the calm steps ahead."""

    def __init__(self, lattice, layers: Layers, settings: Settings, state: State | None,
                 handoff: "Handoff | None", tuning: Tuning):
        self.lattice, self.asked, self.tuning = lattice, settings, tuning
        self.choice = choice = settings.choices()
        dtype = settings.torch_dtype
        if handoff is not None and handoff.lattice is lattice and handoff.settings == settings:
            op = handoff.op           # the operator its relaxation was made for (checked in _continued)
        else:
            op = lattice if isinstance(lattice, StrainOperator) else build(lattice, dtype)
        self.op = op
        self.layers = layers = Layers.of(layers.mu, layers.tau, layers.Cs, dtype=dtype)
        B, N, M = layers.batch, op.n_unknowns // 2, op.n_triangles
        snap_set = {float(s) for s in settings.snapshots}
        self.target_C = target_C = settings.targets() + [math.inf]           # float64, as requested
        self.targets = targets = torch.tensor(target_C, dtype=dtype)
        # which targets are snapshots, by index: in float32 C_try is the rounded target
        self.is_snap = torch.tensor([c in snap_set for c in target_C])
        exact = auto_exact(settings, layers.tau)
        self.cap = cap = torch.where(exact, relaxation.dt_cap(settings.dt_max, layers.tau, relaxation.EXACT),
                                     relaxation.dt_cap(settings.dt_max, layers.tau, choice.integrator))
        if bool(exact.any()):
            warnings.warn(f"{settings.integrator} integrator: tau < {EULER_EXACT_BELOW:g} dt_max for "
                          f"{int(exact.sum())} layer(s); they relax with the exact factor at the uncapped dt (dt "
                          f"capped at tau would take over {1 / EULER_EXACT_BELOW:.0f}x the steps)",
                          TorchcrackWarning, stacklevel=3)
        if choice.integrator.caps_at_tau and bool((cap < settings.dt_max).any()):
            warnings.warn(f"euler integrator: dt capped at tau for layers with tau < dt_max = "
                          f"{settings.dt_max:g} (explicit relaxation is unstable for dt > 2 tau); "
                          "use run.integrator = 'exact' to step further", TorchcrackWarning, stacklevel=3)
        if dtype == torch.float32 and settings.cg_tol < FLOAT32_TOL_FLOOR:
            warnings.warn(f"cg_tol = {settings.cg_tol:g} is below what float32 residuals can reach; "
                          f"using {FLOAT32_TOL_FLOOR:g} (use dtype = 'float64' for tighter solves)",
                          TorchcrackWarning, stacklevel=3)
            settings = dataclasses.replace(settings, cg_tol=FLOAT32_TOL_FLOOR)
        self.settings = settings
        self.dt_min = torch.minimum(torch.full_like(cap, settings.dt_min), cap)
        st = state if state is not None else State.initial(B, N, M, float(settings.dt_max), dtype)
        if st.C.shape != (B,) or st.u.shape[1] != N or st.alive.shape[1] != M:
            raise ValueError(f"state has batch {tuple(st.C.shape)}, {st.u.shape[1]} sites, {st.alive.shape[1]} "
                             f"triangles; the run has {B} layers, {N} sites, {M} triangles")
        # targets already passed by a given state (a run continued with new settings): C has
        # reached them, except the one a cascade is still working at
        done = (targets[None, :-1] < st.C[:, None]) | ((targets[None, :-1] == st.C[:, None]) & ~st.cascade[:, None])
        self.state = st.set(dt=torch.minimum(st.dt, cap), next_target=done.sum(-1))
        relax = _continued(handoff, op, layers, settings, state)
        if relax is None:
            relax = _Relaxation(op, layers, settings, st.alive, choice, exact, broke_step=st.broke_step,
                                factor_base=st.factor_base)
        self.relax = relax
        self.arange_B = torch.arange(B)
        self.refreshes_seen = -1             # relax.precond.refreshes when factor_base was last compared
        # calm steps several at a time (torchcrack.loop.ahead: the same arithmetic), after a direct solve's calm step
        self.width = width = max(M, 2 * N)
        runs_ahead = tuning.ahead_steps > 0 and choice.guess_decides and width <= tuning.ahead_max_width
        self.horizon = ahead.Horizon.start(B * width, tuning.ahead_steps, tuning.ahead_max_width) \
            if runs_ahead else None

    def accepted(self, st: State, tr: "_Trial", e1, C_try, dt_try, remove, victim, reached, rec) -> State:
        """The state of every layer as if it accepted its trial (removing ``victim`` where ``remove``);
        the removals go to the recorder."""
        alive_new, broke_step = st.alive, st.broke_step
        if bool(remove.any()):           # states are never changed in place: copy only what changes
            alive_new = st.alive.clone()
            rows = torch.nonzero(remove).flatten()
            alive_new[rows, victim[rows]] = False
            broke_step = broke_step.clone()
            broke_step[rows, victim[rows]] = st.steps[rows] + 1      # the removal order, for a replay
            record_removals(rec, rows, victim, C_try)
        cascade_new = remove & (self.layers.tau == 0)
        # the slope of U feeds the next initial guess; a step that follows a removal
        # carries the jump of U from that removal, which is no rate
        slope_ok = (dt_try > 0) & ~st.broke
        if not bool(slope_ok.any()):      # no layer has a rate (B = 1, after a removal): the slope carries over
            dUdC = st.dUdC
        else:
            dUdC = trial.slope(tr.U, st.U, torch.where(slope_ok, dt_try, 1.0)[:, None, None])
            if not bool(slope_ok.all()):
                dUdC = torch.where(slope_ok[:, None, None], dUdC, st.dUdC)
        return State(
            C=C_try, u=tr.u, w=tr.w, U=tr.U, W=tr.W, dUdC=dUdC, e1=e1, alive=alive_new,
            dt=torch.where(st.cascade, st.dt, trial.grow(st.dt, self.settings.dt_growth, self.cap)),
            cascade=cascade_new, broke=remove,
            next_target=st.next_target + (reached & ~cascade_new).long(),
            steps=st.steps + 1, rejected=torch.zeros_like(st.rejected),
            first_break=torch.where(remove & torch.isnan(st.first_break), C_try, st.first_break),
            failed=st.failed, broke_step=broke_step, factor_base=st.factor_base,
            # a removal changes K: the guess extrapolated over it cannot pass
            guess=(tr.kept & ~remove) | (st.steps == 0) | ((st.steps + 1) % self.tuning.guess_every == 0))

    def record(self, rec, st: State, new: State, tr: "_Trial", accept, all_accept: bool, C_try, dt_try,
               rejected_before, reached, target_index) -> None:
        """The series rows of the accepted layers (``st``: after the pass) and the snapshots they reached
        (``reached``: accepted at their target; a cascade there takes its snapshot once it ends)."""
        energy_now = energy.total(self.op, new.e1, new.alive, tr.u, tr.w)
        if all_accept:       # every row: no gathers (the tensors are new this pass, never changed in place)
            idx = self.arange_B
            pick = lambda x: x
        else:
            idx = torch.nonzero(accept).flatten()
            pick = lambda x: x[idx]
        rec.rows(trial.rows(
            member=idx.numpy().copy(), step=pick(st.steps).numpy(), C=pick(C_try).numpy(),
            dt=pick(dt_try).numpy(), energy=pick(energy_now).numpy(),
            n_broken=pick(st.n_broken).numpy(), n_slip=pick(tr.slipping).sum(-1).numpy(),
            cg_iters=pick(tr.iterations).numpy(), rejected=pick(rejected_before).numpy()))
        if not bool(reached.any()):
            return
        for b in torch.nonzero(reached & ~new.cascade & self.is_snap[target_index]).flatten().tolist():
            rec.snapshot(b, {"C": np.float64(self.target_C[int(target_index[b])]), "broken": (~new.alive[b]).numpy(),
                             "e1": new.e1[b].numpy(), "slipping": tr.slipping[b].numpy(),
                             "u": tr.u[b].numpy(), "w": tr.w[b].numpy()})

    def track_refactors(self, st: State) -> State:
        """``factor_base`` kept equal to the factors' last refactors: they fold removals in only in a
        refresh, so it is compared once (a continued relaxation's earlier refreshes) and after each."""
        refreshes = getattr(self.relax.precond, "refreshes", None)
        if refreshes is not None and refreshes != self.refreshes_seen:
            self.refreshes_seen = refreshes
            if not torch.equal(self.relax.precond.folded, st.factor_base):
                st = st.set(factor_base=self.relax.precond.folded.clone())
        return st

    def ahead(self, st: State, tr: "_Trial", accept, n_cand, rec) -> tuple[State, int]:
        """After the pass, the calm layers' next steps taken ahead (:mod:`torchcrack.loop.ahead`):
        the state after them and how many were taken."""
        calm = accept & tr.kept if self.horizon is not None else None
        if calm is None or not bool(calm.any()):
            return st, 0
        # a layer kept its guess: the rest of the test
        calm &= (n_cand == 0) & ~st.failed & torch.isfinite(self.targets[st.next_target])
        if self.relax.any_slip and not ahead.slips_ahead(self.settings.slip_iters, self.width,
                                                         self.tuning.ahead_slip_width):
            calm &= ~tr.slipping.any(-1)
        E = torch.nonzero(calm).flatten()
        h = self.horizon.steps(len(E), self.width) if E.numel() else 0
        if not h:
            return st, 0
        got = ahead.run_ahead(self.relax, st, self.targets[st.next_target], self.cap, self.settings.dt_growth,
                              E, h, self.tuning.ahead_slip_width)
        self.horizon.update(h, got.taken)
        if got.rows is None:
            return st, 0
        rec.rows(got.rows)
        return got.state, int(got.taken.sum())

    def result(self, st: State, stopped: bool, failures: dict, solves: int, wall: float, mem) -> Result:
        # likely continued next (the next segment of a chunk): hand over what a replay would rebuild
        handed = Handoff(lattice=self.lattice, op=self.op, layers=self.layers, settings=self.asked, state=st,
                         relax=self.relax) if stopped else None
        finished = ~torch.isfinite(self.targets[st.next_target])
        status = [Status(Status.FAILED, failures[b]) if b in failures else
                  Status(Status.FAILED, text="failed: (before this call)") if bool(st.failed[b]) else
                  Status(Status.COMPLETE) if bool(finished[b]) else Status(Status.INCOMPLETE)
                  for b in range(len(finished))]
        return Result(state=st, status=status, series=mem.series() if mem else None,
                      snapshots=mem.snapshots() if mem else None, wall_seconds=wall, solves=solves,
                      failures=failures, handoff=handed)


@dataclass(frozen=True)
class Handoff:
    """The relaxation of a call that ended by ``stop``, with the operands it was made for."""

    lattice: Lattice | StrainOperator      # as the call was given it
    op: StrainOperator
    layers: Layers
    settings: Settings
    state: State
    relax: "_Relaxation"


def _same(a: State, b: State) -> bool:
    for f in dataclasses.fields(State):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if x is y:
            continue
        if x.shape != y.shape or x.dtype != y.dtype or not bool(((x == y) | (x != x) & (y != y)).all()):
            return False
    return True


def _continued(handoff: Handoff | None, op, layers: Layers, settings: Settings, state: State | None):
    """The relaxation ``handoff`` carries, if ``state`` continues that very call.

    Reusing it is the same arithmetic as replaying the removal history (what a fresh
    process does from a checkpoint), without refactoring every layer again: at n = 100 the
    replay costs about a second per layer late in a run."""
    if state is None or handoff is None or handoff.op is not op or handoff.settings != settings:
        return None
    old = handoff.layers
    if not all(torch.equal(getattr(old, k), getattr(layers, k)) for k in ("mu", "tau", "Cs")):
        return None
    if not _same(handoff.state, state):
        return None
    return handoff.relax


@dataclass(frozen=True)
class _Trial:
    U: torch.Tensor
    u: torch.Tensor
    W: torch.Tensor
    w: torch.Tensor
    slipping: torch.Tensor
    iterations: torch.Tensor
    converged: torch.Tensor
    relres: torch.Tensor
    solves: int
    kept: torch.Tensor        # (B,) bool: the first solve kept its extrapolated guess


class _Relaxation:
    """Steps 2-3 of a trial: U from one batched solve (direct or CG), slip of W, Kelvin relaxation of u and w."""

    def __init__(self, op: StrainOperator, layers: Layers, settings: Settings, alive: torch.Tensor,
                 choice: Choices | None = None, exact: torch.Tensor | None = None, *,
                 broke_step: torch.Tensor | None = None, factor_base: torch.Tensor | None = None):
        self.op, self.layers, self.settings = op, layers, settings
        self.choice = choice = settings.choices() if choice is None else choice
        self.exact = exact if exact is not None and bool(exact.any()) else None   # see auto_exact
        self.stiff = Stiffness(op, layers.mu)
        self.precond = choice.preconditioner(op, layers.mu, solver=settings.solver)
        self.any_slip = bool(torch.isfinite(layers.Cs).any())
        # sites to solver blocks: a direct solve takes them in the sites' own layout, (2N, B) column-major
        # views. The factor solves a column at a time from column-major storage and the column norms sum
        # rows of the transpose (in an order fixed by the length, reduction.rowsum), so neither the copies
        # to row-major nor the factor's copy back is made; CG's products with K want row-major blocks
        self.block = site_columns if choice.direct else columns
        B = alive.shape[0]
        known = broke_step is not None and bool(((broke_step >= 0) == ~alive).all())
        if known:
            # the shrink load and factors of a continued state, rebuilt by the same
            # update calls in the same order as they were first made (bit for bit)
            self.load = op.shrink_load(torch.ones_like(alive.T))
            self._replay(broke_step, factor_base if factor_base is not None else torch.zeros(B, dtype=torch.int64))
        else:
            self.load = op.shrink_load(alive.T)       # kept current by update()
            cracked = torch.nonzero(~alive.all(-1)).flatten()
            if cracked.numel():            # a state without its history: rebuild what is left
                self.precond.refresh(cracked, alive)

    def _replay(self, broke_step: torch.Tensor, factor_base: torch.Tensor) -> None:
        """Apply the removals of broke_step (B, M) in their order; refactor at factor_base (B,)."""
        B, M = broke_step.shape
        n = (broke_step >= 0).sum(-1)
        if not bool(n.any()):
            return
        order = torch.argsort(torch.where(broke_step >= 0, broke_step, torch.iinfo(torch.int64).max), dim=-1,
                              stable=True)
        rank = torch.empty_like(order)
        rank.scatter_(1, order, torch.arange(M).expand(B, M).contiguous())   # removal index of each triangle
        rank = torch.where(broke_step >= 0, rank, torch.iinfo(torch.int64).max)
        refactored = torch.nonzero(factor_base > 0).flatten()
        if refactored.numel():
            self.precond.refresh(refactored, rank >= factor_base[:, None])
        for k in range(int(n.max())):
            rows = torch.nonzero(n > k).flatten()
            m = order[rows, k]
            self._unload(rows, m)
            later = rows[k >= factor_base[rows]]
            if later.numel():
                self.precond.broke(later, order[later, k], rank > k)

    def solve(self, st: State, C: torch.Tensor, W: torch.Tensor, x0: torch.Tensor, active: torch.Tensor,
              check: torch.Tensor):
        """check (B,) bool: the layers that test x0 before a direct solve (CG tests every one)."""
        op, s, block = self.op, self.settings, self.block
        rhs = op.rhs(C, block(W), self.load)
        alive = st.alive
        # bound on first use: a direct solve that tests no guess makes no product with K, and
        # binding a mask after a removal gathers every broken triangle's rows
        matvec = lambda X, cols: self.stiff.bind(alive)(X, cols)
        return self.choice.linear(matvec, rhs, block(x0), precond=self.precond.apply(st.alive),
                                  tol=s.cg_tol, max_iter=s.cg_max_iter, active=active, rule=self.choice.cg_rule,
                                  check=check)

    def trial(self, st: State, C: torch.Tensor, dt: torch.Tensor, active: torch.Tensor) -> _Trial:
        sol = self.solve(st, C, st.W, trial.extrapolate(st.U, st.dUdC, dt[:, None, None]), active, st.guess)
        U, iters, conv, relres = sites(sol.x), sol.iterations, sol.converged, sol.relres
        kept = sol.iterations == 0
        solves = int(active.sum())
        W = st.W
        slipping = torch.zeros(U.shape[:2], dtype=torch.bool)
        if self.any_slip:
            W, slipping = slip.project(U, st.W, self.layers.Cs, self.op.site_area)
            for _ in range(self.settings.slip_iters):
                again = active & slipping.any(-1)
                if not again.any():
                    break
                sol = self.solve(st, C, W, U, again, torch.zeros_like(again))   # W moved: U is no guess
                U = torch.where(again[:, None, None], sites(sol.x), U)
                iters, conv = iters + sol.iterations, conv & sol.converged
                # a layer's reported residual: its worst solve of the step (columns left
                # out of this solve come back with relres 0)
                relres = torch.maximum(relres, sol.relres)
                solves += int(again.sum())
                W2, slip2 = slip.project(U, W, self.layers.Cs, self.op.site_area)
                W, slipping = torch.where(again[:, None, None], W2, W), slipping | (slip2 & again[:, None])
        phi = relaxation.factor(dt, self.layers.tau, self.choice.integrator)
        if self.exact is not None:
            phi = torch.where(self.exact, relaxation.factor(dt, self.layers.tau, relaxation.EXACT), phi)
        u = relaxation.relax(st.u, U, phi[:, None, None])
        w = relaxation.relax(st.w, W, phi[:, None, None]) if self.any_slip else st.w
        return _Trial(U=U, u=u, W=W, w=w, slipping=slipping, iterations=iters, converged=conv,
                      relres=relres, solves=solves, kept=kept)

    def _unload(self, rows: torch.Tensor, m: torch.Tensor) -> None:
        """Triangles m (R,) of layers rows (R,), one per layer, no longer load their vertices."""
        # g -= kappa T_m (row a of G_m)
        contrib = KAPPA * self.op.tri_area[m][:, None] * self.op.tri_coef[m, 0]      # (R, 6)
        self.load.index_put_((self.op.tri_dofs[m], rows[:, None].expand(-1, 6)), -contrib, accumulate=True)

    def update(self, accept: torch.Tensor, iterations: torch.Tensor, remove: torch.Tensor,
               victim: torch.Tensor, alive: torch.Tensor) -> None:
        """Keep the shrink load and the factors equal to each layer's after the removals (alive: after them).

        A layer whose accepted solve still needed many iterations (rounding piling up in
        the low-rank update of the factor preconditioner) is refreshed as a safeguard
        (a no-op for Jacobi).
        """
        if remove.any():
            rows = torch.nonzero(remove).flatten()
            m = victim[rows]
            self._unload(rows, m)
            self.precond.broke(rows, m, alive)
        if self.choice.direct:      # a direct solve counts no iterations to judge by
            return
        stale = accept & (iterations > self.settings.refactor_iters)
        if stale.any():
            self.precond.refresh(torch.nonzero(stale).flatten(), alive)
