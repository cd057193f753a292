"""Issue 10's calm-pass targets: torchcrack's calm window against a plain step measured beside it.

The issue states its targets against "a plain numpy/scipy step of the same model that does solve
(one splu solve per step)". That step is the expert's script (:mod:`torchcrack.bench.expert`) with
``factor="splu"``: numpy around scipy's ``splu`` with its defaults, one solve per step. Two
stricter bars are measured and printed beside it, without a verdict: the same script with ``splu``
in torchcrack's SuperLU options (``"splu-symmetric"``: half the fill, a solve about 0.65x as dear at
n = 40) and with its CHOLMOD factor (``"cholmod"``, where scikit-sparse imports; a solve about 0.15x
as dear). Each plain step is timed on the same lattice and layer as the difference of
two runs (to ``window.CALM_C`` and ``steps`` steps of dt_max = 0.001 further), so that its setup and
factorization drop out; the median of ``reps`` such differences (a best-of of a difference is
biased low). torchcrack's side is the speed bench's calm window (``steps`` steps per layer from
``window.CALM_C``; nothing slips or breaks, each step tests the extrapolated guess with one product
with K, and most steps are taken several at a time by :mod:`torchcrack.loop.ahead`), best of ``reps``,
per layer-trial.
Targets: n = 10, B = 1 within 1.5x the plain step; n = 40, B = 16 at most 0.5x per layer.
"""
from __future__ import annotations

import dataclasses
import math
import statistics

from .. import make_lattice
from ..linalg import solvers
from ..model.operator import build
from . import expert, window

TARGETS = {(10, 1): 1.5, (40, 16): 0.5}     # (n, B) -> at most this x the plain step


def plain_step_ms(lat, p: window.Plan, steps: int, cpu: bool = False, factor: str = "splu") -> float:
    """ms per step of the expert's script with ``factor`` in the calm stretch; NaN if the difference
    is not positive."""
    kw = dict(mu=p.mu, tau=p.tau, Cs=p.Cs, factor=factor)
    short = expert.simulate(lat, C_end=window.CALM_C, **kw)
    long = expert.simulate(lat, C_end=window.CALM_C + 1e-3 * steps, **kw)
    if long.n_broken or long.series["n_slip"].any():
        raise RuntimeError("calm.plain_step_ms: the window is not calm (a slip or a break)")
    key = "cpu_s" if cpu else "wall_s"
    ms = 1e3 * (getattr(long, key) - getattr(short, key)) / (long.steps - short.steps)
    return ms if ms > 0 else math.nan


def calm_vs_plain(ns=(10, 40), batches=(1, 16), reps: int = 3, steps: int = 100, cpu: bool = False,
                  say=print) -> list[dict]:
    """Per (n, B): torchcrack's calm ms per layer-trial; the issue's plain step (splu) in ms, the
    ratio and the verdict where the issue sets a bound; the stricter plain steps (splu-symmetric,
    CHOLMOD: NaN where scikit-sparse does not import) and their ratios. ``cpu``: the plain steps by
    process time (the caller then times the windows by process time too, as
    ``benchmarks/calm_plain.py`` does)."""
    p = dataclasses.replace(window.FULL, passes=steps)
    factors = ("splu", "splu-symmetric") + (("cholmod",) if solvers.installed("cholmod") else ())
    rows = []
    for n in ns:
        lat = make_lattice("random", n, p.L, 0.5, 0)
        op = build(lat)
        calm, _ = window.warm_states(lat, op, p)
        best = {B: math.inf for B in batches}
        plains = {f: [] for f in factors}
        for _ in range(reps):        # alternating: the plain steps, then each batch
            for f in factors:
                plains[f].append(plain_step_ms(lat, p, steps, cpu, f))
            for B in batches:
                w = window.window(op, window.spread_layers(p, B), window.repeat(calm, B), p)
                best[B] = min(best[B], 1e3 * w["wall"] / max(w["solves"], 1))
        plain = {f: _median_finite(plains.get(f, [])) for f in ("splu", "splu-symmetric", "cholmod")}
        for B in batches:
            bound = TARGETS.get((n, B), math.nan)
            ratio = best[B] / plain["splu"]
            judged = math.isfinite(bound) and math.isfinite(ratio)
            rows.append(dict(n=n, sites=lat.n_sites, batch=B, calm_ms=best[B], plain_ms=plain["splu"], ratio=ratio,
                             bound=bound, met=bool(ratio <= bound) if judged else None,
                             symmetric_ms=plain["splu-symmetric"], symmetric_ratio=best[B] / plain["splu-symmetric"],
                             cholmod_ms=plain["cholmod"], cholmod_ratio=best[B] / plain["cholmod"]))
            r = rows[-1]
            say(f"calm n = {n}, B = {B}: {best[B]:.3f} ms per layer-trial; plain step with splu {plain['splu']:.3f} ms "
                f"({ratio:.2f}x), symmetric splu {r['symmetric_ms']:.3f} ms ({r['symmetric_ratio']:.2f}x), CHOLMOD "
                f"{r['cholmod_ms']:.3f} ms ({r['cholmod_ratio']:.2f}x)")
    return rows


def _median_finite(xs: list[float]) -> float:
    ok = [x for x in xs if math.isfinite(x)]
    return statistics.median(ok) if ok else math.nan


def target_lines(rows: list[dict]) -> list[str]:
    """The Targets section's lines for the (n, B) pairs the issue bounds."""
    out = []
    for r in rows:
        if not math.isfinite(r["bound"]):
            continue
        if r["met"] is None:
            out.append(f"- calm pass, n = {r['n']}, B = {r['batch']}: not measured (no positive timing of the "
                       "plain step: raise the window's steps).")
            continue
        verdict = "met" if r["met"] else "NOT met"
        strict = "".join(f"; against the stricter plain step with {name}, {r[k + '_ms']:.3f} ms, {r[k + '_ratio']:.2f}x"
                         for k, name in (("symmetric", "splu in symmetric mode"), ("cholmod", "CHOLMOD"))
                         if math.isfinite(r.get(k + "_ratio", math.nan)))
        out.append(f"- calm pass, n = {r['n']}, B = {r['batch']}: {r['calm_ms']:.3f} ms per layer-trial against the "
                   f"issue's plain step (one splu solve per step) of {r['plain_ms']:.3f} ms = {r['ratio']:.2f}x "
                   f"({verdict}: at most {r['bound']:g}x{strict}; \"Calm pass against a plain step\" below).")
    return out
