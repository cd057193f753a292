"""Pattern statistics of a crack image: the statistics of :func:`torchcrack.statistics.snapshot`
measured on pixels, for any binary (or thresholded greyscale) crack pattern.

    st = torchcrack.statistics.from_image("mask.png", pixel_size=10 / 256)
    m = torchcrack.data.imagestats.measure(mask)          # the same, with the label images and network

An image is an (H, W) array; pixel (r, c) is a square of side ``pixel_size``. Counts are
per image; areas are in pixel_size**2, lengths in pixel_size (1.0: pixels). ``min_area``,
``merge``, ``arm`` and ``line_width`` are in pixels. The rules follow the lattice's
(torchcrack/statistics.py), with pixels for triangles and pixel corners for sites:

1. Crack. Crack pixels are the nonzero ones (or those > ``threshold``; ``invert`` for dark
   cracks on a light ground).
2. Cells. Connected components of intact pixels, 4-connected (two intact pixels touching only
   at a corner are separated by the crack, which is 8-connected): ``skimage.measure.label``.
   Components of fewer than ``min_area`` pixels are fragments, not cells (as min_triangles).
   With ``separate`` = s > 0, regions joined only through a neck narrower than 2 s + 1 pixels
   are separate cells: the seeds are the 4-connected components of the intact pixels whose
   (2 s + 1)^2 square is all intact (``scipy.ndimage.binary_erosion``; beyond the border and
   outside ``valid`` are not intact), and every intact pixel joins the seed whose flood,
   ordered by the distance to the crack and kept inside the intact pixels, reaches it first
   (``skimage.segmentation.watershed``); no pixel changes side. An intact piece with no seed
   (thinner than 2 s + 1 everywhere) is a fragment.
3. Crack length: the length of the crack's one-pixel centre line, ``skimage.morphology.
   skeletonize`` of the crack mask, each pair of 8-neighbours on it counted once (1 across
   an edge, sqrt 2 across a corner where no edge path joins them). The mask is padded by edge
   replication before thinning, so a crack that leaves the image keeps its centre line to the
   border (the pair straddling the border counts half). One face only: the lattice's
   ``crack_length`` counts both faces along lattice edges (about 2 x 1.2 x the centre line).
4. Regions. Every pixel not in a cell (crack or fragment) joins the cell nearest to it in
   Euclidean distance (``skimage.segmentation.expand_labels``), so the grown cells tile the
   image and a crack band of any width becomes one boundary along its middle; the outside of
   the image is one more region.
5. Network. Boundary edges are the pixel edges between two regions (the image's border
   separates a region from the outside); a pixel corner where three or more regions meet is a
   junction site. Steps 3-5 of the lattice (:func:`torchcrack.statistics.junctions`, the same
   code): sites within ``merge`` of a group's first site are one junction, branches followed
   ``arm`` along the boundary, T-like when a degree-3 junction's largest angle is >= 150
   degrees (``statistics.T_ANGLE``), corners the sectors < 150 degrees, Domokos n, n* and v
   over the cells and junctions that do not touch the image border. ``merge`` and ``arm``
   default to 2.5 and 6 line widths (the lattice's 2.5 a and 6 a for a band about a wide).
6. Euler characteristic of the crack network: ``skimage.measure.euler_number`` of the crack
   mask, 8-connected (components of crack minus the holes they enclose, i.e. the cells that
   do not touch the border, fragments included).

Edge cases, no exception: an empty image is one cell (if >= min_area) with no crack
(crack_length 0, no junctions, n, n*, v NaN); an all-crack image has no cell (area
statistics NaN, crack_area_fraction 1, crack_length 0: no intact side, no centre line).

skan's skeleton graph (node degrees of the centre line) was not used for the network: the
T/Y rule and the Domokos corners need the cell on each side of a branch, which the regions
of step 4 give directly; a skeleton graph of thick lines also has spurs and junction clusters
to prune, and skan would add numba to the install.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import statistics

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".gif", ".webp", ".npy")
# the per-image scalars of from_image (statistics.SCALARS without the slip columns, plus the image's own)
SCALARS = ("n_cells", "n_fragments", "area_mean", "area_median", "area_cv", "crack_length",
           "crack_area_fraction", "n_junctions", "n_T", "n_Y", "n_X", "junction_degree", "T_fraction",
           "domokos_n", "domokos_n_star", "domokos_v", "euler_number", "line_width")
MIN_AREA = 16          # pixels: default smallest cell
SQRT2 = float(np.sqrt(2.0))


class ImageError(ValueError):
    """A source that is not a 2D image (unreadable, not an image, wrong shape); the message names it."""


def _skimage():
    try:
        import skimage  # noqa: F401
    except ImportError as e:          # an optional extra: say which
        raise ImportError("image statistics need scikit-image: scikit-image is a dependency of torchcrack: pip install 'scikit-image>=0.22'") from e
    from skimage import measure, morphology, segmentation
    return measure, morphology, segmentation


def read_image(source) -> np.ndarray:
    """The (H, W) array of an image file (PNG, JPEG, TIFF, ... through Pillow; ``.npy``) or array-like.

    A colour image whose channels are all equal (grey stored as RGB) is read as grey; any other
    colour image, an array that is not 2D, or an empty one raises :class:`ImageError`.
    """
    if isinstance(source, (str, Path)):
        path = Path(source)
        name = str(path)
        try:
            if path.suffix.lower() == ".npy":
                a = np.load(path, allow_pickle=False)
            else:
                from PIL import Image
                with Image.open(path) as im:
                    im.load()
                    if im.mode == "P":
                        im = im.convert("RGBA" if "transparency" in im.info else "RGB")
                    a = np.asarray(im)
        except Exception as e:          # PIL's UnidentifiedImageError, OSError, ValueError ...
            raise ImageError(f"{name}: cannot read as an image ({type(e).__name__}: {e})") from None
    else:
        name = "array"
        a = np.asarray(source)
    if a.ndim == 3 and a.shape[-1] in (2, 3, 4):
        colour = a[..., :3] if a.shape[-1] >= 3 else a[..., :1]
        if a.shape[-1] in (2, 4) and (a[..., -1] != a[..., -1].flat[0]).any():
            raise ImageError(f"{name}: has a varying alpha channel; give a 2D mask")
        if (colour != colour[..., :1]).any():
            raise ImageError(f"{name}: not 2D: a colour image (shape {a.shape}) with distinct channels; "
                             f"give a greyscale or binary mask")
        a = colour[..., 0]
    if a.ndim != 2:
        raise ImageError(f"{name}: not 2D (shape {a.shape}); give an (H, W) mask")
    if a.size == 0:
        raise ImageError(f"{name}: empty image (shape {a.shape})")
    if a.dtype == bool:
        return a
    if not np.issubdtype(a.dtype, np.number):
        raise ImageError(f"{name}: not numeric (dtype {a.dtype})")
    if np.issubdtype(a.dtype, np.floating) and not np.isfinite(a).all():
        raise ImageError(f"{name}: has NaN or infinite values")
    return a


def crack_mask(source, threshold: float | None = None, invert: bool = False) -> np.ndarray:
    """(H, W) bool crack mask: nonzero pixels, or those > ``threshold``; ``invert`` flips it."""
    a = read_image(source)
    crack = (a > threshold) if threshold is not None else (a != 0)
    return ~crack if invert else crack


def centre_line(crack: np.ndarray) -> tuple[np.ndarray, float]:
    """The crack's one-pixel centre line (H, W) bool and its length in pixels (module docstring, 3)."""
    _, morphology, _ = _skimage()
    if not crack.any() or crack.all():
        return np.zeros_like(crack), 0.0
    from scipy.ndimage import distance_transform_edt
    p = int(np.ceil(distance_transform_edt(crack).max())) + 2   # wider than half the widest band
    s = morphology.skeletonize(np.pad(crack, p, mode="edge"))
    inside = np.zeros(s.shape, float)
    inside[p:-p, p:-p] = 1.0

    def pairs(a, b, wa, wb):       # weight 1 both inside, 1/2 straddling the border, 0 outside
        return float(((a & b) * (wa + wb)).sum()) / 2.0
    length = pairs(s[:, :-1], s[:, 1:], inside[:, :-1], inside[:, 1:])
    length += pairs(s[:-1], s[1:], inside[:-1], inside[1:])
    # a diagonal step only where neither pixel of the edge path between its ends is on the line
    d1 = s[:-1, :-1] & s[1:, 1:] & ~s[:-1, 1:] & ~s[1:, :-1]
    d2 = s[:-1, 1:] & s[1:, :-1] & ~s[:-1, :-1] & ~s[1:, 1:]
    length += SQRT2 * (float((d1 * (inside[:-1, :-1] + inside[1:, 1:])).sum()) +
                       float((d2 * (inside[:-1, 1:] + inside[1:, :-1])).sum())) / 2.0
    return s[p:-p, p:-p], length


