"""Run configuration: typed frozen dataclasses mapped 1:1 from TOML.

Tables and keys (defaults in the dataclasses below, units in SPEC §1):
  [lattice] kind, n, L, jitter, seed, site_area, hull_quality
  [model]   mu, tau, Cs              (Cs = inf: sticky bottom)
  [run]     C_end, dt_max, dt_min, dt_growth, cg_tol, cg_max_iter, integrator, dtype,
            preconditioner, solver, refactor_iters, cg_rule, locate, slip_iters, snapshots, name, images, threads,
            workers, batch_size, checkpoint_seconds, executor, scheduler
  [sweep]   mu, tau, Cs, seed: lists; their cartesian product is the batch (a key
            left out takes the single value of [model] / [lattice]); or a random design:
            samples = N, root_seed, and mu, tau, Cs as ranges {min, max, log} (torchcrack.data.design)
  [dataset] write, resolution, fields, min_triangles   (torchcrack.data.writer),
            splits = {train, validation, test}, holdout = boxes   (torchcrack.data.splits)
Unknown tables or keys, wrong types and values out of range raise :class:`ConfigError`
with a one-line message naming the key and the allowed range.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from dataclasses import dataclass, field, fields
from pathlib import Path

from ..data import design, splits as splits_mod
from ..model import lattice, state
from ..base import rules
from ..data.design import Range
from .executor import EXECUTORS
from ..base.rules import ConfigError
from ..loop.stepping import SETTINGS_RULES, Settings, run_notes  # noqa: F401 (run_notes: for rundir)


@dataclass(frozen=True)
class LatticeConfig:
    kind: str = "random"
    n: int = 20
    L: float = 10.0
    jitter: float = 0.5
    seed: int = 0
    site_area: str = "voronoi"
    hull_quality: float = 0.1


@dataclass(frozen=True)
class ModelConfig:
    mu: float = 1.0
    tau: float = 0.01
    Cs: float = 0.5


@dataclass(frozen=True)
class RunConfig(Settings):
    """The ``[run]`` table: the numerical :class:`~torchcrack.Settings` plus output keys."""

    name: str = "run"
    images: bool = True
    threads: int = 1
    workers: int = 0                  # auto: torchcrack.run.executor.auto_workers
    batch_size: int = 0               # auto: torchcrack.run.chunk.auto_batch
    checkpoint_seconds: float = 60.0
    executor: str = "local"
    scheduler: str = ""

    def settings(self) -> Settings:
        """The numerical settings handed to :func:`torchcrack.simulate`."""
        keys = {f.name for f in fields(Settings)}
        return Settings(**{k: v for k, v in dataclasses.asdict(self).items() if k in keys})


@dataclass(frozen=True)
class SweepConfig:
    """Cartesian lists, or (``samples`` >= 1) a random design of ranges; see :mod:`torchcrack.data.design`."""

    mu: tuple[float, ...] | Range = ()
    tau: tuple[float, ...] | Range = ()
    Cs: tuple[float, ...] | Range = ()
    seed: tuple[int, ...] = ()
    samples: int = 0
    root_seed: int = 0


@dataclass(frozen=True)
class DatasetConfig:
    """The ``[dataset]`` table: the run directory's dataset/ (see :mod:`torchcrack.data.writer`)."""

    write: bool = True
    resolution: int = 256
    fields: tuple[str, ...] = ()
    min_triangles: int = 5
    splits: splits_mod.Splits = splits_mod.Splits()      # fractions of the layers (torchcrack.data.splits)
    holdout: tuple[splits_mod.Box, ...] = ()            # parameter boxes held out as split "holdout"


@dataclass(frozen=True)
class Config:
    lattice: LatticeConfig = field(default_factory=LatticeConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    run: RunConfig = field(default_factory=RunConfig)
    sweep: SweepConfig = field(default_factory=SweepConfig)
    dataset: DatasetConfig = field(default_factory=DatasetConfig)

    def members(self) -> list[dict]:
        """The batch: one dict (member, mu, tau, Cs, seed) per layer (:func:`torchcrack.data.design.members`)."""
        return design.members(self)


# the tables and their dataclasses, in file order (also read by torchcrack.run.configdoc and rundir)
TABLES = {"lattice": LatticeConfig, "model": ModelConfig, "run": RunConfig, "sweep": SweepConfig,
          "dataset": DatasetConfig}


def _check_type(table: str, key: str, value, typ):
    where = f"[{table}] {key}"
    if typ is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {value!r}")
        return value
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} must be an integer, got {value!r}")
        return value
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} must be a number, got {value!r}")
        return float(value)
    if typ is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {value!r}")
        return value
    # tuples of numbers or strings
    inner = int if typ == tuple[int, ...] else str if typ == tuple[str, ...] else float
    if not isinstance(value, list):
        raise ConfigError(f"{where} must be a list, got {value!r}")
    return tuple(_check_type(table, key, v, inner) for v in value)


