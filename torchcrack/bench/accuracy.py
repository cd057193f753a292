"""Cost and error of each numerical knob against a tightly converged reference run.

One lattice, one seed, one layer (batch 1, so a wall time belongs to one setting). The
reference runs with tight settings (:data:`REFERENCE`); every other case deviates from
the default ``tc.Settings()`` in one knob (or in a few, the combinations). Errors of a
case against the reference, all at the end of the run C_end unless said otherwise:

- ``first_break_err``: |C_first_break - C_first_break_ref| (shrinking-rate units);
- ``nbroken_l1``: integral over [0, C_end] of |f(C) - f_ref(C)| dC, f = n_broken / M the
  broken fraction as a step function of C (value of the last accepted step); units of C;
- ``iou``: |A & A_ref| / |A | A_ref| of the final broken masks (1 when both are empty;
  empty when the case runs on another lattice, where triangles do not correspond);
- ``energy_rel_l1``: integral of |E - E_ref| over C divided by the integral of |E_ref|,
  E linearly interpolated on a common grid of C (E = 0 at C = 0);
- ``cells_diff``: crack cells (>= MIN_CELL triangles) at C_end minus the reference's.

Lattice knobs (``n``, ``site_area``) go to :func:`torchcrack.make_lattice`; a case with
another n runs on another lattice of the same L and seed, so only statistics compare.

Output in ``out_dir``: ``accuracy.csv`` (one row per case, :data:`COLUMNS`),
``accuracy.md`` (table, machine, reference, presets) and ``accuracy.png`` (time versus
error, Pareto front marked).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import Layers, Settings, make_lattice, simulate
from ..data.observables import cells
from . import report

REFERENCE = dict(cg_tol=1e-10, dt_max=1e-4, locate="interpolation", slip_iters=2, integrator="exact")
# the quick mode is a smoke test: a looser reference step keeps it well under a minute
QUICK_REFERENCE = dict(REFERENCE, dt_max=5e-4)
MIN_CELL = 5            # triangles; smaller components are crumbs, not cells
# the scalar error of the Pareto front and the presets: the final pattern's mismatch. The
# statistics (n_broken L1, cells) barely separate the settings, while the pattern does:
# which triangle breaks first is decided by the knobs, and the rest follows from it
ERROR_KEY = "one_minus_iou"
COLUMNS = ["case", "group", "overrides", "status", "wall_s", "steps", "solves", "cg_iters_mean",
           "n_triangles", "first_break_C", "n_broken", "n_cells", "first_break_err", "nbroken_l1",
           "iou", "one_minus_iou", "energy_rel_l1", "cells_diff", "iou_vs_default", "pareto"]


@dataclass(frozen=True)
class Scene:
    """The physical scene of the benchmark (scaled units of SPEC §1)."""

    n: int
    L: float
    C_end: float
    seed: int = 0
    mu: float = 1.0
    tau: float = 0.01
    Cs: float = 0.5


# Fig. 7's parameters (mu = 1, tau = 0.01, Cs = 0.5) on a smaller lattice: at n = 40,
# L = 8 sqrt(2) the first break comes near C = 1.05 and ~10 cells form by C = 2-2.5
FULL_SCENE = Scene(n=40, L=8 * math.sqrt(2), C_end=2.0)
QUICK_SCENE = Scene(n=16, L=8.0, C_end=1.3)


@dataclass(frozen=True)
class Case:
    """One benchmarked setting: overrides of ``Settings()`` and of ``make_lattice``'s arguments."""

    name: str
    group: str                       # "reference" | "knob" | "combination"
    settings: dict = field(default_factory=dict)
    lattice: dict = field(default_factory=dict)

    @property
    def overrides(self) -> str:
        d = {**self.settings, **self.lattice}
        return " ".join(f"{k}={v}" for k, v in d.items()) or "(defaults)"


