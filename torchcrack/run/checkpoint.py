"""Checkpoints of a chunk of layers: what a killed run continues from, bit for bit.

A checkpoint is a dict of tensors and plain containers (str, int, float, bool, None,
lists, dicts), saved with ``torch.save`` and read back with ``torch.load(weights_only=True)``
(no pickled code runs on loading). The :class:`~torchcrack.model.state.State` inside carries the
removal order and the factors' last refactor, so that the stepper rebuilds everything it
keeps between steps in the order that produced it (stepping._Relaxation).

Writing is atomic: a temporary file in the same folder, fsync, the old checkpoint kept
as ``<name>.prev`` (a hard link), rename, fsync of the folder.

Checked on reading (:func:`load_checked`): ``torch.load`` does not check the zip's CRC, so a
flipped bit in a tensor loads as a wrong number. Every checkpoint carries a SHA-256 digest of
its content (:func:`digest`: each key, tensor dtype, shape and bytes, and plain value), and
its schema is checked against the chunk it belongs to (:func:`check`: keys, types, the
members, and the shape and dtype of every state field). A checkpoint that fails either is
rejected with its reason, and the caller falls back to ``.prev``, then to the chunk's start.
"""
from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import torch

from ..base import atomic, faults
from ..model.state import State

FORMAT = 2              # 2: with a digest; 1 (no digest) is still read, its schema checked
READABLE = (1, 2)


class CheckpointError(ValueError):
    """A checkpoint that loads but is not what its chunk needs: digest or schema; one line."""


# State fields by kind: (B,) per layer, (B, N, 2) per site, (B, M) per triangle, with their dtype
# (None: the run's float dtype)
_SHAPES = {f.name: ("B",) for f in dataclasses.fields(State)}
_SHAPES.update({k: ("B", "N", 2) for k in ("u", "w", "U", "W", "dUdC")})
_SHAPES.update({k: ("B", "M") for k in ("e1", "alive", "broke_step")})
_DTYPES = {k: None for k in ("C", "u", "w", "U", "W", "dUdC", "e1", "dt", "first_break")}
_DTYPES.update({k: torch.bool for k in ("alive", "cascade", "broke", "failed", "guess")})
_DTYPES.update({k: torch.int64 for k in ("next_target", "steps", "rejected", "broke_step", "factor_base")})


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


def _feed(h, obj) -> None:
    if isinstance(obj, torch.Tensor):
        t = obj.detach().contiguous()
        h.update(f"T{t.dtype}{tuple(t.shape)}".encode())
        h.update(t.numpy().tobytes())
    elif isinstance(obj, dict):
        h.update(f"D{len(obj)}".encode())
        for k in sorted(obj, key=repr):
            h.update(f"K{k!r}".encode())
            _feed(h, obj[k])
    elif isinstance(obj, (list, tuple)):
        h.update(f"L{len(obj)}".encode())
        for v in obj:
            _feed(h, v)
    else:
        h.update(f"V{type(obj).__name__}:{obj!r}".encode())


def digest(obj) -> str:
    """SHA-256 (hex) of a checkpoint's content: keys, tensors' dtype, shape and bytes, plain values."""
    h = hashlib.sha256()
    _feed(h, obj)
    return h.hexdigest()


def save(path: str | Path, payload: dict, guard=None) -> None:
    """Write ``payload`` (tensors and plain containers) to ``path`` atomically, keeping the old one;
    ``guard()`` runs before the rename (the writer's lock check)."""
    path = Path(path)
    data = dict(payload, format=FORMAT)
    data["digest"] = digest(data)

    def before_rename():
        if guard is not None:
            guard()
        faults.point("checkpoint-rename")
    with atomic.replace(path, "wb", previous=previous_of(path), before_rename=before_rename) as f:
        torch.save(data, f)


def _read(p: Path) -> dict:
    """One checkpoint file, its digest checked; raises CheckpointError with the reason."""
    try:
        data = torch.load(p, weights_only=True)
    except Exception as e:                # torn, not a zip, a pickle that is not plain data
        raise CheckpointError(f"unreadable ({type(e).__name__})") from None
    if not isinstance(data, dict) or data.get("format") not in READABLE:
        raise CheckpointError(f"not a checkpoint of format {READABLE}")
    if data["format"] >= 2 or "digest" in data:
        want = data.pop("digest", None)
        if want != digest(data):
            raise CheckpointError("its digest does not match its content (damaged)")
    return data


