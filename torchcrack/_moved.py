"""The import paths of 0.1.0's flat layout, kept for one release: ``import torchcrack.stepping`` gives
:mod:`torchcrack.loop.stepping` with a DeprecationWarning naming the new path (docs/architecture.md, "What moved").

A meta path finder, installed by ``torchcrack/__init__.py``, answers only for these names; it hands
out the module itself, so old and new paths are one object (monkeypatching either is the same).
"""
from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

# old module (under torchcrack.) -> where it lives now
MOVED = {
    "rules": "base.rules",
    "atomic": "base.atomic",
    "faults": "base.faults",
    "tables": "base.tables",
    "lattice": "model.lattice",
    "operator": "model.operator",
    "stiffness": "model.stiffness",
    "energy": "model.energy",
    "breaking": "model.breaking",
    "slip": "model.slip",
    "relaxation": "model.relaxation",
    "state": "model.state",
    "reduction": "model.reduction",
    "masks": "model.masks",
    "cg": "linalg.cg",
    "precond": "linalg.precond",
    "solvers": "linalg.solvers",
    "stepping": "loop.stepping",
    "ahead": "loop.ahead",
    "settings": "loop.settings",
    "locate": "loop.locate",
    "recorder": "loop.recorder",
    "design": "data.design",
    "splits": "data.splits",
    "dataset": "data.writer",
    "raster": "data.raster",
    "imagestats": "data.imagestats",
    "compare": "data.compare",
    "overview": "data.overview",
    "datastats": "data.datastats",
    "card": "data.card",
    "baseline": "data.baseline",
    "render": "data.render",
    "observables": "data.observables",
    "config": "run.config",
    "rundir": "run.rundir",
    "runfiles": "run.runfiles",
    "chunk": "run.chunk",
    "executor": "run.executor",
    "checkpoint": "run.checkpoint",
    "runlock": "run.runlock",
    "runstatus": "run.runstatus",
    "budget": "run.budget",
    "scenes": "run.scenes",
    "configdoc": "run.configdoc",
    "runstats": "run.runstats",
    "figures": "paper.figures",
    "crackspeed": "paper.crackspeed",
    "theory": "paper.theory",
}


class _Alias(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    def find_spec(self, fullname, path=None, target=None):
        old = fullname.partition("torchcrack.")[2] if fullname.startswith("torchcrack.") else None
        if old in MOVED:
            return importlib.util.spec_from_loader(fullname, self)
        return None

    def create_module(self, spec):
        new = "torchcrack." + MOVED[spec.name.partition("torchcrack.")[2]]
        warnings.warn(f"{spec.name} moved to {new} (torchcrack 0.1.0); the old path goes in the next release",
                      DeprecationWarning, stacklevel=_importer_level())
        return importlib.import_module(new)

    def exec_module(self, module):
        pass


def _importer_level() -> int:
    """The warning's stacklevel that names the line with the import, past this file's frames (warn
    itself skips importlib's), so that the default filters show it where that line is in ``__main__``."""
    frame, level = sys._getframe(1), 1
    while frame is not None and (frame.f_code.co_filename.startswith("<frozen importlib")
                                 or frame.f_code.co_filename == __file__):
        if frame.f_code.co_filename == __file__:
            level += 1
        frame = frame.f_back
    return level


def install() -> None:
    if not any(isinstance(f, _Alias) for f in sys.meta_path):
        sys.meta_path.append(_Alias())