@dataclass(frozen=True)
class ImageMeasure:
    """Everything :func:`measure` found in one image.

    Attributes:
        crack: (H, W) bool crack mask.
        labels: (H, W) int cell index of each pixel (cells by area, descending), -1 for crack and fragments.
        region: (H, W) int the grown cells (step 4), -1 only where there is no cell at all.
        skeleton: (H, W) bool the crack's centre line.
        network: the :class:`torchcrack.statistics.Network` of the pixel-corner graph; its
            ``position`` is (J, 2) (x, y) in pixels with x = column, y = -row, at pixel corners.
        junction_rc: (J, 2) junction positions as (row, column) pixel-centre coordinates.
        stats: the statistics dict of :func:`from_image`.
    """

    crack: np.ndarray
    labels: np.ndarray
    region: np.ndarray
    skeleton: np.ndarray
    network: statistics.Network
    junction_rc: np.ndarray
    stats: dict = field(repr=False)


def cells(crack: np.ndarray, min_area: int = MIN_AREA, valid: np.ndarray | None = None,
          separate: int = 0) -> tuple[np.ndarray, np.ndarray, int]:
    """Cells of a crack mask (H, W) bool (module docstring, step 2).

    min_area and separate in pixels; valid: optional (H, W) bool, pixels outside it are not
    material. Returns the cell labels (H, W) int (-1: crack, fragment or not valid; cells
    numbered by area, descending), the cell areas in pixels (n_cells,), and the number of
    fragments (pieces of intact pixels that are not cells).
    """
    measure_, _, segmentation = _skimage()
    intact = ~crack if valid is None else ~crack & valid
    if separate:
        # seeds: the intact pixels whose (2 s + 1)^2 square is all intact (beyond the border
        # and outside valid count as not intact); every intact pixel joins the seed its flood
        # reaches first, the flood ordered by the distance to the crack and kept inside intact
        from scipy.ndimage import binary_erosion, distance_transform_edt
        k = int(separate)
        core = binary_erosion(np.pad(intact, k + 1), np.ones((2 * k + 1,) * 2, bool))[k + 1:-k - 1, k + 1:-k - 1]
        seeds = measure_.label(core, connectivity=1)
        lab = segmentation.watershed(-distance_transform_edt(intact), seeds, mask=intact, connectivity=1)
        # intact pieces thinner than 2 s + 1 everywhere hold no seed: fragments, one per piece
        unseeded = measure_.label(intact & (lab == 0), connectivity=1).max()
    else:
        lab = measure_.label(intact, connectivity=1)            # 0 = crack, 1..K components
        unseeded = 0
    area = np.bincount(lab.ravel())[1:]
    present = area > 0
    big = area >= min_area
    order = np.argsort(-area[big], kind="stable")
    relabel = np.full(len(area) + 1, -1)
    relabel[1:][np.nonzero(big)[0][order]] = np.arange(big.sum())
    return relabel[lab], area[big][order], int((present & ~big).sum()) + int(unseeded)