def cases(scene: Scene, quick: bool) -> list[Case]:
    """The reference, each knob alone, then a few combinations (quick: a handful)."""
    ref = Case("reference", "reference", dict(QUICK_REFERENCE if quick else REFERENCE))
    if quick:
        return [ref, Case("default", "knob"), Case("float32", "knob", dict(dtype="float32")),
                Case("bisection", "knob", dict(locate="bisection")),
                Case(f"n={scene.n + 4}", "knob", lattice=dict(n=scene.n + 4))]
    knobs = [
        Case("default", "knob"),
        Case("cg_tol=1e-4", "knob", dict(cg_tol=1e-4)),
        Case("cg_tol=1e-8", "knob", dict(cg_tol=1e-8)),
        Case("cg_rule=initial", "knob", dict(cg_rule="initial")),
        Case("float32", "knob", dict(dtype="float32")),
        Case("dt_max=3e-4", "knob", dict(dt_max=3e-4)),
        Case("dt_max=1e-4", "knob", dict(dt_max=1e-4)),
        Case("exact", "knob", dict(integrator="exact")),
        Case("bisection", "knob", dict(locate="bisection")),
        Case("jacobi", "knob", dict(preconditioner="jacobi")),
        Case("slip_iters=1", "knob", dict(slip_iters=1)),
        Case("slip_iters=2", "knob", dict(slip_iters=2)),
        Case("lumped", "knob", lattice=dict(site_area="lumped")),
        Case(f"n={round(scene.n * 0.75)}", "knob", lattice=dict(n=round(scene.n * 0.75))),
        Case(f"n={round(scene.n * 1.5)}", "knob", lattice=dict(n=round(scene.n * 1.5))),
    ]
    combos = [
        Case("bisection+slip1", "combination", dict(locate="bisection", slip_iters=1)),
        Case("exact+slip1", "combination", dict(integrator="exact", slip_iters=1)),
        Case("slip1+dt3e-4", "combination", dict(slip_iters=1, dt_max=3e-4)),
        Case("cg1e-4+slip1", "combination", dict(cg_tol=1e-4, slip_iters=1)),
        Case("float32+cg1e-4+jacobi", "combination", dict(dtype="float32", cg_tol=1e-4, preconditioner="jacobi")),
    ]
    # the default again at the end: the spread of its two wall times is the timing noise
    return [ref] + knobs + combos + [Case("default (repeat)", "repeat")]


@dataclass
class Outcome:
    """What one case produced (numpy; curves over its accepted steps, shape (K,))."""

    wall: float
    status: str
    C: np.ndarray
    n_broken: np.ndarray
    energy: np.ndarray
    broken: np.ndarray          # (M,) bool at C_end
    n_triangles: int
    n_cells: int
    first_break: float
    solves: int
    cg_iters: np.ndarray


def run_case(scene: Scene, case: Case) -> Outcome:
    """Build the case's lattice, simulate one layer to C_end, and collect its curves."""
    lat = make_lattice("random", **{**dict(n=scene.n, L=scene.L, jitter=0.5, seed=scene.seed), **case.lattice})
    settings = Settings(C_end=scene.C_end, **case.settings)
    t = time.perf_counter()   # includes operator and factor setup: the cost a user pays
    res = simulate(lat, Layers.of(scene.mu, scene.tau, scene.Cs), settings)
    wall = time.perf_counter() - t
    s = res.series
    broken = ~res.state.alive[0].numpy()
    return Outcome(wall=wall, status=res.status[0], C=s["C"].astype(float), n_broken=s["n_broken"].astype(float),
                   energy=s["energy"].astype(float), broken=broken, n_triangles=lat.n_triangles,
                   n_cells=cells(lat, broken, MIN_CELL).n_cells, first_break=float(res.first_break_C[0]),
                   solves=res.solves, cg_iters=s["cg_iters"].astype(float))


