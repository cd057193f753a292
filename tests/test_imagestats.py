"""Statistics of crack images (torchcrack.data.imagestats): known answers on drawn tilings, agreement
with the lattice statistics of the same snapshots, sets compared, and the measure / compare commands."""
import math

import numpy as np
import pytest

pytest.importorskip("skimage")

from PIL import Image, ImageDraw                                   # noqa: E402

from torchcrack.data import compare as C                                # noqa: E402
from torchcrack.run import config, rundir                             # noqa: E402
from torchcrack import data, statistics                             # noqa: E402
from torchcrack.data import raster                                 # noqa: E402
from torchcrack.data import imagestats as I                             # noqa: E402
from torchcrack.run.chunk import lattice_of                            # noqa: E402
from torchcrack.run.reader import Run                                 # noqa: E402


# --- drawn patterns: segments ((x0, y0), (x1, y1)) in pixels, x = column, y = row ---------------

def draw(segments, size, width):
    """(H, W) bool crack mask of the segments drawn ``width`` pixels wide (Pillow)."""
    H, W = size
    im = Image.new("L", (W, H), 0)
    d = ImageDraw.Draw(im)
    for a, b in segments:
        d.line([tuple(a), tuple(b)], fill=255, width=width)
    return np.asarray(im) > 0


def grid(s, size):
    H, W = size
    return [((x, -5), (x, H + 5)) for x in np.arange(s, W, s)] + [((-5, y), (W + 5, y)) for y in np.arange(s, H, s)]


def bricks(h, size):
    """Rows h high of bricks 2h long, the joints of one row over the middle of the next's bricks."""
    H, W = size
    segs = [((-5, y), (W + 5, y)) for y in np.arange(h, H, h)]
    for i, y0 in enumerate(np.arange(0, H, h)):
        segs += [((x, y0), (x, y0 + h)) for x in np.arange(h / 2 + (i % 2) * h, W, 2 * h)]
    return segs


def hexagons(side, size):
    H, W = size
    w = side * np.sqrt(3)
    segs = []
    for r in range(-1, int(H / (1.5 * side)) + 2):
        for q in range(-1, int(W / w) + 2):
            cx, cy = q * w + (r % 2) * w / 2, r * 1.5 * side
            c = [(cx + side * np.cos(np.radians(30 + 60 * i)), cy + side * np.sin(np.radians(30 + 60 * i)))
                 for i in range(6)]
            segs += [(c[i], c[(i + 1) % 6]) for i in range(6)]
    return segs


def voronoi(n_points, size, seed=1, lloyd=30):
    """Voronoi ridges of Lloyd-relaxed random sites in the box (mirrored at its sides, so every ridge
    in it is finite). Returns segments, sites (n, 2) and each site's polygon (k, 2)."""
    from scipy.spatial import Voronoi
    H, W = size
    p = np.random.default_rng(seed).uniform([0, 0], [W, H], (n_points, 2))

    def vor(p):
        v = Voronoi(np.concatenate([p, np.c_[-p[:, 0], p[:, 1]], np.c_[2 * W - p[:, 0], p[:, 1]],
                                    np.c_[p[:, 0], -p[:, 1]], np.c_[p[:, 0], 2 * H - p[:, 1]]]))
        return v, [v.vertices[v.regions[v.point_region[i]]] for i in range(len(p))]
    for _ in range(lloyd):
        p = np.array([poly.mean(0) for poly in vor(p)[1]])
    v, polys = vor(p)
    segs = [(v.vertices[a], v.vertices[b]) for a, b in v.ridge_vertices if a >= 0 and b >= 0]
    return segs, p, polys


# geometry scaled by 1 and 2 (240 and 480 pixels a side); the larger one with -m slow
RESOLUTIONS = (1, pytest.param(2, marks=pytest.mark.slow))
WIDTHS = (1, 4)             # line width in pixels


