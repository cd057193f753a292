"""Crack-tip speed measured from the order of removals of a 2D run (SPEC §7).

Input: the centroid of each removed triangle, in the order of removal, with the C at
which it was removed (``removals/m###.npz`` of a run directory, or
``MemoryRecorder.removal_table()``). The tip is followed as follows (robust to branching,
because only distances to earlier removals are used, never a crack's shape):

1. parent: each removal joins the nearest earlier removal within ``radius`` (default 2.5
   lattice spacings L/n). A removal with none starts a new crack;
2. a removal whose parent broke more than ``gap`` earlier in C (an arrested crack, from
   whose side a new one starts, as in Fig. 9) starts a new *branch* at itself; otherwise
   it belongs to its parent's branch. Splitting tips stay in one branch;
3. the front of a branch at C is the largest distance from the branch's first removal
   reached by its removals up to C; each removal that moves the front out is a record
   (C_k, F_k);
4. growth phase: the records from the start until the front first reaches 90 % of its
   final reach; the branch's speed is the least-squares slope dF/dC over them. A branch
   needs ``min_records`` records and a final reach of ``min_reach`` spacings, else it
   is left out (a widening of a crack, a short spur).

A crack growing both ways from where it nucleated is measured by its faster tip (the
front is the larger of the two distances). Units: lengths as the lattice (scaled units),
speed in length per unit C (= per unit time, since C == t).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Branch:
    """One growing tip (or pair of tips) of a crack.

    Attributes:
        start_C: C of the branch's first removal.
        end_C: C at which the front reached 90 % of its final reach.
        speed: dF/dC over the growth phase, length per unit C.
        reach: final front distance from the branch's first removal.
        n_records: front records in the growth phase.
        first: index (in removal order) of the branch's first removal.
    """

    start_C: float
    end_C: float
    speed: float
    reach: float
    n_records: int
    first: int


def parents(xy: np.ndarray, radius: float) -> np.ndarray:
    """(R,) index of the nearest earlier removal within ``radius`` of each removal, -1 if none. xy (R, 2)."""
    R = len(xy)
    out = np.full(R, -1)
    for i in range(1, R):
        # nearest among 0..i-1; a KD tree per prefix would cost more than this for R ~ 1e3-1e4
        d = np.hypot(*(xy[:i] - xy[i]).T)
        j = int(np.argmin(d))
        if d[j] <= radius:
            out[i] = j
    return out


def branches(xy: np.ndarray, C: np.ndarray, spacing: float, radius: float = 2.5, gap: float = 0.02,
             min_records: int = 5, min_reach: float = 4.0) -> list[Branch]:
    """Branches of a removal sequence with their growth-phase speeds.

    Args:
        xy: (R, 2) centroids of the removed triangles in removal order.
        C: (R,) their C, non-decreasing.
        spacing: lattice spacing L/n; radius and min_reach are in units of it.
        radius: largest parent distance (step 1), in spacings.
        gap: largest C between a removal and its parent within one branch (step 2).
        min_records, min_reach: a branch's least number of front records and reach (spacings).
    Returns:
        the branches that pass the thresholds, in order of their first removal.
    """
    xy, C = np.asarray(xy, float), np.asarray(C, float)
    if len(C) and np.any(np.diff(C) < 0):
        raise ValueError("removal C must be non-decreasing (removals in the order they happened)")
    _, head = _heads(xy, C, radius * spacing, gap)
    out = []
    for h in np.unique(head):
        idx = np.nonzero(head == h)[0]
        dist = np.hypot(*(xy[idx] - xy[h]).T)
        front = np.maximum.accumulate(dist)
        rec = np.concatenate([[0], np.nonzero(np.diff(front) > 0)[0] + 1])
        Ck, Fk = C[idx][rec], front[rec]
        if Fk[-1] < min_reach * spacing:
            continue
        stop = int(np.argmax(Fk >= 0.9 * Fk[-1]))
        Ck, Fk = Ck[:stop + 1], Fk[:stop + 1]
        if len(Ck) < min_records or Ck[-1] <= Ck[0]:
            continue
        slope = np.polyfit(Ck - Ck[0], Fk, 1)[0]
        out.append(Branch(start_C=float(Ck[0]), end_C=float(Ck[-1]), speed=float(slope),
                          reach=float(front[-1]), n_records=len(Ck), first=int(h)))
    return out


def _heads(xy: np.ndarray, C: np.ndarray, radius: float, gap: float) -> tuple[np.ndarray, np.ndarray]:
    """Parent of each removal (step 1) and the first removal of its branch (step 2). (R,) each, int."""
    par = parents(xy, radius)
    head = np.arange(len(C))
    for i in range(len(C)):        # in removal order: a parent's head is final before its children
        j = par[i]
        if j >= 0 and C[i] - C[j] <= gap:
            head[i] = head[j]
    return par, head


def _axis(pts: np.ndarray) -> np.ndarray | None:
    """Unit principal axis of a point cloud (k, 2), None if fewer than 3 points."""
    if len(pts) < 3:
        return None
    X = pts - pts.mean(0)
    return np.linalg.eigh(X.T @ X)[1][:, 1]


def junction_angles(xy: np.ndarray, C: np.ndarray, spacing: float, radius: float = 2.5, gap: float = 0.02,
                    span: float = 5.0, min_removals: int = 5) -> np.ndarray:
    """Angles (degrees, 0-90) at which new cracks meet the cracks they start from.

    A junction is the first removal of a branch (step 2 of the module docstring) whose parent is
    an earlier, arrested crack. The new crack's direction is the principal axis of the branch's
    removals within ``span`` spacings of the junction; the old crack's, that of the removals
    that came before the branch within ``span`` spacings of the parent. Branches with fewer than
    ``min_removals`` removals there are skipped. xy (R, 2), C (R,) as for :func:`branches`.
    """
    xy, C = np.asarray(xy, float), np.asarray(C, float)
    par, head = _heads(xy, C, radius * spacing, gap)
    out = []
    for h in np.unique(head):
        j = par[h]
        if j < 0:
            continue                      # a crack nucleated away from any other: no junction
        mine = np.nonzero(head == h)[0]
        near = mine[np.hypot(*(xy[mine] - xy[h]).T) <= span * spacing]
        old = np.arange(h)
        old = old[np.hypot(*(xy[old] - xy[j]).T) <= span * spacing]
        if len(near) < min_removals or len(old) < min_removals:
            continue
        a, b = _axis(xy[near]), _axis(xy[old])
        out.append(np.degrees(np.arccos(min(1.0, abs(float(a @ b))))))
    return np.array(out)


def layer_speed(bs: list[Branch]) -> float:
    """One speed per layer: the median over its branches (nan if none)."""
    return float(np.median([b.speed for b in bs])) if bs else float("nan")


def from_run(run_dir: str | Path, member: int, **kw) -> list[Branch]:
    """Branches of one member of a run directory (needs its lattice and ``removals/m###.npz``)."""
    from ..run.reader import Run
    run = Run.read(run_dir)
    return of_removals(run.lattice(run.member(member)["seed"]), run.removals(member), run.spacing, **kw)


def of_removals(lat, rem, spacing: float, **kw) -> list[Branch]:
    """:func:`branches` of a lattice's arrays (``points`` (N, 2), ``triangles`` (M, 3)) and one
    member's removals (``triangle`` (K,), ``C`` (K,), in removal order); spacing L / n."""
    centroid = lat["points"][lat["triangles"]].mean(axis=1)
    return branches(centroid[rem["triangle"]], rem["C"], spacing, **kw)


def fit_power(x: np.ndarray, y: np.ndarray, groups: np.ndarray | None = None, n_boot: int = 2000,
              seed: int = 0) -> tuple[float, float, float]:
    """Slope of log y against log x with its standard error and a bootstrap standard deviation.

    x, y: (K,) positive samples; groups: (K,) labels (e.g. lattice seeds) resampled
    together in the bootstrap (None: each sample alone). Returns (slope, fit stderr, bootstrap sd).
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = (x > 0) & (y > 0) & np.isfinite(y)
    lx, ly = np.log(x[ok]), np.log(y[ok])
    g = np.arange(ok.sum()) if groups is None else np.asarray(groups)[ok]
    A = np.vstack([lx, np.ones_like(lx)]).T
    coef, res, *_ = np.linalg.lstsq(A, ly, rcond=None)
    dof = max(len(lx) - 2, 1)
    s2 = float(((ly - A @ coef) ** 2).sum()) / dof
    se = float(np.sqrt(s2 * np.linalg.inv(A.T @ A)[0, 0]))
    rng = np.random.default_rng(seed)
    labels = np.unique(g)
    boot = []
    for _ in range(n_boot):
        pick = np.concatenate([np.nonzero(g == l)[0] for l in rng.choice(labels, len(labels))])
        if np.ptp(lx[pick]) > 0:
            boot.append(np.polyfit(lx[pick], ly[pick], 1)[0])
    return float(coef[0]), se, float(np.std(boot))
