"""Issue 10's calm-pass targets: torchcrack's calm window against a plain step measured beside it.

The plain step is the expert's (:mod:`torchcrack.bench.expert`: numpy around one CHOLMOD factor,
one solve per step) on the same lattice and layer, timed as the difference of two runs (to
``speed.CALM_C`` and ``steps`` steps of dt_max = 0.001 further), so that its setup and
factorization drop out; the median of ``reps`` such differences (a best-of of a difference is
biased low). torchcrack's side is the speed bench's calm window (``steps`` steps per layer from
``speed.CALM_C``; nothing slips or breaks, each step tests the extrapolated guess with one product
with K, and most steps are taken several at a time by :mod:`torchcrack.ahead`), best of ``reps``,
per layer-trial. Needs scikit-sparse (the expert's factor).
Targets: n = 10, B = 1 within 1.5x the plain step; n = 40, B = 16 at most 0.5x per layer.
"""
from __future__ import annotations

import dataclasses
import math
import statistics

from .. import make_lattice
from ..operator import build
from . import expert, speed

TARGETS = {(10, 1): 1.5, (40, 16): 0.5}     # (n, B) -> at most this x the plain step


def plain_step_ms(lat, p: speed.Plan, steps: int, cpu: bool = False) -> float:
    """ms per step of the expert's script in the calm stretch; NaN if the difference is not positive."""
    kw = dict(mu=p.mu, tau=p.tau, Cs=p.Cs)
    short = expert.simulate(lat, C_end=speed.CALM_C, **kw)
    long = expert.simulate(lat, C_end=speed.CALM_C + 1e-3 * steps, **kw)
    if long.n_broken or long.series["n_slip"].any():
        raise RuntimeError("calm.plain_step_ms: the window is not calm (a slip or a break)")
    key = "cpu_s" if cpu else "wall_s"
    ms = 1e3 * (getattr(long, key) - getattr(short, key)) / (long.steps - short.steps)
    return ms if ms > 0 else math.nan


def calm_vs_plain(ns=(10, 40), batches=(1, 16), reps: int = 3, steps: int = 100, cpu: bool = False,
                  say=print) -> list[dict]:
    """Per (n, B): torchcrack's calm ms per layer-trial, the plain step's ms and their ratio, with
    the issue's bound where it sets one. ``cpu``: the plain step by process time (the caller then
    times the windows by process time too, as ``benchmarks/calm_plain.py`` does)."""
    p = dataclasses.replace(speed.FULL, passes=steps)
    rows = []
    for n in ns:
        lat = make_lattice("random", n, p.L, 0.5, 0)
        op = build(lat)
        calm, _ = speed.warm_states(lat, op, p)
        best = {B: math.inf for B in batches}
        plains = []
        for _ in range(reps):        # alternating: the plain step, then each batch
            plains.append(plain_step_ms(lat, p, steps, cpu))
            for B in batches:
                w = speed.window(op, speed.spread_layers(p, B), speed.repeat(calm, B), p)
                best[B] = min(best[B], 1e3 * w["wall"] / max(w["solves"], 1))
        ok = [x for x in plains if math.isfinite(x)]
        plain = statistics.median(ok) if ok else math.nan
        for B in batches:
            bound = TARGETS.get((n, B), math.nan)
            ratio = best[B] / plain
            judged = math.isfinite(bound) and math.isfinite(ratio)
            rows.append(dict(n=n, sites=lat.n_sites, batch=B, calm_ms=best[B], plain_ms=plain, ratio=ratio,
                             bound=bound, met=bool(ratio <= bound) if judged else None))
            say(f"calm n = {n}, B = {B}: {best[B]:.3f} ms per layer-trial, plain step {plain:.3f} ms ({ratio:.2f}x)")
    return rows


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
        out.append(f"- calm pass, n = {r['n']}, B = {r['batch']}: {r['calm_ms']:.3f} ms per layer-trial against a plain "
                   f"step of {r['plain_ms']:.3f} ms = {r['ratio']:.2f}x ({verdict}: at most {r['bound']:g}x; "
                   "the plain step is the expert's CHOLMOD script, \"Calm pass against a plain step\" below).")
    return out
