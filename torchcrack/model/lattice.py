"""The random (or regular) triangular lattice of SPEC §2: sites, Delaunay cells, areas.

A :class:`Lattice` is built once and shared by every layer of a batch. It is fully
determined by ``(kind, n, L, jitter, seed)``: the same inputs give the same lattice,
bit for bit (numpy's PCG64 generator and Qhull on the same points).

Boundary. Delaunay triangulation of jittered sites fills the ragged convex hull with
long flat triangles. They are removed *from the hull only*, repeatedly: a triangle with
an edge on the current boundary and quality ``q = 4 sqrt(3) T / sum(edge^2)`` below
``hull_quality`` (default 0.1) is dropped, the new boundary is examined again, and
sites left without a triangle are removed. Interior triangles are never dropped (that
would open a hole, an inner free boundary where cracks start early).

Site areas. ``site_area="voronoi"`` (default) splits each triangle among its three
vertices by the perpendicular bisectors of its edges (the part of the triangle nearer
to each vertex than to the other two), and sums the pieces per site. For a Delaunay
cell whose triangles are non-obtuse this is exactly the Voronoi cell of the site
clipped to the triangulated domain; for obtuse triangles it is the nearest-vertex
partition of each triangle (always positive, where the signed circumcentric formula
can go negative). ``site_area="lumped"`` gives each vertex one third of each adjacent
triangle. Both satisfy ``sum(site_area) == sum(tri_area)``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import Delaunay

from ..base import rules
from ..base.rules import HULL_QUALITY_MAX

KINDS = ("random", "regular")


@dataclass(frozen=True, eq=False)
class Lattice:
    """Topology and geometry of one lattice (numpy, float64).

    Attributes:
        points: (N, 2) site coordinates, in scaled length units (SPEC §1).
        triangles: (M, 3) int64 vertex indices, counter-clockwise.
        tri_area: (M,) triangle areas T_m.
        site_area: (N,) site areas V_n; ``site_area.sum() == tri_area.sum()``.
        min_quality: smallest triangle quality 4 sqrt(3) T / sum(edge^2) (1 = equilateral).
        n_trimmed: hull triangles removed when the boundary was formed.
        params: the inputs that determine the lattice.
    """

    points: np.ndarray
    triangles: np.ndarray
    tri_area: np.ndarray
    site_area: np.ndarray
    min_quality: float
    n_trimmed: int
    params: dict

    @property
    def n_sites(self) -> int:
        return int(self.points.shape[0])

    @property
    def n_triangles(self) -> int:
        return int(self.triangles.shape[0])

    def __repr__(self) -> str:
        p = self.params
        return (f"Lattice(kind={p['kind']!r}, n={p['n']}, L={p['L']:.4g}, jitter={p['jitter']}, "
                f"seed={p['seed']}, sites={self.n_sites}, triangles={self.n_triangles}, "
                f"min_quality={self.min_quality:.3f})")


def triangle_quality(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Quality 4 sqrt(3) T / (a^2 + b^2 + c^2) per triangle: 1 equilateral, 0 degenerate. Shape (M,)."""
    p = points[triangles]
    e2 = sum(((p[:, (i + 1) % 3] - p[:, i]) ** 2).sum(-1) for i in range(3))
    return 4.0 * np.sqrt(3.0) * signed_area(points, triangles) / e2


