"""Closed forms of the paper's 1D model (Kitsunezaki 1999, Secs. II-III).

Units: the scaled model of eq. `1d energy` -- lengths (L, x_s, x_r) in units of
the layer thickness H, energies per H^2, k1 the horizontal stiffness (default 1)
and q = sqrt(k2/k1) (default 1).  Every size argument is the product ``qL``
(q times the half-size L of a cell, itself in units of H), which is the paper's
vertical axis ``qL/H`` in Figs. 3 and 4.  Shrinking rates s, s_b, s_s, s_Gamma
are dimensionless (linear free shrinking rate).

Every function accepts floats, numpy arrays or torch tensors (broadcast
together) and returns the same kind (a torch tensor, float64, if any input was
one).  Outside a formula's domain a ``ValueError`` names the argument and the
allowed range.  Implicit relations are solved by vectorized bisection to
machine precision (monotone brackets are proved in the docstrings).
"""
from __future__ import annotations

import numpy as np

try:  # torch is a dependency of the package, but keep the closed forms usable without it
    import torch
except ImportError:  # pragma: no cover
    torch = None

__all__ = [
    "first_break_rate_fixed", "first_break_size_fixed", "fixed_bottom_energy",
    "slip_onset_rate", "slip_onset_size", "slip_front",
    "first_break_size_slip", "first_break_rate_slip", "sticky_size_at_break",
    "final_cell_size", "final_sticky_size",
    "s_gamma", "griffith_release_fixed", "griffith_rate_fixed", "griffith_size_fixed",
    "griffith_slip_front", "slip_energy_initial", "slip_energy_final",
    "slip_dissipation", "griffith_release_slip", "griffith_slip_size",
    "griffith_slip_scaling",
]

QL_GRIFFITH_SLIP_MIN = 1.9150080481545  # root of y = 2 tanh(y): below it eq. `x_r` has no root


# ----------------------------------------------------------------------------- helpers
def _wrap(fn):
    """Convert torch inputs to numpy, call ``fn``, convert the result back."""
    def wrapper(*args, **kwargs):
        is_torch = torch is not None and any(isinstance(a, torch.Tensor) for a in
                                              list(args) + list(kwargs.values()))
        conv = [a.detach().cpu().double().numpy() if torch is not None and isinstance(a, torch.Tensor)
                else a for a in args]
        kconv = {k: (v.detach().cpu().double().numpy() if torch is not None and isinstance(v, torch.Tensor)
                     else v) for k, v in kwargs.items()}
        out = fn(*[np.asarray(a, dtype=float) for a in conv],
                 **{k: np.asarray(v, dtype=float) for k, v in kconv.items()})
        if is_torch:
            return torch.as_tensor(out, dtype=torch.float64)
        return out if np.ndim(out) else float(out)
    wrapper.__name__, wrapper.__doc__ = fn.__name__, fn.__doc__
    wrapper.__wrapped__ = fn
    return wrapper


def _require(cond, name, allowed):
    if not np.all(cond):
        raise ValueError(f"{name} out of range: need {allowed}")


def _bisect(f, lo, hi, n_iter=200):
    """Root of f, increasing from f(lo) < 0 to f(hi) > 0, elementwise (arrays lo, hi)."""
    lo, hi = np.broadcast_arrays(np.array(lo, dtype=float), np.array(hi, dtype=float))
    lo, hi = lo.copy(), hi.copy()
    for _ in range(n_iter):
        mid = 0.5 * (lo + hi)
        pos = f(mid) > 0
        hi = np.where(pos, mid, hi)
        lo = np.where(pos, lo, mid)
        if np.all(hi - lo <= 4e-16 * np.maximum(np.abs(hi), 1e-300)):
            break
    return 0.5 * (lo + hi)


def _coth(y):
    return 1.0 / np.tanh(y)


