"""Every file name of a run directory, written once: its writers (run.rundir, run.runfiles, data.writer)
and its readers (run.reader, run.runstatus, run.runstats, paper.crackspeed, data.loaders) take them
from here. What each file holds: docs/rundir.md.

    RUN/config.toml  manifest.json  members.csv  series.csv  run.lock  lattice.npz [lattice_seed{S}.npz]
    RUN/series.part{k}.csv            a chunk's rows until the run merges them into series.csv
    RUN/checkpoints/chunk{k:03d}.pt   RUN/snapshots/m{member:03d}.npz   RUN/removals/m{member:03d}.npz
    RUN/images/m{member:03d}_C{C:07.3f}.png   RUN/dataset/ (its own config.toml and series.csv)
"""
from __future__ import annotations

from pathlib import Path

CONFIG, MANIFEST, MEMBERS, SERIES, LOCK = "config.toml", "manifest.json", "members.csv", "series.csv", "run.lock"
SNAPSHOTS, REMOVALS, CHECKPOINTS, IMAGES, DATASET = "snapshots", "removals", "checkpoints", "images", "dataset"
LATTICE = "lattice.npz"


def config(run: str | Path) -> Path:
    return Path(run) / CONFIG


def manifest(run: str | Path) -> Path:
    return Path(run) / MANIFEST


def members(run: str | Path) -> Path:
    return Path(run) / MEMBERS


def series(run: str | Path) -> Path:
    return Path(run) / SERIES


def series_part(run: str | Path, k: int) -> Path:
    return Path(run) / f"series.part{k}.csv"


def checkpoint(run: str | Path, k: int) -> Path:
    return Path(run) / CHECKPOINTS / f"chunk{k:03d}.pt"


def lattice_seed(run: str | Path, seed: int) -> Path:
    """lattice_seed{S}.npz: seed S's own lattice file (a run over several seeds writes one per seed)."""
    return Path(run) / f"lattice_seed{seed}.npz"


def lattice(run: str | Path, seed: int, first_seed: int) -> Path:
    """The lattice file of ``seed``: lattice.npz for the run's first seed, else lattice_seed{S}.npz."""
    return Path(run) / LATTICE if seed == first_seed else lattice_seed(run, seed)


def lattice_of_seed(run: str | Path, seed: int) -> Path:
    """The lattice file a reader takes for ``seed`` without the run's first seed: its own if there is one."""
    own = lattice_seed(run, seed)
    return own if own.exists() else Path(run) / LATTICE


def snapshot(run: str | Path, member: int) -> Path:
    return Path(run) / SNAPSHOTS / f"m{member:03d}.npz"


def removals(run: str | Path, member: int) -> Path:
    return Path(run) / REMOVALS / f"m{member:03d}.npz"


def image(run: str | Path, member: int, C: float) -> Path:
    return Path(run) / IMAGES / f"m{member:03d}_C{C:07.3f}.png"


def dataset(run: str | Path) -> Path:
    return Path(run) / DATASET


def is_run(path: str | Path) -> bool:
    """Whether ``path`` holds a run (its config.toml and manifest.json)."""
    return config(path).is_file() and manifest(path).is_file()
