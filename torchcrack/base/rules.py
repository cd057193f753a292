"""Range rules of every setting, written once and reported two ways.

A :class:`Rule` names a value, tests it and says what it must be. The same rule raises
``ValueError("dt_max must be finite and > 0, got inf")`` from the Python API
(:meth:`Settings.check <torchcrack.Settings.check>`, :func:`~torchcrack.make_lattice`,
:meth:`Layers.of <torchcrack.Layers.of>`) and ``ConfigError("[run] dt_max must be ...")``
from :func:`torchcrack.run.config.validate`: only the place named differs.

A rule that depends on another setting (``dt_min <= dt_max``, snapshots in (0, C_end])
takes the object holding both (a :class:`~torchcrack.Settings`) as its second argument.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any, Callable, Iterable


class ConfigError(ValueError):
    """A configuration key is unknown, of the wrong type, or out of range (re-exported by
    :mod:`torchcrack.run.config`; defined here, below every module that raises it)."""


@dataclass(frozen=True)
class Rule:
    """One setting's range.

    Attributes:
        name: the argument / TOML key it checks.
        test: ``test(value, owner) -> bool``; owner is the object holding the other settings.
        text: what the value must be (or ``text(owner) -> str`` for dependent rules).
        each: the value is a sequence and every element is tested.
    """

    name: str
    test: Callable[[Any, Any], bool]
    text: str | Callable[[Any], str]
    each: bool = False

    def describe(self, owner: Any = None) -> str:
        return self.text(owner) if callable(self.text) else self.text

    def check(self, value: Any, owner: Any = None, where: str | None = None,
              error: type[Exception] = ValueError) -> None:
        """Raise ``error("<where> must be <text>, got <value>")`` unless value passes (where: name)."""
        for v in (value if self.each else (value,)):
            try:
                ok = bool(self.test(v, owner))
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise error(f"{where or self.name} must be {self.describe(owner)}, got {v!r}")


def check_all(rules: Iterable[Rule], owner: Any, where: Callable[[str], str] = lambda k: k,
              error: type[Exception] = ValueError) -> None:
    """Check ``getattr(owner, rule.name)`` for every rule, in order."""
    for r in rules:
        r.check(getattr(owner, r.name), owner, where(r.name), error)


def _finite(v) -> bool:
    # a real number, not one spelled as a string (float("0.1") would let "0.1" through)
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)


def _integer(v) -> bool:
    return not isinstance(v, bool) and _finite(v) and float(v) == int(v)


def one_of(name: str, choices: Iterable[str]) -> Rule:
    """The value is one of ``choices`` (a registry's keys)."""
    allowed = tuple(choices)
    return Rule(name, lambda v, _: isinstance(v, str) and v in allowed, f"one of {allowed}")


def positive(name: str, allow_inf: bool = False) -> Rule:
    if allow_inf:
        return Rule(name, lambda v, _: not math.isnan(float(v)) and float(v) > 0, "> 0 (inf allowed)")
    return Rule(name, lambda v, _: _finite(v) and v > 0, "finite and > 0")


def non_negative(name: str) -> Rule:
    return Rule(name, lambda v, _: _finite(v) and v >= 0, "finite and >= 0")


def interval(name: str, lo: float, hi: float, open_lo: bool = False, open_hi: bool = False) -> Rule:
    left, right = "(" if open_lo else "[", ")" if open_hi else "]"
    return Rule(name, lambda v, _: _finite(v) and (v > lo if open_lo else v >= lo)
                and (v < hi if open_hi else v <= hi), f"in {left}{lo:g}, {hi:g}{right}")


def integer(name: str, minimum: int, note: str = "") -> Rule:
    return Rule(name, lambda v, _: _integer(v) and v >= minimum, f"an integer >= {minimum}{note}")


# ---- [lattice] (make_lattice); the kinds and site-area rules are named in lattice.py
# above this the peeling of trim_hull reaches ordinary interior triangles of a jittered
# lattice, ring by ring (0.5 already drops 1.6 % of them at n = 100, 0.95 most of the layer)
HULL_QUALITY_MAX = 0.5
# past these no machine holds the run (n = 10,000: 1.2e8 sites, about 0.9 TB for one layer: torchcrack.run.budget)
# and the Delaunay triangulation loses its precision (qhull fails on coordinates near 1e300)
N_MAX = 10_000
L_RANGE = (1e-6, 1e6)
N = Rule("n", lambda v, _: _integer(v) and 3 <= v <= N_MAX, f"an integer in [3, {N_MAX}]")
L = interval("L", *L_RANGE)
JITTER = interval("jitter", 0.0, 0.5)
SEED = integer("seed", 0)
HULL_QUALITY = interval("hull_quality", 0.0, HULL_QUALITY_MAX)

# ---- [model] (Layers.of, and every [sweep] list)
MU = positive("mu")
TAU = non_negative("tau")
CS = positive("Cs", allow_inf=True)

# ---- [run] (Settings.check); the algorithm choices are the registries' keys
C_END = positive("C_end")
DT_MAX = positive("dt_max")
DT_MIN = Rule("dt_min", lambda v, s: _finite(v) and 0 < v <= s.dt_max, lambda s: f"in (0, dt_max = {s.dt_max:g}]")
DT_GROWTH = Rule("dt_growth", lambda v, _: _finite(v) and v >= 1, "finite and >= 1")
CG_TOL = interval("cg_tol", 0.0, 1.0, open_lo=True, open_hi=True)
CG_MAX_ITER = integer("cg_max_iter", 1)
REFACTOR_ITERS = integer("refactor_iters", 1)
SLIP_ITERS = integer("slip_iters", 0)
SNAPSHOTS = Rule("snapshots", lambda v, s: _finite(v) and 0 < v <= s.C_end,
                 lambda s: f"values in (0, C_end = {s.C_end:g}]", each=True)
DTYPES = ("float64", "float32")
DTYPE = one_of("dtype", DTYPES)

# ---- [run] output keys (RunConfig only)
NAME = Rule("name", lambda v, _: isinstance(v, str) and bool(v) and all(c.isalnum() or c in "-_." for c in v),
            "a non-empty name of letters, digits, '-', '_' or '.'")
WORKERS = integer("workers", 0, " (0: auto, one process per usable core for a run large enough to pay for them)")
THREADS_MAX = 1024            # OpenMP fails to allocate its team far past the cores of any machine
THREADS = Rule("threads", lambda v, _: _integer(v) and 0 <= v <= THREADS_MAX,
               f"an integer in [0, {THREADS_MAX}] (0: torch's default)")

# ---- [sweep] random design (design.random_design, design.Range); a range is named by its
# parameter (Cs.min), and its bounds also obey that parameter's [model] rule
SAMPLES_MAX = 10_000_000       # also the most layers of any run (torchcrack.run.budget.MAX_LAYERS)
SAMPLES = Rule("samples", lambda v, _: _integer(v) and 1 <= v <= SAMPLES_MAX, f"an integer in [1, {SAMPLES_MAX:,}]")
ROOT_SEED = integer("root_seed", 0)
RANGE = (Rule("min", lambda v, _: _finite(v), "a finite number"),
         Rule("max", lambda v, _: _finite(v), "a finite number"),
         Rule("min", lambda v, r: v <= r.max, lambda r: f"<= max = {r.max:g}"),
         Rule("min", lambda v, r: v > 0 or not r.log, "> 0 with log = true"))
# a range's bounds: the parameter's own rule, finite (Cs = inf is a sticky bottom, not a bound)
RANGE_BOUND = {"mu": MU, "tau": TAU, "Cs": positive("Cs")}

# ---- [dataset] (dataset.Writer, statistics.cells); the field names are dataset.FIELDS' keys
RESOLUTION = Rule("resolution", lambda v, _: _integer(v) and 8 <= v <= 4096, "an integer in [8, 4096]")
MIN_TRIANGLES = integer("min_triangles", 1)
UNIQUE_FIELDS = Rule("fields", lambda v, _: len(set(v)) == len(v), "names without repeats")
