"""Pattern statistics on hand-made patterns whose answers are known."""
import numpy as np
import pytest
from matplotlib.tri import Triangulation

from torchcrack import make_lattice
from torchcrack.data import statistics as S


def cut(lat, segments, step=0.02):
    """Broken mask: every triangle a segment ((x0, y0), (x1, y1)) passes through."""
    find = Triangulation(lat.points[:, 0], lat.points[:, 1], lat.triangles).get_trifinder()
    broken = np.zeros(lat.n_triangles, bool)
    for (x0, y0), (x1, y1) in segments:
        k = max(2, int(np.hypot(x1 - x0, y1 - y0) / step))
        t = find(np.linspace(x0, x1, k), np.linspace(y0, y1, k))
        broken[t[t >= 0]] = True
    return broken


@pytest.fixture(scope="module")
def lat():
    return make_lattice("random", 24, 12.0, 0.5, 2)


def interior(net):
    return ~net.outside


@pytest.mark.parametrize("k", [1, 2, 4])
def test_k_parallel_cuts_give_k_plus_1_cells(lat, k):
    xs = np.linspace(0, 12, k + 2)[1:-1]
    broken = cut(lat, [((x, -1.0), (x, 13.0)) for x in xs])
    st = S.cells(lat, broken)
    assert st.n_cells == k + 1
    net = S.network(lat, st.labels, st.n_cells)
    # every cut ends on the layer's edge in two T junctions with the outside; none inside
    assert len(net.degree) == 2 * k and net.outside.all() and (net.degree == 3).all()
    # both faces of each cut, each about the layer's height (12) times the tortuosity of lattice paths (~1.2)
    assert 1.0 < st.crack_length / (2 * 12.0 * k) < 1.4


def test_cross_gives_four_cells_and_one_degree_4_junction(lat):
    broken = cut(lat, [((6.0, -1.0), (6.0, 13.0)), ((-1.0, 6.0), (13.0, 6.0))])
    st = S.cells(lat, broken)
    assert st.n_cells == 4
    net = S.network(lat, st.labels, st.n_cells)
    inner = ~net.outside
    assert inner.sum() == 1 and net.degree[inner][0] == 4 and net.kind[inner][0] == "X"
    assert np.allclose(net.position[inner][0], (6.0, 6.0), atol=1.0)
    assert np.sort(net.angles[np.nonzero(inner)[0][0]]) == pytest.approx([90, 90, 90, 90], abs=20)
    assert (net.degree[net.outside] == 3).sum() == 4


def crosses(merge: float = 2.5) -> list[tuple]:
    """Interior junction degrees of 24 crosses (n = 24 and 40, 12 seeds) with junctions merged
    within ``merge`` lattice spacings (docs/statistics.md, Resolution, counts those that are (4,))."""
    found = []
    for seed in range(12):
        for n in (24, 40):
            lat = make_lattice("random", n, 12.0, 0.5, seed)
            x, y = 6.0 + 0.1 * seed, 6.0 - 0.07 * seed
            st = S.cells(lat, cut(lat, [((x, -1.0), (x, 13.0)), ((-1.0, y), (13.0, y))]))
            net = S.network(lat, st.labels, st.n_cells, merge=merge * S.spacing(lat))
            found.append(tuple(net.degree[~net.outside].tolist()))
    return found


def test_crosses_on_many_lattices_are_resolved_as_one_junction():
    """The crossing point is where four grown regions meet; on a random lattice it may resolve into
    two triple points a few spacings apart, which merge = 2.5 a groups into one junction."""
    found = crosses()
    assert sum(f == (4,) for f in found) >= 22, found        # measured: 23 of 24


def test_t_gives_one_t_junction_with_right_angles(lat):
    broken = cut(lat, [((-1.0, 7.0), (13.0, 7.0)), ((6.0, 7.0), (6.0, -1.0))])
    st = S.cells(lat, broken)
    assert st.n_cells == 3
    net = S.network(lat, st.labels, st.n_cells)
    inner = np.nonzero(~net.outside)[0]
    assert len(inner) == 1 and net.kind[inner[0]] == "T"
    assert np.sort(net.angles[inner[0]]) == pytest.approx([90, 90, 180], abs=15)
    # the two lower cells have the T as a corner, the upper one (straight side) does not
    top = st.labels[np.argmax(lat.points[lat.triangles].mean(1)[:, 1])]
    assert net.corners[top] == 2 and net.vertices[top] == 3      # its two edge T's and the inner T


def honeycomb(side):
    """Edges of a hexagonal tiling of side ``side`` (pointy-top hexagons), as segments."""
    w = side * np.sqrt(3)
    segs, centres = [], []
    for r in range(-1, 12):
        for q in range(-1, 12):
            cx, cy = q * w + (r % 2) * w / 2, r * 1.5 * side
            centres.append((cx, cy))
            corner = [(cx + side * np.cos(np.radians(30 + 60 * i)), cy + side * np.sin(np.radians(30 + 60 * i)))
                      for i in range(6)]
            segs += [(corner[i], corner[(i + 1) % 6]) for i in range(6)]
    return segs, np.array(centres)