def _graph(slot: np.ndarray):
    """The pixel-corner boundary graph of a region image (H, W) (module docstring, step 5).

    Returns pts (V, 2) corner positions (x = column, y = -row, in pixels, corner (i, j) at the
    top left of pixel (i, j)), boundary edges (B, 2) with their regions bl <= br (-1 outside),
    and the junction corners (sites where >= 3 regions meet, the outside counting as one).
    """
    H, W = slot.shape
    P = np.pad(slot, 1, constant_values=-1)
    vid = np.arange((H + 1) * (W + 1)).reshape(H + 1, W + 1)
    # horizontal pixel edges: corner (i, j) - (i, j + 1), pixel P[i, j + 1] above, P[i + 1, j + 1] below
    up, down = P[:H + 1, 1:W + 1], P[1:H + 2, 1:W + 1]
    hz = up != down
    # vertical pixel edges: corner (i, j) - (i + 1, j), pixel P[i + 1, j] left, P[i + 1, j + 1] right
    left, right = P[1:H + 1, :W + 1], P[1:H + 1, 1:W + 2]
    vt = left != right
    bE = np.concatenate([np.stack([vid[:, :-1][hz], vid[:, 1:][hz]], 1),
                         np.stack([vid[:-1, :][vt], vid[1:, :][vt]], 1)])
    a = np.concatenate([up[hz], left[vt]])
    b = np.concatenate([down[hz], right[vt]])
    four = np.sort(np.stack([P[:H + 1, :W + 1], P[:H + 1, 1:], P[1:, :W + 1], P[1:, 1:]]), axis=0)
    distinct = 1 + (np.diff(four, axis=0) != 0).sum(0)
    jsites = vid[distinct >= 3]
    i, j = np.divmod(np.arange(vid.size), W + 1)
    pts = np.stack([j, -i], 1).astype(float)
    return pts, bE, np.minimum(a, b), np.maximum(a, b), jsites