def signed_area(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Signed area per triangle (positive when counter-clockwise). Shape (M,)."""
    p = points[triangles]
    d1, d2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    return 0.5 * (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])


def sites(kind: str, n: int, L: float, jitter: float, seed: int) -> np.ndarray:
    """Triangular-lattice sites of spacing 1/n in [0, 1]^2, jittered, scaled by L. Shape (N, 2).

    Rows are a*sqrt(3)/2 apart, odd rows offset by a/2, n sites per row; each coordinate
    is shifted by an independent uniform number in [-jitter*a, jitter*a].
    """
    a = 1.0 / n
    n_rows = int(np.floor(1.0 / (a * np.sqrt(3.0) / 2.0) + 1e-9)) + 1
    j, i = np.meshgrid(np.arange(n_rows), np.arange(n), indexing="ij")
    x = (i + 0.5 * (j % 2)) * a
    y = j * a * np.sqrt(3.0) / 2.0
    pts = np.stack([x.ravel(), y.ravel()], axis=1)
    if kind == "random" and jitter > 0:
        rng = np.random.Generator(np.random.PCG64(seed))
        pts = pts + rng.uniform(-jitter * a, jitter * a, size=pts.shape)
    return pts * L


def triangle_edges(triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every triangle's three edges as sorted vertex pairs: (edges (3M, 2), owner (3M,)).

    Row k is an edge of triangle ``owner[k]``; the rows are the edges (0, 1) of all
    triangles, then (1, 2), then (2, 0). An interior edge appears twice, a boundary edge once.
    """
    e = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    return np.sort(e, axis=1), np.tile(np.arange(len(triangles)), 3)


def triangle_adjacency(triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pairs of triangles sharing an edge. Returns (t1, t2, edge) with edge (K, 2) vertex pairs."""
    e, owner = triangle_edges(triangles)
    order = np.lexsort((e[:, 1], e[:, 0]))
    e, owner = e[order], owner[order]
    same = (e[1:] == e[:-1]).all(axis=1)
    return owner[:-1][same], owner[1:][same], e[:-1][same]


def _boundary_edges(triangles: np.ndarray) -> np.ndarray:
    """Boolean (M,) mask: triangle has at least one edge used by no other triangle."""
    e, _ = triangle_edges(triangles)
    _, inv, counts = np.unique(e, axis=0, return_inverse=True, return_counts=True)
    on_boundary = (counts[inv.ravel()] == 1).reshape(3, -1)
    return on_boundary.any(axis=0)


def trim_hull(points: np.ndarray, triangles: np.ndarray, min_quality: float) -> tuple[np.ndarray, int]:
    """Drop boundary triangles of quality < min_quality until none is left. Returns (triangles, n_dropped)."""
    q = triangle_quality(points, triangles)
    dropped = 0
    while True:
        bad = _boundary_edges(triangles) & (q < min_quality)
        if not bad.any():
            return triangles, dropped
        dropped += int(bad.sum())
        triangles, q = triangles[~bad], q[~bad]


def voronoi_site_area(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Nearest-vertex partition of each triangle, summed per site (see module docstring). Shape (N,).

    For a non-obtuse triangle the part of vertex i is (|e_ij|^2 cot k + |e_ik|^2 cot j)/8;
    with an obtuse angle at k, vertex i != k gets the right triangle cut off by the
    bisector of edge ik, |e_ik|^2 tan(i)/8, and k gets the rest.
    """
    p = points[triangles]                                   # (M, 3, 2)
    area = signed_area(points, triangles)                   # (M,)
    part = np.empty((len(triangles), 3))
    # edge opposite vertex i: from i+1 to i+2; angle at i from the two adjacent edges
    cot = np.empty((len(triangles), 3))
    len2 = np.empty((len(triangles), 3))                    # |edge opposite i|^2
    for i in range(3):
        a, b = p[:, (i + 1) % 3] - p[:, i], p[:, (i + 2) % 3] - p[:, i]
        cot[:, i] = (a * b).sum(-1) / (2.0 * area)          # cot = dot / |cross|, |cross| = 2T
        len2[:, i] = ((b - a) ** 2).sum(-1)
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        # |e_ij|^2 is opposite k, |e_ik|^2 opposite j
        part[:, i] = (len2[:, k] * cot[:, k] + len2[:, j] * cot[:, j]) / 8.0
    obtuse = cot < 0                                        # at most one per triangle
    for k in range(3):
        rows = obtuse[:, k]
        if not rows.any():
            continue
        for i in ((k + 1) % 3, (k + 2) % 3):
            # edge i-k is opposite the third vertex j; tan(angle i) = 1/cot
            j = 3 - i - k
            part[rows, i] = len2[rows, j] / cot[rows, i] / 8.0
        others = [(k + 1) % 3, (k + 2) % 3]
        part[rows, k] = area[rows] - part[rows][:, others].sum(-1)
    out = np.zeros(len(points))
    np.add.at(out, triangles.ravel(), part.ravel())
    return out


def lumped_site_area(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """One third of each adjacent triangle's area per site. Shape (N,)."""
    out = np.zeros(len(points))
    np.add.at(out, triangles.ravel(), np.repeat(signed_area(points, triangles) / 3.0, 3))
    return out


def make_lattice(kind: str = "random", n: int = 20, L: float = 10.0, jitter: float = 0.5,
                 seed: int = 0, site_area: str = "voronoi", hull_quality: float = 0.1) -> Lattice:
    """Build the lattice of SPEC §2.

    Args:
        kind: ``"random"`` (jittered) or ``"regular"`` (jitter forced to 0).
        n: sites per unit side before scaling (lattice spacing L/n), >= 3.
        L: side of the square layer, scaled length units (> 0).
        jitter: half-width of the uniform site shift in units of the spacing, in [0, 0.5].
        seed: seed of the jitter.
        site_area: ``"voronoi"`` or ``"lumped"`` (see module docstring).
        hull_quality: hull triangles of lower quality are trimmed, in [0, HULL_QUALITY_MAX = 0.5].
    """
    args = dict(kind=kind, n=n, L=L, jitter=jitter, seed=seed, site_area=site_area, hull_quality=hull_quality)
    for key, rule in RULES.items():
        rule.check(args[key])
    if kind == "regular":
        jitter = 0.0
    pts = sites(kind, int(n), float(L), float(jitter), int(seed))
    tri = Delaunay(pts).simplices.astype(np.int64)
    tri = np.sort(tri, axis=1)                      # canonical order, independent of Qhull's
    sa = signed_area(pts, tri)
    tri[sa < 0] = tri[sa < 0][:, [0, 2, 1]]         # counter-clockwise
    tri = tri[np.lexsort((tri[:, 2], tri[:, 1], tri[:, 0]))]
    tri, n_trimmed = trim_hull(pts, tri, hull_quality)
    used = np.zeros(len(pts), bool)
    used[tri.ravel()] = True
    if not used.all():                              # sites orphaned by the trimming
        new_index = np.cumsum(used) - 1
        pts, tri = pts[used], new_index[tri]
    area = signed_area(pts, tri)
    if not (area > 0).all():
        raise RuntimeError("lattice has a degenerate or inverted triangle after trimming")
    v = SITE_AREAS[site_area](pts, tri)
    return Lattice(points=pts, triangles=tri, tri_area=area, site_area=v,
                   min_quality=float(triangle_quality(pts, tri).min()), n_trimmed=n_trimmed,
                   params=dict(kind=kind, n=int(n), L=float(L), jitter=float(jitter), seed=int(seed),
                               site_area=site_area, hull_quality=float(hull_quality)))


# name -> site-area rule (the [lattice] site_area setting)
SITE_AREAS = {"voronoi": voronoi_site_area, "lumped": lumped_site_area}
SITE_AREA_RULES = tuple(SITE_AREAS)
# the arguments of make_lattice / the keys of [lattice], in the order they are checked
RULES = {r.name: r for r in (rules.one_of("kind", KINDS), rules.N, rules.L, rules.JITTER, rules.SEED,
                             rules.one_of("site_area", SITE_AREA_RULES), rules.HULL_QUALITY)}
