"""Pattern statistics of one snapshot: crack cells, crack measures, and the crack network.

All functions take the lattice (numpy) and the masks of one snapshot, so they apply to a
finished run's ``snapshots/m*.npz`` and to a live :class:`~torchcrack.State` alike. Lengths
and areas are in the scaled units of SPEC §1; ``a = L / n`` is the lattice spacing.

Cells (:func:`cells`). A crack cell is a connected component of unbroken triangles joined
across shared edges; components of fewer than ``min_triangles`` triangles are *fragments*,
not cells. ``crack_length`` is the total length of the edges between a broken and an
unbroken triangle: both faces of every crack (a crack one triangle wide counts twice).

The network (:func:`network`), built on the triangulation itself:
  1. Regions. Every triangle that is not in a cell (broken, or in a fragment) is given to
     the nearest cell, nearest by the path through triangle centroids across shared edges
     (a multi-source Dijkstra). The cells so grown tile the layer; the outside of the
     layer is one more region.
  2. Boundaries. A lattice edge whose two sides lie in different regions is a boundary
     edge; the hull edges separate a region from the outside. So a crack band, however
     wide, becomes one curve of lattice edges along its middle, and a dead-end crack
     inside one cell (the same region on both sides) is not part of the network. (The curve
     zig-zags across the band, so its edge length is no measure of crack length: use
     ``crack_length``.)
  3. Junctions. A site whose incident triangles (and the outside, for a hull site) belong
     to three or more regions is a junction site. Junction sites are grouped in site-index
     order: a site within ``merge`` (default 2.5 a) of a group's first site joins it, else
     it starts a group; each group is one junction at its mean position. So a crossing
     resolved as two close triple points is one junction of degree 4, and a group spans at
     most 2 merge (no chaining along a wide crack zone).
  4. Branches. Each boundary edge leaving a junction starts a branch (unless the curve
     leads back into the same junction: a short curve between two of its sites); the branch is
     followed along the boundary until it is ``arm`` (default 6 a) from the junction, or
     reaches another junction or a dead end; its direction is the mean offset from the
     junction of the sites passed beyond arm / 2 (averaging the zig-zag of the boundary
     across the crack band). The junction's degree is its number of branches; its angles
     are those between consecutive branch directions, summing to 360 degrees. A degree-3 junction is T-like when
     its largest angle is >= 150 degrees (nearer 180 than 120), Y-like otherwise.
  5. Domokos et al. (PNAS 117, 2020) describe a mosaic by (n, v): v = mean junction
     degree, n = mean number of vertices (corners) per cell. The sector between two
     consecutive branches belongs to the region both branches bound; it is a corner of
     that cell when its angle is < 150 degrees, so the straight side of a T is not a
     corner. T-dominated mosaics sit near (4, 3), Y-dominated ones near (6, 3).
     ``n_star`` counts every junction on a cell's boundary (6 for both, when v = 3).
     Cells and junctions that touch the outside are left out of n, n_star and v (the
     layer's edge is not a crack), and n, n_star, v are NaN when none is left.
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra

from ..base import rules
from ..model.lattice import Lattice, triangle_adjacency, triangle_edges

OUTSIDE = -2          # region label of the outside of the layer
UNREACHED = -1        # region label of crack triangles no cell reaches (no cell at all)
T_ANGLE = 150.0       # degrees: largest angle of a T-like junction / smallest non-corner sector


_TOPOLOGY: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _topology(lattice: Lattice) -> dict:
    """Edge tables of a lattice, computed once per lattice (every snapshot of a run shares them)."""
    top = _TOPOLOGY.get(lattice)
    if top is None:
        t1, t2, edge = triangle_adjacency(lattice.triangles)
        E, t_a, t_b = _edges(lattice.triangles, lattice.n_sites)
        top = dict(t1=t1, t2=t2, edge=edge, E=E, t_a=t_a, t_b=t_b,
                   centre=lattice.points[lattice.triangles].mean(axis=1))
        _TOPOLOGY[lattice] = top
    return top


@dataclass(frozen=True)
class CellStats:
    """Crack cells of one snapshot.

    Attributes:
        n_cells: number of cells (components of >= min_triangles unbroken triangles).
        areas: (n_cells,) cell areas, descending.
        labels: (M,) cell index of each triangle (-1 for broken and fragment triangles).
        crack_length: total length of the edges between a broken and an unbroken triangle.
        n_fragments: components of unbroken triangles below min_triangles.
    """

    n_cells: int
    areas: np.ndarray
    labels: np.ndarray
    crack_length: float
    n_fragments: int = 0


def components(lattice: Lattice, broken: np.ndarray) -> np.ndarray:
    """(M,) int64: the connected component of each unbroken triangle, joined across shared
    edges only (two triangles meeting at a vertex are not joined), numbered 0.. in no
    particular order; -1 on broken triangles. broken (M,) bool. Cells and fragments alike."""
    broken = np.asarray(broken, bool)
    M = lattice.n_triangles
    top = _topology(lattice)
    t1, t2 = top["t1"], top["t2"]
    keep = ~broken[t1] & ~broken[t2]
    g = sp.coo_matrix((np.ones(keep.sum()), (t1[keep], t2[keep])), shape=(M, M))
    _, lab = connected_components(g, directed=False)
    return np.where(broken, -1, lab).astype(np.int64)


def cells(lattice: Lattice, broken: np.ndarray, min_triangles: int = 1) -> CellStats:
    """Crack cells of a broken mask (M,) bool; components smaller than min_triangles are fragments."""
    rules.MIN_TRIANGLES.check(min_triangles)
    broken = np.asarray(broken, bool)
    M = lattice.n_triangles
    top = _topology(lattice)
    t1, t2, edge = top["t1"], top["t2"], top["edge"]
    lab = components(lattice, broken)
    ids, inverse = np.unique(lab[lab >= 0], return_inverse=True)
    area = np.bincount(inverse, weights=lattice.tri_area[lab >= 0], minlength=len(ids))
    count = np.bincount(inverse, minlength=len(ids))
    big = count >= min_triangles
    order = np.argsort(-area[big], kind="stable")
    relabel = np.full(len(ids), -1)
    relabel[np.nonzero(big)[0][order]] = np.arange(big.sum())
    labels = np.full(M, -1)
    labels[lab >= 0] = relabel[inverse]
    crack = broken[t1] != broken[t2]
    d = lattice.points[edge[crack, 0]] - lattice.points[edge[crack, 1]]
    return CellStats(n_cells=int(big.sum()), areas=area[big][order], labels=labels,
                     crack_length=float(np.linalg.norm(d, axis=1).sum()), n_fragments=int((~big).sum()))


def spacing(lattice: Lattice) -> float:
    """Lattice spacing a = L / n."""
    return float(lattice.params["L"]) / float(lattice.params["n"])


def regions(lattice: Lattice, labels: np.ndarray) -> np.ndarray:
    """Cells grown over the crack triangles (step 1 of the module docstring). (M,) int, >= 0 or UNREACHED."""
    labels = np.asarray(labels)
    crack = labels < 0
    if not crack.any() or crack.all():
        return np.where(crack, UNREACHED, labels)
    top = _topology(lattice)
    t1, t2, centre = top["t1"], top["t2"], top["centre"]
    use = crack[t1] | crack[t2]
    w = np.linalg.norm(centre[t1[use]] - centre[t2[use]], axis=1)
    M = lattice.n_triangles
    g = sp.csr_matrix((w, (t1[use], t2[use])), shape=(M, M))
    sources = np.nonzero(~crack)[0]
    _, _, src = dijkstra(g, directed=False, indices=sources, min_only=True, return_predecessors=True)
    out = labels.copy()
    reached = crack & (src >= 0)
    out[reached] = labels[src[reached]]
    out[crack & (src < 0)] = UNREACHED
    return out


@dataclass(frozen=True)
class Network:
    """The crack network of one snapshot (module docstring, steps 1-5).

    Attributes:
        region: (M,) region of each triangle (cell index, or UNREACHED).
        position: (J, 2) junction positions.
        degree: (J,) number of branches.
        angles: list of J arrays, the angles (degrees) between consecutive branches, summing to 360.
        outside: (J,) bool, the junction touches the outside of the layer.
        kind: (J,) str, ``"T"``, ``"Y"`` (degree 3), ``"X"`` (degree >= 4) or ``"-"`` (degree < 3).
        corners: (n_regions,) corners per region (sectors < T_ANGLE), indexed by region label.
        vertices: (n_regions,) junctions on each region's boundary.
        interior: (n_regions,) bool, the region does not touch the outside.
    """

    region: np.ndarray
    position: np.ndarray
    degree: np.ndarray
    angles: list
    outside: np.ndarray
    kind: np.ndarray
    corners: np.ndarray
    vertices: np.ndarray
    interior: np.ndarray


def _edges(triangles: np.ndarray, N: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All lattice edges (E, 2) (sorted vertex pairs), with their one or two triangles (E,), (E,) (-1: hull)."""
    e, owner = triangle_edges(triangles)
    keys, inv = np.unique(e[:, 0] * N + e[:, 1], return_inverse=True)   # 1-D keys: much faster than axis=0
    uniq = np.stack([keys // N, keys % N], axis=1)
    inv = inv.ravel()
    first = np.full(len(uniq), -1)
    second = np.full(len(uniq), -1)
    order = np.argsort(inv, kind="stable")
    inv_s, own_s = inv[order], owner[order]
    start = np.r_[True, inv_s[1:] != inv_s[:-1]]
    first[inv_s[start]] = own_s[start]
    dup = ~start
    second[inv_s[dup]] = own_s[dup]
    return uniq, first, second


def network(lattice: Lattice, labels: np.ndarray, n_cells: int, *, merge: float | None = None,
            arm: float | None = None) -> Network:
    """The crack network from cell labels (M,) (:attr:`CellStats.labels`); see the module docstring.

    ``merge`` and ``arm`` default to 2.5 and 6 lattice spacings.
    """
    a = spacing(lattice)
    merge = 2.5 * a if merge is None else merge
    arm = 6.0 * a if arm is None else arm
    pts, tri = lattice.points, lattice.triangles
    region = regions(lattice, labels)
    n_reg = n_cells + 1                                  # + UNREACHED, stored at index n_cells
    slot = np.where(region >= 0, region, n_cells)        # region -> array slot
    top = _topology(lattice)
    E, t_a, t_b = top["E"], top["t_a"], top["t_b"]
    hull = t_b < 0
    lab_a = slot[t_a]
    lab_b = np.where(hull, -1, slot[np.maximum(t_b, 0)])  # -1 = outside
    bnd = lab_a != lab_b
    bE, bl, br = E[bnd], np.minimum(lab_a, lab_b)[bnd], np.maximum(lab_a, lab_b)[bnd]
    interior = np.ones(n_reg, bool)
    interior[slot[t_a[hull]]] = False
    N = len(pts)
    # regions at each site: triangle fans plus the outside at hull sites
    site = np.concatenate([tri.ravel(), E[hull].ravel()])
    reg = np.concatenate([np.repeat(slot, 3), np.full(2 * hull.sum(), -1)])
    key = np.unique(site * (n_reg + 1) + (reg + 1))       # distinct (site, region) pairs
    n_at = np.bincount(key // (n_reg + 1), minlength=N)
    jsites = np.nonzero(n_at >= 3)[0]
    return Network(region=region, interior=interior,
                   **junctions(pts, bE, bl, br, jsites, n_reg, merge=merge, arm=arm))


def junctions(pts: np.ndarray, bE: np.ndarray, bl: np.ndarray, br: np.ndarray, jsites: np.ndarray,
              n_reg: int, *, merge: float, arm: float) -> dict:
    """Steps 3-5 of the module docstring on any planar boundary graph (the lattice's, or an image's
    pixel corners in torchcrack.data.imagestats): the junctions, their branches, angles and kinds.

    pts (N, 2) vertex positions; bE (B, 2) boundary edges (vertex pairs) with the regions on
    their two sides bl, br (B,) (region slots 0..n_reg-1, -1 = outside); jsites: the vertices
    where three or more regions meet; merge, arm in the units of pts. Returns the Network fields
    position, degree, angles, outside, kind, corners, vertices.
    """
    N = len(pts)
    empty = dict(position=np.zeros((0, 2)), degree=np.zeros(0, int), angles=[], outside=np.zeros(0, bool),
                 kind=np.zeros(0, "<U1"), corners=np.zeros(n_reg, int), vertices=np.zeros(n_reg, int))
    if len(jsites) == 0:
        return empty
    cluster = _clusters(pts[jsites], merge)
    n_j = int(cluster.max()) + 1
    junction_of = np.full(N, -1)
    junction_of[jsites] = cluster
    # boundary graph: neighbours and the region pair of each boundary edge
    nb: dict[int, list] = {}
    for (u, v), l, r in zip(bE.tolist(), bl.tolist(), br.tolist()):
        nb.setdefault(u, []).append((v, l, r))
        nb.setdefault(v, []).append((u, l, r))
    position = np.zeros((n_j, 2))
    np.add.at(position, cluster, pts[jsites])
    position /= np.bincount(cluster, minlength=n_j)[:, None]
    degree = np.zeros(n_j, int)
    angles, kinds = [], []
    outside = np.zeros(n_j, bool)
    corners = np.zeros(n_reg, int)
    vertices = np.zeros(n_reg, int)
    members = [[] for _ in range(n_j)]
    for s, c in zip(jsites.tolist(), cluster.tolist()):
        members[c].append(s)
    for j in range(n_j):
        branches = []                                    # (angle, left region, right region)
        for s in members[j]:
            for v, l, r in nb.get(s, ()):
                if junction_of[v] == j:
                    continue
                d = _direction(pts, nb, junction_of, position[j], arm, s, v, j)
                if d is None:                            # leads back into the same junction
                    continue
                branches.append((np.degrees(np.arctan2(d[1], d[0])) % 360.0, l, r))
        branches.sort()
        degree[j] = len(branches)
        regs = {x for b in branches for x in b[1:]}
        outside[j] = -1 in regs
        for x in regs - {-1}:
            vertices[x] += 1
        if len(branches) >= 2:
            th = np.array([b[0] for b in branches])
            sector = np.diff(np.r_[th, th[0] + 360.0])
            for k, ang in enumerate(sector):
                common = set(branches[k][1:]) & set(branches[(k + 1) % len(branches)][1:]) - {-1}
                if len(common) == 1 and ang < T_ANGLE:
                    corners[common.pop()] += 1
        else:
            sector = np.zeros(0)
        angles.append(sector)
        kinds.append("-" if degree[j] < 3 else "X" if degree[j] > 3 else
                     "T" if sector.max() >= T_ANGLE else "Y")
    return dict(position=position, degree=degree, angles=angles, outside=outside, kind=np.array(kinds),
                corners=corners, vertices=vertices)


def _clusters(p: np.ndarray, radius: float) -> np.ndarray:
    """Cluster index (J,) of points (J, 2): each point joins the first cluster whose first point is
    within ``radius``, else starts a new one. Unlike single linkage this cannot chain along a band
    of close points; a cluster spans at most 2 radius."""
    seeds: list[int] = []
    out = np.empty(len(p), int)
    for i in range(len(p)):
        if seeds:
            d = np.hypot(*(p[seeds] - p[i]).T)
            k = int(np.argmin(d))
            if d[k] < radius:
                out[i] = k
                continue
        out[i] = len(seeds)
        seeds.append(i)
    return out


def _direction(pts, nb, junction_of, origin, arm, start, nxt, j) -> np.ndarray | None:
    """Direction (2,) of the branch leaving ``start`` through ``nxt`` (module docstring, step 4).

    None when the boundary leads back into junction j (a curve between two of its sites).
    The boundary is followed until ``arm`` from origin, a junction or a fork; the direction is
    the mean offset of the sites passed in the outer half of that arm, which averages out the
    zig-zag of the boundary across a crack band (the last site if none is that far).
    """
    prev, cur = start, nxt
    path = [cur]
    while np.hypot(*(pts[cur] - origin)) < arm and junction_of[cur] < 0 and len(nb.get(cur, ())) == 2:
        a, b = nb[cur]
        prev, cur = cur, (b[0] if a[0] == prev else a[0])
        path.append(cur)
    if junction_of[cur] == j:
        return None
    d = pts[path] - origin
    far = np.hypot(d[:, 0], d[:, 1]) >= arm / 2
    return d[far].mean(axis=0) if far.any() else d[-1]


def snapshot(lattice: Lattice, broken: np.ndarray, slipping: np.ndarray | None = None, *,
             min_triangles: int = 5) -> dict:
    """Every statistic of one snapshot as a flat dict (the dataset's metadata columns).

    broken (M,) bool; slipping (N,) bool or None (then the slip columns are NaN).
    Scalars: n_cells, n_fragments, area_mean, area_median, area_cv (std / mean), crack_length,
    crack_area_fraction, slipping_fraction (of the site area), sticky_area
    (site area not slipping), n_junctions, n_T, n_Y, n_X, junction_degree (mean over all
    junctions), domokos_n, domokos_n_star, domokos_v (interior only; module docstring), and
    cell_areas: the list of cell areas, descending (the area distribution).
    """
    broken = np.asarray(broken, bool)
    cs = cells(lattice, broken, min_triangles)
    net = network(lattice, cs.labels, cs.n_cells)
    total = float(lattice.tri_area.sum())
    areas = cs.areas
    inner_j = ~net.outside
    inner_c = net.interior[:cs.n_cells]
    out = dict(
        n_cells=cs.n_cells, n_fragments=cs.n_fragments,
        area_mean=float(areas.mean()) if len(areas) else float("nan"),
        area_median=float(np.median(areas)) if len(areas) else float("nan"),
        area_cv=float(areas.std() / areas.mean()) if len(areas) else float("nan"),
        crack_length=cs.crack_length,
        crack_area_fraction=float(lattice.tri_area[broken].sum() / total),
        n_junctions=int(len(net.degree)), n_T=int((net.kind == "T").sum()), n_Y=int((net.kind == "Y").sum()),
        n_X=int((net.kind == "X").sum()),
        junction_degree=float(net.degree.mean()) if len(net.degree) else float("nan"),
        domokos_n=float(net.corners[:cs.n_cells][inner_c].mean()) if inner_c.any() else float("nan"),
        domokos_n_star=float(net.vertices[:cs.n_cells][inner_c].mean()) if inner_c.any() else float("nan"),
        domokos_v=float(net.degree[inner_j].mean()) if inner_j.any() else float("nan"),
    )
    if slipping is None:
        out.update(slipping_fraction=float("nan"), sticky_area=float("nan"))
    else:
        slipping = np.asarray(slipping, bool)
        out.update(slipping_fraction=float(lattice.site_area[slipping].sum() / total),
                   sticky_area=float(lattice.site_area[~slipping].sum()))
    out["cell_areas"] = [float(x) for x in areas]
    return out


SCALARS = ("n_cells", "n_fragments", "area_mean", "area_median", "area_cv", "crack_length",
           "crack_area_fraction", "slipping_fraction", "sticky_area", "n_junctions", "n_T", "n_Y", "n_X",
           "junction_degree", "domokos_n", "domokos_n_star", "domokos_v")