def measure(source, pixel_size: float = 1.0, *, threshold: float | None = None, invert: bool = False,
            min_area: int = MIN_AREA, close: int = 0, separate: int = 0, valid=None,
            merge: float | None = None, arm: float | None = None) -> ImageMeasure:
    """Measure one crack image (module docstring): an (H, W) array or an image file.

    pixel_size: the side of a pixel in the units wanted for areas and lengths. min_area, close,
    separate, merge, arm in pixels (merge, arm default to 2.5 and 6 line widths, at least 3 and 15 pixels).
    close: the crack is closed (``skimage.morphology.closing``) with a (2 close + 1)^2 square
    first, which bridges gaps in a crack up to 2 close pixels wide (a mask rasterized from a
    lattice has zero-width pinches where two broken triangles share only a vertex); it turns
    the intact pixels of the gap into crack.
    separate: intact regions joined only through a neck narrower than 2 separate + 1 pixels
    are separate cells (module docstring, step 2); no pixel changes side, so areas and the
    crack are kept (for masks sampled at pixel centres from a lattice, which open 1-2 pixel
    necks where two intact triangles share only a vertex; torchcrack's dataset masks keep the
    lattice's separations and need 0: torchcrack.data.raster, "Topology").
    valid: optional (H, W) bool region of interest; pixels outside it are the outside of the
    pattern, as beyond the image border (e.g. the pixels a lattice does not cover).
    """
    if not (pixel_size > 0 and np.isfinite(pixel_size)):
        raise ValueError(f"pixel_size must be > 0, got {pixel_size!r}")
    if min_area < 1:
        raise ValueError(f"min_area must be >= 1 pixel, got {min_area!r}")
    if close < 0:
        raise ValueError(f"close must be >= 0 pixels, got {close!r}")
    if separate < 0 or separate != int(separate):
        raise ValueError(f"separate must be a whole number of pixels >= 0, got {separate!r}")
    _, morphology, segmentation = _skimage()
    crack = crack_mask(source, threshold, invert)
    H, W = crack.shape
    if valid is not None:
        valid = np.asarray(valid, bool)
        if valid.shape != crack.shape:
            raise ValueError(f"valid has shape {valid.shape}, the image {crack.shape}")
    if close:
        crack = morphology.closing(crack, np.ones((2 * close + 1,) * 2, bool))
    if valid is not None:
        crack &= valid
    labels, areas, n_frag = cells(crack, min_area, valid, separate)
    n_cells = len(areas)
    skel, length = centre_line(crack)
    width = float("nan")
    if skel.any():
        from scipy.ndimage import distance_transform_edt
        # a centre-line pixel of a band w wide lies (w + 1) / 2 from the nearest intact pixel centre
        width = float(2.0 * np.median(distance_transform_edt(crack)[skel]) - 1.0)
    w = width if np.isfinite(width) else 1.0
    merge = max(2.5 * w, 3.0) if merge is None else float(merge)
    arm = max(6.0 * w, 15.0) if arm is None else float(arm)
    if n_cells:
        # grow every cell over the crack and fragments to the nearest cell (step 4)
        region = segmentation.expand_labels(labels + 1, distance=H + W) - 1
    else:
        region = labels
    n_reg = n_cells + 1                               # + "no cell", stored at slot n_cells
    slot = np.where(region >= 0, region, n_cells)
    if valid is not None:
        region = np.where(valid, region, -1)
        slot = np.where(valid, slot, -1)              # the outside, as beyond the border
    pts, bE, bl, br, jsites = _graph(slot)
    interior = np.ones(n_reg, bool)
    interior[br[bl == -1]] = False                    # regions with a boundary edge on the outside
    net = statistics.Network(region=region, interior=interior,
                             **statistics.junctions(pts, bE, bl, br, jsites, n_reg, merge=merge, arm=arm))
    rc = np.stack([-net.position[:, 1] - 0.5, net.position[:, 0] - 0.5], 1) if len(net.degree) else np.zeros((0, 2))
    st = _stats(crack, valid, areas * pixel_size ** 2, n_frag, length * pixel_size, net, interior[:n_cells], width)
    return ImageMeasure(crack=crack, labels=labels, region=region, skeleton=skel, network=net,
                        junction_rc=rc, stats=st)