# ----------------------------------------------------------------------------- fixed bottom
@_wrap
def first_break_size_fixed(s, s_b):
    """qL at the first break of a cell on a fixed bottom, eq. `crack contraction without slip`.

    qL = arccosh(s / (s - s_b)): the half-size whose centre spring reaches the
    critical energy k1 s_b^2/2 (eq. `e_1(0) at fix b.c.`) at shrinking rate s.
    Needs s > s_b > 0.
    """
    _require(s_b > 0, "s_b", "s_b > 0")
    _require(s > s_b, "s", "s > s_b (no break below the critical rate)")
    return np.arccosh(s / (s - s_b))


@_wrap
def first_break_rate_fixed(qL, s_b):
    """Shrinking rate s of the first break on a fixed bottom: inverse of `crack contraction without slip`.

    s = s_b / (1 - 1/cosh(qL)).  Needs qL > 0, s_b > 0.
    """
    _require(qL > 0, "qL", "qL > 0")
    _require(s_b > 0, "s_b", "s_b > 0")
    return s_b / (1.0 - 1.0 / np.cosh(qL))


@_wrap
def fixed_bottom_energy(qL, s, k1=1.0, q=1.0):
    """Elastic energy of a whole cell (-L..L) on a fixed bottom, eq. before `Griffith condition on f.b.c.`.

    E = (k1 s^2 / q) (qL - tanh qL), per H^2 (the paper's k1 s^2 H L (1 - H tanh(qL/H)/(qL))).
    Needs qL >= 0.
    """
    _require(qL >= 0, "qL", "qL >= 0")
    return k1 * s ** 2 / q * (qL - np.tanh(qL))


# ----------------------------------------------------------------------------- slip
@_wrap
def slip_onset_rate(qL, s_s):
    """Shrinking rate at which slip starts at the cell edges, eq. `slip contraction`: s = s_s / tanh(qL).

    Needs qL > 0, s_s > 0.
    """
    _require(qL > 0, "qL", "qL > 0")
    _require(s_s > 0, "s_s", "s_s > 0")
    return s_s / np.tanh(qL)


@_wrap
def slip_onset_size(s, s_s):
    """Inverse of eq. `slip contraction`: qL = arctanh(s_s / s), the smallest cell slipping at s. Needs s > s_s > 0."""
    _require(s_s > 0, "s_s", "s_s > 0")
    _require(s > s_s, "s", "s > s_s (no cell slips below s_s)")
    return np.arctanh(s_s / s)


@_wrap
def slip_front(s, qL, s_s):
    """q x_s, the edge of the sticky region of a fresh symmetric cell, eq. `x_s`.

    Solves q(L - x_s) = s/s_s - coth(q x_s) for 0 < q x_s <= qL.  The residual
    qL - y - s/s_s + coth(y) falls strictly in y (derivative -1 - 1/sinh^2 y),
    from +inf at y -> 0 to coth(qL) - s/s_s <= 0 once slip has started, so the
    root is unique.  Before slip starts (s <= s_s coth qL) the whole cell
    sticks and qL is returned.  Needs s > 0, qL > 0, s_s > 0.
    """
    _require(s > 0, "s", "s > 0")
    _require(qL > 0, "qL", "qL > 0")
    _require(s_s > 0, "s_s", "s_s > 0")
    s, qL, s_s = np.broadcast_arrays(s, qL, s_s)
    started = s > s_s / np.tanh(qL)
    # f(y) = -(residual) increases in y; bracket (tiny, qL]
    f = lambda y: -(qL - y - s / s_s + _coth(y))
    y = _bisect(f, np.full(s.shape, 1e-300), qL)
    return np.where(started, y, qL)


@_wrap
def first_break_size_slip(s, s_b, s_s):
    """qL of a cell whose centre first breaks at s after slip started, eq. `crack contraction`.

    qL = arcsinh(s_s/(s - s_b)) + s/s_s - sqrt(1 + ((s - s_b)/s_s)^2); decreasing
    in s from +inf (s -> s_b) to s_b/s_s (s -> inf).  Needs s > s_b > 0, s_s > 0.
    """
    _require(s_b > 0, "s_b", "s_b > 0")
    _require(s_s > 0, "s_s", "s_s > 0")
    _require(s > s_b, "s", "s > s_b")
    r = (s - s_b) / s_s
    return np.arcsinh(1.0 / r) + s / s_s - np.sqrt(1.0 + r ** 2)


