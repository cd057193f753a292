"""Designs of layers: which (mu, tau, Cs, seed) each member of a run gets.

Cartesian (the default): ``[sweep] mu, tau, Cs, seed`` are lists and the batch is their
product, in that order (mu slowest); a key left out takes the [model] / [lattice] value.

Random: ``[sweep] samples = N`` and a range per swept parameter, an inline table
``{min = ..., max = ..., log = false}`` (log = true: uniform in log, min > 0); parameters
without a range take the [model] value. Member i's values come from ``root_seed`` and i
alone: parameter k (mu 0, tau 1, Cs 2) is drawn from
``numpy.random.SeedSequence(entropy=root_seed, spawn_key=(i, k))``, the stream that
``SeedSequence(root_seed).spawn(i + 1)[i].spawn(k + 1)[k]`` gives (stream 3 is reserved,
stream 4 is the member's split, :mod:`torchcrack.data.splits`). So a member's values do not
depend on N, on the order members run, on chunks or workers, or on which members already
ran; adding a range leaves the other parameters' draws unchanged.

Lattices: every member shares the ``[lattice] seed`` lattice, so the members run in batches
of ``[run] batch_size`` (torchcrack.run.chunk groups members by lattice seed). A design that asks
for lattice seeds, ``[sweep] seed = [s0, s1, ...]``, deals them round robin: member i gets
``seed[i % len(seed)]`` (again i alone), and each seed's members share that seed's lattice.
A list with one seed per member gives every member its own lattice (and its own batch).
(Before issue 24 every member of a random design drew its own lattice seed; an interrupted run
directory of that time names other members and cannot be resumed by this code.)
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from ..base import rules
from ..base.rules import ConfigError

PARAMS = ("mu", "tau", "Cs")
STREAM = {"mu": 0, "tau": 1, "Cs": 2, "seed": 3}


@dataclass(frozen=True)
class Range:
    """A parameter's range in a random design: uniform in [min, max], or in log when ``log``."""

    min: float
    max: float
    log: bool = False

    def value(self, u: float) -> float:
        """The value at quantile u in [0, 1)."""
        if self.log:
            return math.exp(math.log(self.min) + u * (math.log(self.max) - math.log(self.min)))
        return self.min + u * (self.max - self.min)


def _error(msg: str):
    return ConfigError(msg)


def check_range(key: str, r: Range, prefix: str = "", error: type[Exception] = ValueError) -> None:
    """Raise ``error("<prefix><key>.min must be ...")`` unless r is a valid range of parameter ``key``.

    The rules of :mod:`torchcrack.base.rules` (``RANGE``: finite bounds, min <= max, min > 0 with
    log) and the parameter's own ([model], ``Layers.of``) rule on both bounds.
    """
    rules.check_all(rules.RANGE, r, lambda k: f"{prefix}{key}.{k}", error)
    for k in ("min", "max"):                 # the same bounds as Layers.of and [model], finite
        rules.RANGE_BOUND[key].check(getattr(r, k), None, f"{prefix}{key}.{k}", error)


def parse_range(key: str, value: dict) -> Range:
    """``[sweep] key = {min, max, log}`` -> Range; ConfigError naming the key on bad input."""
    where = f"[sweep] {key}"
    for k in value:
        if k not in ("min", "max", "log"):
            raise _error(f"unknown key {where}.{k}; allowed: min, max, log")
    for k in ("min", "max"):
        if k not in value:
            raise _error(f"{where} needs {k} (a range is {{min = ..., max = ..., log = false}})")
    log = value.get("log", False)
    if not isinstance(log, bool):
        raise _error(f"{where}.log must be true or false, got {log!r}")
    r = Range(value["min"], value["max"], log)
    check_range(key, r, "[sweep] ", ConfigError)
    return Range(float(r.min), float(r.max), log)


def validate(sweep, given: set[str]) -> None:
    """Check the design rules of a SweepConfig; ``given`` are the keys the TOML table set."""
    random = "samples" in given
    if random:
        rules.SAMPLES.check(sweep.samples, sweep, "[sweep] samples", ConfigError)
    rules.ROOT_SEED.check(sweep.root_seed, sweep, "[sweep] root_seed", ConfigError)
    for key in PARAMS:
        v = getattr(sweep, key)
        if isinstance(v, Range) and not random:
            raise _error(f"[sweep] {key} is a range: set [sweep] samples = N for a random design")
        if random and not isinstance(v, Range) and len(v):
            raise _error(f"[sweep] {key} must be a range {{min, max}} in a random design "
                         f"(samples = {sweep.samples}), got the list {list(v)!r}")


def _uniform(root: int, index: int, stream: int) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(entropy=root, spawn_key=(index, stream))))


def random_member(root_seed: int, index: int, ranges: dict[str, Range], fixed: dict,
                  seeds: tuple[int, ...] = ()) -> dict:
    """Member ``index`` of a random design: ``fixed`` (mu, tau, Cs and the lattice ``seed``, 0 when
    absent) overridden by draws from ``ranges``; with ``seeds``, the lattice seed ``seeds[index % len]``."""
    m = dict(member=index, **{k: fixed[k] for k in PARAMS})
    for key, r in ranges.items():
        m[key] = r.value(float(_uniform(root_seed, index, STREAM[key]).random()))
    m["seed"] = int(seeds[index % len(seeds)]) if len(seeds) else int(fixed.get("seed", 0))
    return m


def random_design(root_seed: int, samples: int, ranges: dict[str, Range], fixed: dict,
                  seeds: tuple[int, ...] = ()) -> list[dict]:
    """Members 0 .. samples - 1 of a random design (:func:`random_member`), after checking
    ``samples``, ``root_seed`` and each range (ValueError naming the argument, e.g. ``Cs.min``)."""
    rules.SAMPLES.check(samples)
    rules.ROOT_SEED.check(root_seed)
    for key, r in ranges.items():
        check_range(key, r)
    return [random_member(root_seed, i, ranges, fixed, seeds) for i in range(samples)]


def members(cfg) -> list[dict]:
    """The batch of a Config: one dict (member, mu, tau, Cs, seed) per layer, in design order."""
    sw = cfg.sweep
    if sw.samples >= 1:
        ranges = {k: getattr(sw, k) for k in PARAMS if isinstance(getattr(sw, k), Range)}
        fixed = dict(mu=cfg.model.mu, tau=cfg.model.tau, Cs=cfg.model.Cs, seed=cfg.lattice.seed)
        return random_design(sw.root_seed, sw.samples, ranges, fixed, sw.seed)
    axes = [sw.mu or (cfg.model.mu,), sw.tau or (cfg.model.tau,), sw.Cs or (cfg.model.Cs,),
            sw.seed or (cfg.lattice.seed,)]
    return [dict(member=i, mu=mu, tau=tau, Cs=Cs, seed=seed)
            for i, (mu, tau, Cs, seed) in enumerate(itertools.product(*axes))]


def swept(members: list[dict]) -> list[str]:
    """The parameters (of mu, tau, Cs, seed) that vary across ``members``."""
    return [k for k in ("Cs", "tau", "mu", "seed") if len({m[k] for m in members}) > 1]