def _stats(crack, valid, areas, n_frag, length, net, inner_c, width) -> dict:
    """The statistics dict (statistics.snapshot's names where they apply)."""
    from skimage.measure import euler_number
    nan = float("nan")
    inner_j = ~net.outside
    n_T, n_Y = int((net.kind == "T").sum()), int((net.kind == "Y").sum())
    n = len(areas)
    ang = [a for a, d, o in zip(net.angles, net.degree, net.outside) if d >= 3 and not o]
    out = dict(
        n_cells=n, n_fragments=n_frag,
        area_mean=float(areas.mean()) if n else nan,
        area_median=float(np.median(areas)) if n else nan,
        area_cv=float(areas.std() / areas.mean()) if n else nan,
        crack_length=float(length),
        crack_area_fraction=float(crack.mean() if valid is None else crack.sum() / max(valid.sum(), 1)),
        n_junctions=int(len(net.degree)), n_T=n_T, n_Y=n_Y, n_X=int((net.kind == "X").sum()),
        junction_degree=float(net.degree.mean()) if len(net.degree) else nan,
        T_fraction=n_T / (n_T + n_Y) if n_T + n_Y else nan,
        domokos_n=float(net.corners[:n][inner_c].mean()) if inner_c.any() else nan,
        domokos_n_star=float(net.vertices[:n][inner_c].mean()) if inner_c.any() else nan,
        domokos_v=float(net.degree[inner_j].mean()) if inner_j.any() else nan,
        euler_number=int(euler_number(crack, connectivity=2)),
        line_width=width,
    )
    out["cell_areas"] = [float(x) for x in areas]
    out["junction_angles"] = [float(x) for x in (np.concatenate(ang) if ang else [])]
    return out


def from_image(source, pixel_size: float = 1.0, **options) -> dict:
    """Statistics of one crack image as a flat dict (the names of :func:`torchcrack.statistics.snapshot`).

    source: an (H, W) array (crack = nonzero, or > threshold) or an image file path; options:
    the keywords of :func:`measure` (threshold, invert, min_area, close, separate, valid, merge, arm).
    Scalars (:data:`SCALARS`): n_cells, n_fragments, area_mean, area_median, area_cv (areas in
    pixel_size**2), crack_length (centre line, pixel_size), crack_area_fraction, n_junctions,
    n_T, n_Y, n_X, junction_degree (all junctions), T_fraction = n_T / (n_T + n_Y), domokos_n,
    domokos_n_star, domokos_v (interior cells and junctions), euler_number, line_width (pixels).
    Lists: cell_areas (descending), junction_angles (degrees, the sectors of the interior
    junctions of degree >= 3).
    """
    return measure(source, pixel_size, **options).stats