@_wrap
def first_break_rate_slip(qL, s_b, s_s):
    """Shrinking rate s of the first break with slip: eq. `crack contraction` solved for s.

    Bisection in log(s - s_b) on the monotone qL(s).  Needs qL > s_b/s_s
    (smaller cells never break, the asymptote of `final cell size`).
    """
    _require(s_b > 0, "s_b", "s_b > 0")
    _require(s_s > 0, "s_s", "s_s > 0")
    _require(qL > s_b / s_s, "qL", "qL > s_b/s_s (smaller cells never break with slip)")
    qL, s_b, s_s = np.broadcast_arrays(qL, s_b, s_s)
    size = lambda t: first_break_size_slip.__wrapped__(s_b + np.exp(t), s_b, s_s)
    # size decreases in t; f = qL - size increases.  Bracket in t = log(s - s_b).
    t = _bisect(lambda t: qL - size(t), np.log(s_s) - 60.0, np.log(s_s) + 60.0)
    return s_b + np.exp(t)


@_wrap
def sticky_size_at_break(s, s_b, s_s):
    """q x_s at the first break with slip, eq. `crack condition for s and x_s` at equality.

    q x_s = arcsinh(s_s / (s - s_b)); its large-s form is `final_sticky_size`.  Needs s > s_b, s_s > 0.
    """
    _require(s_s > 0, "s_s", "s_s > 0")
    _require(s > s_b, "s", "s > s_b")
    return np.arcsinh(s_s / (s - s_b))


@_wrap
def final_cell_size(s_b, s_s):
    """Asymptotic final half-size qL ~ s_b/s_s after full desiccation, eq. `final cell size` (L ~ (H/q) s_b/s_s)."""
    _require(s_b > 0, "s_b", "s_b > 0")
    _require(s_s > 0, "s_s", "s_s > 0")
    return s_b / s_s


@_wrap
def final_sticky_size(s, s_b, s_s):
    """Asymptotic sticky half-size q x_s ~ s_s/(s - s_b), eq. `final cell size`, valid for s - s_b >~ s_s."""
    _require(s_s > 0, "s_s", "s_s > 0")
    _require(s > s_b, "s", "s > s_b")
    return s_s / (s - s_b)


# ----------------------------------------------------------------------------- Griffith, fixed bottom
@_wrap
def s_gamma(Gamma, H, k1=1.0, q=1.0):
    """s_Gamma = sqrt(q Gamma / (k1 H)), eq. `Griffith condition on f.b.c.` (Gamma: surface energy per area,
    H: thickness, in the units of k1).  Needs Gamma > 0, H > 0."""
    _require(Gamma > 0, "Gamma", "Gamma > 0")
    _require(H > 0, "H", "H > 0")
    return np.sqrt(q * Gamma / (k1 * H))


@_wrap
def griffith_release_fixed(qL):
    """Scaled energy release q dE/(k1 s^2) of halving a cell of half-size L on a fixed bottom, eq. `Delta E`.

    2 tanh(qL/2) - tanh(qL), i.e. E(L) - 2 E(L/2) of `fixed_bottom_energy` (here L is the
    half-size of the cell that breaks, as on the axis of Fig. 3).  Increasing, -> 1 (qL >> 1),
    ~ (qL)^3/4 (qL << 1).  Needs qL >= 0.
    """
    _require(qL >= 0, "qL", "qL >= 0")
    return 2.0 * np.tanh(qL / 2.0) - np.tanh(qL)


