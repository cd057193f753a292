"""Mosaic statistics of a crack pattern: the public face of :mod:`torchcrack.data.statistics` (a
lattice snapshot) and :mod:`torchcrack.data.imagestats` (any crack image, :func:`from_image`)."""
from .data.statistics import *  # noqa: F401,F403 (every public name: snapshot, cells, junctions, SCALARS, ...)


def from_image(source, pixel_size: float = 1.0, **options) -> dict:
    """The statistics of a crack *image* (an (H, W) array or an image file), by the rules of the
    lattice's statistics on pixels: :func:`torchcrack.data.imagestats.from_image` (scikit-image)."""
    from .data.imagestats import from_image as measure_image
    return measure_image(source, pixel_size, **options)
