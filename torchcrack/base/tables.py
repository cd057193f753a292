"""CSV tables that a killed writer may have left with a torn last row."""
from __future__ import annotations

import csv
import os
from pathlib import Path


def whole_length(path: str | Path, n_fields: int) -> int:
    """Byte length of the file's whole rows: each ends in a newline and has ``n_fields`` fields.

    A last row without its newline, or with fewer fields (a write cut short), is torn."""
    data = Path(path).read_bytes()
    end = data.rfind(b"\n") + 1
    if end:
        start = data.rfind(b"\n", 0, end - 1) + 1
        last = data[start:end].decode(errors="replace")
        if len(next(csv.reader([last]), [])) != n_fields:
            end = start
    return end


def drop_torn_tail(path: str | Path, n_fields: int) -> int:
    """Cut a torn last row off ``path``; return the bytes removed (0: the table was whole)."""
    path = Path(path)
    size = path.stat().st_size
    keep = whole_length(path, n_fields)
    if keep < size:
        os.truncate(path, keep)
    return size - keep


def read_rows(path: str | Path, n_fields: int) -> list[list[str]]:
    """The whole rows of ``path`` (a torn last row left out)."""
    path = Path(path)
    with open(path, newline="") as f:
        text = f.read(whole_length(path, n_fields))
    return list(csv.reader(text.splitlines()))
