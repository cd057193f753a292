"""The paper's 2D figures (Figs. 7-18), the first-break runs and the crack-speed plot: the figure table and the drawing
(the numbers they show: :mod:`torchcrack.paper.measures`).

``make(out, quick=False, only=None, overrides=())`` is the library call behind
``torchcrack figures``. Each figure names the runs it needs (a config under
``configs/paper/`` plus overrides); a run lives in ``out/runs/<run name>/`` and is made by
:func:`torchcrack.run.rundir.run` when missing. An existing run directory is reused only if
its resolved ``config.toml`` is the one asked for but for the keys that only say how a run
executes (``rundir.HOW_KEYS``; so a quick run is never taken for a full one). Images go to ``out/<figure>*.png``, the numbers behind them to
``out/summary.json`` (merged with what an earlier call wrote there).

``quick`` shrinks every run (lattice n/5, at least 10; C_end at most 1.6, snapshots past
it dropped and C_end taken instead; two lattice seeds at most; no per-snapshot images) so
that the whole set runs in a few minutes; the figures are then of the reduced runs.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..base import atomic, paths
from ..run import config as config_mod, rundir, scenes
from ..run.reader import Run
from . import crackspeed, theory
from .measures import burst_share, cell_stats, crack_angles, first_break_site, hexatic, junctions, sticky_marks
from ..data import render

CONFIGS = scenes.folder() / "paper"
QUICK_C_END = 1.6
QUICK_SEEDS = 2
DPI = 80
L2 = "28.284271247461902"


@dataclass(frozen=True)
class RunSpec:
    """One run a figure needs: its directory name, config file (in configs/paper/) and overrides."""
    name: str
    config: str
    overrides: tuple[str, ...] = ()
    optional: bool = False     # a full-size run that is only drawn when already there (costly)


def quick_overrides(cfg: config_mod.Config) -> list[str]:
    """The overrides that turn a config into its quick form (see the module docstring)."""
    C_end = min(cfg.run.C_end, QUICK_C_END)
    snaps = sorted({s for s in cfg.run.snapshots if s <= C_end} | ({C_end} if cfg.run.snapshots else set()))
    out = [f"lattice.n={max(10, cfg.lattice.n // 5)}", f"run.C_end={C_end!r}",
           f"run.snapshots=[{', '.join(repr(float(s)) for s in snaps)}]", "run.images=false"]
    if len(cfg.sweep.seed) > QUICK_SEEDS:
        out.append(f"sweep.seed=[{', '.join(str(s) for s in cfg.sweep.seed[:QUICK_SEEDS])}]")
    return out


def resolve(spec: RunSpec, quick: bool, overrides: tuple[str, ...] = ()) -> config_mod.Config:
    """The config of a run: file, the spec's overrides, the user's, then the quick ones."""
    sets = list(spec.overrides) + list(overrides)
    cfg = config_mod.load(CONFIGS / spec.config, sets)
    if quick:
        cfg = config_mod.load(CONFIGS / spec.config, sets + quick_overrides(cfg))
    return cfg


def ensure_run(spec: RunSpec, root: Path, quick: bool, overrides: tuple[str, ...] = (),
               log: Callable[[str], None] = lambda s: None) -> Path:
    """The run directory of ``spec`` under ``root``, made if missing. Raises FileExistsError if a
    directory of that name holds another config or an unfinished run.

    Another config: one that differs in a key other than those that only say how the run
    executes (:data:`torchcrack.run.rundir.HOW_KEYS`, which a resume may change too)."""
    cfg = resolve(spec, quick, overrides)
    d = root / spec.name
    if paths.manifest(d).exists():
        # read back through load(): keys added to the config since the run was made take their
        # defaults on both sides, so a run stays reusable across versions that only add keys
        try:
            manifest = json.loads(paths.manifest(d).read_text())
        except json.JSONDecodeError:
            manifest = {}
        try:
            diff = rundir.config_diff(config_mod.load(paths.config(d)), cfg, manifest)
        except config_mod.ConfigError:
            diff = ["config.toml (unreadable)"]
        status = manifest.get("status")
        if diff:
            raise FileExistsError(f"run directory {str(d)!r} holds another config than {spec.config} "
                                  f"{' '.join(spec.overrides + tuple(overrides))}{' (quick)' if quick else ''} "
                                  f"({diff[0]} differs); remove it or choose another --out")
        if status != "complete":
            raise FileExistsError(f"run directory {str(d)!r} is {status!r}, not complete; remove it to rerun")
        return d
    log(f"running {spec.name} ({len(cfg.members())} layers, n = {cfg.lattice.n}, C_end = {cfg.run.C_end:g})")
    return rundir.run(cfg, d)


# ----------------------------------------------------------------------------- drawing

def _figure(w: float, h: float) -> Figure:
    fig = Figure(figsize=(w, h), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: Path) -> Path:
    with atomic.replace(path, "wb") as f:
        fig.savefig(f, format="png", dpi=DPI)
    return path


def _patterns(run: Run, panels: list[tuple[int, int, str]], path: Path, size: float = 3.0) -> Path:
    """Crack patterns as in the paper: panels = (member, snapshot index, label)."""
    fig = _figure(size * len(panels), size + 0.35)
    for k, (member, s, label) in enumerate(panels):
        m = next(x for x in run.members if x["member"] == member)
        lat, snap = run.lattice(m["seed"]), run.snapshot(member)
        ax = fig.add_axes([k / len(panels) + 0.005, 0.01, 1 / len(panels) - 0.01, size / (size + 0.35) - 0.02])
        render.draw(ax, lat["points"], lat["triangles"], snap["broken"][s], snap["e1"][s], snap["slipping"][s],
                    dot_size=0.6)
        ax.set_title(f"{label} C = {float(snap['C'][s]):.2f}, broken {int(snap['broken'][s].sum())}", fontsize=8)
    return _save(fig, path)


def _band(ax, run: Run, members: list[dict], column: str, label: str, color=None):
    """Median over seeds on a common C grid, with the min-max band of the seeds."""
    curves = [run.curve(m["member"], column) for m in members]
    C_end = min(c[0][-1] for c in curves)
    grid = np.linspace(0, C_end, 800)
    ys = np.array([np.interp(grid, np.r_[0, C], np.r_[y[0] if column == "energy" else 0, y]) for C, y in curves])
    line, = ax.plot(grid, np.median(ys, 0), lw=1, label=label + (f" ({len(ys)} seeds)" if len(ys) > 1 else ""),
                    color=color)
    if len(ys) > 1:
        ax.fill_between(grid, ys.min(0), ys.max(0), alpha=0.25, color=line.get_color(), lw=0)


def _series(run: Run, key: str, column: str, ylabel: str, path: Path, title: str, logx=False) -> Path:
    fig = _figure(4.6, 3.2)
    ax = fig.add_axes([0.16, 0.15, 0.8, 0.75])
    for v in sorted({m[key] for m in run.members}):
        _band(ax, run, run.where(**{key: v}), column, f"{key} = {v:g}")
    ax.set_xlabel("C")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    if logx:
        ax.set_xscale("log")
    ax.legend(fontsize=7)
    return _save(fig, path)


# ----------------------------------------------------------------------------- the figures

def _fig07(runs, out):
    r = runs["fig07"]
    return {"images": [str(_patterns(r, [(0, s, "(" + "abcd"[s] + ")") for s in range(len(r.snapshot(0)["C"]))],
                                     out / "fig07.png", size=2.6))],
            "first_break_C": r.members[0]["first_break_C"], "cells": cell_stats(r, 0), "sticky": sticky_marks(r, 0)}


def _fig08_10(runs, out):
    r = runs["fig08_10"]
    a = _series(r, "tau", "energy", "total energy E", out / "fig08.png", "Fig. 8: energy, mu = 1, Cs = 0.5")
    b = _series(r, "tau", "n_broken", "broken triangles", out / "fig10.png", "Fig. 10: broken count, mu = 1, Cs = 0.5")
    zoom = _figure(4.6, 3.2)
    ax = zoom.add_axes([0.16, 0.15, 0.8, 0.75])
    for m in r.members:
        C, y = r.curve(m["member"], "n_broken")
        ax.plot(C, y, lw=1, label=f"tau = {m['tau']:g}")
    ax.set_xlim(0.95, 1.6)
    ax.set_xlabel("C")
    ax.set_ylabel("broken triangles")
    ax.set_title("Fig. 10, 0.95 <= C <= 1.6: steps at tau = 0.001", fontsize=9)
    ax.legend(fontsize=7)
    c = _save(zoom, out / "fig10_zoom.png")
    summary = {}
    for m in r.members:
        C, E = r.curve(m["member"], "energy")
        _, nb = r.curve(m["member"], "n_broken")
        k = int(np.argmax(E))
        done = C[np.argmax(nb >= 0.9 * nb[-1])]
        summary[f"tau={m['tau']:g}"] = dict(first_break_C=m["first_break_C"], E_max=float(E[k]), C_at_E_max=float(C[k]),
                                             E_end=float(E[-1]), n_broken_end=int(nb[-1]), C_90pct_broken=float(done),
                                             cells=cell_stats(r, m["member"]), sticky=sticky_marks(r, m["member"]),
                                             burst_share=burst_share(r, m["member"]), junctions=junctions(r, m["member"]))
    return {"images": [str(a), str(b), str(c)], "members": summary}


def _single(name, label):
    def fig(runs, out):
        r = runs[name]
        snaps = len(r.snapshot(0)["C"])
        path = _patterns(r, [(0, s, f"{label} ({chr(97 + s)})") for s in range(snaps)], out / f"{name}.png")
        return {"images": [str(path)], "first_break_C": r.members[0]["first_break_C"], "cells": cell_stats(r, 0),
                "junctions": junctions(r, 0), "burst_share": burst_share(r, 0, hi=float(r.snapshot(0)["C"][-1]))}
    return fig


def _fig12_15(runs, out):
    r = runs["fig12_15"]
    seed0 = min(m["seed"] for m in r.members)
    pick = lambda Cs: next(m["member"] for m in r.where(Cs=Cs, seed=seed0))
    im = [_patterns(r, [(pick(max(m["Cs"] for m in r.members)), -1, "Fig. 12")], out / "fig12.png"),
          _patterns(r, [(pick(min(m["Cs"] for m in r.members)), -1, "Fig. 13")], out / "fig13.png"),
          _series(r, "Cs", "n_broken", "broken triangles", out / "fig14.png", "Fig. 14: L = 20 sqrt 2, tau = 0.01")]
    Cs = np.array([m["Cs"] for m in r.members])
    nb = np.array([m["n_broken_final"] for m in r.members], float)
    fit = np.polyfit(Cs, nb, 1)
    resid = nb - np.polyval(fit, Cs)
    fig = _figure(4.6, 3.2)
    ax = fig.add_axes([0.16, 0.15, 0.8, 0.75])
    ax.plot(Cs, nb, "o", ms=3, alpha=0.6, label="layers (seeds)")
    xs = np.unique(Cs)
    ax.errorbar(xs, [nb[Cs == x].mean() for x in xs], [nb[Cs == x].std() for x in xs], fmt="s", ms=4, capsize=3,
                label="mean +- sd")
    ax.plot(xs, np.polyval(fit, xs), "k-", lw=1, label=f"fit {fit[0]:.0f} Cs + {fit[1]:.0f}")
    ax.set_xlabel("Cs")
    ax.set_ylabel("broken triangles at C_end")
    ax.set_title("Fig. 15: final broken count against Cs", fontsize=9)
    ax.legend(fontsize=7)
    im.append(_save(fig, out / "fig15.png"))
    per = {f"Cs={x:g}": dict(mean=float(nb[Cs == x].mean()), sd=float(nb[Cs == x].std()), n=int((Cs == x).sum()),
                             first_break_C=[m["first_break_C"] for m in r.where(Cs=x)],
                             cells=[cell_stats(r, m["member"]) for m in r.where(Cs=x)]) for x in xs}
    return {"images": [str(p) for p in im], "fit_slope": float(fit[0]), "fit_intercept": float(fit[1]),
            "residual_rms": float(np.sqrt((resid ** 2).mean())), "per_Cs": per}


def _fig16_17(runs, out):
    r = runs["fig16_17"]
    seed0 = min(m["seed"] for m in r.members)
    small = next(m["member"] for m in r.where(mu=min(m["mu"] for m in r.members), seed=seed0))
    a = _patterns(r, [(small, -1, "Fig. 16")], out / "fig16.png")
    b = _series(r, "mu", "n_broken", "broken triangles", out / "fig17.png", "Fig. 17: Cs = 0.5, tau = 0.01")
    per = {}
    for mu in sorted({m["mu"] for m in r.members}):
        ms = r.where(mu=mu)
        done = []
        for m in ms:
            C, nb = r.curve(m["member"], "n_broken")
            done.append(float(C[np.argmax(nb >= 0.9 * nb[-1])]) if nb[-1] > 0 else float("nan"))
        per[f"mu={mu:g}"] = dict(first_break_C=[m["first_break_C"] for m in ms],
                                 n_broken_end=[m["n_broken_final"] for m in ms], C_90pct_broken=done,
                                 cells=[cell_stats(r, m["member"]) for m in ms])
    return {"images": [str(a), str(b)], "per_mu": per}


def _fig18(runs, out):
    # the same config on the random lattice (= the scene of Fig. 7), so that overrides apply to both;
    # optional at full size, where Fig. 7's own run is that scene (it is compared when present)
    reg = runs["fig18"]
    rnd = runs.get("fig18_random") or runs.get("fig07")
    rnd_member = 0
    a = _patterns(reg, [(0, s, "Fig. 18") for s in range(len(reg.snapshot(0)["C"]))], out / "fig18.png")
    fig = _figure(4.6, 3.2)
    ax = fig.add_axes([0.14, 0.15, 0.82, 0.75])
    res = {}
    pairs = [(reg, 0, "regular (Fig. 18)")] + ([(rnd, rnd_member, "random (Fig. 7 scene)")] if rnd else [])
    for r, member, label in pairs:
        lat, snap = r.lattice(0), r.snapshot(member)
        ang = crack_angles(lat["points"], lat["triangles"], snap["broken"][-1], r.spacing)
        ax.hist(ang, bins=36, range=(0, 180), density=True, histtype="step", lw=1.2,
                label=f"{label}: |<e^6i theta>| = {hexatic(ang):.2f}, |<e^12i theta>| = "
                      f"{abs(np.exp(12j * np.radians(ang)).mean()) if len(ang) else float('nan'):.2f}")
        # the lattice's symmetry axes are its edge directions (0, 60, 120) and their normals (30, 90, 150):
        # a zig-zag crack across the rows runs along a normal; |<exp(12 i theta)>| counts both families
        axes = float(np.mean(np.min(np.abs((ang[:, None] % 30.0) - [0.0, 30.0]), axis=1) <= 5)) if len(ang) else None
        res[label] = dict(n_directions=len(ang), hexatic=hexatic(ang), share_within_5deg_of_axes=axes,
                          order12=float(np.abs(np.exp(12j * np.radians(ang)).mean())) if len(ang) else None,
                          share_within_5deg_of_lattice=float(np.mean(np.min(np.abs(((ang[:, None] - [0, 60, 120, 180])
                                                                                     )), axis=1) <= 5)) if len(ang) else None)
    for x in range(0, 181, 30):
        ax.axvline(x, color="grey", lw=0.5, ls=":" if x % 60 == 0 else "--")
    ax.set_xlabel("local crack direction (degrees)")
    ax.set_ylabel("density")
    ax.set_title("crack directions at C_end (edges 0, 60, 120; their normals 30, 90, 150)", fontsize=8)
    ax.legend(fontsize=7)
    b = _save(fig, out / "fig18_angles.png")
    return {"images": [str(a), str(b)], "angles": res, "cells": cell_stats(reg, 0)}


FIRSTBREAK_RUNS = ("firstbreak_n50", "firstbreak_n100", "firstbreak_n200", "firstbreak_n50_tau0", "firstbreak_n100_L2")


def _firstbreak(runs, out):
    fig = _figure(8.4, 3.4)
    ax, bx = fig.add_axes([0.1, 0.15, 0.48, 0.75]), fig.add_axes([0.66, 0.15, 0.3, 0.75])
    res = {}
    names = [n for n in FIRSTBREAK_RUNS if n in runs]
    for k, name in enumerate(names):
        r = runs[name]
        la, mo = r.cfg["lattice"], r.cfg["model"]
        fb = [m["first_break_C"] for m in r.members]
        sites = [first_break_site(r, m["member"]) for m in r.members if np.isfinite(m["first_break_C"])]
        label = f"n = {la['n']}, L = {la['L']:.4g}, tau = {mo['tau']:g}"
        ax.plot(np.full(len(fb), k), fb, "o", ms=4, alpha=0.7)
        ax.plot([k + 0.15], [_fixed_bottom_first_break(la["L"], r.members[0]["mu"])], "kx", ms=6,
                label="1D strip, fixed bottom" if k == 0 else None)
        if sites:
            bx.plot(*np.array(sites).T, "o", ms=4, alpha=0.7, label=label)
        res[name] = dict(n=la["n"], L=la["L"], tau=mo["tau"], first_break_C=fb, sites_over_half_L=sites,
                         fixed_bottom_1d=_fixed_bottom_first_break(la["L"], r.members[0]["mu"]))
    ax.set_xticks(range(len(names)), [n.replace("firstbreak_", "") for n in names], fontsize=7)
    ax.set_ylabel("C of the first break")
    ax.legend(fontsize=7)
    ax.set_title("first break, 5 lattice seeds per run (mu = 1, Cs = 0.5)", fontsize=9)
    bx.set_xlim(-1, 1)
    bx.set_ylim(-1, 1)
    bx.set_aspect("equal")
    bx.set_title("where (units of L/2 from the centre)", fontsize=8)
    bx.legend(fontsize=5, loc="lower left")
    return {"images": [str(_save(fig, out / "firstbreak.png"))], "runs": res}


def _fixed_bottom_first_break(L: float, mu: float) -> float:
    """The 1D fixed-bottom first-break rate for a cell of half-size L/2, decay length sqrt((kappa+mu)/k2).

    A straight, infinitely long strip of width L on a sticky bottom: across the strip the
    displacement obeys (kappa + mu) u'' = k2 u (plane strain in the layer's plane, e_xx only),
    so the 1D closed form of eq. `crack contraction without slip` applies with q = sqrt(k2/(kappa+mu))
    (torchcrack.oned.theory.first_break_rate_fixed, s_b = 1)."""
    from ..oned import theory as t1
    return float(t1.first_break_rate_fixed(np.sqrt(1.0 / (1.0 + mu)) * L / 2, 1.0))


def _crackspeed(runs, out):
    r = runs["crackspeed"]
    rows = []
    for m in r.members:
        bs = crackspeed.of_removals(r.lattice(m["seed"]), r.removals(m["member"]), r.spacing)
        # the first crack of a layer grows at nearly the same C (its first break) whatever tau and
        # mu, which is what the theory's "at fixed C / C_th" asks; later branches grow at
        # other C and in the stress left by earlier cracks (their median is kept beside it)
        first = [b for b in bs if b.first == 0]
        rows.append(dict(mu=m["mu"], tau=m["tau"], seed=m["seed"], speed=first[0].speed if first else float("nan"),
                         median_branch_speed=crackspeed.layer_speed(bs), n_branches=len(bs),
                         first_break_C=m["first_break_C"], first_growth_end_C=first[0].end_C if first else float("nan")))
    mus, taus = sorted({x["mu"] for x in rows}), sorted({x["tau"] for x in rows})
    fig = _figure(8.4, 3.4)
    ax, bx = fig.add_axes([0.08, 0.15, 0.4, 0.72]), fig.add_axes([0.58, 0.15, 0.4, 0.72])
    fits = {}
    for mu in mus:
        sel = [x for x in rows if x["mu"] == mu]
        t = np.array([x["tau"] for x in sel])
        v = np.array([x["speed"] for x in sel])
        line = ax.plot(t, v, "o", ms=3, alpha=0.5)[0]
        med = [np.nanmedian(v[t == tt]) if np.isfinite(v[t == tt]).any() else np.nan for tt in taus]
        ax.plot(taus, med, "-", color=line.get_color(), lw=1, label=f"mu = {mu:g}")
        good = np.isfinite(v) & (v > 0)
        if len(set(t[good])) >= 2:
            slope, se, sd = crackspeed.fit_power(t[good], v[good], groups=np.array([x["seed"] for x in sel])[good])
            fits[f"mu={mu:g}"] = dict(slope=slope, stderr=se, bootstrap_sd=sd, n=int(good.sum()))
        ref = np.nanmedian(v[t == taus[len(taus) // 2]]) if np.isfinite(v[t == taus[len(taus) // 2]]).any() else np.nan
        ax.plot(taus, ref * taus[len(taus) // 2] / np.array(taus), ":", color=line.get_color(), lw=1)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("tau")
    ax.set_ylabel("first crack's tip speed (length / unit C)")
    ax.set_title("measured (points, median line); theory 1/tau (dotted)", fontsize=8)
    ax.legend(fontsize=7)
    mu_grid = np.logspace(np.log10(min(mus)), np.log10(max(mus)), 50)
    for tau in taus:
        sel = [x for x in rows if x["tau"] == tau]
        mu_a = np.array([x["mu"] for x in sel])
        v = np.array([x["speed"] for x in sel])
        line = bx.plot(mu_a, v, "o", ms=3, alpha=0.5)[0]
        med = np.array([np.nanmedian(v[mu_a == m]) if np.isfinite(v[mu_a == m]).any() else np.nan for m in mus])
        bx.plot(mus, med, "-", color=line.get_color(), lw=1, label=f"tau = {tau:g}")
        if np.isfinite(med[-1]):
            bx.plot(mu_grid, med[-1] * theory.speed_ratio_mu(mu_grid, mus[-1]), ":", color=line.get_color(), lw=1)
    bx.set_xscale("log")
    bx.set_yscale("log")
    bx.set_xlabel("mu")
    bx.set_title("theory F+(0)^2 dependence, anchored at mu = 1 (dotted)", fontsize=8)
    bx.legend(fontsize=7)
    good = [x for x in rows if np.isfinite(x["speed"]) and x["speed"] > 0]
    pooled = None
    if len({x["tau"] for x in good}) >= 2:
        # one exponent for all mu: log v = p log tau + a_mu, by fitting v / (median over tau at that mu)
        norm = np.array([x["speed"] / np.exp(np.mean([np.log(y["speed"]) for y in good if y["mu"] == x["mu"]]))
                         for x in good])
        slope, se, sd = crackspeed.fit_power(np.array([x["tau"] for x in good]), norm,
                                             groups=np.array([x["seed"] for x in good]))
        pooled = dict(slope=slope, stderr=se, bootstrap_sd=sd, n=len(good))
    return {"images": [str(_save(fig, out / "crackspeed.png"))], "layers": rows, "tau_exponent_per_mu": fits,
            "tau_exponent_pooled": pooled, "theory_exponent": -1.0,
            "theory_mu_ratio": {f"mu={m:g}": float(theory.speed_ratio_mu(m)) for m in mus}}


FIGURES: dict[str, tuple[tuple[RunSpec, ...], Callable]] = {
    "fig07": ((RunSpec("fig07", "fig07.toml"),), _fig07),
    "fig08_10": ((RunSpec("fig08_10", "fig08_10.toml"),), _fig08_10),
    "fig09": ((RunSpec("fig09", "fig09.toml"),), _single("fig09", "Fig. 9")),
    "fig11": ((RunSpec("fig11", "fig11.toml"),), _single("fig11", "Fig. 11")),
    "fig12_15": ((RunSpec("fig12_15", "fig12_15.toml"),), _fig12_15),
    "fig16_17": ((RunSpec("fig16_17", "fig16_17.toml"),), _fig16_17),
    "fig18": ((RunSpec("fig18", "fig18.toml"),
               RunSpec("fig18_random", "fig18.toml", ('lattice.kind="random"', "lattice.jitter=0.5"), optional=True),
               RunSpec("fig07", "fig07.toml", optional=True)), _fig18),
    "firstbreak": ((RunSpec("firstbreak_n50", "firstbreak.toml", ("lattice.n=50",)),
                    RunSpec("firstbreak_n100", "firstbreak.toml"),
                    RunSpec("firstbreak_n200", "firstbreak.toml", ("lattice.n=200", "run.C_end=1.02"), optional=True),
                    RunSpec("firstbreak_n50_tau0", "firstbreak.toml", ("lattice.n=50", "model.tau=0.0", "run.C_end=1.03")),
                    RunSpec("firstbreak_n100_L2", "firstbreak.toml", (f"lattice.L={L2}", "run.C_end=1.003"))),
                   _firstbreak),
    "crackspeed": ((RunSpec("crackspeed", "crackspeed.toml"),), _crackspeed),
}


def make(out: str | Path = "runs/figures", quick: bool = False, only: list[str] | None = None,
         overrides: tuple[str, ...] = (), log: Callable[[str], None] = lambda s: None) -> dict:
    """Run what is missing and draw the figures; return (and write to out/summary.json) their numbers.

    Args:
        out: output directory: run directories in ``out/runs/``, images and summary.json in ``out``.
        quick: the reduced runs (module docstring), for CI and a first look.
        only: figure names (keys of FIGURES) to make; None: all.
        overrides: ``section.key=value`` applied to every run of the selected figures.
        log: receives one line per run started and per figure drawn.
    Returns:
        {figure: {"images": [paths], ...numbers...}}.
    Raises:
        ValueError for an unknown figure name; config_mod.ConfigError for a bad override;
        FileExistsError when a run directory holds another config.
    """
    names = list(FIGURES) if not only else list(only)
    bad = [n for n in names if n not in FIGURES]
    if bad:
        raise ValueError(f"unknown figure {bad[0]!r}; choose from {', '.join(FIGURES)}")
    out = Path(out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    # resolve every config first: a bad override fails before anything runs
    for n in names:
        for spec in FIGURES[n][0]:
            resolve(spec, quick, tuple(overrides))
    summary_path = out / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    for n in names:
        specs, draw = FIGURES[n]
        runs = {}
        for s in specs:
            if s.optional and not quick and not paths.manifest(out / "runs" / s.name).exists():
                log(f"{n}: skipping optional run {s.name}; make it with torchcrack run configs/paper/{s.config} "
                    f"--out {out / 'runs' / s.name} " + " ".join(f"--set {o}" for o in s.overrides + tuple(overrides)))
                continue
            runs[s.name] = Run.read(ensure_run(s, out / "runs", quick, tuple(overrides), log))
        summary[n] = dict(draw(runs, out), quick=quick, overrides=list(overrides),
                          wall_seconds={k: json.loads(paths.manifest(out / "runs" / k).read_text())
                                        ["wall_seconds"] for k in runs})
        log(f"{n}: {', '.join(summary[n]['images'])}")
        with atomic.replace(summary_path) as f:
            json.dump(summary, f, indent=1, default=float)
    return {n: summary[n] for n in names}