def _expect(what, key: str, ok: bool) -> None:
    if not ok:
        raise CheckpointError(f"{key}: {what}")


def check(data: dict, members: list[int], sites: int | None = None, triangles: int | None = None,
          dtype: torch.dtype | None = None) -> None:
    """Raise CheckpointError unless ``data`` is a checkpoint of the chunk of ``members`` (global
    member indices, in chunk order): its keys and types; for an unfinished chunk, every State
    field a tensor of its shape ((B,), (B, N, 2) or (B, M), with N = ``sites`` and M =
    ``triangles`` where given, else one N and one M for all) and dtype (``dtype``: the run's
    float dtype, where given); for a finished one, a result per member."""
    B = len(members)
    _expect("is not the chunk's members", "members", data.get("members") == list(members))
    for k, typ in (("chunk", int), ("done", bool), ("segment", int), ("series_bytes", int)):
        _expect(f"missing or not {typ.__name__}", k, isinstance(data.get(k), typ))
    _expect("negative", "series_bytes", data["series_bytes"] >= 0)
    status = data.get("status")
    _expect(f"not {B} strings", "status", isinstance(status, list) and len(status) == B
            and all(isinstance(x, str) for x in status))
    if data["done"]:
        res = data.get("results")
        _expect("not a result per member", "results", isinstance(res, dict) and sorted(res) == sorted(members))
        for m, r in res.items():
            _expect("lacks status, first_break_C or n_broken_final", f"results[{m}]", isinstance(r, dict)
                    and {"status", "first_break_C", "n_broken_final"} <= set(r))
        return
    st = data.get("state")
    _expect("missing", "state", isinstance(st, dict))
    if "guess" not in st and data["format"] == 1:     # older than the field: state_from fills it
        st = dict(st, guess=torch.ones(B, dtype=torch.bool))
    sizes = {"B": B, "N": sites, "M": triangles}
    for name, shape in _SHAPES.items():
        t = st.get(name)
        _expect("missing or not a tensor", f"state.{name}", isinstance(t, torch.Tensor))
        _expect(f"has {t.dim()} dimensions, not {len(shape)}", f"state.{name}", t.dim() == len(shape))
        for axis, (want, got) in enumerate(zip(shape, t.shape)):
            if isinstance(want, str):
                if sizes[want] is None:
                    sizes[want] = int(got)
                want = sizes[want]
            _expect(f"shape {tuple(t.shape)}: axis {axis} is not {want}", f"state.{name}", got == want)
        kind = _DTYPES[name]
        if kind is None:
            _expect(f"dtype {t.dtype} is not floating", f"state.{name}", t.is_floating_point()
                    and (dtype is None or t.dtype == dtype))
        else:
            _expect(f"dtype {t.dtype}, not {kind}", f"state.{name}", t.dtype == kind)


def load_checked(path: str | Path, members: list[int] | None = None,
                 **expect) -> tuple[dict | None, list[tuple[Path, str]]]:
    """The first of the checkpoint at ``path`` and its ``.prev`` that exists, matches its digest
    and (with ``members``) passes :func:`check` (``expect``: sites, triangles, dtype); None if
    neither does. Also the files rejected on the way, with their reasons (the caller sets them
    aside and notes it)."""
    path = Path(path)
    rejected = []
    for p in (path, previous_of(path)):
        if not p.exists():
            continue
        try:
            data = _read(p)
            if members is not None:
                check(data, members, **expect)
        except CheckpointError as e:
            rejected.append((p, str(e)))
            continue
        return data, rejected
    return None, rejected


def load(path: str | Path) -> dict | None:
    """The checkpoint at ``path`` (or its ``.prev`` if that one is missing, torn or damaged);
    None if neither. Its digest is checked, its schema not (see :func:`load_checked`)."""
    return load_checked(path)[0]
