"""Discrete spring chain of eq. `descrete 1d energy`, driven quasi-statically in s.

Scaled units (lengths per H, k1 = horizontal stiffness, k2 = q^2 k1).  A chain of
n nodes at spacing h (= a/H) represents a cell of half-size L = n h / 2: node j
sits at the centre of its own piece [-L + j h, -L + (j+1) h] (so lengths add up
exactly when the chain is cut), horizontal spring j joins nodes j and j+1 at
x = -L + (j+1) h.  With K1 = k1/h and K2 = k2 h the energy

    E = sum_j K1/2 (u_{j+1} - u_j + s h)^2 + sum_i K2/2 (u_i - w_i)^2

is the paper's eq. `descrete 1d energy` without its v-term (which vanishes in
balance), and a second-order cell-centred discretization of eq. `1d energy`.

Rules (in the scaled form the paper states them):
  slip      (`slip condition`):     |u_i - w_i| reaches d_s = s_s/q  -> w_i follows u_i at that distance
                                      (the force K2|u-w| equals F_s = K2 s_s/q); a slipping node sticks again
                                      when its slip would reverse.
  crack 1   (`crack condition 1`):  |(u_{j+1}-u_j)/h + s| >= s_b      -> horizontal spring j cut
  crack 2   (`crack condition 2`):  q |u_i - w_i| >= s_bv (= s_b)     -> vertical spring i cut
  Griffith  (`Griffith criterion for slipping`): a cell is cut at its centre spring when
            E_before - E_after - W_friction >= Gamma/H = k1 s_Gamma^2 / q.

Driving: between events the balanced state is affine in s (fixed stick/slip sets,
stuck w fixed, slipping nodes carry a constant force), so each iteration solves the
chain once for u(s) = alpha + beta s and jumps to the exact s of the next event:
a node reaching the friction threshold, a slipping node whose rate reverses, a
spring reaching its break threshold, or s_end.  After a break the chain is
re-balanced at the same s (active-set return mapping for the slip) before s moves
on, so cascades of breaks at one s are resolved one break at a time.  Under the
Griffith criterion s also moves by at most ``ds_max`` between checks.

All chains of a batch advance together (each with its own s); the loop is over
events only.  Shapes: B chains, M = max nodes; padding nodes are inert.
"""
from __future__ import annotations

import contextlib
from dataclasses import dataclass

import numpy as np
import torch

from . import tridiag

SLIP, STICK, BREAK_H, BREAK_V = 0, 1, 2, 3
EVENT_NAMES = {SLIP: "slip", STICK: "stick", BREAK_H: "break_h", BREAK_V: "break_v"}
_F = torch.float64
_EPS_ANCHOR = 1e-10
_TOL_SET = 1e-9      # relative tolerance of the friction threshold in the return mapping  # weak anchoring (relative to K2) so a wholly slipping cell stays non-singular


@dataclass(frozen=True)
class ChainParams:
    """Per-chain parameters, all shape (B,), float64 (n_nodes int64).

    n_nodes: nodes of the chain (its half-size is L = n_nodes h / 2); h: spacing a/H;
    s_b: critical rate of horizontal springs; s_bv: of vertical springs (inf: never);
    s_s: friction rate (inf: sticky bottom); q, k1: stiffness parameters;
    s_gamma: Griffith rate (used only with criterion 'griffith').
    criterion: 'stress' (crack conditions 1, 2), 'griffith' (whole-cell halving), 'none'.
    """
    n_nodes: torch.Tensor
    h: torch.Tensor
    s_b: torch.Tensor
    s_bv: torch.Tensor
    s_s: torch.Tensor
    q: torch.Tensor
    k1: torch.Tensor
    s_gamma: torch.Tensor
    criterion: str = "stress"

    @property
    def L(self) -> torch.Tensor:
        """Half-size of each chain (B,), in units of H."""
        return self.n_nodes.to(_F) * self.h / 2

    @property
    def batch(self) -> int:
        return int(self.n_nodes.shape[0])