def interior(m):
    net = m.network
    return net, ~net.outside, net.interior[:m.stats["n_cells"]]


@pytest.mark.parametrize("res", RESOLUTIONS)
@pytest.mark.parametrize("w", WIDTHS)
def test_grid_of_squares_has_x_junctions_and_four_corners(res, w):
    s, size = 30 * res, (240 * res, 240 * res)
    m = I.measure(draw(grid(s, size), size, w))
    st = m.stats
    k = 240 * res // s                                  # squares a side
    assert st["n_cells"] == k * k and st["n_fragments"] == 0
    net, inner, cells_in = interior(m)
    assert inner.sum() == (k - 1) ** 2 and (net.degree[inner] == 4).all() and (net.kind[inner] == "X").all()
    assert st["domokos_n"] == 4 and st["domokos_n_star"] == 4 and st["domokos_v"] == 4
    assert np.allclose(st["junction_angles"], 90, atol=3)
    # the centre line of 2 (k - 1) lines across the image, each 240 res long
    assert st["crack_length"] == pytest.approx(2 * (k - 1) * 240 * res, rel=0.01)
    # one crack component; the cells that do not touch the border are its holes
    assert st["euler_number"] == 1 - (k - 2) ** 2 == 1 - cells_in.sum()
    assert st["line_width"] == pytest.approx(w, abs=1)


@pytest.mark.parametrize("res", RESOLUTIONS)
@pytest.mark.parametrize("w", WIDTHS)
def test_brick_wall_has_t_junctions(res, w):
    h, size = 24 * res, (240 * res, 240 * res)
    m = I.measure(draw(bricks(h, size), size, w))
    st = m.stats
    net, inner, _ = interior(m)
    assert inner.sum() >= 60
    assert (net.degree[inner] == 3).all() and (net.kind[inner] == "T").all()
    # a crack one pixel wide: the growth's ties put the boundary on either face of the crack
    # pixels, so a junction is a pixel off the line and its angles up to 11 degrees off over the arm
    err = np.array([np.abs(np.sort(net.angles[j]) - [90, 90, 180]).max() for j in np.nonzero(inner)[0]])
    assert err.max() < (12 if w == 1 else 3) and np.median(err) < (6 if w == 1 else 1)
    # four corners per brick, six junctions on its boundary (two on each long side's middle)
    assert st["domokos_n"] == 4 and st["domokos_n_star"] == 6 and st["domokos_v"] == 3


@pytest.mark.parametrize("res", RESOLUTIONS)
@pytest.mark.parametrize("w", WIDTHS)
def test_hexagonal_tiling_has_y_junctions_and_six_corners(res, w):
    size = (240 * res, 240 * res)
    m = I.measure(draw(hexagons(20 * res, size), size, w))
    st = m.stats
    net, inner, cells_in = interior(m)
    assert inner.sum() >= 80 and cells_in.sum() >= 30
    assert (net.degree[inner] == 3).all() and (net.kind[inner] == "Y").all()
    ang = np.asarray(st["junction_angles"])
    # a one-pixel line drawn at 30 degrees is a staircase: a few degrees of scatter over the arm
    assert np.sqrt(np.mean((ang - 120) ** 2)) < 8 and np.abs(ang - 120).max() < 15
    assert st["domokos_n"] == 6 and st["domokos_n_star"] == 6 and st["domokos_v"] == 3


def polygon_answer(poly, merge):
    """(junctions on the cell's boundary, or None where a polygon edge is near the merge distance:
    its two ends may or may not be one junction) of a Voronoi cell."""
    e = np.hypot(*(np.roll(poly, -1, 0) - poly).T)
    if ((e > merge / 2) & (e < 2 * merge)).any():
        return None
    return int((e >= merge).sum())