def step_l1(Ca: np.ndarray, fa: np.ndarray, Cb: np.ndarray, fb: np.ndarray, C_end: float) -> float:
    """Integral over [0, C_end] of |fa - fb| for two step functions (value f[k] on [C[k], C[k+1]), 0 before C[0])."""
    grid = np.unique(np.concatenate([[0.0, C_end], Ca[Ca < C_end], Cb[Cb < C_end]]))

    def value(C, f):
        i = np.searchsorted(C, grid[:-1], side="right") - 1
        return np.where(i >= 0, f[np.clip(i, 0, None)] if len(f) else 0.0, 0.0)

    return float(np.sum(np.abs(value(Ca, fa) - value(Cb, fb)) * np.diff(grid)))


def energy_rel_l1(a: Outcome, ref: Outcome, C_end: float, points: int = 4001) -> float:
    """L1 of E - E_ref over [0, C_end] relative to the L1 of E_ref (E interpolated linearly, E(0) = 0)."""
    grid = np.linspace(0.0, C_end, points)
    Ea = np.interp(grid, np.r_[0.0, a.C], np.r_[0.0, a.energy])
    Er = np.interp(grid, np.r_[0.0, ref.C], np.r_[0.0, ref.energy])
    return float(np.trapezoid(np.abs(Ea - Er), grid) / np.trapezoid(np.abs(Er), grid))


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two bool masks; 1.0 when both are empty."""
    union = np.logical_or(a, b).sum()
    return 1.0 if union == 0 else float(np.logical_and(a, b).sum() / union)


def compare(a: Outcome, ref: Outcome, C_end: float, same_lattice: bool) -> dict:
    """The error columns of a case against the reference (see the module docstring)."""
    return dict(
        first_break_err=abs(a.first_break - ref.first_break),   # nan when either never broke
        nbroken_l1=step_l1(a.C, a.n_broken / a.n_triangles, ref.C, ref.n_broken / ref.n_triangles, C_end),
        iou=iou(a.broken, ref.broken) if same_lattice else math.nan,
        one_minus_iou=1 - iou(a.broken, ref.broken) if same_lattice else math.nan,
        energy_rel_l1=energy_rel_l1(a, ref, C_end),
        cells_diff=a.n_cells - ref.n_cells)


def pareto(cost: np.ndarray, error: np.ndarray) -> np.ndarray:
    """(R,) bool: points not dominated (another with cost <= and error <= , one of them <)."""
    cost, error = np.asarray(cost, float), np.asarray(error, float)
    ok = np.isfinite(cost) & np.isfinite(error)
    front = np.zeros(len(cost), bool)
    for i in np.nonzero(ok)[0]:
        dom = ok & (cost <= cost[i]) & (error <= error[i]) & ((cost < cost[i]) | (error < error[i]))
        front[i] = not dom.any()
    return front


def presets(rows: list[dict]) -> dict[str, dict]:
    """Pick the presets from the measured rows (same-lattice, completed knob/combination cases).

    - ``default``: the most accurate case costing at most 1.1x the current default
      (the same cost within the timing noise);
    - ``fast``: the fastest case whose error is at most twice the chosen default's;
    - ``accurate``: the most accurate case costing at most 4x the chosen default.
    Errors are ``ERROR_KEY``; ties in error go to the cheaper case.
    """
    pool = [r for r in rows if r["group"] in ("knob", "combination") and r["status"] == "complete"
            and math.isfinite(r[ERROR_KEY])]
    base = next((r for r in pool if r["case"] == "default"), None)
    if base is None:
        return {}

    def best(limit):
        return min((r for r in pool if r["wall_s"] <= limit), key=lambda r: (r[ERROR_KEY], r["wall_s"]))

    default = best(1.1 * base["wall_s"])
    fast = min((r for r in pool if r[ERROR_KEY] <= 2 * default[ERROR_KEY]), key=lambda r: r["wall_s"])
    return dict(fast=fast, default=default, accurate=best(4 * default["wall_s"]))


def _plot(path: Path, rows: list[dict], title: str) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.6))
    FigureCanvasAgg(fig)
    panels = [("one_minus_iou", "1 - IoU of the final broken mask"), ("nbroken_l1", "n_broken L1 error (broken fraction x C)")]
    for k, (key, label) in enumerate(panels):
        ax = fig.add_subplot(1, 2, k + 1)
        pts = [r for r in rows if r["group"] != "reference" and r["status"] == "complete"
               and math.isfinite(r.get(key, math.nan))]
        if not pts:
            continue
        t = np.array([r["wall_s"] for r in pts])
        e = np.array([r[key] for r in pts])
        floor = max(np.min(e[e > 0]) / 3, 1e-12) if (e > 0).any() else 1e-6
        e_plot = np.maximum(e, floor)      # zero error drawn at the floor of the log axis
        front = pareto(t, e)
        ax.scatter(t[~front], e_plot[~front], c="tab:blue", s=22, label="case")
        order = np.argsort(t[front])
        ax.plot(t[front][order], e_plot[front][order], "o-", c="tab:red", ms=6, label="Pareto front")
        for r, x, y in zip(pts, t, e_plot):
            ax.annotate(r["case"], (x, y), fontsize=6, xytext=(3, 2), textcoords="offset points")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("wall time per run [s]")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    with report.atomic.replace(path, "wb") as f:
        fig.savefig(f, format="png", dpi=120)


def run(out_dir: str | Path, *, quick: bool = False, progress: bool = True) -> dict:
    """Run every case, write accuracy.csv/.md/.png into out_dir, return a summary dict."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    say = report.Progress(progress, "bench accuracy")
    scene = QUICK_SCENE if quick else FULL_SCENE
    todo = cases(scene, quick)
    t_all = time.perf_counter()
    rows, ref, masks = [], None, {}
    for i, case in enumerate(todo):
        o = run_case(scene, case)
        if ref is None:
            if o.status != "complete":
                raise RuntimeError(f"the reference run failed: {o.status}")
            ref = o
        same = not case.lattice.get("n") or case.lattice["n"] == scene.n
        err = compare(o, ref, scene.C_end, same)
        rows.append(dict(case=case.name, group=case.group, overrides=case.overrides, status=o.status,
                         wall_s=o.wall, steps=len(o.C), solves=o.solves,
                         cg_iters_mean=float(o.cg_iters.mean()) if len(o.cg_iters) else math.nan,
                         n_triangles=o.n_triangles, first_break_C=o.first_break, n_broken=int(o.broken.sum()),
                         n_cells=o.n_cells, **err))
        say(f"[{i + 1}/{len(todo)}] {case.name}: {o.wall:.1f} s, {o.status}, first break {o.first_break:.4g}, "
            f"broken {int(o.broken.sum())}, n_broken L1 {err['nbroken_l1']:.3g}, IoU {err['iou']:.3g}")
        masks[case.name] = o.broken if same else None
    # does a knob change the pattern against today's default (not only against the reference)?
    for r in rows:
        m, d = masks[r["case"]], masks.get("default")
        r["iou_vs_default"] = iou(m, d) if m is not None and d is not None else math.nan
    total = time.perf_counter() - t_all
    chosen = write(out, scene, rows, quick, total)
    return dict(cases=len(rows), seconds=round(total, 1), reference_s=round(rows[0]["wall_s"], 1),
                default_s=round(next(r["wall_s"] for r in rows if r["case"] == "default"), 2),
                **{f"preset_{k}": v["case"] for k, v in chosen.items()},
                files="accuracy.csv accuracy.md accuracy.png")


