"""Pictures of a snapshot, drawn as in the paper's Fig. 7.

Broken triangles black, e1 of the unbroken ones in grey (white 0 -> dark at the breaking
value 1/2), slipping sites as small dots.
"""
from __future__ import annotations

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import PolyCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from ..model.breaking import THRESHOLD


def draw(ax, points: np.ndarray, triangles: np.ndarray, broken: np.ndarray, e1: np.ndarray,
         slipping: np.ndarray | None = None, dot_size: float = 1.5) -> None:
    """Draw one snapshot into matplotlib axes ``ax``. points (N,2), triangles (M,3), broken (M,), e1 (M,), slipping (N,)."""
    grey = 0.95 - 0.75 * Normalize(0.0, THRESHOLD, clip=True)(e1)
    colors = np.where(broken[:, None], 0.0, np.repeat(grey[:, None], 3, axis=1))
    ax.add_collection(PolyCollection(points[triangles], facecolors=colors, edgecolors="none",
                                     antialiaseds=False))
    if slipping is not None and slipping.any():
        p = points[slipping]
        ax.plot(p[:, 0], p[:, 1], ".", color="tab:blue", markersize=dot_size)
    ax.set_xlim(points[:, 0].min(), points[:, 0].max())
    ax.set_ylim(points[:, 1].min(), points[:, 1].max())
    ax.set_aspect("equal")
    ax.set_axis_off()


def snapshot_figure(points: np.ndarray, triangles: np.ndarray, broken: np.ndarray, e1: np.ndarray,
                    slipping: np.ndarray | None = None, title: str = "", size: float = 6.0) -> Figure:
    """Figure of one snapshot. points (N,2), triangles (M,3), broken (M,), e1 (M,), slipping (N,)."""
    fig = Figure(figsize=(size, size + 0.5), dpi=100)
    FigureCanvasAgg(fig)
    draw(fig.add_axes([0.02, 0.02, 0.96, 0.9]), points, triangles, broken, e1, slipping)
    fig.suptitle(title, fontsize=9)
    return fig


def save_snapshot(path, points, triangles, broken, e1, slipping=None, title: str = "") -> None:
    """Write the snapshot figure to a PNG file."""
    snapshot_figure(points, triangles, broken, e1, slipping, title).savefig(path)