def make_params(L, h, s_b, s_s=float("inf"), *, q=1.0, k1=1.0, s_bv=None, s_gamma=float("nan"),
                criterion: str = "stress") -> ChainParams:
    """Broadcast scalars/arrays to a batch.  n_nodes = round(2 L / h) (even numbers keep a centre spring).

    L: half-size in units of H (> 0); h: spacing (> 0, at most L); s_b > 0; s_s > 0 (inf: sticky);
    s_bv: vertical threshold (default s_b; inf disables crack condition 2).
    """
    if criterion not in ("stress", "griffith", "none"):
        raise ValueError(f"criterion must be 'stress', 'griffith' or 'none', got {criterion!r}")
    if s_bv is None:
        s_bv = s_b
    t = torch.broadcast_tensors(*[torch.as_tensor(v, dtype=_F).reshape(-1) if np.ndim(v) else
                                  torch.tensor([float(v)], dtype=_F)
                                  for v in (L, h, s_b, s_bv, s_s, q, k1, s_gamma)])
    L_, h_, s_b_, s_bv_, s_s_, q_, k1_, sg_ = [x.clone() for x in t]
    for name, v, ok, rng in (("L", L_, L_ > 0, "> 0"), ("h", h_, (h_ > 0) & (h_ <= L_), "0 < h <= L"),
                             ("s_b", s_b_, s_b_ > 0, "> 0"), ("s_bv", s_bv_, s_bv_ > 0, "> 0"),
                             ("s_s", s_s_, s_s_ > 0, "> 0 (inf: sticky)"), ("q", q_, q_ > 0, "> 0"),
                             ("k1", k1_, k1_ > 0, "> 0")):
        if not bool(ok.all()):
            raise ValueError(f"{name} out of range: need {rng}")
    if criterion == "griffith" and not bool((sg_ > 0).all()):
        raise ValueError("s_gamma out of range: need > 0 with criterion 'griffith'")
    n = torch.round(2 * L_ / h_).to(torch.int64).clamp(min=2)
    return ChainParams(n, h_, s_b_, s_bv_, s_s_, q_, k1_, sg_, criterion)


@dataclass
class ChainState:
    """Balanced state of the batch.  s (B,); u, w (B, M) displacements (units of H);
    sig (B, M) slip direction of slipping nodes (+1, -1) or 0 (stuck);
    alive_h (B, M-1), alive_v (B, M) unbroken springs; friction_work (B,) (per H^2)."""
    s: torch.Tensor
    u: torch.Tensor
    w: torch.Tensor
    sig: torch.Tensor
    alive_h: torch.Tensor
    alive_v: torch.Tensor
    friction_work: torch.Tensor

    def clone(self) -> "ChainState":
        return ChainState(*[getattr(self, f).clone() for f in self.__dataclass_fields__])


@dataclass
class ChainResult:
    """Outcome of `simulate`.  events: dict of (E,) tensors chain, s, kind, index, x, sticky
    (sticky: half-width of the stuck region of the broken cell just before a break, else nan)."""
    params: ChainParams
    state: ChainState
    events: dict
    iterations: int
    s_end: torch.Tensor

    def _select(self, b, kind):
        m = (self.events["chain"] == b) & (self.events["kind"] == kind)
        return self.events["s"][m], self.events["x"][m], self.events["sticky"][m]

    def _first_index(self, kind) -> torch.Tensor:
        """(B,) index into the event record of each chain's first event of ``kind`` (-1 if none);
        events of a chain are recorded in non-decreasing s."""
        E = len(self.events["s"])
        B = self.params.batch
        idx = torch.where(self.events["kind"] == kind, torch.arange(E), E)
        first = torch.full((B,), E, dtype=torch.int64).scatter_reduce_(0, self.events["chain"], idx, "amin")
        return torch.where(first < E, first, -1)

    def first_event_s(self, kind) -> torch.Tensor:
        """(B,) s of the first event of ``kind`` (nan if none)."""
        i = self._first_index(kind)
        s = torch.cat([self.events["s"], torch.tensor([float("nan")], dtype=_F)])
        return s[i]  # index -1 picks the nan

    def first_slip_s(self) -> torch.Tensor:
        """(B,) rate s at which the first bottom element slips (`slip contraction`)."""
        return self.first_event_s(SLIP)

    def first_break(self):
        """(s, x, sticky) of the first horizontal break of each chain, each (B,) (nan if none)."""
        i = self._first_index(BREAK_H)
        nan = torch.tensor([float("nan")], dtype=_F)
        return tuple(torch.cat([self.events[k], nan])[i] for k in ("s", "x", "sticky"))

    def breaks(self, b: int):
        """(s, x) of every horizontal break of chain b, in order."""
        s, x, _ = self._select(b, BREAK_H)
        return s, x

    def slip_front(self, b: int, first_break_s: float | None = None):
        """Slip-onset record of chain b before its first break: (s, |x|) per newly slipping node.
        For a symmetric cell |x| is the edge of the sticky region x_s at that s (eq. `x_s`)."""
        s, x, _ = self._select(b, SLIP)
        fb = float(self.first_break()[0][b]) if first_break_s is None else first_break_s
        keep = s <= fb if np.isfinite(fb) else torch.ones_like(s, dtype=torch.bool)
        return s[keep], x[keep].abs()

    def cell_half_sizes(self, b: int) -> torch.Tensor:
        """Half-sizes (units of H) of the cells of chain b in the final state, left to right."""
        n = int(self.params.n_nodes[b])
        cuts = torch.nonzero(~self.state.alive_h[b, : n - 1]).reshape(-1)
        edges = torch.cat([torch.tensor([-1]), cuts, torch.tensor([n - 1])])
        return (edges[1:] - edges[:-1]).to(_F) * self.params.h[b] / 2

    def sticky_half_sizes(self, b: int) -> torch.Tensor:
        """Half of the number of stuck nodes times h, per final cell of chain b (the sticky region |x| < x_s)."""
        n = int(self.params.n_nodes[b])
        cid = _cell_ids(self.state.alive_h[b: b + 1])[0, :n]
        stuck = (self.state.sig[b, :n] == 0) & self.state.alive_v[b, :n]
        cnt = torch.zeros(int(cid.max()) + 1, dtype=_F).index_add_(0, cid, stuck.to(_F))
        return cnt * self.params.h[b] / 2


