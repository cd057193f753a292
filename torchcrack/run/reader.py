"""A run directory read back: the one reader that the figures, the crack speed, the statistics of a
run and its status use (the paths: :mod:`torchcrack.base.paths`; what each file holds: docs/rundir.md).

    run = Run.read("runs/fig7")
    run.members[0]["first_break_C"], run.curve(0, "energy"), run.snapshot(0)["broken"], run.removals(0)["C"]
"""
from __future__ import annotations

import csv
import tomllib
from functools import cached_property
from pathlib import Path

import numpy as np

from ..base import paths

_FLOATS, _INTS = ("mu", "tau", "Cs", "first_break_C"), ("member", "seed", "n_broken_final")


def run_dir_of(path: str | Path) -> Path:
    """The run directory of ``path`` (itself, or the parent of its ``dataset/``); FileNotFoundError
    in one line when it is neither."""
    p = Path(path)
    for run in (p,) + ((p.parent,) if p.name == paths.DATASET and p.is_dir() else ()):
        if paths.is_run(run):
            return run
    raise FileNotFoundError(f"{str(p)!r} is not a run directory (config.toml and manifest.json) nor its dataset/")


def read_members(run: str | Path, typed: bool = True) -> list[dict]:
    """members.csv's rows (member, mu, tau, Cs, seed, status, first_break_C, n_broken_final); with
    ``typed`` the numbers as numbers (a pending layer's empty first_break_C and n_broken_final as NaN
    and -1). OSError if the file is missing; csv.Error, KeyError or ValueError if it is not a run's."""
    with open(paths.members(run), newline="") as f:
        rows = [dict(r) for r in csv.DictReader(f)]
    if typed:
        for m in rows:
            for k in _FLOATS:
                m[k] = float(m[k]) if m[k] != "" else float("nan")
            for k in _INTS:
                m[k] = int(m[k]) if m[k] != "" else -1
    return rows


class Run:
    """A run directory, read back: ``cfg`` (config.toml as a dict), ``members`` (typed rows of
    members.csv), ``series`` (series.csv as a dict of arrays, read when first asked for).

    Its lattice, snapshot and removal files are read once, when first asked for, and kept (the
    figures ask for the same member's files several times)."""

    def __init__(self, path: Path, cfg: dict, members: list[dict]):
        self.path, self.cfg, self.members = path, cfg, members
        self._files: dict = {}

    @classmethod
    def read(cls, path: str | Path) -> "Run":
        path = Path(path)
        return cls(path, tomllib.loads(paths.config(path).read_text()), read_members(path))

    @cached_property
    def series(self) -> dict[str, np.ndarray]:
        rows = np.genfromtxt(paths.series(self.path), delimiter=",", names=True)
        return {k: np.atleast_1d(rows[k]) for k in rows.dtype.names}

    def _npz(self, path: Path) -> dict[str, np.ndarray]:
        if path not in self._files:
            with np.load(path) as z:
                self._files[path] = {k: z[k] for k in z.files}
        return self._files[path]

    def member(self, member: int) -> dict:
        return next(m for m in self.members if m["member"] == member)

    def lattice(self, seed: int) -> dict[str, np.ndarray]:
        """The lattice file of ``seed``: points (N, 2), triangles (M, 3), tri_area, site_area, min_quality."""
        return self._npz(paths.lattice_of_seed(self.path, seed))

    def snapshot(self, member: int) -> dict[str, np.ndarray]:
        """snapshots/m###.npz: C (S,), broken (S, M), e1 (S, M), slipping (S, N), u, w (S, N, 2)."""
        return self._npz(paths.snapshot(self.path, member))

    def removals(self, member: int) -> dict[str, np.ndarray]:
        """removals/m###.npz: triangle (K,) and C (K,) of each removal, in order."""
        return self._npz(paths.removals(self.path, member))

    def where(self, **kw) -> list[dict]:
        return [m for m in self.members if all(np.isclose(m[k], v) for k, v in kw.items())]

    def curve(self, member: int, column: str) -> tuple[np.ndarray, np.ndarray]:
        s = self.series["member"] == member
        return self.series["C"][s], self.series[column][s]

    @property
    def spacing(self) -> float:
        """L / n of the run's lattice."""
        return self.cfg["lattice"]["L"] / self.cfg["lattice"]["n"]