@_wrap
def griffith_rate_fixed(qL, s_gamma):
    """First-break rate under the Griffith criterion on a fixed bottom: s = s_Gamma / sqrt(dE~(qL)),
    eq. `Griffith condition on f.b.c.`.  Needs qL > 0, s_gamma > 0."""
    _require(qL > 0, "qL", "qL > 0")
    _require(s_gamma > 0, "s_gamma", "s_gamma > 0")
    return s_gamma / np.sqrt(griffith_release_fixed.__wrapped__(qL))


@_wrap
def griffith_size_fixed(s, s_gamma):
    """qL solving 2 tanh(qL/2) - tanh(qL) = (s_Gamma/s)^2 (eqs. `Griffith condition on f.b.c.`, `Delta E`).

    The left side increases from 0 to 1, so a root exists iff s > s_Gamma.
    """
    _require(s_gamma > 0, "s_gamma", "s_gamma > 0")
    _require(s > s_gamma, "s", "s > s_gamma")
    target = (s_gamma / s) ** 2
    target = np.broadcast_to(target, np.broadcast(s, s_gamma).shape)
    f = lambda y: griffith_release_fixed.__wrapped__(y) - target
    return _bisect(f, np.full(target.shape, 0.0), np.full(target.shape, 60.0))


# ----------------------------------------------------------------------------- Griffith with slip
@_wrap
def griffith_slip_front(qL):
    """q x_r, the new slip region beside a fresh crack, eq. `x_r`: q(L - 2 x_r) = 2 tanh(q(L - x_r)).

    The residual qL - 2y - 2 tanh(qL - y) falls strictly on (0, qL/2) (derivative
    -2 + 2 sech^2 < 0), is negative at y = qL/2 and positive at 0 iff qL > 2 tanh qL,
    i.e. qL > 1.91501; below that no root exists.
    """
    _require(qL > QL_GRIFFITH_SLIP_MIN, "qL", f"qL > {QL_GRIFFITH_SLIP_MIN:.5f} (root of qL = 2 tanh qL)")
    qL = np.asarray(qL, dtype=float)
    f = lambda y: -(qL - 2 * y - 2 * np.tanh(qL - y))
    return _bisect(f, np.zeros(qL.shape), qL / 2.0)


@_wrap
def slip_energy_initial(qL, s, s_s, k1=1.0, q=1.0):
    """E_s(2L): energy of a whole slipping cell (-L..L) just before it breaks, eq. `initial energy for slipping case`.

    (k1 s_s^2/q) [ (q(L - x_s))^3/3 + (s/s_s)^2 q x_s - s/s_s ], with x_s from eq. `x_s`.
    Needs slip to have started: s >= s_s coth(qL).
    """
    _require(s >= s_s / np.tanh(qL) * (1 - 1e-12), "s", "s >= s_s coth(qL) (slip started)")
    y = slip_front.__wrapped__(s, qL, s_s)
    r = s / s_s
    return k1 * s_s ** 2 / q * ((qL - y) ** 3 / 3.0 + r ** 2 * y - r)


@_wrap
def slip_energy_final(qL, s_s, k1=1.0, q=1.0):
    """2 E'_s(L): energy of both halves after the crack opened quasi-statically, eq. `final energy for slipping case`.

    (k1 s_s^2/q) { [(q x_r)^3 + (q(L - x_r))^3]/3 - qL }, with x_r from eq. `x_r`.
    Needs qL > 1.91501 (see `griffith_slip_front`).
    """
    yr = griffith_slip_front.__wrapped__(qL)
    return k1 * s_s ** 2 / q * ((yr ** 3 + (qL - yr) ** 3) / 3.0 - qL)


@_wrap
def slip_dissipation(qL, s, s_s, k1=1.0, q=1.0):
    """2 W_s: friction work of both halves while the crack opens, eq. `dissipation energy for slip`.

    (k1 s_s^2/q) [ (2/3)((q x_s)^3 - 2 (q x_r)^3) + qL (q x_r)^2 - (qL - s/s_s)(q x_s)^2 ].
    Valid where the paper's assumption x_s < x_r holds; raises otherwise.
    """
    ys = slip_front.__wrapped__(s, qL, s_s)
    yr = griffith_slip_front.__wrapped__(qL)
    _require(ys < yr, "s", "large enough that x_s < x_r (the paper's assumption for eq. `final slip`)")
    return k1 * s_s ** 2 / q * (2.0 / 3.0 * (ys ** 3 - 2 * yr ** 3) + qL * yr ** 2 - (qL - s / s_s) * ys ** 2)