def vertex_kinds(segs):
    """Voronoi vertex (x, y) -> its angles (degrees, sorted) from the ridges meeting there."""
    ends: dict = {}
    for a, b in segs:
        for p, q in ((a, b), (b, a)):
            ends.setdefault((round(p[0], 6), round(p[1], 6)), []).append(np.asarray(q) - np.asarray(p))
    out = {}
    for p, ds in ends.items():
        if len(ds) == 3:
            th = np.sort([math.degrees(math.atan2(d[1], d[0])) % 360 for d in ds])
            out[p] = np.diff(np.r_[th, th[0] + 360])
    return out


@pytest.mark.parametrize("res", RESOLUTIONS)
@pytest.mark.parametrize("w", WIDTHS)
def test_voronoi_cells_junctions_and_kinds_match_the_geometry(res, w):
    size = (240 * res, 240 * res)
    segs, sites, polys = voronoi(40, size)
    m = I.measure(draw(segs, size, w))
    net, inner, cells_in = interior(m)
    merge = max(2.5 * m.stats["line_width"], 3.0)       # measure's default
    # every interior cell: as many junctions on its boundary as its polygon has vertices (those
    # closer than merge are one junction); the cell found by the site nearest its centroid
    rr, cc = np.nonzero(m.labels >= 0)
    lab = m.labels[rr, cc]
    n = np.bincount(lab)
    centroid = np.stack([np.bincount(lab, cc) / n, np.bincount(lab, rr) / n], 1)
    checked = 0
    for c in np.nonzero(cells_in)[0]:
        want = polygon_answer(polys[np.argmin(np.hypot(*(sites - centroid[c]).T))], merge)
        if want is not None:
            assert net.vertices[c] == want, c
            checked += 1
    assert checked >= 10
    # every interior junction near a Voronoi vertex: degree 3, T/Y as the vertex's own angles say
    # (left out: a largest angle within 12 degrees of the 150-degree rule)
    kinds = vertex_kinds(segs)
    vx = np.array(list(kinds))
    seen = 0
    for j in np.nonzero(inner)[0]:
        r, c = m.junction_rc[j]
        d = np.hypot(vx[:, 0] - c, vx[:, 1] - r)
        k = int(np.argmin(d))
        if d[k] > 2 + w or net.degree[j] != 3:
            continue
        ang = kinds[tuple(vx[k])]
        if abs(ang.max() - statistics.T_ANGLE) < 12:
            continue
        assert net.kind[j] == ("T" if ang.max() >= statistics.T_ANGLE else "Y"), (j, ang)
        assert np.sort(net.angles[j]) == pytest.approx(np.sort(ang), abs=12)
        seen += 1
    assert seen >= 25
    assert (net.degree[inner] == 3).mean() >= 0.9


def test_single_straight_crack():
    m = np.zeros((100, 160), bool)
    m[48:51] = True
    st = I.from_image(m, pixel_size=0.5)
    assert st["n_cells"] == 2 and st["cell_areas"] == [49 * 160 * 0.25, 48 * 160 * 0.25]
    assert st["crack_length"] == pytest.approx(160 * 0.5)       # to the border, both ends
    assert st["crack_area_fraction"] == pytest.approx(3 / 100)
    # two T junctions with the image's border, nothing interior
    assert st["n_junctions"] == 2 and st["n_T"] == 2 and math.isnan(st["domokos_v"]) and math.isnan(st["domokos_n"])
    assert st["euler_number"] == 1 and st["line_width"] == 3
    # a diagonal line: the centre line counts sqrt 2 per diagonal step
    d = draw([((0, 0), (199, 199))], (200, 200), 1)
    assert I.from_image(d)["crack_length"] == pytest.approx(200 * math.sqrt(2), rel=0.01)


