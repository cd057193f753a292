"""Fixed-size images of a snapshot, rasterized from the triangle geometry.

An image of resolution R covers the layer's square [0, L]^2 with R x R pixels of side
h = L / R. Row 0 is the top (y near L), column 0 the left (x near 0), as images are
shown. Rule: pixel (r, c) samples the point at its centre, x = (c + 1/2) h,
y = L - (r + 1/2) h, and takes the value of the triangle containing that point (closed
triangles; a centre on a shared edge or vertex goes to the lowest triangle index).
Centres outside the triangulated domain (the lattice does not fill the square to its
edges: its last column of sites lies half a spacing inside) are *outside*: 0 in every
image, -1 in :attr:`PixelMap.triangle`.

- crack mask (:func:`mask`): 255 where the triangle is broken, 0 elsewhere (uint8);
- triangle fields (e1): the triangle's value, piecewise constant;
- site fields (slipping, slip): linear (barycentric) interpolation of the three vertex
  values, as a P1 finite element would.

Topology. Sampling centres loses the lattice's separations: where two unbroken triangles
of different cells meet only at a vertex (a crack pinched to a point), or across a crack of
sliver triangles narrower than a pixel, pixels of both cells can touch across a pixel edge,
and an image's 4-connected intact regions would join the two cells. Given the lattice's
components (:func:`torchcrack.statistics.components`), :func:`mask` turns one pixel of each
such pair into crack, so the mask's 4-connected intact regions never join two lattice cells
(the dataset writer does so; a pixel's field and cell label there are 0, as on any crack).

The pixel -> triangle map depends only on the lattice and R: it is built once
(:func:`pixel_map`) and each snapshot's image is then a gather.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.lattice import Lattice


@dataclass(frozen=True, eq=False)
class PixelMap:
    """Which triangle each pixel centre lies in.

    Attributes:
        triangle: (R, R) int64, the triangle index, -1 outside the triangulated domain.
        bary: (R, R, 3) float64 barycentric coordinates of the centre in that triangle (0 outside).
        vertices: (R, R, 3) int64 the triangle's vertices (0 outside).
        L: side of the covered square.
    """

    triangle: np.ndarray
    bary: np.ndarray
    vertices: np.ndarray
    L: float

    @property
    def resolution(self) -> int:
        return int(self.triangle.shape[0])


def pixel_map(points: np.ndarray, triangles: np.ndarray, L: float, R: int) -> PixelMap:
    """Map every pixel centre of the R x R image of [0, L]^2 to its triangle (module rule).

    points (N, 2), triangles (M, 3). Vectorized over triangles: each triangle tests the
    pixel centres of its bounding box, triangles grouped by box size.
    """
    h = L / R
    p = points[triangles]                                  # (M, 3, 2)
    # pixel centre i (x) or j (y, from the bottom) sits at (i + 1/2) h
    lo = np.ceil(p.min(1) / h - 0.5 - 1e-9).astype(np.int64)
    hi = np.floor(p.max(1) / h - 0.5 + 1e-9).astype(np.int64)
    lo, hi = np.clip(lo, 0, R - 1), np.clip(hi, -1, R - 1)
    size = np.maximum(hi - lo + 1, 0).max(1)               # (M,) box side in pixels
    owner = np.full(R * R, len(triangles), np.int64)       # flat index j * R + i, min triangle wins
    d1, d2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    det = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    tol = 1e-12
    k = 1
    while True:
        group = np.nonzero((size <= k) & (size > k // 2) if k > 1 else (size <= 1))[0]
        if len(group):
            off = np.arange(k)
            ii = lo[group, 0, None, None] + off[None, None, :]          # (G, 1, k)
            jj = lo[group, 1, None, None] + off[None, :, None]          # (G, k, 1)
            x = (ii + 0.5) * h - p[group, 0, 0, None, None]
            y = (jj + 0.5) * h - p[group, 0, 1, None, None]
            dt = det[group, None, None]
            b1 = (x * d2[group, 1, None, None] - y * d2[group, 0, None, None]) / dt
            b2 = (y * d1[group, 0, None, None] - x * d1[group, 1, None, None]) / dt
            inside = (b1 >= -tol) & (b2 >= -tol) & (b1 + b2 <= 1 + tol)
            inside &= (ii <= hi[group, 0, None, None]) & (jj <= hi[group, 1, None, None])
            g, jy, ix = np.nonzero(inside)
            flat = (lo[group[g], 1] + jy) * R + lo[group[g], 0] + ix
            np.minimum.at(owner, flat, group[g])
        if k >= size.max(initial=0):
            break
        k *= 2
    owner = owner.reshape(R, R)[::-1]                      # rows from the top
    tri = np.where(owner < len(triangles), owner, -1)
    inside = tri >= 0
    t = np.where(inside, tri, 0)
    r, c = np.mgrid[0:R, 0:R]
    x, y = (c + 0.5) * h - p[t, 0, 0], (L - (r + 0.5) * h) - p[t, 0, 1]
    b1 = (x * d2[t, 1] - y * d2[t, 0]) / det[t]
    b2 = (y * d1[t, 0] - x * d1[t, 1]) / det[t]
    bary = np.stack([1 - b1 - b2, b1, b2], -1) * inside[..., None]
    return PixelMap(triangle=tri, bary=bary, vertices=np.where(inside[..., None], triangles[t], 0), L=float(L))


def lattice_map(lattice: Lattice, R: int) -> PixelMap:
    """:func:`pixel_map` of a lattice over its square [0, L]^2."""
    return pixel_map(lattice.points, lattice.triangles, float(lattice.params["L"]), int(R))


def mask(pm: PixelMap, broken: np.ndarray, parts: np.ndarray | None = None) -> np.ndarray:
    """Crack mask (R, R) uint8: 255 on broken triangles, 0 on unbroken ones and outside. broken (M,) bool.

    parts: optional (M,) int, the component of each unbroken triangle across shared edges
    (:func:`torchcrack.statistics.components`; any value on broken ones). Given, the mask keeps
    the lattice's separations (module docstring, "Topology"): wherever two 4-adjacent intact
    pixels lie in different components, the one whose centre is nearer its triangle's boundary
    (smaller least barycentric coordinate; the first of the pair on a tie) is crack too.
    """
    b = np.r_[np.asarray(broken, bool), False]             # index -1 -> the appended False
    crack = b[pm.triangle]
    if parts is not None:
        crack = crack | separations(pm, crack, np.asarray(parts))
    return (crack * np.uint8(255)).astype(np.uint8)


def separations(pm: PixelMap, crack: np.ndarray, parts: np.ndarray) -> np.ndarray:
    """(R, R) bool: the intact pixels :func:`mask` turns into crack so that no two 4-adjacent
    intact pixels lie in different lattice components. crack (R, R) bool, parts (M,) int."""
    inside = pm.triangle >= 0
    part = np.where(inside, np.r_[parts, -1][pm.triangle], -1)
    intact = inside & ~crack
    depth = pm.bary.min(-1)                                  # 0 on the triangle's boundary
    out = np.zeros_like(crack)
    for axis in (0, 1):
        a = [slice(None), slice(None)]
        a[axis] = slice(None, -1)
        first = tuple(a)
        a[axis] = slice(1, None)
        second = tuple(a)
        clash = intact[first] & intact[second] & (part[first] != part[second])
        take_first = clash & (depth[first] <= depth[second])
        out[first] |= take_first
        out[second] |= clash & ~take_first
    return out


def triangle_field(pm: PixelMap, values: np.ndarray) -> np.ndarray:
    """(R, R) float32 image of a per-triangle field (M,), piecewise constant; 0 outside."""
    v = np.r_[np.asarray(values, np.float64), 0.0]
    return v[pm.triangle].astype(np.float32)


def site_field(pm: PixelMap, values: np.ndarray) -> np.ndarray:
    """(R, R) float32 image of a per-site field (N,), interpolated linearly in each triangle; 0 outside."""
    v = np.asarray(values, np.float64)
    return (v[pm.vertices] * pm.bary).sum(-1).astype(np.float32)
