"""The in-memory recorder: its columns give back exactly what was appended, and what it keeps is its own."""
from __future__ import annotations

import numpy as np

from torchcrack.loop.recorder import SERIES_COLUMNS, Columns, MemoryRecorder


def _rows(member, step, dtype=np.float64):
    k = len(member)
    return {c: (np.asarray(member) if c == "member" else np.asarray(step) if c == "step" else
                np.arange(k, dtype=dtype) + 0.5 * step[0]) for c in SERIES_COLUMNS}


def test_columns_across_growth_equal_the_concatenation():
    parts = [{"a": np.arange(k, dtype=np.int32) + 10 * i, "b": np.full(k, 0.1 * i, np.float32)}
             for i, k in enumerate([700, 1, 0, 900, 3000, 5])]         # grows past 1024 twice
    col = Columns(("a", "b"))
    for p in parts:
        col.append(p)
    assert len(col) == sum(len(p["a"]) for p in parts)
    got = col.table()
    for c in ("a", "b"):
        want = np.concatenate([p[c] for p in parts])
        assert got[c].dtype == want.dtype
        np.testing.assert_array_equal(got[c], want)
    np.testing.assert_array_equal(col.table(1601)["a"], np.concatenate([p["a"] for p in parts])[1601:])


def test_columns_promote_a_dtype_as_concatenate_does():
    col = Columns(("a",))
    col.append({"a": np.array([1, 2], np.int64)})
    col.append({"a": np.array([2.5], np.float64)})
    col.append({"a": np.array([0.1], np.float32)})
    want = np.concatenate([np.array([1, 2], np.int64), np.array([2.5]), np.array([0.1], np.float32)])
    got = col.table()["a"]
    assert got.dtype == want.dtype == np.float64
    np.testing.assert_array_equal(got, want)


def test_memory_recorder_keeps_copies_and_sorts_the_series():
    rec = MemoryRecorder()
    first = _rows([2, 0, 1], [1, 1, 1])
    rec.rows(first)
    rec.rows(_rows([0, 2], [2, 2]))
    snap = {"C": np.float64(1.0), "u": np.ones((4, 2))}
    rec.snapshot(1, snap)
    tri, C = np.array([5, 7]), np.array([0.5, 0.6])
    rec.removals(np.array([0, 2]), tri, C)
    for a in (first["C"], snap["u"], tri, C):    # the loop hands over views of tensors it reuses
        a[...] = -1
    s = rec.series()
    np.testing.assert_array_equal(s["member"], [0, 0, 1, 2, 2])
    np.testing.assert_array_equal(s["step"], [1, 2, 1, 1, 2])
    np.testing.assert_array_equal(s["C"], [1.5, 1.0, 2.5, 0.5, 2.0])
    np.testing.assert_array_equal(rec.arrivals(3)["member"], [0, 2])
    np.testing.assert_array_equal(rec.snapshots()[1]["u"], np.ones((1, 4, 2)))
    r = rec.removal_table()
    np.testing.assert_array_equal(r["triangle"], [5, 7])
    np.testing.assert_array_equal(r["C"], [0.5, 0.6])


def test_an_empty_recorder_gives_empty_tables():
    rec = MemoryRecorder()
    assert all(len(v) == 0 for v in rec.series().values()) and set(rec.series()) == set(SERIES_COLUMNS)
    assert all(len(v) == 0 for v in rec.removal_table().values())
    assert rec.snapshots() == {} and rec.n_rows == 0