# ----------------------------------------------------------------------------- geometry and system
def _geometry(p: ChainParams):
    M = int(p.n_nodes.max())
    j = torch.arange(M, dtype=_F)
    valid = j[None, :] < p.n_nodes[:, None]
    x_node = -p.L[:, None] + (j[None, :] + 0.5) * p.h[:, None]
    x_spring = -p.L[:, None] + (j[None, :-1] + 1.0) * p.h[:, None]
    return M, valid, x_node, x_spring


def _cell_ids(alive_h: torch.Tensor) -> torch.Tensor:
    """(B, M-1) bool -> (B, M) int64: index of the cell of each node (cells counted from the left)."""
    cut = (~alive_h).to(torch.int64)
    return torch.cat([torch.zeros_like(cut[:, :1]), torch.cumsum(cut, 1)], 1)


class _Chain:
    """Constant per-batch tensors and the linear system of the current active set."""

    def __init__(self, p: ChainParams):
        self.p = p
        self.M, self.valid, self.x_node, self.x_spring = _geometry(p)
        c = lambda v: v[:, None]
        self.h, self.q = c(p.h), c(p.q)
        self.K1 = c(p.k1 / p.h)
        self.K2 = c(p.k1 * p.q ** 2 * p.h)
        self.ds = c(p.s_s / p.q)               # friction distance |u - w| = s_s/q
        self.dv = c(p.s_bv / p.q)              # vertical break distance
        self.s_b = c(p.s_b)
        self.slippy = torch.isfinite(self.ds)
        self.spring_valid = self.valid[:, 1:]

    def system(self, st: ChainState):
        """diag (B,M), off (B,M-1), b0, b1 (B,M): A u = b0 + s b1 for the current stick/slip sets."""
        kh = self.K1 * st.alive_h
        stick = self.valid & st.alive_v & (st.sig == 0)
        slipping = st.sig != 0
        anchor = _EPS_ANCHOR * self.K2 * self.valid
        diag = anchor + self.K2 * stick + (~self.valid).to(_F)
        diag[:, :-1] += kh
        diag[:, 1:] += kh
        b1 = torch.zeros_like(diag)
        b1[:, :-1] += kh * self.h
        b1[:, 1:] -= kh * self.h
        force = torch.where(slipping, st.sig * torch.where(self.slippy, self.ds, 0.0), 0.0)
        b0 = self.K2 * torch.where(stick, st.w, 0.0) - self.K2 * force + anchor * st.u
        return diag, -kh, b0, b1

    def solve_affine(self, st: ChainState):
        diag, off, b0, b1 = self.system(st)
        x = tridiag.solve(diag, off, torch.stack([b0, b1], -1))
        return x[..., 0], x[..., 1]

    def solve_at(self, st: ChainState):
        diag, off, b0, b1 = self.system(st)
        return tridiag.solve(diag, off, (b0 + st.s[:, None] * b1)[..., None])[..., 0]

    def energy_density(self, st: ChainState, u: torch.Tensor):
        """Per-spring energies: horizontal (B,M-1) and vertical (B,M), per H^2."""
        eh = 0.5 * self.K1 * st.alive_h * (u[:, 1:] - u[:, :-1] + st.s[:, None] * self.h) ** 2
        ev = 0.5 * self.K2 * (st.alive_v & self.valid) * (u - st.w) ** 2
        return eh, ev

    def equilibrate(self, st: ChainState, max_iter: int = 500) -> torch.Tensor:
        """Re-balance at fixed s after a sudden change (a cut): active-set return mapping of the slip.

        Stuck nodes beyond the friction distance start slipping along their force; slipping
        nodes whose slip would reverse stick at their old w.  Updates st in place and returns the
        friction work per node (B, M) done by the jump, K2 d_s |w_new - w_old| (= F_s |dw|).
        """
        w_old = st.w.clone()
        for _ in range(max_iter):
            u = self.solve_at(st)
            stick = self.valid & st.alive_v & (st.sig == 0) & self.slippy
            g = u - w_old
            # tolerances of 1e-9 d_s: nodes exactly at the threshold are neutral, and switching them
            # on rounding noise makes the active set cycle
            tol = _TOL_SET * torch.where(self.slippy, self.ds, 1.0)
            new_slip = stick & (g.abs() > self.ds + tol)
            w_try = u - st.sig * torch.where(self.slippy, self.ds, 0.0)
            back = (st.sig != 0) & (st.sig * (w_try - w_old) < -tol)
            if not bool((new_slip | back).any()):
                break
            st.sig = torch.where(new_slip, torch.sign(g), torch.where(back, 0.0, st.sig))
        else:
            raise RuntimeError(f"slip return mapping did not converge in {max_iter} iterations")
        slipping = st.sig != 0
        st.w = torch.where(slipping, w_try, w_old)
        st.u = u
        work = self.K2 * torch.where(slipping, self.ds, 0.0) * (st.w - w_old).abs()
        st.friction_work = st.friction_work + work.sum(1)
        return work

    # ------------------------------------------------------------------ Griffith
    def cell_release(self, st: ChainState):
        """Energy released by halving every cell at its centre spring, per H^2.

        Returns (cid, centre, release): cid (B, M) cell index of each node, centre (B, M) index of the
        centre spring of cell c (-1 where cell c has < 2 nodes or does not exist), release (B, M) =
        E_before - E_after - W_friction of cell c (nan where no centre).  The opened state is found by
        the return mapping from the current state: the paper's quasi-static release of the crack
        traction, assuming each element slips monotonically while the traction falls.
        """
        B, M = st.u.shape
        cid = _cell_ids(st.alive_h)
        cid = torch.where(self.valid, cid, M - 1)  # padding: never a real cell with a centre
        idx = torch.arange(M).expand(B, M)
        count = torch.zeros(B, M, dtype=torch.int64).scatter_add_(1, cid, self.valid.to(torch.int64))
        first = torch.full((B, M), M, dtype=torch.int64).scatter_reduce_(1, cid, torch.where(
            self.valid, idx, M), reduce="amin")
        has = count >= 2
        centre = torch.where(has, first + count // 2 - 1, -1)
        eh, ev = self.energy_density(st, st.u)
        e_before = _cell_sum(eh, ev, cid)
        trial = st.clone()
        cut = torch.zeros(B, M - 1, dtype=torch.bool)
        rows = torch.arange(B)[:, None].expand(B, M)
        cut[rows[has], centre[has]] = True
        trial.alive_h = trial.alive_h & ~cut
        work = self.equilibrate(trial)
        eh2, ev2 = self.energy_density(trial, trial.u)
        e_after = _cell_sum(eh2, ev2, cid)
        w_cell = torch.zeros(B, M, dtype=_F).scatter_add_(1, cid, work)
        rel = torch.where(has, e_before - e_after - w_cell, float("nan"))
        return cid, centre, rel


def _cell_sum(eh, ev, cid):
    """Sum spring energies per cell: springs belong to the cell of their left node."""
    B, M = ev.shape
    tot = torch.zeros(B, M, dtype=_F).scatter_add_(1, cid, ev)
    return tot.scatter_add_(1, cid[:, :-1], eh)


def initial_state(p: ChainParams) -> ChainState:
    """Unloaded chain: s = 0, no slip, nothing broken (shapes (B,) and (B, M))."""
    M, valid, _, _ = _geometry(p)
    B = p.batch
    z = torch.zeros(B, M, dtype=_F)
    return ChainState(torch.zeros(B, dtype=_F), z.clone(), z.clone(), z.clone(),
                      valid[:, 1:].clone(), valid.clone(), torch.zeros(B, dtype=_F))


# ----------------------------------------------------------------------------- driver
def _first_crossing(level, value, rate, outward_only=False):
    """Smallest ds >= 0 with |value + rate ds| = level (inf if never).

    At or beyond the level: 0 (an event now), except with ``outward_only`` where a value
    moving back inside (a node at the friction threshold whose force is falling) is no event.
    """
    ds = (torch.sign(rate) * level - value) / rate
    ds = torch.where(rate.abs() > 1e-300, ds, float("inf"))
    beyond = value.abs() >= level
    now = beyond & (torch.sign(value) * rate > 0) if outward_only else beyond
    ds = torch.where(now, 0.0, torch.where(beyond, float("inf"), ds))
    return torch.nan_to_num(ds.clamp(min=0.0), nan=float("inf"))


@contextlib.contextmanager
def single_thread():
    """Run torch on one thread, restoring the setting after.  The chain's tensors are small
    (B*M ~ 1e5) and intra-op threading only costs here: measured 0.75 ms vs 24 ms per
    elementwise op on a loaded 2-core machine."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


def simulate(p: ChainParams, s_end, **kwargs) -> "ChainResult":
    """Drive the batch quasi-statically from its state (default unloaded) to s = s_end, on one torch thread.

    p: ChainParams (B chains); s_end: float or (B,) tensor.  Keywords: stop_at_first_break (freeze a chain
    just after its first horizontal break), ds_max (largest step in s between Griffith checks; required
    with criterion 'griffith'), max_iterations (raises RuntimeError beyond), state (start from a ChainState).
    Returns a ChainResult: final ChainState and the event record.
    """
    with single_thread():
        return _simulate(p, s_end, **kwargs)


def _simulate(p: ChainParams, s_end, *, stop_at_first_break: bool = False, ds_max: float | None = None,
             max_iterations: int = 200_000, state: ChainState | None = None) -> ChainResult:
    """Drive the batch quasi-statically from its state (default unloaded) to s = s_end.

    s_end: float or (B,) tensor; stop_at_first_break: freeze a chain at its first horizontal break
    (state just after it); ds_max: largest step in s between checks (required for 'griffith').
    Returns a ChainResult with the final state and the event record.
    """
    ch = _Chain(p)
    st = initial_state(p) if state is None else state.clone()
    B, M = st.u.shape
    s_end = torch.as_tensor(s_end, dtype=_F).expand(B).clone()
    if p.criterion == "griffith" and ds_max is None:
        raise ValueError("ds_max must be given (> 0) with criterion 'griffith'")
    g_thr = p.k1 * p.s_gamma ** 2 / p.q  # Gamma/H in scaled units
    done = st.s >= s_end
    last_check = st.s.clone()
    rec = {k: [] for k in ("chain", "s", "kind", "index", "x", "sticky")}
    rows = torch.arange(B)
    stress = p.criterion == "stress"

    def record(mask, kind, index, x, sticky=None):
        if index is None:  # mask (B, M): every flagged node
            b, i = torch.nonzero(mask, as_tuple=True)
        else:              # mask (B,): one element index[b] per flagged chain
            b = torch.nonzero(mask).reshape(-1)
            i = index[b]
        if len(b) == 0:
            return
        rec["chain"].append(b)
        rec["s"].append(st.s[b])
        rec["kind"].append(torch.full_like(b, kind))
        rec["index"].append(i)
        rec["x"].append(x[b, i])
        rec["sticky"].append(torch.full((len(b),), float("nan"), dtype=_F) if sticky is None else sticky[b])

    def sticky_of_cell(spring):
        """Half-width of the stuck region of the cell containing spring index `spring` (B,)."""
        cid = _cell_ids(st.alive_h)
        mine = cid == cid[rows, spring.clamp(min=0)][:, None]
        stuck = mine & ch.valid & st.alive_v & (st.sig == 0)
        return stuck.sum(1).to(_F) * p.h / 2

    it = 0
    while not bool(done.all()):
        it += 1
        if it > max_iterations:
            raise RuntimeError(f"chain did not reach s_end within max_iterations={max_iterations}")
        act = ~done
        alpha, beta = ch.solve_affine(st)
        s0 = st.s[:, None]
        u_now = alpha + beta * s0
        stick = ch.valid & st.alive_v & (st.sig == 0)
        g = u_now - st.w
        inf = torch.full_like(g, float("inf"))
        ds_slip = torch.where(stick & ch.slippy, _first_crossing(ch.ds, g, beta, outward_only=True), inf)
        tol_rate = 1e-9 * (1 + beta.abs().amax(1, keepdim=True))
        unstick = (st.sig != 0) & (st.sig * beta < -tol_rate)
        ds_unst = torch.where(unstick, 0.0, inf)
        if stress:
            eps = (u_now[:, 1:] - u_now[:, :-1]) / ch.h + s0
            deps = (beta[:, 1:] - beta[:, :-1]) / ch.h + 1.0
            ds_h = torch.where(st.alive_h, _first_crossing(ch.s_b, eps, deps), inf[:, 1:])
            ds_v = torch.where(stick & torch.isfinite(ch.dv), _first_crossing(ch.dv, g, beta), inf)
        else:
            ds_h, ds_v = inf[:, 1:], inf
        # amin/argmin rather than min(dim): the latter was measured 500x slower on this CPU build
        dh, jh = ds_h.amin(1), ds_h.argmin(1)
        dv, jv = ds_v.amin(1), ds_v.argmin(1)
        step = torch.stack([dh, dv, ds_slip.amin(1), ds_unst.amin(1), s_end - st.s], 1).amin(1)
        if ds_max is not None:  # Griffith: never pass a due check
            step = torch.minimum(step, (last_check + ds_max - st.s).clamp(min=0.0))
        step = torch.where(act, step.clamp(min=0.0), 0.0)
        tol = 1e-12 * (1 + st.s.abs())
        # advance every chain to its next event (slipping nodes carry w along)
        st.s = st.s + step
        st.u = alpha + beta * st.s[:, None]
        st.w = torch.where(st.sig != 0, st.u - st.sig * torch.where(ch.slippy, ch.ds, 0.0), st.w)
        brk_h = act & (dh <= step + tol)
        brk_v = act & ~brk_h & (dv <= step + tol)
        quiet = act & ~brk_h & ~brk_v
        onset = quiet[:, None] & stick & ch.slippy & (ds_slip <= step[:, None] + tol[:, None])
        unst = quiet[:, None] & unstick
        st.sig = torch.where(onset, torch.sign(st.u - st.w), torch.where(unst, 0.0, st.sig))
        record(onset, SLIP, None, ch.x_node)
        record(unst, STICK, None, ch.x_node)
        due = act & ((st.s >= last_check + ds_max - tol) | (st.s >= s_end - tol)) if ds_max else act
        if p.criterion == "griffith" and bool(due.any()):
            # the trial halving costs a return mapping: do it every ds_max in s, not at every slip event
            last_check = torch.where(due, st.s, last_check)
            cid, centre, rel = ch.cell_release(st)
            over = torch.where(due[:, None] & (rel >= g_thr[:, None]), rel - g_thr[:, None], -1.0)
            best, cbest = over.amax(1), over.argmax(1)
            gb = act & (best >= 0)
            jh = torch.where(gb, centre[rows, cbest], jh)
            brk_h = gb
        if bool(brk_h.any()):
            record(brk_h, BREAK_H, jh, ch.x_spring, sticky_of_cell(jh))
            st.alive_h[rows[brk_h], jh[brk_h]] = False
        if bool(brk_v.any()):
            record(brk_v, BREAK_V, jv, ch.x_node)
            st.alive_v[rows[brk_v], jv[brk_v]] = False
        if bool((brk_h | brk_v).any()):
            ch.equilibrate(st)
        done = done | (st.s >= s_end - tol) | (brk_h & stop_at_first_break)
    events = {k: (torch.cat(v) if v else torch.zeros(0, dtype=_F if k in ("s", "x", "sticky") else torch.int64))
              for k, v in rec.items()}
    return ChainResult(p, st, events, it, s_end)


def release(p: ChainParams, st: ChainState):
    """Per-cell energy release of halving at the centre (see `_Chain.cell_release`), for a given state.
    Returns (cid, centre, release), each (B, M); release per H^2, nan where a cell has no centre."""
    with single_thread():
        return _Chain(p).cell_release(st.clone())
