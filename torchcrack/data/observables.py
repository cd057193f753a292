"""Kept for existing callers: the pattern statistics live in :mod:`torchcrack.statistics`."""
from ..model.lattice import triangle_adjacency  # noqa: F401
from .statistics import CellStats, cells  # noqa: F401