def _release_slip(qL, s, s_s):
    """Delta E_s in units k1 s_s^2/q and the mask where x_s < x_r (no domain checks)."""
    ys = slip_front.__wrapped__(s, qL, s_s)
    yr = griffith_slip_front.__wrapped__(np.maximum(qL, QL_GRIFFITH_SLIP_MIN + 1e-12))
    r = s / s_s
    e0 = (qL - ys) ** 3 / 3.0 + r ** 2 * ys - r
    e1 = (yr ** 3 + (qL - yr) ** 3) / 3.0 - qL
    w = 2.0 / 3.0 * (ys ** 3 - 2 * yr ** 3) + qL * yr ** 2 - (qL - r) * ys ** 2
    return e0 - e1 - w, (ys < yr) & (qL > QL_GRIFFITH_SLIP_MIN)


@_wrap
def griffith_release_slip(qL, s, s_s, k1=1.0, q=1.0):
    """Delta E_s = E_s(2L) - 2[E'_s(L) + W_s], eq. `Griffith criterion for slipping` (per H^2).

    A cell breaks when this reaches Gamma/H = k1 s_Gamma^2 / q.  Valid where x_s < x_r
    (raises otherwise), i.e. for 1.915 < qL <~ s/s_s.
    """
    _require(s >= s_s / np.tanh(qL) * (1 - 1e-12), "s", "s >= s_s coth(qL) (slip started)")
    val, ok = _release_slip(qL, s, s_s)
    _require(ok, "qL", "a size where x_s < x_r (the paper's assumption for eq. `final slip`)")
    return k1 * s_s ** 2 / q * val


@_wrap
def griffith_slip_size(s, s_s, s_gamma):
    """qL at which a slipping cell reaches the Griffith threshold at rate s: Delta E_s = k1 s_Gamma^2/q.

    Delta E_s ~ (k1 s_s^2/6q)(qL)^3 grows with qL; the smallest root inside the window where
    x_s < x_r is found by a log-spaced scan in qL followed by bisection (elementwise).
    Raises if the threshold is not reached inside that window.
    """
    s, s_s, s_gamma = np.broadcast_arrays(s, s_s, s_gamma)
    out = np.empty(s.shape)
    grid = np.geomspace(QL_GRIFFITH_SLIP_MIN + 1e-6, 400.0, 600)
    for idx in np.ndindex(s.shape):  # not a hot path: a handful of points for plots
        si, ssi, target = s[idx], s_s[idx], (s_gamma[idx] / s_s[idx]) ** 2
        val, ok = _release_slip(grid, si, ssi)
        hit = np.nonzero(ok & (val >= target))[0]
        _require(hit.size > 0 and hit[0] > 0 and ok[hit[0] - 1], "s_gamma",
                 "a threshold crossed inside the window 1.915 < qL <~ s/s_s where x_s < x_r")
        lo, hi = grid[hit[0] - 1], grid[hit[0]]
        out[idx] = _bisect(lambda y: _release_slip(y, si, ssi)[0] - target, lo, hi)
    return out


@_wrap
def griffith_slip_scaling(s_gamma, s_s):
    """Asymptotic final half-size with slip under Griffith: qL ~ 6^(1/3) (s_Gamma/s_s)^(2/3) (qL >> 1, s/s_s -> inf)."""
    _require(s_s > 0, "s_s", "s_s > 0")
    _require(s_gamma > 0, "s_gamma", "s_gamma > 0")
    return 6.0 ** (1.0 / 3.0) * (s_gamma / s_s) ** (2.0 / 3.0)