def write(out: Path, scene: Scene, rows: list[dict], quick: bool, total: float) -> dict:
    """Mark the Pareto front, choose the presets, write accuracy.csv/.md/.png; return the presets."""
    front = pareto([r["wall_s"] for r in rows], [r[ERROR_KEY] if r["group"] != "reference" else math.nan
                                                  for r in rows])
    for r, f in zip(rows, front):
        r["pareto"] = bool(f)
    chosen = presets(rows)
    report.write_csv(out / "accuracy.csv", rows, COLUMNS)
    report.write_text(out / "accuracy.md", _markdown(scene, rows, chosen, quick, total))
    _plot(out / "accuracy.png", rows, f"Cost vs error, n = {scene.n}, L = {scene.L:.3g}, C_end = {scene.C_end:g}, "
          f"mu = {scene.mu}, tau = {scene.tau}, Cs = {scene.Cs}, seed {scene.seed}")
    return chosen


def _markdown(scene: Scene, rows: list[dict], chosen: dict, quick: bool, total: float) -> str:
    ref = QUICK_REFERENCE if quick else REFERENCE
    lines = [f"# Accuracy versus cost of the numerical settings{' (quick)' if quick else ''}", "",
             f"Scene: random lattice n = {scene.n}, L = {scene.L:.6g}, seed {scene.seed}; mu = {scene.mu}, "
             f"tau = {scene.tau}, Cs = {scene.Cs}; one layer from C = 0 to C_end = {scene.C_end:g}.",
             f"Reference: `Settings({', '.join(f'{k}={v!r}' for k, v in ref.items())})`; every other case "
             f"deviates from `Settings()` (dt_max 1e-3, cg_tol 1e-6, euler, interpolation, factor, float64, slip_iters 0) "
             f"in the overrides listed.", "",
             f"Machine: {report.machine()}.", f"Whole benchmark: {total:.0f} s.", "",
             f"Errors against the reference: first-break C (abs), n_broken L1 = integral over [0, C_end] of "
             f"|n/M - n_ref/M_ref| dC, IoU of the final broken masks (empty across lattices), energy relative "
             f"L1 over C, crack cells (>= {MIN_CELL} triangles) minus the reference's; 'IoU vs default': of the final mask against the default case's (does the knob change the pattern at all?); 'default (repeat)': the default run again at the end, its wall time against the first one's shows the timing noise. Wall time includes setup "
             f"(operator, factorization). Pareto: not dominated in (wall time, {ERROR_KEY} = 1 - IoU). One seed: the errors "
             f"of a chaotic pattern are single samples, not averages.", ""]
    lines += report.md_table(rows, [("case", "case"), ("overrides", "overrides"), ("status", "status"),
                                    ("wall_s", "wall s"), ("steps", "steps"), ("solves", "solves"),
                                    ("cg_iters_mean", "CG it/step"), ("first_break_C", "first break C", 6),
                                    ("n_broken", "broken"), ("n_cells", "cells"),
                                    ("first_break_err", "dC first break"), ("nbroken_l1", "n_broken L1"),
                                    ("iou", "IoU"), ("energy_rel_l1", "energy rel L1"),
                                    ("cells_diff", "d cells"), ("iou_vs_default", "IoU vs default"),
                                    ("pareto", "Pareto")])
    lines += ["", "## Proposed presets", "",
              "Chosen by rule from the table above (same lattice, completed cases; see `presets()` in "
              f"torchcrack/bench/accuracy.py), error = {ERROR_KEY}: default = most accurate case costing <= 1.1x the "
              "current default; fast = fastest with error <= 2x that; accurate = most accurate costing <= 4x default. "
              "Wall times on a shared machine vary by tens of percent.", ""]
    if chosen:
        lines += report.md_table([dict(preset=k, **v) for k, v in chosen.items()],
                                 [("preset", "preset"), ("case", "case"), ("overrides", "Settings overrides"),
                                  ("wall_s", "wall s"), ("iou", "IoU"), ("nbroken_l1", "n_broken L1"),
                                  ("first_break_err", "dC first break"), ("energy_rel_l1", "energy rel L1")])
    else:
        lines.append("(no preset: the default case did not complete)")
    return "\n".join(lines) + "\n"
