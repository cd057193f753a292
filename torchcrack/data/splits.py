"""Train / validation / test splits of a dataset, by layer, without leakage.

Every layer (member) of a run goes to one split, and all its snapshots go with it: a
layer never spans two splits. The split of member ``i`` depends on the root seed, ``i``
and the member's own parameters alone (not on the number of layers, the chunks or the
order they ran), so growing a design never moves an existing layer to another split:

1. Held-out boxes (``[dataset] holdout``) first: a member whose parameters lie in any box
   (every bound of the box inclusive) goes to the split ``holdout``, for out-of-distribution
   tests. A box is ``{Cs = {min = 0.8}}``: per parameter (mu, tau, Cs) a ``min``, a ``max``
   or both; ``holdout`` is one box or a list of them.
2. Otherwise u, a uniform number in [0, 1) drawn from
   ``numpy.random.SeedSequence(entropy=root_seed, spawn_key=(i, STREAM))`` (the member's own
   stream, beside those of its parameters in :mod:`torchcrack.data.design`), picks the split by
   the cumulative fractions of ``[dataset] splits`` in the order train, validation, test:
   train when u < f_train, validation when u < f_train + f_validation, else test.

So the split sizes are binomial, not exact: with few layers a split may be small or empty
(the card gives the counts). The default is ``{train = 0.8, validation = 0.1, test = 0.1}``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

NAMES = ("train", "validation", "test")
HOLDOUT = "holdout"
ALL = NAMES + (HOLDOUT,)
PARAMS = ("mu", "tau", "Cs")
STREAM = 4                 # design.STREAM uses 0-3 (mu, tau, Cs, lattice seed)


@dataclass(frozen=True)
class Splits:
    """Fractions of the layers in each split (``[dataset] splits``), >= 0, summing to 1."""

    train: float = 0.8
    validation: float = 0.1
    test: float = 0.1

    def check(self, where: str = "splits", error: type[Exception] = ValueError) -> None:
        for k in NAMES:
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not 0 <= v <= 1:
                raise error(f"{where}.{k} must be a number in [0, 1], got {v!r}")
        total = sum(getattr(self, k) for k in NAMES)
        if abs(total - 1.0) > 1e-9:
            raise error(f"{where} must sum to 1 (train + validation + test), got {total:g}")
        if self.train <= 0:
            raise error(f"{where}.train must be > 0, got {self.train!r}")


@dataclass(frozen=True)
class Box:
    """A held-out box: ``bounds`` is ((parameter, min, max), ...), -inf / inf where a bound is not given."""

    bounds: tuple[tuple[str, float, float], ...]

    def contains(self, member: dict) -> bool:
        return all(lo <= float(member[k]) <= hi for k, lo, hi in self.bounds)

    def as_toml(self) -> dict:
        out = {}
        for k, lo, hi in self.bounds:
            out[k] = {**({"min": lo} if lo > -math.inf else {}), **({"max": hi} if hi < math.inf else {})}
        return out


def parse_splits(value, error: type[Exception] = ValueError, where: str = "[dataset] splits") -> Splits:
    """``{train = .., validation = .., test = ..}`` -> Splits; keys left out are 0."""
    if not isinstance(value, dict):
        raise error(f"{where} must be a table {{train = 0.8, validation = 0.1, test = 0.1}}, got {value!r}")
    for k in value:
        if k not in NAMES:
            raise error(f"unknown key {where}.{k}; allowed: {', '.join(NAMES)} (held-out boxes: [dataset] holdout)")
    s = Splits(**{k: value.get(k, 0.0) for k in NAMES})
    s.check(where, error)
    return Splits(**{k: float(getattr(s, k)) for k in NAMES})


def parse_holdout(value, error: type[Exception] = ValueError, where: str = "[dataset] holdout") -> tuple[Box, ...]:
    """One box ``{Cs = {min = 0.8}}`` or a list of boxes -> tuple of Box."""
    boxes = value if isinstance(value, list) else [value]
    out = []
    for b in boxes:
        if not isinstance(b, dict) or not b:
            raise error(f"{where} must be a box such as {{Cs = {{min = 0.8}}}} (or a list of them), got {b!r}")
        bounds = []
        for k, r in b.items():
            if k not in PARAMS:
                raise error(f"unknown parameter {where}.{k}; allowed: {', '.join(PARAMS)}")
            if not isinstance(r, dict) or not r or any(x not in ("min", "max") for x in r):
                raise error(f"{where}.{k} must be {{min = ..., max = ...}} (either or both), got {r!r}")
            for x in ("min", "max"):
                v = r.get(x, 0.0)
                if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v):
                    raise error(f"{where}.{k}.{x} must be a number, got {v!r}")
            lo, hi = float(r.get("min", -math.inf)), float(r.get("max", math.inf))
            if lo > hi:
                raise error(f"{where}.{k}.min must be <= max = {hi:g}, got {lo:g}")
            bounds.append((k, lo, hi))
        out.append(Box(tuple(bounds)))
    return tuple(out)


def uniform(root_seed: int, index: int) -> float:
    """The member's split draw u in [0, 1) (module docstring, step 2)."""
    g = np.random.Generator(np.random.PCG64(np.random.SeedSequence(entropy=root_seed, spawn_key=(index, STREAM))))
    return float(g.random())


def assign(member: dict, root_seed: int, splits: Splits = Splits(), holdout: tuple[Box, ...] = ()) -> str:
    """The split of one member dict (member, mu, tau, Cs, ...): one of :data:`ALL`."""
    if any(b.contains(member) for b in holdout):
        return HOLDOUT
    u = uniform(root_seed, int(member["member"]))
    if u < splits.train:
        return "train"
    if u < splits.train + splits.validation:
        return "validation"
    return "test"


def of_config(cfg) -> dict[int, str]:
    """member -> split of every member of a Config."""
    ds = cfg.dataset
    return {m["member"]: assign(m, cfg.sweep.root_seed, ds.splits, ds.holdout) for m in cfg.members()}


def describe(cfg) -> str:
    """The rule in one sentence, with this config's fractions and boxes (for the card)."""
    s, boxes = cfg.dataset.splits, cfg.dataset.holdout
    text = (f"train / validation / test = {s.train:g} / {s.validation:g} / {s.test:g} of the layers, drawn per "
            f"layer from root_seed = {cfg.sweep.root_seed} and the layer's index")
    if boxes:
        text += "; held out (split `holdout`): " + " or ".join(
            " and ".join(f"{lo:g} <= {k} <= {hi:g}".replace("-inf <= ", "").replace(" <= inf", "")
                         for k, lo, hi in b.bounds) for b in boxes)
    return text
