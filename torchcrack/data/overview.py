"""The overview picture of a dataset: each layer's final mask in a grid ordered by the swept parameters
(at most MAX_TILES layers, evenly spaced over the members, so that a large design draws a picture of
bounded size).

Columns follow Cs (or the first swept parameter when Cs is fixed), rows the other swept
parameters (tau, mu, seed). When the members form a full grid (a cartesian design) each
cell is one combination; otherwise (a random design) the members are sorted by the row
parameter, cut into rows of equal length, and each row is sorted by the column parameter.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

ORDER = ("Cs", "tau", "mu", "seed")
TILE = 128          # pixels per tile at most (masks are max-pooled down to it)
MAX_TILES = 100     # layers drawn at most: past it an evenly spaced subset (memory stays flat in layers)


def layout(final) -> tuple[list[list[int | None]], str, list[str]]:
    """Grid of row indices of ``final`` (one row per member), the column key, the row keys."""
    swept = [k for k in ORDER if final[k].nunique() > 1]
    across = swept[0] if swept else "Cs"
    down = swept[1:]
    n = len(final)
    cols = sorted(final[across].unique())
    if down:
        keys = sorted({tuple(r) for r in final[down].itertuples(index=False)})
    else:
        keys = [()]
    if len(cols) * len(keys) == n:                       # a full grid
        pos = {(tuple(r[down]) if down else (), r[across]): i for i, (_, r) in enumerate(final.iterrows())}
        return [[pos.get((k, c)) for c in cols] for k in keys], across, down
    width = math.ceil(math.sqrt(n))
    by_down = final.sort_values(down + [across] if down else [across], kind="stable")
    idx = [final.index.get_loc(i) for i in by_down.index]
    grid = []
    for start in range(0, n, width):
        chunk = sorted(idx[start:start + width], key=lambda i: final.iloc[i][across])
        grid.append(chunk + [None] * (width - len(chunk)))
    return grid, across, down


def pooled(img: np.ndarray, size: int = TILE) -> np.ndarray:
    """Max-pool a square image down to at most ``size`` pixels a side (thin cracks stay visible)."""
    s = max(1, math.ceil(img.shape[0] / size))
    R = img.shape[0] // s * s
    return img[:R, :R].reshape(R // s, s, R // s, s).max(axis=(1, 3))


def overview_png(root: Path, meta, file) -> None:
    """Draw the overview of the dataset at ``root`` (metadata DataFrame ``meta``) as PNG into ``file``."""
    from PIL import Image
    final = meta.sort_values("snapshot").groupby("member", sort=True).tail(1).sort_values("member")
    final = final.reset_index(drop=True)
    total = len(final)
    if total > MAX_TILES:
        final = final.iloc[np.linspace(0, total - 1, MAX_TILES).round().astype(int)].reset_index(drop=True)
    grid, across, down = layout(final)
    rows, cols = len(grid), len(grid[0])
    fig = Figure(figsize=(1.6 * cols + 0.4, (1.45 + 0.13 * (1 + len(down))) * rows + 0.35), dpi=100)
    FigureCanvasAgg(fig)
    for r, line in enumerate(grid):
        for c, i in enumerate(line):
            ax = fig.add_subplot(rows, cols, r * cols + c + 1)
            ax.set_axis_off()
            if i is None:
                continue
            row = final.iloc[i]
            img = np.asarray(Image.open(Path(root) / row["file_name"]))
            ax.imshow(pooled(img), cmap="gray", vmin=0, vmax=255, interpolation="nearest")
            label = f"{across} = {row[across]:.3g}" + "".join(f"\n{k} = {row[k]:.3g}" for k in down)
            ax.set_title(label, fontsize=7)
    fig.suptitle(f"final masks (C = {final['C'].max():.3g}): {across} across"
                 + (f", {', '.join(down)} down" if down else "")
                 + (f"; {len(final)} of {total} layers, evenly spaced" if total > len(final) else ""), fontsize=9)
    fig.subplots_adjust(left=0.02, right=0.98, bottom=0.02, top=1 - (0.35 + 0.13 * (1 + len(down))) / fig.get_figheight(),
                        wspace=0.08, hspace=0.45)
    fig.savefig(file, format="png")
