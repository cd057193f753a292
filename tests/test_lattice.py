import numpy as np
import pytest
from scipy.spatial import Voronoi

from torchcrack.model.lattice import _boundary_edges, make_lattice, signed_area, triangle_quality


@pytest.mark.parametrize("kind", ["random", "regular"])
def test_areas_positive_and_conserved(kind):
    lat = make_lattice(kind, 30, 7.0, 0.5, 1)
    assert (signed_area(lat.points, lat.triangles) > 0).all()
    assert (lat.tri_area > 0).all() and (lat.site_area > 0).all()
    assert lat.site_area.sum() == pytest.approx(lat.tri_area.sum(), rel=1e-13)
    lumped = make_lattice(kind, 30, 7.0, 0.5, 1, site_area="lumped")
    assert lumped.site_area.sum() == pytest.approx(lumped.tri_area.sum(), rel=1e-13)


def test_site_count_and_spacing_match_spec():
    # SPEC / MEASUREMENTS: n = 100 gives 11,600 sites (100 per row, 116 rows)
    lat = make_lattice("regular", 100, 1.0)
    assert lat.n_sites == 11600
    assert lat.min_quality == pytest.approx(0.6, abs=1e-9)   # hull triangles of the offset rows


def test_deterministic_bit_for_bit():
    a = make_lattice("random", 25, 5.0, 0.5, 7)
    b = make_lattice("random", 25, 5.0, 0.5, 7)
    c = make_lattice("random", 25, 5.0, 0.5, 8)
    for f in ("points", "triangles", "tri_area", "site_area"):
        assert np.array_equal(getattr(a, f), getattr(b, f))
    assert not np.array_equal(a.points, c.points)


def test_hull_trimmed_only():
    lat = make_lattice("random", 40, 5.0, 0.5, 0, hull_quality=0.1)
    q = triangle_quality(lat.points, lat.triangles)
    on_hull = _boundary_edges(lat.triangles)
    assert lat.n_trimmed > 0
    assert q[on_hull].min() >= 0.1
    # no hole: the boundary is one closed loop (Euler: V - E + F = 1 for a disc)
    e = np.sort(np.concatenate([lat.triangles[:, [0, 1]], lat.triangles[:, [1, 2]],
                                lat.triangles[:, [2, 0]]]), axis=1)
    n_edges = len(np.unique(e, axis=0))
    assert lat.n_sites - n_edges + lat.n_triangles == 1


def test_voronoi_area_equals_scipy_voronoi_for_acute_stars():
    lat = make_lattice("random", 20, 4.0, 0.5, 2)
    vor = Voronoi(lat.points)
    p = lat.points[lat.triangles]
    acute = np.ones(lat.n_triangles, bool)
    for i in range(3):
        a, b = p[:, (i + 1) % 3] - p[:, i], p[:, (i + 2) % 3] - p[:, i]
        acute &= (a * b).sum(-1) > 0
    bad_site = np.zeros(lat.n_sites, bool)
    bad_site[lat.triangles[~acute].ravel()] = True
    bad_site[lat.triangles[_boundary_edges(lat.triangles)].ravel()] = True
    checked = 0
    for n in np.nonzero(~bad_site)[0]:
        region = vor.regions[vor.point_region[n]]
        if -1 in region or not region:
            continue
        poly = vor.vertices[region]
        x, y = poly[:, 0], poly[:, 1]
        area = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
        assert lat.site_area[n] == pytest.approx(area, rel=1e-9)
        checked += 1
    assert checked > 20


def test_bad_arguments_raise():
    for kw, key in [(dict(n=2), "n"), (dict(L=-1.0), "L"), (dict(jitter=0.7), "jitter"),
                    (dict(kind="hex"), "kind"), (dict(site_area="x"), "site_area")]:
        with pytest.raises(ValueError, match=key):
            make_lattice(**kw)


def _clip(poly, a, b):
    """Sutherland-Hodgman: the part of polygon poly (K, 2) where a . x <= b."""
    out = []
    for k in range(len(poly)):
        p, q = poly[k], poly[(k + 1) % len(poly)]
        fp, fq = a @ p - b, a @ q - b
        if fp <= 0:
            out.append(p)
        if fp * fq < 0:
            out.append(p + fp / (fp - fq) * (q - p))
    return np.array(out)


def _shoelace(poly):
    if len(poly) < 3:
        return 0.0
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def test_voronoi_area_equals_clipped_polygons_with_obtuse_triangles():
    """Every site's area, obtuse triangles included, against a direct polygon computation: each
    triangle clipped to the half-planes nearer its vertex i than its other two vertices
    (perpendicular bisectors, Sutherland-Hodgman), the pieces summed per site."""
    lat = make_lattice("random", 12, 4.0, 0.5, 2)
    p = lat.points[lat.triangles]
    cos = np.stack([((p[:, (i + 1) % 3] - p[:, i]) * (p[:, (i + 2) % 3] - p[:, i])).sum(-1) for i in range(3)], 1)
    obtuse = (cos < 0).any(1)
    assert obtuse.sum() >= 20                      # the branch under test is exercised
    want = np.zeros(lat.n_sites)
    for t, tri in enumerate(lat.triangles):
        for i in range(3):
            poly = p[t]
            for j in range(3):
                if j != i:     # |x - p_i|^2 <= |x - p_j|^2  <=>  2 (p_j - p_i) . x <= |p_j|^2 - |p_i|^2
                    poly = _clip(poly, 2 * (p[t, j] - p[t, i]), p[t, j] @ p[t, j] - p[t, i] @ p[t, i])
            want[tri[i]] += _shoelace(poly)
    assert np.allclose(lat.site_area, want, rtol=1e-10, atol=1e-14)
    in_obtuse = np.unique(lat.triangles[obtuse])
    assert np.allclose(lat.site_area[in_obtuse], want[in_obtuse], rtol=1e-10)
