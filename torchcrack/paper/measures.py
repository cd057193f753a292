"""The pattern measures behind the paper's figures, from a run read back (:class:`torchcrack.run.reader.Run`):
the cells and junctions of a member's last snapshot, how bursty its removals are, the angles at which
new cracks meet old ones, sticky marks, local crack directions and their hexatic order, the first
break's site. :mod:`torchcrack.paper.figures` draws them; each returns plain numbers.
"""
from __future__ import annotations

import numpy as np

from ..run.reader import Run
from . import crackspeed


class _Lat:
    """The Lattice attributes torchcrack.statistics needs, from a lattice.npz and the run's [lattice] table."""

    def __init__(self, d, params: dict):
        self.points, self.triangles, self.tri_area = d["points"], d["triangles"], d["tri_area"]
        self.site_area = d["site_area"]
        self.n_triangles, self.n_sites = len(self.triangles), len(self.points)
        self.params = params


def cell_stats(run: Run, member: int, min_triangles: int = 5) -> dict:
    """Cells of a member's last snapshot: C, count, mean area, crack length, and the junction
    counts of torchcrack.statistics.snapshot (n_junctions, n_T, n_Y, n_X)."""
    from ..data import statistics
    m = next(x for x in run.members if x["member"] == member)
    snap = run.snapshot(member)
    lat = _Lat(run.lattice(m["seed"]), run.cfg["lattice"])
    full = statistics.snapshot(lat, snap["broken"][-1], snap["slipping"][-1], min_triangles=min_triangles)
    return dict(C=float(snap["C"][-1]), n_cells=full["n_cells"], mean_area=full["area_mean"] if full["n_cells"] else 0.0,
                crack_length=full["crack_length"], n_broken=int(snap["broken"][-1].sum()),
                **{k: full[k] for k in ("n_junctions", "n_T", "n_Y", "n_X")})


def burst_share(run: Run, member: int, lo: float = 1.0, hi: float = 2.0, width: float = 0.005, top: int = 10) -> float:
    """Share of the removals in [lo, hi) that fall in the ``top`` busiest C bins of ``width``:
    near 1 when cracks form in a few bursts (a step-like broken count), ``top * width / (hi - lo)``
    when they form at an even rate."""
    C = run.removals(member)["C"]
    C = C[(C >= lo) & (C < hi)]
    if not len(C):
        return float("nan")
    counts = np.histogram(C, bins=int(round((hi - lo) / width)), range=(lo, hi))[0]
    return float(np.sort(counts)[::-1][:top].sum() / len(C))


def junctions(run: Run, member: int) -> dict:
    """Angles at which new cracks meet older ones (crackspeed.junction_angles): count, median,
    share above 75 degrees (a uniform spread of directions puts 1/6 there)."""
    m = next(x for x in run.members if x["member"] == member)
    lat = run.lattice(m["seed"])
    rem = run.removals(member)
    centroid = lat["points"][lat["triangles"]].mean(axis=1)
    ang = crackspeed.junction_angles(centroid[rem["triangle"]], rem["C"], run.spacing)
    return dict(n=len(ang), median=float(np.median(ang)) if len(ang) else None,
                share_above_75=float(np.mean(ang > 75)) if len(ang) else None)


def sticky_marks(run: Run, member: int) -> list[dict]:
    """Per snapshot: share of sites not slipping, and the mean distance to the nearest broken
    triangle of sticky and of slipping sites (sticky marks at cell centres lie farther from cracks)."""
    from scipy.spatial import cKDTree
    m = next(x for x in run.members if x["member"] == member)
    lat, snap = run.lattice(m["seed"]), run.snapshot(member)
    out = []
    for k in range(len(snap["C"])):
        broken, slip = snap["broken"][k], snap["slipping"][k]
        row = dict(C=float(snap["C"][k]), sticky_share=float(1 - slip.mean()))
        if broken.any():
            d = cKDTree(lat["points"][lat["triangles"][broken]].mean(1)).query(lat["points"])[0]
            row.update(sticky_distance=float(d[~slip].mean()) if (~slip).any() else None,
                       slipping_distance=float(d[slip].mean()) if slip.any() else None)
        out.append(row)
    return out


def crack_angles(points: np.ndarray, triangles: np.ndarray, broken: np.ndarray, spacing: float,
                 radius: float = 4.0, elongation: float = 3.0) -> np.ndarray:
    """Local crack directions (degrees in [0, 180)) at each broken triangle.

    The direction is the principal axis of the centroids of the broken triangles within
    ``radius`` spacings, kept where that cloud is elongated (eigenvalue ratio > ``elongation``):
    a direction on the scale of a few spacings, not the lattice's own edge directions.
    """
    from scipy.spatial import cKDTree
    c = points[triangles[broken]].mean(axis=1)
    tree = cKDTree(c)
    out = []
    for nb in tree.query_ball_point(c, radius * spacing):
        if len(nb) < 5:
            continue
        X = c[nb] - c[nb].mean(0)
        w, v = np.linalg.eigh(X.T @ X)
        if w[1] > elongation * max(w[0], 1e-30):
            out.append(np.degrees(np.arctan2(v[1, 1], v[0, 1])) % 180.0)
    return np.array(out)


def hexatic(angles_deg: np.ndarray) -> float:
    """|<exp(6 i theta)>| of crack directions: 1 when all lie on the three lattice directions, ~0 when isotropic."""
    return float(np.abs(np.exp(6j * np.radians(angles_deg)).mean())) if len(angles_deg) else float("nan")


def first_break_site(run: Run, member: int) -> tuple[float, float]:
    """Centroid of the first removed triangle, relative to the layer's centre, in units of L/2."""
    m = next(x for x in run.members if x["member"] == member)
    lat = run.lattice(m["seed"])
    rem = run.removals(member)
    c = lat["points"][lat["triangles"][rem["triangle"][0]]].mean(0)
    centre = 0.5 * (lat["points"].min(0) + lat["points"].max(0))
    return tuple(float(x) for x in (c - centre) / (0.5 * run.cfg["lattice"]["L"]))
