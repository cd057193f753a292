"""The scenes that ship with the package: ready configs, read by name.

A scene is a TOML config in the package's ``configs/`` folder (the repository's top-level
``configs/`` is a link to it, so ``configs/quick.toml`` works in a clone): ``quick`` (the
default scene), ``dataset_small``, ``fig7``, ``sweep16``, and the paper's ``paper/fig07`` ...
``paper/crackspeed``. They are package data, read through :mod:`importlib.resources`, so an
installed wheel runs them from any directory: ``torchcrack run quick``, ``torchcrack run``
(the default scene), ``torchcrack scenes`` (list them, ``--copy NAME DEST`` to edit one).
"""
from __future__ import annotations

import shutil
from importlib import resources
from pathlib import Path

DEFAULT = "quick"


def folder() -> Path:
    """The folder of the shipped scenes (a real folder: the package is installed unzipped)."""
    return Path(str(resources.files("torchcrack") / "configs"))


def names() -> list[str]:
    """Every scene's name, top-level ones first: ``quick``, ..., ``paper/fig07``, ..."""
    root = folder()
    return sorted((str(p.relative_to(root).with_suffix("")) for p in root.rglob("*.toml")),
                  key=lambda n: (n.count("/"), n))


def summary(name: str) -> str:
    """The scene's first comment line: what it is."""
    for line in path(name).read_text().splitlines():
        if line.startswith("#"):
            return line.lstrip("# ").strip()
    return ""


def path(name: str) -> Path:
    """The file of scene ``name`` (``quick``, ``paper/fig07``; a trailing ``.toml`` is allowed);
    FileNotFoundError naming the scenes there are when there is none."""
    p = folder() / (name if name.endswith(".toml") else f"{name}.toml")
    if not p.is_file():
        raise FileNotFoundError(f"no scene named {name!r}; the scenes are: {', '.join(names())}")
    return p


def find(config: str) -> Path:
    """A config argument as a file: an existing path as it is, else the scene of that name."""
    p = Path(config)
    if p.exists():
        return p
    try:
        return path(config)
    except FileNotFoundError:
        return p                  # config.load then says that the file is not found


def copy(name: str, dest: str | Path) -> Path:
    """Copy scene ``name`` to ``dest`` (a file, or a folder to put ``<name>.toml`` in); return the file.
    An existing file is not overwritten (FileExistsError)."""
    src, dest = path(name), Path(dest)
    if dest.is_dir():
        dest = dest / src.name
    if dest.exists():
        raise FileExistsError(f"{str(dest)!r} exists; choose another destination")
    shutil.copyfile(src, dest)
    return dest