# the output keys of [run] (RunConfig only; the numerical ones are Settings')
BATCH_SIZE = rules.integer("batch_size", 0, " (0: auto, from the lattice's size)")
CHECKPOINT_SECONDS = rules.positive("checkpoint_seconds")
EXECUTOR = rules.one_of("executor", EXECUTORS)
SCHEDULER = rules.Rule("scheduler", lambda v, r: isinstance(v, str) and (not v or r.executor == "dask"),
                       'empty unless executor = "dask" (a dask.distributed address such as "tcp://host:8786")')
RUN_OUTPUT_RULES = (rules.NAME, rules.WORKERS, rules.THREADS, BATCH_SIZE, CHECKPOINT_SECONDS, EXECUTOR, SCHEDULER)


def validate(cfg: Config) -> Config:
    """Check every value's range; return cfg unchanged or raise ConfigError.

    The rules are those of the Python API (:mod:`torchcrack.base.rules`: ``make_lattice``,
    ``Layers.of``, ``Settings.check``), reported with the TOML key (``[run] dt_max``).
    """
    def where(table):
        return lambda key: f"[{table}] {key}"

    rules.check_all(lattice.RULES.values(), cfg.lattice, where("lattice"), ConfigError)
    rules.check_all(state.RULES.values(), cfg.model, where("model"), ConfigError)
    for key, rule in state.RULES.items():
        values = getattr(cfg.sweep, key)
        for v in (values if isinstance(values, tuple) else ()):      # ranges: design.parse_range
            rule.check(v, cfg.sweep, f"[sweep] {key}", ConfigError)
    for v in cfg.sweep.seed:
        rules.SEED.check(v, cfg.sweep, "[sweep] seed", ConfigError)
    rules.check_all(SETTINGS_RULES + RUN_OUTPUT_RULES, cfg.run, where("run"), ConfigError)
    from ..data import writer as dataset                                   # lazy: PIL, scipy
    rules.check_all(dataset.RULES, cfg.dataset, where("dataset"), ConfigError)
    return cfg


def from_dict(data: dict) -> Config:
    """Build and validate a Config from parsed TOML."""
    if not isinstance(data, dict):
        raise ConfigError("config must be a table of tables")
    parts = {}
    for table, value in data.items():
        if table not in TABLES:
            raise ConfigError(f"unknown table [{table}]; allowed: {', '.join('[' + t + ']' for t in TABLES)}")
        if not isinstance(value, dict):
            raise ConfigError(f"[{table}] must be a table, got {value!r}")
        cls = TABLES[table]
        types = typing.get_type_hints(cls)          # the annotations are strings (__future__)
        kw = {}
        for key, v in value.items():
            if key not in types:
                raise ConfigError(f"unknown key [{table}] {key}; allowed: {', '.join(types)}")
            if table == "sweep" and key in design.PARAMS and isinstance(v, dict):
                kw[key] = design.parse_range(key, v)
                continue
            if table == "dataset" and key in ("splits", "holdout"):
                parse = splits_mod.parse_splits if key == "splits" else splits_mod.parse_holdout
                kw[key] = parse(v, ConfigError)
                continue
            typ = types[key]
            if table == "sweep" and key in design.PARAMS:
                typ = tuple[float, ...]
            kw[key] = _check_type(table, key, v, typ)
        parts[table] = cls(**kw)
        if table == "sweep":
            design.validate(parts[table], set(value))
    return validate(Config(**parts))


def load(path: str | Path, overrides: list[str] = ()) -> Config:
    """Read a TOML config file and apply ``section.key=value`` overrides (values in TOML syntax)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"config file {str(path)!r} not found") from None
    except IsADirectoryError:
        raise ConfigError(f"config file {str(path)!r} is a directory, not a TOML file") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"config file {str(path)!r} is not UTF-8 text (byte {e.start}): TOML files are UTF-8") from None
    except OSError as e:
        raise ConfigError(f"config file {str(path)!r} cannot be read: {e.strerror or e}") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"config file {str(path)!r} is not valid TOML: {e}") from None
    for item in overrides:
        apply_override(data, item)
    return from_dict(data)


def apply_override(data: dict, item: str) -> None:
    """Set ``data[section][key]`` from ``"section.key=value"``; bare words are strings."""
    name, sep, raw = item.partition("=")
    section, dot, key = name.strip().partition(".")
    if not sep or not dot or not section or not key:
        raise ConfigError(f"--set expects section.key=value, got {item!r}")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    data.setdefault(section, {})
    if not isinstance(data[section], dict):
        raise ConfigError(f"[{section}] must be a table")
    data[section][key] = value


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "inf" if v == math.inf else repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, dict):                       # a design.Range, through dataclasses.asdict
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    return "[" + ", ".join(_toml_value(x) for x in v) + "]"


def to_toml(cfg: Config) -> str:
    """The resolved config, every default filled in, as TOML that :func:`load` reads back."""
    out = []
    for table in TABLES:
        out.append(f"[{table}]")
        for k, v in dataclasses.asdict(getattr(cfg, table)).items():
            if table == "sweep" and k == "samples" and v == 0:
                continue                          # no samples key: a cartesian design
            if table == "dataset" and k == "holdout":
                v = [b.as_toml() for b in cfg.dataset.holdout]
            out.append(f"{k} = {_toml_value(v)}")
        out.append("")
    return "\n".join(out)
