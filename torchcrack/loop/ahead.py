"""Calm steps taken several at a time, with the loop's own arithmetic.

In a calm stretch of a layer (its extrapolated U passes the solve's test, no triangle reaches the
threshold; its sites may slip) a pass of :func:`torchcrack.loop.stepping.simulate` computes, for that
layer: C + dt, the extrapolated U and its test (one product with K), the slip projection of W,
the relaxation of u and w, e1 from u, the candidates and the step's energy. Only C, dt, U, its
slope, W, u and w chain one step to the next; everything else is per step and per column. So
:func:`run_ahead` takes up to ``h`` steps of the layers that have just made a calm step: the
chained quantities step by step (a few elementwise operations each, and the slip projection),
everything else once for all h steps, as the h x e columns of one block.

Each operation is the loop's, on the same operands: elementwise operations, products with sparse
matrices (scipy's kernel sums every column in the same order whatever the block,
:func:`torchcrack.model.operator.spmm`) and the batch-invariant sums (:mod:`torchcrack.model.reduction`)
give a column the same bits in any block. So the steps it accepts are bit for bit the steps the
loop would have taken, and a layer's leading calm steps are accepted up to its first step that
is not calm, which the loop then takes as it always does (``tests/test_ahead.py`` compares whole
runs with and without it).

The chain runs in numpy: the same IEEE operations on the same operands, at a fraction of torch's
cost per call, which at small n is most of a step's; the slip projection's site norm is torch's own
(:class:`_Projection`). A slipping step counts as calm only with ``slip_iters = 0`` (the default;
with more, the loop solves again after the slip, which the chain does not) and on a lattice no wider
than SLIP_WIDTH (at n = 100 it would cost what it saves). The guess test only
decides; it runs as plain sums with a margin, and a step it cannot decide is left to the loop
(:func:`_surely_kept`). The work of steps past a layer's first non-calm one
is lost, so ``h`` starts from a cheap block and doubles while every layer takes all of its steps
(:class:`Horizon`); where the block of one step is wide (many layers of a large lattice) a pass is
memory-bound work that running ahead cannot remove, and no layer runs ahead (MAX_WIDTH).

A layer that slides on its bottom (every site slipping, its guess kept step after step: late in a
long run on a small lattice) runs ahead too: ``benchmarks/long_run.py`` (n = 10 to C = 100) took
0.22x the loop's time with slipping steps left to the loop (docs/performance.md, "Long runs and tiny tau").
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..model import breaking, energy, relaxation, slip
from ..model.operator import K2, columns, rhs_of
from ..model.state import State
from . import trial

H_MIN, H_MAX = 2, 256      # steps per call (the default of Tuning.ahead_steps; 0: the loop never runs ahead)
START_ENTRIES = 1 << 14    # the first call's h: as many steps as this many entries hold (a cheap miss)
BLOCK_ENTRIES = 1 << 19    # at most this many entries (h e max(M, 2N)) in one stacked array (4 MB)
# layers x max(M, 2N) above which nobody runs ahead: there a pass is memory-bound work that running
# ahead does not remove, only its fixed cost, small beside it (measured: docs/performance.md,
# "Calm steps taken ahead": n = 40 with 16 layers, 60,000, no faster; n = 100 with 16, slower)
MAX_WIDTH = 1 << 15
MAX_WAIT = 63              # chances let go by after calls that took nothing, at most (Horizon)
# a layer's max(M, 2N) above which its slipping steps stay the loop's: at n = 100 (23,200) a slipping
# step ahead costs about what the loop's step with a kept guess does (the Fig. 7 scene to C = 10,
# `SLIP_WIDTH=65536 benchmarks/ahead_share.py 100 10 1`: 3,306 steps ahead in 564 calls, 18-24 s of its
# 101-122 s of CPU; the run no faster within this machine's spread); at n = 10 and 40 the call overhead it saves is most of a step (docs/performance.md,
# "Slipping steps run ahead")
SLIP_WIDTH = 1 << 13


def slips_ahead(slip_iters: int, width: int, slip_width: int = SLIP_WIDTH) -> bool:
    """Whether a step in which sites slip may run ahead: only with slip_iters = 0 (with more, the loop
    solves again after the slip, which the chain does not) and on a lattice of at most ``slip_width``
    (SLIP_WIDTH) = max(M, 2N) entries per layer."""
    return not slip_iters and width <= slip_width


@dataclass
class Horizon:
    """Steps per call of :func:`run_ahead`: doubled after a call in which every layer took all of
    them (a long calm stretch), halved after one that some layer left early. After a call in which
    no layer took a step (a calm step followed by one that is not, as in the cracking phase, where a
    layer keeps its guess while it slips and breaks every few steps) the next ``wait`` chances are
    let go by, ``wait`` doubling with each such call up to MAX_WAIT, back to 0 after a call that
    took a step: a call's block costs about as much as its steps in the loop."""

    h: int = H_MIN
    wait: int = 0         # chances still to let go by
    backoff: int = 0      # the wait set after the last call that took nothing
    h_max: int = H_MAX    # the most steps of a call (Tuning.ahead_steps)
    max_width: int = MAX_WIDTH   # layers x max(M, 2N) above which nobody runs ahead (Tuning.ahead_max_width)

    @staticmethod
    def start(entries: int, h_max: int = H_MAX, max_width: int = MAX_WIDTH) -> "Horizon":
        """The horizon of a run of ``entries`` = B max(M, 2N) entries per step: a first h whose block
        holds at most START_ENTRIES entries (what a first call that misses at once costs), since a
        calm stretch lasts hundreds of steps (the first from C = 0 to the first slip)."""
        return Horizon(max(H_MIN, min(h_max, START_ENTRIES // max(entries, 1))), h_max=h_max, max_width=max_width)

    def steps(self, layers: int, width: int) -> int:
        """This call's h for ``layers`` layers of ``width`` = max(M, 2N) entries per column; 0: do not
        run ahead (more than MAX_WIDTH entries per step, or a chance let go by)."""
        if layers * width > self.max_width:
            return 0
        if self.wait:
            self.wait -= 1
            return 0
        return max(1, min(self.h, BLOCK_ENTRIES // max(layers * width, 1)))

    def update(self, h: int, taken: torch.Tensor) -> None:
        self.h = min(2 * h, self.h_max) if bool((taken == h).all()) else max(H_MIN, h // 2)
        self.backoff = min(2 * self.backoff + 1, MAX_WAIT) if not bool(taken.any()) else 0
        self.wait = self.backoff


@dataclass(frozen=True)
class Ahead:
    """What :func:`run_ahead` accepted.

    Attributes:
        taken: (e,) int64, the steps each layer of E took (0 where its first was not calm).
        state: the state after them (every layer; the others as they were).
        rows: the series rows of those steps (SERIES_COLUMNS, numpy, step-major), None if none.
    """

    taken: torch.Tensor
    state: State
    rows: dict | None


def run_ahead(relax, st: State, target: torch.Tensor, cap: torch.Tensor, growth: float,
              E: torch.Tensor, h: int, slip_width: int = SLIP_WIDTH) -> Ahead:
    """Take up to h calm steps of the layers E (e,) int64 from st, as the loop would.

    Args:
        relax: the run's :class:`torchcrack.loop.stepping._Relaxation` (operator, parameters, settings,
            stiffness and shrink load).
        st: the state after an accepted calm step of every layer in E (its guess kept, no
            candidate, nothing removed; with slip_iters > 0 or wider than slip_width also nothing
            slipped), solved directly (``run.solve = "direct"``)
            under the stopping rule "rhs" (the default; under "initial" a guess is kept only with
            a zero residual, and the stepper does not run ahead).
        target: (B,) the next C target of each layer; a step may not reach it (the loop cuts it).
        cap: (B,) largest dt; growth: dt's factor after an accepted step.
        h: steps to try.
        slip_width: a layer's max(M, 2N) above which a slipping step is not calm (:func:`slips_ahead`).
    Returns:
        :class:`Ahead`.
    """
    op, lay, s = relax.op, relax.layers, relax.settings
    e, N = len(E), st.U.shape[1]
    C, dt, tgt, capE = st.C[E], st.dt[E], target[E], cap[E]
    U, dU, u, w, W = st.U[E], st.dUdC[E], st.u[E], st.w[E], st.W[E]
    # the chain, step by step, in numpy: the same IEEE operations on the same operands as the loop's
    # torch ones (an elementwise +, -, * or / rounds alike in either), at a fraction of the call cost
    Cn, dtn, tgtn, capn = (x.numpy() for x in (C, dt, tgt, capE))
    Cj, dtj, dt_state = (np.empty((h, e), dtype=Cn.dtype) for _ in range(3))
    fits = np.empty((h, e), dtype=bool)
    for j in range(h):
        np.add(Cn, dtn, out=Cj[j])
        np.subtract(Cj[j], Cn, out=dtj[j])
        fits[j] = (Cj[j] < tgtn) & (dtj[j] > 0)
        dtn = dt_state[j] = trial.grow(dtn, growth, capn)
        Cn = Cj[j]
    dts = torch.from_numpy(dtj)                                                     # (h, e)
    tau = lay.tau[E].expand(h, e)
    phi = relaxation.factor(dts, tau, relax.choice.integrator)
    if relax.exact is not None:
        phi = torch.where(relax.exact[E], relaxation.factor(dts, tau, relaxation.EXACT), phi)
    ones, phi = (phi == 1).numpy(), phi.numpy()
    # U, its slope, u and w in the solver's column layout (2N, e), step j into slice j of an
    # (h, 2N, e) buffer (elementwise operations round the same in any layout); the products then
    # take the (2N, h e) block of columns, one copy per quantity
    Uc, dUc, uc, wc, Wc = (columns(x).numpy() for x in (U, dU, u, w, W))
    # XW[j + 1]: W after step j's slip projection, XW[0] = W before the first (step j's rhs uses XW[j])
    XU, XdU, Xu, Xw = (torch.empty(h, 2 * N, e, dtype=U.dtype) for _ in range(4))
    XW = torch.empty(h + 1, 2 * N, e, dtype=U.dtype)
    nU, ndU, nu, nw, nW = (x.numpy() for x in (XU, XdU, Xu, Xw, XW))
    nW[0] = Wc
    slips = np.zeros((h, e), dtype=np.int64)          # sites slipping at each step, per layer
    proj = _Projection(relax, E) if relax.any_slip else None
    for j in range(h):
        d, p = dtj[j], phi[j]
        x0 = nU[j] = trial.extrapolate(Uc, dUc, d)
        dUc = ndU[j] = trial.slope(x0, Uc, d)
        uc = nu[j] = relaxation.relax(uc, x0, p, ones[j])
        if proj is not None:
            Wc = proj(x0, Wc, nW[j + 1], slips[j])                                  # slip.project
            wc = nw[j] = relaxation.relax(wc, Wc, p, ones[j])
        else:
            nw[j] = wc
            nW[j + 1] = Wc
        Uc = x0
    Cj, dt_state, fits = torch.from_numpy(Cj), torch.from_numpy(dt_state), torch.from_numpy(fits)
    hE = h * e
    block = lambda X: X.permute(1, 0, 2).reshape(2 * N, hE)     # (h, 2N, e) -> (2N, h e), column j e + i
    # everything else once, over the h e columns (column j e + i: layer E[i] at its step j + 1)
    rows = E.repeat(h)
    Cst = Cj.reshape(-1)
    b = rhs_of(op.spring[:, :, None], XW[:h].permute(1, 0, 2), Cst.reshape(1, h, e), relax.load[:, E][:, None, :])
    b = b.reshape(2 * N, hE)
    alive = st.alive[E]
    everything = torch.arange(hE)
    r = b - relax.stiff.take(rows).bind(alive.repeat(h, 1))(block(XU), everything)
    calm = fits.reshape(-1).clone()
    calm &= _surely_kept(r, b, s.cg_tol)
    if relax.any_slip and not slips_ahead(s.slip_iters, max(op.n_triangles, 2 * N), slip_width):
        calm &= torch.from_numpy(slips.reshape(-1) == 0)
    e1 = energy.e1(op.strain(block(Xu)), Cst, lay.mu[rows])                                    # (h e, M)
    calm &= ~breaking.candidates(e1.reshape(h, e, -1), alive).any(-1).reshape(-1)
    # a layer's steps up to its first that is not calm
    taken = torch.cumprod(calm.reshape(h, e).to(torch.int64), dim=0).sum(0)        # (e,)
    moved = taken > 0
    if not bool(moved.any()):
        return Ahead(taken=taken, state=st, rows=None)
    A, j_last = E[moved], taken[moved] - 1
    last = j_last * e + torch.nonzero(moved).flatten()
    i_moved = torch.nonzero(moved).flatten()
    at_last = lambda X: X[j_last, :, i_moved][:, :, None]      # (A, 2N, 1) of an (h, 2N, e) buffer
    as_sites = lambda X: at_last(X).reshape(len(A), N, 2)
    pick = lambda new, old: old.index_copy(0, A, new)
    new = st.set(C=pick(Cst[last], st.C), U=pick(as_sites(XU), st.U), u=pick(as_sites(Xu), st.u),
                 w=pick(as_sites(Xw), st.w), dUdC=pick(as_sites(XdU), st.dUdC), e1=pick(e1[last], st.e1),
                 W=pick(as_sites(XW[1:]), st.W),
                 dt=pick(dt_state.reshape(-1)[last], st.dt),
                 steps=st.steps.index_add(0, A, taken[moved]))
    keep = torch.nonzero((torch.arange(h)[:, None] < taken[None, :]).reshape(-1)).flatten()
    as_rows = lambda X: X.permute(0, 2, 1).reshape(hE, N, 2)     # (h, 2N, e) -> (h e, N, 2), row j e + i
    energies = energy.total(op, e1, alive.expand(h, e, -1).reshape(hE, -1), as_rows(Xu), as_rows(Xw))
    whole = len(keep) == hE
    at = (lambda x: x) if whole else (lambda x: x[keep])
    energies = at(energies)
    step = (st.steps[E][None, :] + torch.arange(1, h + 1)[:, None]).reshape(-1)
    zeros = np.zeros(len(keep), dtype=np.int64)
    n_slip = torch.from_numpy(slips.reshape(-1))
    table = trial.rows(member=at(rows).numpy(), step=at(step).numpy(), C=at(Cst).numpy(),
                       dt=at(dts.reshape(-1)).numpy(), energy=energies.numpy(),
                       n_broken=at(st.n_broken[rows]).numpy(), n_slip=at(n_slip).numpy(), cg_iters=zeros,
                       rejected=zeros)
    return Ahead(taken=taken, state=new, rows=table)


class _Projection:
    """:func:`torchcrack.model.slip.project` of the layers E, one step of the chain at a time, in the
    solver's column layout (2N, e): the same operations on the same operands. The site norm is
    torch's own ``vector_norm`` on the same contiguous (e, N, 2) array as the loop's (it rounds with
    an fma that numpy has no equivalent of); everything else is elementwise in numpy. Not
    ``slip.project`` itself on views of the chain's arrays: that is some fifteen torch calls a step,
    and ``benchmarks/long_run.py`` took 74.4-78.0 s with it (a variant tried, not kept) against
    45.5-48.2 s with this, two alternating pairs. ``tests/test_ahead.py`` holds the two equal, bit
    for bit."""

    def __init__(self, relax, E: torch.Tensor):
        op = relax.op
        self.e, self.N = len(E), op.n_unknowns // 2
        kv = (K2 * op.site_area).numpy()
        self.kv = np.repeat(kv, 2)[:, None]                                # k2 V per coordinate, (2N, 1)
        self.limit = slip.limit(relax.layers.Cs[E]).numpy()                 # (e,), as slip.project's
        self.tiny = torch.finfo(relax.op.site_area.dtype).tiny

    def __call__(self, U: np.ndarray, W: np.ndarray, out: np.ndarray, count: np.ndarray) -> np.ndarray:
        """W after the slip of the step whose U is ``U`` (2N, e), written to ``out``; the number of
        slipping sites per layer into ``count`` (e,). Returns ``out``."""
        d = slip.pulled(U, W, self.kv)
        pairs = torch.from_numpy(np.ascontiguousarray(d.T).reshape(self.e, self.N, 2))
        r = torch.linalg.vector_norm(pairs, dim=-1).numpy()                  # (e, N)
        slipping = r >= self.limit[:, None]
        count[:] = slipping.sum(-1)
        if not slipping.any():
            out[:] = W
            return out
        scale = slip.scale(r, self.limit[:, None], slipping, self.tiny)
        moved = slip.moved(U, d, np.repeat(scale.T, 2, axis=0))
        np.copyto(out, np.where(np.repeat(slipping.T, 2, axis=0), moved, W))
        return out


MARGIN = 1e-9   # relative, at least: far above the rounding by which two orders of a float64 sum differ


def margin(terms: int, dtype: torch.dtype) -> float:
    """The relative band around a threshold that a plain sum of ``terms`` nonnegative terms (and a
    few roundings more) cannot decide like the loop's sum of them in its own order: two orders differ
    by at most about 2 terms eps relative; four times that, and at least MARGIN."""
    return max(MARGIN, 8 * terms * torch.finfo(dtype).eps)


def _surely_kept(r: torch.Tensor, b: torch.Tensor, tol: float) -> torch.Tensor:
    """(k,) bool: columns whose guess :func:`torchcrack.linalg.cg.direct` surely keeps under the rule "rhs"
    (|r| <= tol |b| by its batch-invariant norms): |r|^2 <= tol^2 |b|^2 (1 - m) by plain sums down the
    columns, m = :func:`margin` of their length. A column this cannot decide is left to the loop,
    which decides it exactly. r, b: (2N, k)."""
    bb = (b * b).sum(0)
    m = margin(b.shape[0], b.dtype)
    return ((r * r).sum(0) <= tol * tol * bb * (1 - m)) & (bb > 0) & torch.isfinite(bb)