def test_empty_and_all_crack_images_have_defined_values():
    empty = I.from_image(np.zeros((50, 60), np.uint8))
    assert empty["n_cells"] == 1 and empty["cell_areas"] == [3000.0] and empty["crack_length"] == 0
    assert empty["crack_area_fraction"] == 0 and empty["n_junctions"] == 0 and empty["euler_number"] == 0
    assert all(math.isnan(empty[k]) for k in ("domokos_n", "domokos_n_star", "domokos_v", "T_fraction", "line_width"))
    full = I.from_image(np.full((50, 60), 255, np.uint8))
    assert full["n_cells"] == 0 and full["cell_areas"] == [] and math.isnan(full["area_mean"])
    assert full["crack_area_fraction"] == 1 and full["crack_length"] == 0 and full["n_junctions"] == 0
    assert full["euler_number"] == 1
    # a cell below min_area is a fragment
    dot = np.ones((30, 30), bool)
    dot[10:13, 10:13] = False
    assert I.from_image(dot)["n_fragments"] == 1 and I.from_image(dot, min_area=9)["n_cells"] == 1


def test_separate_cuts_narrow_necks_and_keeps_every_pixel():
    """Two intact squares joined by a neck 1 or 2 pixels wide: one cell; with separate = 1 two,
    their areas summing to every intact pixel (none turned to crack); a neck 3 wide stays."""
    for neck, want in ((1, 2), (2, 2), (3, 1)):
        m = np.ones((40, 70), bool)
        m[5:35, 5:30] = m[5:35, 40:65] = False              # two 30 x 25 squares
        m[18:18 + neck, 30:40] = False                       # the neck, 10 long
        assert I.from_image(m)["n_cells"] == 1
        st = I.from_image(m, separate=1)
        assert st["n_cells"] == want and sum(st["cell_areas"]) == (~m).sum(), (neck, st["cell_areas"])
        assert st["n_fragments"] == 0 and st["crack_area_fraction"] == m.mean()
    with pytest.raises(ValueError, match="separate"):
        I.from_image(m, separate=-1)


def test_inputs(tmp_path):
    img = (draw(grid(30, (120, 120)), (120, 120), 2) * 200).astype(np.uint8)
    Image.fromarray(img).save(tmp_path / "g.png")
    Image.fromarray(np.stack([img] * 3, -1)).save(tmp_path / "rgb_grey.png")      # grey stored as RGB
    np.save(tmp_path / "g.npy", img)
    ref = I.from_image(img)
    for p in ("g.png", "rgb_grey.png", "g.npy"):
        assert I.from_image(tmp_path / p)["n_cells"] == ref["n_cells"] == 16
    assert I.from_image(img, threshold=250)["n_cells"] == 1                      # 200 is not above 250
    assert I.from_image(255 - img, invert=True, threshold=128)["n_cells"] == 16  # dark cracks
    colour = np.zeros((20, 20, 3), np.uint8)
    colour[..., 0] = 255
    Image.fromarray(colour).save(tmp_path / "red.png")
    (tmp_path / "text.png").write_text("not an image")
    np.save(tmp_path / "cube.npy", np.zeros((4, 5, 6)))
    for p, what in (("red.png", "colour"), ("text.png", "cannot read"), ("cube.npy", "not 2D")):
        with pytest.raises(I.ImageError, match=what) as e:
            I.from_image(tmp_path / p)
        assert p in str(e.value)
    with pytest.raises(ValueError, match="pixel_size"):
        I.from_image(img, pixel_size=0)
    # the re-export in torchcrack.statistics
    assert statistics.from_image(img)["n_cells"] == 16


# --- against the lattice: the masks of a small run (n = 40, the dataset writer's rasterization) ----

