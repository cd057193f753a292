"""The measurement window of the speed benches: a warmed-up layer continued for a fixed number of steps.

Shared by :mod:`torchcrack.bench.speed`, :mod:`~torchcrack.bench.backends` and
:mod:`~torchcrack.bench.calm` (below all three, so that none imports another's window): the
plans (:data:`FULL`, :data:`QUICK`), the warm-up to the calm and the cracking state of Fig. 7's
scene, and :func:`window`, which times the accepted steps after the first pass.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np
import torch

from .. import Layers, MemoryRecorder, Settings, State, simulate

SAMPLE = 4          # layers run one at a time per (n, B): they are statistically alike
SPREAD = 0.10       # relative spread of tau and Cs across a batch
PRE_C = 0.85        # coarse warm-up target: below every first break measured (1.0-1.2)
CALM_C = 0.05       # start of the calm window: no slip (|U - W| << Cs) and no break yet


@dataclass(frozen=True)
class Plan:
    """Sizes of one benchmark mode."""

    ns: tuple[int, ...]
    batches: tuple[int, ...]
    passes: int              # timed accepted steps per layer of a window (B x passes layer-steps)
    replay_steps: int        # accepted steps of the scipy replays
    shortcut_n: int          # n of the shortcut rows
    L: float = 10 * math.sqrt(2)
    mu: float = 1.0
    tau: float = 0.01
    Cs: float = 0.5
    cg_tol: float = 1e-6     # the default, also the scipy rtol


FULL = Plan(ns=(50, 100, 200), batches=(1, 4, 16, 64), passes=24, replay_steps=10, shortcut_n=100)
QUICK = Plan(ns=(24,), batches=(1, 4), passes=12, replay_steps=4, shortcut_n=24, L=10.0)


class _Stop(Exception):
    """Raised from the progress hook to end a warm-up run at its first break."""


def repeat(st: State, B: int) -> State:
    """A batch-1 state copied to B layers (every field along its leading dimension)."""
    return State(**{f.name: getattr(st, f.name).expand(B, *getattr(st, f.name).shape[1:]).clone()
                    for f in dataclasses.fields(st)})


def spread_layers(p: Plan, B: int) -> Layers:
    """B layers around (mu, tau, Cs): tau rising and Cs falling by +-SPREAD/2 across the batch."""
    f = np.linspace(-0.5, 0.5, B) if B > 1 else np.zeros(1)
    return Layers.of(p.mu, p.tau * (1 + SPREAD * f), p.Cs * (1 - SPREAD * f))


def warm_states(lat, op, p: Plan) -> tuple[State, State]:
    """(calm, cracking) batch-1 states: at C = CALM_C, and the pass before the first removal."""
    layer = Layers.of(p.mu, p.tau, p.Cs)
    coarse = Settings(C_end=CALM_C, dt_max=1e-2, integrator="exact")
    calm = simulate(op, layer, coarse).state
    pre = simulate(op, layer, dataclasses.replace(coarse, C_end=PRE_C), state=restart(calm)).state
    if int(pre.n_broken[0]):
        raise RuntimeError(f"n = {lat.params['n']}: a triangle broke before C = {PRE_C}; lower PRE_C")
    last = [pre]

    def hook(st: State) -> None:
        if int(st.n_broken[0]):
            raise _Stop
        last[0] = st

    try:
        simulate(op, layer, Settings(C_end=3.0, cg_tol=p.cg_tol), state=restart(pre), progress=hook)
    except _Stop:
        return calm, last[0]
    raise RuntimeError(f"n = {lat.params['n']}: no break up to C = 3")


def restart(st: State) -> State:
    """A state ready to continue under new Settings (target index back to the first target)."""
    return st.set(next_target=torch.zeros_like(st.next_target))


def window(op, layers: Layers, st: State, p: Plan, **settings) -> dict:
    """Continue st for one pass of the loop, then for p.passes accepted steps per layer (B p.passes layer-steps).

    The first pass (it follows the setup) is not timed; the accepted layer-steps after it are,
    from the progress hook of that pass to that of the pass that completes B p.passes of them.
    A window in steps, not in C: right after the first break the layers take ~100 short steps
    per 0.01 of C (one removal per step), so a window in C would cost ~B x 100 steps. (Not in
    passes either: a pass takes up to :data:`torchcrack.loop.ahead.H_MAX` calm steps of a layer.)
    Solves = accepted + rejected trials (slip_iters = 0).
    """
    rec = MemoryRecorder()
    s = Settings(C_end=float(st.C.max()) + 1.0, cg_tol=p.cg_tol, **settings)
    mark: dict = {"count": 0}

    def hook(now: State) -> None:
        if mark["count"] == 0:
            mark.update(t0=time.perf_counter(), first=now, row0=rec.n_rows)
        mark.update(count=mark["count"] + 1, t1=time.perf_counter(), last=now)
        if rec.n_rows - mark["row0"] >= p.passes * layers.batch:
            raise _Stop

    try:
        simulate(op, layers, s, state=restart(st), recorder=rec, progress=hook)
    except _Stop:
        pass
    rows = rec.arrivals(mark["row0"])
    steps = len(rows["member"])
    rejected = int(rows["rejected"].sum())
    return dict(wall=mark["t1"] - mark["t0"], steps=steps, solves=steps + rejected, passes=mark["count"] - 1,
                iters=float(rows["cg_iters"].sum()),
                breaks=int((mark["last"].n_broken - mark["first"].n_broken).sum()),
                rejected=rejected, C0=float(mark["first"].C.min()), C1=float(mark["last"].C.max()))
