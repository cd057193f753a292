"""Checkpoints of a chunk of layers: what a killed run continues from, bit for bit.

A checkpoint is a dict of tensors and plain containers (str, int, float, bool, None,
lists, dicts), saved with ``torch.save`` and read back with ``torch.load(weights_only=True)``
(no pickled code runs on loading). The :class:`~torchcrack.state.State` inside carries the
removal order and the factors' last refactor, so that the stepper rebuilds everything it
keeps between steps in the order that produced it (stepping._Relaxation).

Writing is atomic: a temporary file in the same folder, fsync, the old checkpoint kept
as ``<name>.prev`` (a hard link), rename, fsync of the folder. A reader takes the
checkpoint, or ``.prev`` where the checkpoint is missing or unreadable.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import torch

from . import atomic, faults
from .state import State

FORMAT = 1


def state_dict(state: State) -> dict[str, torch.Tensor]:
    """The state's fields as a dict of tensors (shared, not copied)."""
    return {f.name: getattr(state, f.name) for f in dataclasses.fields(State)}


def state_from(d: dict[str, torch.Tensor]) -> State:
    """Inverse of :func:`state_dict`; raises ValueError naming a missing field."""
    names = [f.name for f in dataclasses.fields(State)]
    if "guess" not in d and "C" in d:     # a checkpoint older than the field: test every guess
        d = dict(d, guess=torch.ones(d["C"].shape, dtype=torch.bool))
    missing = [n for n in names if n not in d]
    if missing:
        raise ValueError(f"checkpoint state lacks {missing}")
    return State(**{n: d[n] for n in names})


def previous_of(path: Path) -> Path:
    return path.with_name(path.name + ".prev")


def save(path: str | Path, payload: dict) -> None:
    """Write ``payload`` (tensors and plain containers) to ``path`` atomically, keeping the old one."""
    path = Path(path)
    data = dict(payload, format=FORMAT)
    with atomic.replace(path, "wb", previous=previous_of(path),
                        before_rename=lambda: faults.point("checkpoint-rename")) as f:
        torch.save(data, f)


def load(path: str | Path) -> dict | None:
    """The checkpoint at ``path`` (or its ``.prev`` if that one is missing or torn); None if neither."""
    path = Path(path)
    for p in (path, previous_of(path)):
        if not p.exists():
            continue
        try:
            data = torch.load(p, weights_only=True)
        except Exception:
            continue                      # torn or not a checkpoint: try the previous one
        if isinstance(data, dict) and data.get("format") == FORMAT:
            return data
    return None