AGREE = """
[lattice]
kind = "random"
n = 40
L = 10.0
[model]
mu = 1.0
[run]
name = "agree"
C_end = 3.0
dt_max = 0.01
snapshots = [2.0, 3.0]
images = false
[sweep]
Cs = [0.4, 1.0]
tau = [0.2]
seed = [0, 1]
[dataset]
resolution = 256
"""
# (dt_max 10 times the default: the same breaking, located by bisection, in 5 times fewer steps)
# the image rules for masks of a lattice of spacing a pixels: cells of at least the lattice's
# min_triangles = 5 triangles of mean area (2.2 a^2: between the largest fragment, 2.05 a^2, and the
# smallest cell, 2.52 a^2, of dataset_small's masks), 4-connected as the writer's masks keep the
# lattice's separations (raster, "Topology"), so no neck is cut (separate = 0), merge and arm the
# lattice's 2.5 a and 6 a, and the pixels outside the triangulated domain outside the pattern
# (docs/statistics.md, "Statistics of an image")
# per mask: |image - lattice| at most; over the masks: |mean image - mean lattice| at most
# (n and v of one mask average over a few interior cells and junctions: one corner or one junction
# degree of difference among 5-6 of them moves them by 0.2)
TOLERANCE = dict(n_cells=0, area_mean=0.08, crack_area_fraction=0.005, domokos_n=0.5, domokos_n_star=0.6,
                 domokos_v=0.2, T_fraction=0.3)
# (the default test's 8 masks: v 3.170 lattice, 3.200 image; the image sees a few more degree-4 points)
MEAN_TOLERANCE = dict(domokos_n=0.15, domokos_n_star=0.2, domokos_v=0.04, T_fraction=0.1)
# the lattice counts both faces along lattice edges (about 2 x 1.2 x the centre line); the pixels
# that keep the separations add short spurs to the image's centre line
LENGTH_RATIO = (0.83, 1.05)


def lattice_options(row, pm, lattice, min_triangles):
    a = row["resolution"] / row["n"]
    h = row["L"] / row["resolution"]
    min_area = int(round(min_triangles * float(lattice.tri_area.mean()) / h ** 2))
    return dict(min_area=min_area, separate=0, valid=pm.triangle >= 0, merge=2.5 * a, arm=6 * a)


def agreement(run, plain=False, **override) -> "pd.DataFrame":
    """One row per mask of ``run``: the lattice statistics (the dataset's metadata) beside the image's.
    plain: measure each snapshot's mask rasterized without the lattice's separations instead of the file."""
    import pandas as pd
    cfg = config.load(run / "config.toml")
    meta = data.load(run / "dataset")
    rows, maps = [], {}
    for _, r in meta.iterrows():
        if r["seed"] not in maps:
            lat = lattice_of(cfg.lattice, int(r["seed"]))
            maps[r["seed"]] = (lat, raster.lattice_map(lat, int(r["resolution"])))
        lat, pm = maps[r["seed"]]
        opts = {**lattice_options(r, pm, lat, cfg.dataset.min_triangles), **override}
        image = run / "dataset" / r["file_name"]
        if plain:
            image = raster.mask(pm, Run.read(run).snapshot(int(r["member"]))["broken"][int(r["snapshot"])])
        st = I.from_image(image, r["L"] / r["resolution"], **opts)
        T_L = r["n_T"] / (r["n_T"] + r["n_Y"]) if r["n_T"] + r["n_Y"] else math.nan
        rows.append(dict(sample=r["sample"], Cs=r["Cs"], C=r["C"], seed=r["seed"],
                         n_cells_L=r["n_cells"], n_cells_I=st["n_cells"],
                         area_mean_L=r["area_mean"], area_mean_I=st["area_mean"],
                         length_ratio=r["crack_length"] / (2 * st["crack_length"]) if st["crack_length"] else math.nan,
                         **{f"{k}_{s}": v for k in ("domokos_n", "domokos_n_star", "domokos_v")
                            for s, v in (("L", r[k]), ("I", st[k]))},
                         T_fraction_L=T_L, T_fraction_I=st["T_fraction"],
                         crack_area_fraction_L=r["crack_area_fraction"], crack_area_fraction_I=st["crack_area_fraction"]))
    return pd.DataFrame(rows)


