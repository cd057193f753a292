"""The `torchcrack theory1d` report: the chain against the closed forms, Figs. 3-4, thickness scaling.

Scaled units throughout (lengths per H, q = k1 = 1) except the thickness study, which
is in physical units (lengths per a reference thickness).  Every experiment is one
batched `chain.simulate` call.
"""
from __future__ import annotations

import csv
import pathlib
import sys
import time

import numpy as np
import torch

from ..base import atomic
from . import chain as C
from . import theory as T

INF = float("inf")
SB, SS = 1.0, 0.2                  # critical and friction rates of the convergence study (s_s/s_b = 0.2)
SPACINGS = (0.1, 0.05, 0.025, 0.0125)
SPACINGS_QUICK = (0.1, 0.05, 0.025)


def _log(progress, msg):
    if progress:
        print(f"[theory1d] {msg}", file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------- convergence table
def _cases():
    """(quantity, parameters, chain kwargs, s_end, theory) of item 3; chains run to first break or s_end."""
    cases = []
    for qL in (0.5, 1.0, 2.0):  # fixed bottom, neither slip nor vertical breaking (as the paper assumes)
        cases.append(("first_break_fixed", f"qL={qL};s_b={SB}", dict(L=qL, s_b=SB, s_s=INF, s_bv=INF),
                      50.0, T.first_break_rate_fixed(qL, SB)))
    for qL in (0.5, 1.0, 2.0):
        sc = T.slip_onset_rate(qL, SS)
        cases.append(("slip_onset", f"qL={qL};s_s={SS}", dict(L=qL, s_b=1e9, s_s=SS, s_bv=INF), 2.0 * sc, sc))
    for s in (0.4, 0.8, 1.5):
        cases.append(("slip_front", f"qL=3.0;s_s={SS};s={s}", dict(L=3.0, s_b=1e9, s_s=SS, s_bv=INF), 1.2 * s,
                      T.slip_front(s, 3.0, SS)))
    for qL in (6.0, 8.0):
        cases.append(("first_break_slip", f"qL={qL};s_b={SB};s_s={SS}", dict(L=qL, s_b=SB, s_s=SS, s_bv=INF),
                      50.0, T.first_break_rate_slip(qL, SB, SS)))
    for qL in (5.2, 6.0):
        cases.append(("sticky_region", f"qL={qL};s_b={SB};s_s={SS}", dict(L=qL, s_b=SB, s_s=SS, s_bv=INF),
                      50.0, None))
    s_fin = 3.0  # s - s_b = 10 s_s: the regime of eq. `final cell size`
    lc = T.first_break_size_slip(s_fin, SB, SS)
    for f in (0.996, 0.998, 1.0, 1.002, 1.004):  # bracket of half-sizes whose first break falls near s_fin
        cases.append(("final_cell_size", f"s={s_fin};s_b={SB};s_s={SS}", dict(L=float(f * lc), s_b=SB, s_s=SS,
                                                                                s_bv=INF), 50.0, lc))
    for qL in (0.5, 1.0, 2.0):
        cases.append(("griffith_release_fixed", f"qL={qL};s=1", dict(L=qL, s_b=1e9, s_s=INF, s_bv=INF), 1.0,
                      T.griffith_release_fixed(qL)))
    cases.append(("griffith_release_slip", f"qL=5.0;s=2.0;s_s=0.05", dict(L=5.0, s_b=1e9, s_s=0.05, s_bv=INF),
                  2.0, T.griffith_release_slip(5.0, 2.0, 0.05)))
    return cases


def front_at(s_ev, x_ev, s):
    """Slip-front position at rate s from the onset record (s_i, x_i): linear interpolation, or linear
    extrapolation from the two nearest distinct events when s lies outside the record (the front is
    smooth in s, so both are second order in the spacing, unlike clamping to the last event)."""
    s_ev, idx = np.unique(np.asarray(s_ev), return_index=True)
    x_ev = np.asarray(x_ev)[idx]
    if s_ev[0] <= s <= s_ev[-1]:
        return float(np.interp(s, s_ev, x_ev))
    i = [0, 1] if s < s_ev[0] else [-2, -1]
    return float(x_ev[i[0]] + (s - s_ev[i[0]]) * (x_ev[i[1]] - x_ev[i[0]]) / (s_ev[i[1]] - s_ev[i[0]]))


def convergence_table(spacings=SPACINGS):
    """Rows (quantity, parameters, spacing, simulated, theory, rel_error) of every item-3 quantity."""
    cases = _cases()
    cols = {k: [] for k in ("L", "h", "s_b", "s_s", "s_bv", "s_end")}
    for h in spacings:
        for _, _, kw, s_end, _ in cases:
            for k in ("L", "s_b", "s_s", "s_bv"):
                cols[k].append(kw[k])
            cols["h"].append(h)
            cols["s_end"].append(s_end)
    p = C.make_params(np.array(cols["L"]), np.array(cols["h"]), np.array(cols["s_b"]), np.array(cols["s_s"]),
                      s_bv=np.array(cols["s_bv"]))
    res = C.simulate(p, torch.tensor(cols["s_end"]), stop_at_first_break=True)
    _, _, rel = C.release(p, res.state)
    fb_s = res.first_break()[0]
    slip_s = res.first_slip_s()
    rows, b = [], 0
    for h in spacings:
        lc_pts = []
        for quantity, params, kw, s_end, theory in cases:
            L = float(p.L[b])
            if quantity == "first_break_fixed" or quantity == "first_break_slip":
                sim = float(fb_s[b])
            elif quantity == "slip_onset":
                # the outermost node sits at L - h/2: extrapolate the front record to the edge x = L
                s_ev, x_ev = res.slip_front(b, float(fb_s[b]))
                xs, i = np.unique(np.round(-x_ev.numpy(), 9), return_index=True)  # mirror nodes: same |x|
                s1, s2 = s_ev.numpy()[i[:2]]
                x1, x2 = -xs[:2]
                sim = float(s1 + (L - x1) * (s1 - s2) / (x1 - x2))
            elif quantity == "slip_front":
                s_ev, x_ev = res.slip_front(b, float(fb_s[b]))
                sim = front_at(s_ev.numpy(), x_ev.numpy(), s_end / 1.2)
            elif quantity == "sticky_region":
                s_ev, x_ev = res.slip_front(b, float(fb_s[b]))
                sim = front_at(s_ev.numpy(), x_ev.numpy(), float(fb_s[b]))
                theory = T.sticky_size_at_break(float(fb_s[b]), SB, SS)
            elif quantity == "final_cell_size":
                lc_pts.append((float(fb_s[b]), L))
                b += 1
                if len(lc_pts) < 5:
                    continue
                s_pts, l_pts = np.array(lc_pts).T  # s*(L) falls with L: interpolate L at s_fin
                order = np.argsort(s_pts)
                sim = float(np.interp(3.0, s_pts[order], l_pts[order]))
                rows.append((quantity, params, h, sim, theory, abs(sim - theory) / abs(theory)))
                continue
            elif quantity.startswith("griffith_release"):
                sim = float(rel[b, 0])
                if quantity == "griffith_release_fixed":
                    sim /= float(res.state.s[b]) ** 2  # q dE / (k1 s^2)
            rows.append((quantity, params, h, sim, float(theory), abs(sim - theory) / abs(theory)))
            b += 1
    return rows, res.iterations


def convergence_orders(rows):
    """Fitted log-log slope of rel_error against spacing, per (quantity, parameters)."""
    out = {}
    keys = sorted({(r[0], r[1]) for r in rows})
    for k in keys:
        hs = np.array([r[2] for r in rows if (r[0], r[1]) == k])
        er = np.array([r[5] for r in rows if (r[0], r[1]) == k])
        ok = er > 0
        out[k] = float(np.polyfit(np.log(hs[ok]), np.log(er[ok]), 1)[0]) if ok.sum() >= 2 else float("nan")
    return out


# ----------------------------------------------------------------------------- staircases and scaling
def staircase(res, b, x_ref):
    """(s, qL) corners of the history of the half-size of the cell containing x_ref in chain b."""
    s_br, x_br = [v.numpy() for v in res.breaks(b)]
    L0 = float(res.params.L[b])
    lo, hi, out = -L0, L0, [(0.0, L0)]
    for s, x in zip(s_br, x_br):
        if lo < x < hi:
            out.append((s, (hi - lo) / 2))
            lo, hi = (x, hi) if x_ref > x else (lo, x)
            out.append((s, (hi - lo) / 2))
    out.append((float(res.state.s[b]), (hi - lo) / 2))
    return np.array(out)


def thickness_scaling(quick=False):
    """Mean final cell half-size (physical units) against thickness H, both criteria.

    The physical spacing a is fixed, so the scaled spacing a/H changes with H; initial half-lengths
    are log-uniform over one octave (in units of H), which averages out the staircase of repeated
    halving.  Critical stress: s_b = 1, s_s = 0.2, s_end = 3.  Griffith: s_s = 0.05,
    s_Gamma = 0.8 / sqrt(H) (s_Gamma = sqrt(q Gamma/(k1 H))), s_end = 3.
    """
    # quick does not shrink this study: 4 lengths per octave average the halving staircase too
    # coarsely (measured Griffith exponent 0.597 instead of 0.633)
    H = np.geomspace(1.0, 4.0, 5)
    nL = 6
    out = {}
    for name, a, octave, kw in (
            ("stress", 0.1, 6.0, dict(s_b=SB, s_s=SS, s_bv=INF)),
            ("griffith", 0.2, 12.0, dict(s_b=1e9, s_s=0.05, s_bv=INF))):
        L0 = octave * 2 ** (np.arange(nL) / nL)
        HH, LL = np.repeat(H, nL), np.tile(L0, len(H))
        if name == "griffith":
            p = C.make_params(LL, a / HH, s_gamma=0.8 / np.sqrt(HH), criterion="griffith", **kw)
            res = C.simulate(p, 3.0, ds_max=0.05)
        else:
            p = C.make_params(LL, a / HH, **kw)
            res = C.simulate(p, 3.0)
        mean = np.array([np.mean(np.concatenate([res.cell_half_sizes(b).numpy() for b in
                                                 range(i * nL, (i + 1) * nL)])) for i in range(len(H))]) * H
        slope = float(np.polyfit(np.log(H), np.log(mean), 1)[0])
        if name == "griffith":
            crit = H * T.griffith_slip_size(3.0, 0.05, 0.8 / np.sqrt(H))
        else:
            crit = H * T.first_break_size_slip(3.0, SB, SS) * np.ones_like(H)
        out[name] = dict(H=H, mean=mean, slope=slope, critical=crit,
                         critical_slope=float(np.polyfit(np.log(H), np.log(crit), 1)[0]))
    return out


# ----------------------------------------------------------------------------- figures
def _figures(out_dir, tables, res_fix, res_slip, scal):
    import matplotlib
    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    # Fig. 3: fixed bottom
    fig = Figure(figsize=(6, 4.5))
    ax = fig.add_subplot()
    s = np.linspace(1.0005, 12, 800)
    ax.plot(s, T.first_break_size_fixed(s, SB), "k-", label="critical stress, eq. (crack contraction without slip)")
    ax.plot(s, T.griffith_size_fixed(s, 1.0), "k:", label=r"Griffith, eq. (Delta E); $s$ in units of $s_\Gamma$")
    pts = [r for r in tables if r[0] == "first_break_fixed" and r[2] == 0.05]
    ax.plot([r[3] for r in pts], [float(r[1].split(";")[0][3:]) for r in pts], "o", mfc="none", color="C0",
            label="chain, first break (a/H = 0.05)")
    g = [r for r in tables if r[0] == "griffith_release_fixed" and r[2] == 0.05]
    ax.plot([1.0 / np.sqrt(r[3]) for r in g], [float(r[1].split(";")[0][3:]) for r in g], "s", mfc="none",
            color="C1", label=r"chain, Griffith first break $s_\Gamma/\sqrt{\Delta\tilde E}$")
    st = staircase(res_fix, 0, 1e-9)
    ax.plot(st[:, 0], st[:, 1], "-.", color="C3", label="chain, cell-size history (stairs)")
    for (s0, l0), (s1, l1) in zip(st[1:-1:2], st[2::2]):
        ax.annotate("", (s1, l1), (s0, l0), arrowprops=dict(arrowstyle="->", color="C3"))
    ax.set(xlabel=r"$s/s_b$  (or $s/s_\Gamma$)", ylabel=r"$qL/H$", xlim=(0, 12), ylim=(0, 4.2),
           title="Fig. 3: first break on a fixed bottom")
    ax.legend(fontsize=7)
    _save(fig, out_dir / "fig3.png")

    # Fig. 4: slippery bottom
    fig = Figure(figsize=(6, 4.5))
    ax = fig.add_subplot()
    qL = np.geomspace(0.02, 12, 600)
    ax.plot(T.slip_onset_rate(qL, SS) / SB, qL, "k--", label="start of slip, eq. (slip contraction)")
    s = np.linspace(SB * 1.0005, 6, 800)
    ax.plot(s / SB, T.first_break_size_slip(s, SB, SS), "k-", label="first break, eq. (crack contraction)")
    ax.axhline(SB / SS, color="gray", lw=0.8, ls=":", label=r"$qL = s_b/s_s$ (final cell size)")
    on = [r for r in tables if r[0] == "slip_onset" and r[2] == 0.05]
    ax.plot([r[3] for r in on], [float(r[1].split(";")[0][3:]) for r in on], "^", mfc="none", color="C2",
            label="chain, start of slip")
    fbs = [r for r in tables if r[0] == "first_break_slip" and r[2] == 0.05]
    ax.plot([r[3] for r in fbs], [float(r[1].split(";")[0][3:]) for r in fbs], "o", mfc="none", color="C0",
            label="chain, first break")
    st = staircase(res_slip, 0, 1e-9)
    ax.plot(st[:, 0] / SB, st[:, 1], "-.", color="C3", label="chain, cell-size history")
    ax.set(xlabel=r"$s/s_b$", ylabel=r"$qL/H$", xlim=(0, 6), ylim=(0, 12),
           title=rf"Fig. 4: slippery bottom, $s_s/s_b$ = {SS / SB:g}")
    ax.legend(fontsize=7)
    _save(fig, out_dir / "fig4.png")

    # thickness scaling
    fig = Figure(figsize=(6, 4.5))
    ax = fig.add_subplot()
    for name, mk, ref, lab, col in (("stress", "o", 1.0, "critical stress", "C0"),
                                    ("griffith", "s", 2 / 3, "Griffith with slip", "C3")):
        d = scal[name]
        ax.loglog(d["H"], d["mean"], mk, color=col,
                  label=f"{lab}: chain, mean final half-size (fit slope {d['slope']:.3f})")
        c = np.exp(np.polyval(np.polyfit(np.log(d["H"]), np.log(d["mean"]), 1), np.log(d["H"])))
        ax.loglog(d["H"], c, "-", lw=0.8, color=col)
        ax.loglog(d["H"], d["critical"], ":", color=col,
                  label=f"{lab}: theory, largest surviving half-size (slope {d['critical_slope']:.3f})")
        ax.loglog(d["H"], d["mean"][0] * d["H"] ** ref, "--", lw=0.6, color="gray")
    ax.plot([], [], "--", lw=0.6, color="gray", label=r"references $H^1$ and $H^{2/3}$")
    ax.set(xlabel="thickness H (units of a reference thickness)", ylabel="final half-size L (same units)",
           title="Final cell size against thickness")
    ax.legend(fontsize=6.5)
    _save(fig, out_dir / "scaling.png")


def _save(fig, path):
    with atomic.replace(path, "wb") as f:
        fig.savefig(f, dpi=120, format="png", bbox_inches="tight")


def _write_csv(path, rows):
    with atomic.replace(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["quantity", "parameters", "spacing", "simulated", "theory", "rel_error"])
        for r in rows:
            w.writerow([r[0], r[1], f"{r[2]:g}", f"{r[3]:.10g}", f"{r[4]:.10g}", f"{r[5]:.3e}"])


def write_report(out_dir, *, quick: bool = False, progress: bool = True) -> dict:
    """Write fig3.png, fig4.png, scaling.png and chain_vs_theory.csv into out_dir; return a summary.

    Summary keys: max_rel_error_finest {quantity: value}, spacing_finest, orders {quantity|parameters:
    fitted slope}, exponent_stress, exponent_griffith, wall_s.
    """
    t0 = time.time()
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    spacings = SPACINGS_QUICK if quick else SPACINGS
    _log(progress, f"convergence runs, spacings {spacings}")
    rows, _ = convergence_table(spacings)
    _log(progress, f"  done ({time.time() - t0:.1f} s); cascades for Figs. 3-4")
    res_fix = C.simulate(C.make_params(4.0, 0.02, SB, INF, s_bv=INF), 12.0)
    res_slip = C.simulate(C.make_params(11.0, 0.05, SB, SS, s_bv=INF), 6.0)
    _log(progress, f"  done ({time.time() - t0:.1f} s); thickness scaling")
    scal = thickness_scaling(quick)
    _log(progress, f"  done ({time.time() - t0:.1f} s); writing files")
    _write_csv(out_dir / "chain_vs_theory.csv", rows)
    _figures(out_dir, rows, res_fix, res_slip, scal)
    h_fin = min(spacings)
    mx = {}
    for r in rows:
        if r[2] == h_fin:
            mx[r[0]] = max(mx.get(r[0], 0.0), r[5])
    orders = {f"{k[0]}|{k[1]}": v for k, v in convergence_orders(rows).items()}
    summary = dict(max_rel_error_finest=mx, spacing_finest=h_fin, orders=orders,
                   exponent_stress=scal["stress"]["slope"], exponent_griffith=scal["griffith"]["slope"],
                   wall_s=time.time() - t0)
    _log(progress, f"finished in {summary['wall_s']:.1f} s")
    return summary
