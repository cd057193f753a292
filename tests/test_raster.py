"""Rasterized images agree with the triangles they came from."""
import numpy as np
import pytest
from matplotlib.tri import Triangulation

from torchcrack import make_lattice
from torchcrack.data import raster


@pytest.fixture(scope="module")
def setup():
    lat = make_lattice("random", 16, 8.0, 0.5, 1)
    pm = raster.lattice_map(lat, 96)
    return lat, pm


def centres(R, L):
    h = L / R
    r, c = np.mgrid[0:R, 0:R]
    return (c + 0.5) * h, L - (r + 0.5) * h


def test_pixel_map_matches_an_independent_point_location(setup):
    lat, pm = setup
    x, y = centres(96, 8.0)
    find = Triangulation(lat.points[:, 0], lat.points[:, 1], lat.triangles).get_trifinder()
    ref = find(x, y)
    # equal up to centres on a shared edge (ties go to the lowest index here)
    assert (pm.triangle == ref).mean() > 0.999
    assert ((pm.triangle >= 0) == (ref >= 0)).mean() > 0.999


def test_one_broken_triangle_covers_its_area(setup):
    lat, pm = setup
    h2 = (8.0 / 96) ** 2
    for m in (0, lat.n_triangles // 2, lat.n_triangles - 7):
        broken = np.zeros(lat.n_triangles, bool)
        broken[m] = True
        img = raster.mask(pm, broken)
        assert img.dtype == np.uint8 and set(np.unique(img)) <= {0, 255}
        # pixel-centre sampling: the count is the area to within the pixels along the perimeter
        per = sum(np.linalg.norm(lat.points[lat.triangles[m, i]] - lat.points[lat.triangles[m, (i + 1) % 3]])
                  for i in range(3))
        assert abs((img == 255).sum() * h2 - lat.tri_area[m]) < 0.5 * per * (8.0 / 96)


def test_mask_pixels_lie_in_broken_triangles(setup):
    lat, pm = setup
    rng = np.random.default_rng(0)
    broken = rng.random(lat.n_triangles) < 0.3
    img = raster.mask(pm, broken)
    x, y = centres(96, 8.0)
    inside = pm.triangle >= 0
    # every white pixel centre is inside a broken triangle, every black one inside an unbroken one or outside
    t = pm.triangle
    assert broken[t[img == 255]].all() and not broken[t[(img == 0) & inside]].any()
    # total white area approximates the broken area
    assert (img == 255).sum() * (8.0 / 96) ** 2 == pytest.approx(lat.tri_area[broken].sum(), rel=0.05)


def test_fields_piecewise_constant_and_linear(setup):
    lat, pm = setup
    e1 = np.arange(lat.n_triangles, dtype=float)
    img = raster.triangle_field(pm, e1)
    inside = pm.triangle >= 0
    assert np.array_equal(img[inside], pm.triangle[inside].astype(np.float32))
    # a linear site field is reproduced exactly at the pixel centres (P1 interpolation)
    f = 2.0 * lat.points[:, 0] - 3.0 * lat.points[:, 1] + 1.0
    x, y = centres(96, 8.0)
    got = raster.site_field(pm, f)
    assert np.allclose(got[inside], (2 * x - 3 * y + 1)[inside], atol=1e-4)
    assert (got[~inside] == 0).all() and (img[~inside] == 0).all()


def test_mask_keeps_the_lattice_separations(setup):
    """Given the lattice's components, no 4-connected intact region of the mask holds two of them
    (pixel-centre sampling alone joins some across vertex pinches), and each pixel added is the
    cause of one such joint: 4-adjacent to an intact pixel of another component."""
    from skimage import measure
    from torchcrack import statistics
    lat, pm = setup
    broken = np.random.default_rng(3).random(lat.n_triangles) < 0.35
    parts = statistics.components(lat, broken)
    inside = pm.triangle >= 0
    part = np.where(inside, np.r_[parts, -1][pm.triangle], -1)

    def joined(img):
        """the 4-connected intact regions that hold more than one lattice component"""
        intact = inside & (img == 0)
        reg = measure.label(intact, connectivity=1)
        pairs = np.unique(np.stack([reg[intact], part[intact]]), axis=1)
        return len(pairs[0]) - len(np.unique(pairs[0]))

    plain, kept = raster.mask(pm, broken), raster.mask(pm, broken, parts)
    assert joined(plain) > 0 and joined(kept) == 0
    added = (kept > 0) & (plain == 0)
    assert added.any() and not broken[pm.triangle[added]].any()
    intact = inside & (plain == 0)
    P = np.pad(part, 1, constant_values=-1)
    I = np.pad(intact, 1)
    other = np.zeros_like(added)
    for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        nb = (slice(1 + dr, P.shape[0] - 1 + dr), slice(1 + dc, P.shape[1] - 1 + dc))
        other |= I[nb] & (P[nb] != part)
    assert other[added].all()