def summary(df) -> str:
    """The docs' agreement table column for the masks of ``df`` (printed by the slow test, -s)."""
    d = df.n_cells_I - df.n_cells_L
    rel = ((df.area_mean_I - df.area_mean_L) / df.area_mean_L).abs()
    caf = df.crack_area_fraction_I - df.crack_area_fraction_L
    out = [f"cells equal in {(d == 0).sum()} of {len(df)}, max |image - lattice| {d.abs().max()}; "
           f"{df.n_cells_L.sum()} lattice, {df.n_cells_I.sum()} image",
           f"mean cell area: median {rel.median():.1%}, max {rel.max():.1%}",
           f"crack_length / (2 centre line): {df.length_ratio.min():.3f}-{df.length_ratio.max():.3f}, "
           f"median {df.length_ratio.median():.3f}",
           f"crack area fraction: image - lattice {caf.mean():+.4f} on average, max {caf.abs().max():.4f}"]
    for k in ("domokos_n", "domokos_n_star", "domokos_v", "T_fraction"):
        a, b = df[f"{k}_L"], df[f"{k}_I"]
        both = a.notna() & b.notna()
        out.append(f"{k} ({both.sum()} masks): lattice {a[both].mean():.3f}, image {b[both].mean():.3f}, "
                   f"max {(a - b)[both].abs().max():.3f}")
    return "\n".join(out)


def check_agreement(df):
    """The tolerances the docs' agreement table states."""
    d = (df.n_cells_I - df.n_cells_L).abs()
    assert (d <= TOLERANCE["n_cells"]).all(), df[["sample", "n_cells_L", "n_cells_I"]]
    rel = ((df.area_mean_I - df.area_mean_L) / df.area_mean_L).abs()
    assert (rel <= TOLERANCE["area_mean"]).all(), rel
    assert df.length_ratio.between(*LENGTH_RATIO).all(), df.length_ratio
    assert ((df.crack_area_fraction_I - df.crack_area_fraction_L).abs() <= TOLERANCE["crack_area_fraction"]).all()
    for k in ("domokos_n", "domokos_n_star", "domokos_v", "T_fraction"):
        a, b = df[f"{k}_L"], df[f"{k}_I"]
        assert (a.isna() == b.isna()).all(), (k, df[[f"{k}_L", f"{k}_I"]])   # the same masks have interior cells
        both = a.notna()
        assert both.sum() >= len(df) // 2, k
        assert ((a - b)[both].abs() <= TOLERANCE[k]).all(), (k, df[[f"{k}_L", f"{k}_I"]])
        assert abs(a[both].mean() - b[both].mean()) <= MEAN_TOLERANCE[k], (k, a[both].mean(), b[both].mean())


@pytest.fixture(scope="module")
def agree_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("agree")
    (tmp / "c.toml").write_text(AGREE)
    return rundir.run(config.load(tmp / "c.toml"), tmp / "run")


def test_image_statistics_of_masks_agree_with_the_lattice(agree_run):
    check_agreement(agreement(agree_run))


@pytest.mark.parametrize("wrong", [dict(min_area=1), dict(min_area=40), dict(separate=2), dict(plain=True)],
                         ids=["every-speck-a-cell", "one-a-squared", "necks-cut", "mask-without-separations"])
def test_agreement_fails_with_a_wrong_cell_rule(agree_run, wrong):
    """The agreement is no accident of loose tolerances: with every intact speck a cell, cells
    from a^2 (2.3 triangles), the lattice's necks under 5 pixels cut, or the masks rasterized
    without the lattice's separations (pixel centres only), it fails."""
    with pytest.raises(AssertionError):
        check_agreement(agreement(agree_run, **wrong))