def test_honeycomb_gives_y_junctions_and_six_corners():
    lat = make_lattice("random", 48, 12.0, 0.5, 5)
    segs, _ = honeycomb(2.0)
    broken = cut(lat, segs)
    st = S.cells(lat, broken, min_triangles=5)
    net = S.network(lat, st.labels, st.n_cells)
    inner = ~net.outside
    assert inner.sum() >= 10
    assert (net.degree[inner] == 3).all() and (net.kind[inner] == "Y").all()
    ang = np.concatenate([net.angles[j] for j in np.nonzero(inner)[0]])
    # hexagon side 8 lattice spacings, arm 6: the crack band's roughness leaves ~10 degrees of scatter
    assert np.sqrt(np.mean((ang - 120) ** 2)) < 12 and np.abs(ang - 120).max() < 30
    stats = S.snapshot(lat, broken)
    assert stats["domokos_n"] == pytest.approx(6, abs=0.01) and stats["domokos_v"] == pytest.approx(3)
    assert stats["domokos_n_star"] == pytest.approx(6, abs=0.01)


def test_brick_wall_sits_near_4_3():
    """T-dominated mosaic: rows of bricks, joints offset by half a brick."""
    lat = make_lattice("random", 48, 12.0, 0.5, 6)
    segs = [((-1, y), (13, y)) for y in (2.0, 4.0, 6.0, 8.0, 10.0)]
    for i, (y0, y1) in enumerate(zip((-1, 2.0, 4.0, 6.0, 8.0, 10.0), (2.0, 4.0, 6.0, 8.0, 10.0, 13))):
        segs += [((x, y0), (x, y1)) for x in np.arange(1.5 + 1.5 * (i % 2), 12, 3.0)]
    broken = cut(lat, segs)
    st = S.snapshot(lat, broken)
    assert st["domokos_v"] == pytest.approx(3)
    assert st["domokos_n"] == pytest.approx(4, abs=0.2) and st["domokos_n_star"] == pytest.approx(6, abs=0.01)
    cs = S.cells(lat, broken, 5)
    net = S.network(lat, cs.labels, cs.n_cells)
    kinds = net.kind[~net.outside]
    assert len(kinds) >= 20 and (kinds == "T").mean() >= 0.9


def test_snapshot_measures(lat):
    broken = cut(lat, [((6.0, -1.0), (6.0, 13.0))])
    slipping = lat.points[:, 0] > 9.0
    st = S.snapshot(lat, broken, slipping)
    total = lat.tri_area.sum()
    assert st["crack_area_fraction"] == pytest.approx(lat.tri_area[broken].sum() / total)
    assert st["n_cells"] == 2 and sum(st["cell_areas"]) == pytest.approx(total - lat.tri_area[broken].sum())
    # cell areas against an independent computation: the cut at x = 6 puts every unbroken
    # triangle in the cell of its centroid's side, each triangle's area by the shoelace formula
    left, right = cut_cells(lat, broken, [6.0])
    assert st["cell_areas"] == pytest.approx(sorted([left, right], reverse=True), rel=1e-12)
    # slip: a quarter of the layer's width
    assert st["slipping_fraction"] == pytest.approx(0.25, abs=0.05)
    assert st["sticky_area"] == pytest.approx(total * (1 - st["slipping_fraction"]))
    assert set(S.SCALARS) <= set(st)


def shoelace(lat):
    """(M,) triangle areas from the vertex coordinates, 1/2 |x1 (y2 - y3) + x2 (y3 - y1) + x3 (y1 - y2)|."""
    x, y = lat.points[lat.triangles, 0], lat.points[lat.triangles, 1]
    return 0.5 * np.abs(x[:, 0] * (y[:, 1] - y[:, 2]) + x[:, 1] * (y[:, 2] - y[:, 0]) + x[:, 2] * (y[:, 0] - y[:, 1]))


def cut_cells(lat, broken, xs):
    """Areas of the strips between vertical cuts at xs: unbroken triangles by their centroid's x."""
    strip = np.searchsorted(np.asarray(xs), lat.points[lat.triangles].mean(1)[:, 0])
    return [float(shoelace(lat)[~broken & (strip == k)].sum()) for k in range(len(xs) + 1)]


def test_area_statistics_against_shoelace_areas_of_known_strips(lat):
    """Three strips of unequal widths (about 4, 5 and 3 of 12): their mean, median and coefficient
    of variation from areas summed independently of the package (shoelace, strip by centroid)."""
    xs = [4.0, 9.0]
    broken = cut(lat, [((x, -1.0), (x, 13.0)) for x in xs])
    st = S.snapshot(lat, broken, None)
    a = np.array(cut_cells(lat, broken, xs))
    assert st["n_cells"] == 3 and st["n_fragments"] == 0
    assert st["area_mean"] == pytest.approx(a.mean(), rel=1e-12)
    assert st["area_median"] == pytest.approx(np.median(a), rel=1e-12)
    assert st["area_cv"] == pytest.approx(a.std() / a.mean(), rel=1e-9)       # population std (ddof 0)
    assert 0.1 < st["area_cv"] < 0.3                                           # widths 4, 5, 3: cv 0.20


def test_fragments_are_not_cells(lat):
    centre = lat.points[lat.triangles].mean(1)
    ring = np.abs(np.hypot(centre[:, 0] - 6, centre[:, 1] - 6) - 1.0) < 0.35   # a ring cut around a small disc
    inside = np.hypot(centre[:, 0] - 6, centre[:, 1] - 6) < 1.0
    small = S.cells(lat, ring, min_triangles=int(inside.sum()) + 1)
    assert small.n_cells == 1 and small.n_fragments == 1
    assert S.cells(lat, ring, min_triangles=1).n_cells == 2
