"""Shared output helpers of the benchmarks: machine description, CSV and markdown tables, progress.

Every file is written through :func:`torchcrack.base.atomic.replace`, so a reader never sees
a half-written table.
"""
from __future__ import annotations

import csv
import io
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import scipy
import torch

from ..base.version import __version__
from ..base import atomic
from ..run.executor import cpu_model


def machine() -> str:
    """One line naming the machine, the library versions and the thread counts."""
    cpu = cpu_model()
    return (f"{platform.machine()}, {cpu}, {os.cpu_count()} cores; torch {torch.__version__} "
            f"({torch.get_num_threads()} threads, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}), "
            f"numpy {np.__version__}, scipy {scipy.__version__}, torchcrack {__version__}, "
            f"Python {platform.python_version()}; {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")


def fmt(v, digits: int = 3) -> str:
    """A table cell: '' for None/nan, integers as such, floats to ``digits`` significant figures."""
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        if not math.isfinite(v):
            return "" if math.isnan(v) else ("inf" if v > 0 else "-inf")
        return f"{v:.{digits}g}"
    return str(v)


def write_csv(path: Path, rows: list[dict], columns: list[str]) -> None:
    """rows as CSV with exactly ``columns`` (missing cells empty; nan written empty)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([fmt(r.get(c), 6) for c in columns])
    with atomic.replace(path) as f:
        f.write(buf.getvalue())


def md_table(rows: list[dict], columns: list[tuple]) -> list[str]:
    """Markdown table lines; columns are (key, header) or (key, header, significant digits) tuples."""
    cols = [(c[0], c[1], c[2] if len(c) > 2 else 3) for c in columns]
    lines = ["| " + " | ".join(h for _, h, _ in cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(fmt(r.get(k), d) for k, _, d in cols) + " |" for r in rows]
    return lines


def write_text(path: Path, text: str) -> None:
    with atomic.replace(path) as f:
        f.write(text)


class Progress:
    """Timestamped progress lines on stderr (silent when disabled)."""

    def __init__(self, enabled: bool, prefix: str):
        self.enabled, self.prefix, self.t0 = enabled, prefix, time.perf_counter()

    def __call__(self, msg: str) -> None:
        if self.enabled:
            print(f"[{self.prefix} {time.perf_counter() - self.t0:6.1f} s] {msg}", file=sys.stderr, flush=True)