def test_two_halves_compare_close_two_cs_ranges_far(agree_run):
    s = C.measure_set(agree_run, min_area=100, close=2)
    assert len(s.table) == 8 and {"Cs", "seed", "sample"} <= set(s.table.columns)
    halves = C.compare(s.subset(s.table.seed == 0), s.subset(s.table.seed == 1)).set_index("statistic")
    cs = C.compare(s.subset(s.table.Cs < 0.7), s.subset(s.table.Cs > 0.7)).set_index("statistic")
    for k in ("n_cells", "area_mean", "crack_length", "crack_area_fraction", "n_junctions", "euler_number"):
        assert cs.distance[k] > 3 * halves.distance[k], (k, halves.distance[k], cs.distance[k])
    for k in ("junction_angle", "domokos_n", "domokos_v"):
        assert cs.distance[k] > 2 * halves.distance[k], (k, halves.distance[k], cs.distance[k])
    # normalized areas are scale-free: the shape of the distribution, alike in both comparisons
    assert 0 < halves.distance["cell_area_normalized"] < 0.3 and 0 < cs.distance["cell_area_normalized"] < 0.3


def test_measure_command(tmp_path, capsys):
    from torchcrack.cli import main
    folder = tmp_path / "imgs"
    folder.mkdir()
    for i, s in enumerate((20, 30, 40)):
        Image.fromarray((draw(grid(s, (120, 120)), (120, 120), 2) * 255).astype(np.uint8)).save(folder / f"g{i}.png")
    (folder / "broken.png").write_bytes(b"\x89PNG not really")
    np.save(folder / "cube.npy", np.zeros((3, 4, 5)))
    out = tmp_path / "out"
    assert main(["measure", str(folder), str(tmp_path / "missing.png"), "--pixel-size", "0.1", "--out", str(out),
                 "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and any("broken.png" in e for e in err) and any("cube.npy" in e and "not 2D" in e for e in err)
    assert any("missing.png" in e for e in err)
    import pandas as pd
    t = pd.read_csv(out / "measure.csv")
    assert list(t.n_cells) == [36, 16, 9] and (t.pixel_size == 0.1).all() and (out / "measure.png").exists()
    assert main(["measure", str(folder / "g0.png"), "--separate", "1", "--out", str(out), "--quiet"]) == 0
    assert list(pd.read_csv(out / "measure.csv").n_cells) == [36]


def test_compare_command(tmp_path, capsys):
    from torchcrack.cli import main
    for name, f, s in (("sq", grid, 30), ("hex", hexagons, 15)):
        (tmp_path / name).mkdir()
        for i in range(2):
            m = draw(f(s + 3 * i, (150, 150)), (150, 150), 2)
            Image.fromarray((m * 255).astype(np.uint8)).save(tmp_path / name / f"{i}.png")
    out = tmp_path / "cmp"
    assert main(["compare", str(tmp_path / "sq"), str(tmp_path / "hex"), "--out", str(out), "--quiet"]) == 0
    import pandas as pd
    t = pd.read_csv(out / "compare.csv").set_index("statistic")
    assert t.distance["domokos_v"] == pytest.approx(1.0) and t.distance["domokos_n"] == pytest.approx(2.0)
    assert t.kind["junction_angle"] == "KS" and t.distance["junction_angle"] == pytest.approx(1.0)
    assert all((out / f).exists() for f in ("compare.png", "a.csv", "b.csv"))
    assert main(["compare", str(tmp_path / "sq"), str(tmp_path / "nowhere"), "--out", str(out), "--quiet"]) == 2
    assert "nowhere" in capsys.readouterr().err


@pytest.mark.slow
def test_dataset_small_masks_agree_with_the_lattice(tmp_path):
    """The docs' agreement table: every cracked mask of configs/dataset_small.toml (40 of 48; 1-4 minutes
    on 2 shared cores; its numbers: python -m pytest -m slow tests/test_imagestats.py -k dataset_small -s)."""
    from pathlib import Path
    cfg = config.load(Path(__file__).parents[1] / "configs" / "dataset_small.toml", ['dataset.fields=[]'])
    run = rundir.run(cfg, tmp_path / "run")
    df = agreement(run)
    cracked = df[df.n_cells_L > 1]
    print(summary(cracked))
    check_agreement(cracked)
