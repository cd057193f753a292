"""Sets of crack images measured and compared: the library calls behind ``torchcrack measure``
and ``torchcrack compare``.

    s = torchcrack.data.compare.measure_set("runs/x/dataset")      # a dataset, a run dir or a folder of images
    table = torchcrack.data.compare.compare("runs/x", "generated/")  # one row per statistic
    torchcrack.data.compare.write(table, s_a, s_b, "runs/compare")   # compare.csv, compare.png

A source is a dataset directory (``metadata.parquet`` or ``metadata.jsonl``: its masks, with
pixel_size = L / resolution from each row unless one is given, and the row's metadata kept
beside the statistics), a run directory (its ``dataset/``), a folder of images (every file
with a suffix of :data:`torchcrack.data.imagestats.IMAGE_SUFFIXES`, sorted), or a list of image
files. Each image is measured by :func:`torchcrack.data.imagestats.from_image` with the same
options for both sets.

Distances (:func:`compare`), one per statistic:
  cell_area_normalized   Wasserstein-1 between the pooled cell areas, each divided by the mean
                         cell area of its image (scale-free: a shape, not a size, of the
                         area distribution)
  junction_angle         Kolmogorov-Smirnov statistic of the pooled junction angles (interior
                         junctions of degree >= 3), with its p-value
  domokos_n, domokos_n_star, domokos_v, T_fraction
                         |difference of the means over the images| (NaN images left out)
  every other scalar     Wasserstein-1 between the per-image values (in the units of the
                         images' pixel_size where it has units)
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..base import atomic, paths
from . import imagestats

MEAN_DIFF = ("domokos_n", "domokos_n_star", "domokos_v", "T_fraction")
PER_IMAGE = tuple(s for s in imagestats.SCALARS if s not in MEAN_DIFF)
COLUMNS = ("statistic", "distance", "kind", "p_value", "n_a", "n_b", "mean_a", "mean_b", "std_a", "std_b",
           "median_a", "median_b")


@dataclass
class MeasuredSet:
    """The statistics of a set of images.

    Attributes:
        name: a label for tables and figures (the source's path).
        table: pandas DataFrame, one row per measured image: ``file``, ``pixel_size``, the
            scalars of :data:`torchcrack.data.imagestats.SCALARS` and, for a dataset, its metadata columns.
        cell_areas: one array of cell areas per row (pixel_size**2).
        angles: one array of junction angles (degrees) per row.
        errors: (file, message) of the images that could not be measured.
    """

    name: str
    table: object
    cell_areas: list
    angles: list
    errors: list

    def subset(self, keep, name: str | None = None) -> "MeasuredSet":
        """The rows where ``keep`` (a boolean array or Series over the rows) holds."""
        keep = np.asarray(keep, bool)
        idx = np.nonzero(keep)[0]
        return MeasuredSet(name or self.name, self.table.iloc[idx].reset_index(drop=True),
                           [self.cell_areas[i] for i in idx], [self.angles[i] for i in idx], [])


def image_files(folder: Path) -> list[Path]:
    """The image files of a folder (not recursive), sorted by name."""
    return sorted(p for p in Path(folder).iterdir() if p.is_file() and p.suffix.lower() in imagestats.IMAGE_SUFFIXES)


def expand(paths) -> tuple[list[Path], list[str]]:
    """Image files and folders (their images) as one list of files, and a message for each path
    that is missing or a folder without images."""
    files, errors = [], []
    for p in map(Path, paths):
        if p.is_dir():
            found = image_files(p)
            files += found
            if not found:
                errors.append(f"{p}: no images in this folder")
        elif p.exists():
            files.append(p)
        else:
            errors.append(f"{p}: no such file")
    return files, errors


def _dataset_root(path: Path) -> Path | None:
    for root in (path, paths.dataset(path)):
        if (root / "metadata.parquet").exists() or (root / "metadata.jsonl").exists():
            return root
    return None


def measure_files(files, pixel_size=1.0, *, name: str = "", meta=None, progress: bool = False,
                  **options) -> MeasuredSet:
    """Measure image files (a list of paths); pixel_size a number or one per file.

    Files that cannot be measured (not an image, not 2D, unreadable) are listed in ``errors``
    and left out; the others are measured. ``meta``: a DataFrame, one row per file, whose
    columns are kept beside the statistics. ``options``: the keywords of
    :func:`torchcrack.data.imagestats.measure`. ``progress``: a tqdm bar on stderr.
    """
    import pandas as pd
    files = [Path(f) for f in files]
    sizes = np.broadcast_to(np.asarray(pixel_size, float), (len(files),))
    if not (np.isfinite(sizes) & (sizes > 0)).all():
        raise ValueError(f"pixel_size must be > 0, got {pixel_size!r}")
    it = range(len(files))
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc=f"measure {name}".strip(), unit="image", file=sys.stderr, leave=False)
    rows, areas, angles, errors, kept = [], [], [], [], []
    for i in it:
        try:
            st = imagestats.from_image(files[i], float(sizes[i]), **options)
        except imagestats.ImageError as e:
            errors.append((str(files[i]), str(e)))
            continue
        areas.append(np.asarray(st.pop("cell_areas"), float))
        angles.append(np.asarray(st.pop("junction_angles"), float))
        rows.append(dict(file=str(files[i]), pixel_size=float(sizes[i]), **st))
        kept.append(i)
    table = pd.DataFrame(rows, columns=["file", "pixel_size", *imagestats.SCALARS])
    if meta is not None and len(kept):
        extra = meta.iloc[kept].reset_index(drop=True)
        extra = extra[[c for c in extra.columns if c not in table.columns and c != "cell_areas"]]
        table = pd.concat([table, extra], axis=1)
    return MeasuredSet(name or (str(files[0].parent) if files else ""), table, areas, angles, errors)


def measure_set(source, pixel_size: float | None = None, *, progress: bool = False, **options) -> MeasuredSet:
    """Measure a source (module docstring): a dataset or run directory, a folder of images, or a list
    of files. pixel_size: None = a dataset's L / resolution, else 1 (pixels).

    Raises FileNotFoundError for a path that does not exist or a folder without images.
    """
    if isinstance(source, MeasuredSet):
        return source
    if isinstance(source, (list, tuple)):
        return measure_files(source, 1.0 if pixel_size is None else pixel_size, progress=progress, **options)
    path = Path(source)
    if not path.exists():
        raise FileNotFoundError(f"{str(path)!r} does not exist")
    if path.is_file():
        return measure_files([path], 1.0 if pixel_size is None else pixel_size, name=str(path), progress=progress,
                             **options)
    root = _dataset_root(path)
    if root is not None:
        from . import loaders as data
        meta = data.load(root)
        ps = (meta["L"].to_numpy(float) / meta["resolution"].to_numpy(float)) if pixel_size is None else pixel_size
        return measure_files([root / f for f in meta["file_name"]], ps, name=str(path), meta=meta,
                             progress=progress, **options)
    files = image_files(path)
    if not files:
        raise FileNotFoundError(f"{str(path)!r} has no images ({', '.join(imagestats.IMAGE_SUFFIXES)}) and is not "
                                f"a dataset or run directory")
    return measure_files(files, 1.0 if pixel_size is None else pixel_size, name=str(path), progress=progress, **options)


def normalized_areas(s: MeasuredSet) -> np.ndarray:
    """Pooled cell areas, each divided by the mean cell area of its image."""
    parts = [a / a.mean() for a in s.cell_areas if len(a)]
    return np.concatenate(parts) if parts else np.zeros(0)


def pooled_angles(s: MeasuredSet) -> np.ndarray:
    parts = [a for a in s.angles if len(a)]
    return np.concatenate(parts) if parts else np.zeros(0)


def _row(name, kind, a, b, distance, p=math.nan) -> dict:
    def d(x, f):
        return float(f(x)) if len(x) else math.nan
    return dict(statistic=name, distance=float(distance), kind=kind, p_value=float(p), n_a=len(a), n_b=len(b),
                mean_a=d(a, np.mean), mean_b=d(b, np.mean), std_a=d(a, np.std), std_b=d(b, np.std),
                median_a=d(a, np.median), median_b=d(b, np.median))


def compare(a, b, pixel_size: float | None = None, **options):
    """Distances between two sets of patterns (module docstring), one row per statistic (:data:`COLUMNS`).

    a, b: sources or :class:`MeasuredSet` (measured with ``pixel_size`` and ``options`` if not).
    Returns a pandas DataFrame; a distance is NaN where a set has no value of that statistic.
    """
    import pandas as pd
    from scipy.stats import ks_2samp, wasserstein_distance
    A = measure_set(a, pixel_size, **options)
    B = measure_set(b, pixel_size, **options)

    def w1(x, y):
        return wasserstein_distance(x, y) if len(x) and len(y) else math.nan
    rows = []
    x, y = normalized_areas(A), normalized_areas(B)
    rows.append(_row("cell_area_normalized", "W1", x, y, w1(x, y)))
    x, y = pooled_angles(A), pooled_angles(B)
    ks = ks_2samp(x, y) if len(x) and len(y) else None
    rows.append(_row("junction_angle", "KS", x, y, ks.statistic if ks else math.nan, ks.pvalue if ks else math.nan))
    for name in imagestats.SCALARS:
        x = A.table[name].dropna().to_numpy(float)
        y = B.table[name].dropna().to_numpy(float)
        if name in MEAN_DIFF:
            dist = abs(x.mean() - y.mean()) if len(x) and len(y) else math.nan
            rows.append(_row(name, "|mean diff|", x, y, dist))
        else:
            rows.append(_row(name, "W1", x, y, w1(x, y)))
    return pd.DataFrame(rows, columns=list(COLUMNS))


HIST = ("cell_area_normalized", "junction_angle", "n_cells", "area_mean", "area_cv", "crack_length",
        "crack_area_fraction", "junction_degree", "T_fraction", "domokos_n", "euler_number")


def figure(sets: list[MeasuredSet]):
    """Histograms of each statistic, the sets overlaid, and each image on the Domokos (n, v) plane
    (``domokos_n`` is Domokos et al.'s n*, the corners per cell; ``domokos_v`` their v*)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(14, 9.5), dpi=90)
    FigureCanvasAgg(fig)
    colours = ("tab:blue", "tab:orange", "tab:green", "tab:red")

    def values(s, name):
        if name == "cell_area_normalized":
            return normalized_areas(s)
        if name == "junction_angle":
            return pooled_angles(s)
        return s.table[name].dropna().to_numpy(float)
    for i, name in enumerate(HIST):
        ax = fig.add_subplot(3, 4, i + 1)
        data = [values(s, name) for s in sets]
        allv = np.concatenate([d for d in data if len(d)]) if any(len(d) for d in data) else np.zeros(0)
        if len(allv):
            lo, hi = float(allv.min()), float(allv.max())
            bins = np.linspace(lo, hi if hi > lo else lo + 1, 25)
            for s, d, c in zip(sets, data, colours):
                if len(d):
                    ax.hist(d, bins=bins, density=True, histtype="step", lw=1.5, color=c, label=s.name)
        ax.set_title(name, fontsize=9)
        ax.tick_params(labelsize=7)
    ax = fig.add_subplot(3, 4, 12)
    for s, c in zip(sets, colours):
        ax.scatter(s.table["domokos_n"], s.table["domokos_v"], s=12, alpha=0.7, color=c, label=s.name)
    ax.plot([4, 6], [3, 3], "k+", ms=10)                   # T-dominated (4, 3), Y-dominated (6, 3)
    ax.set_xlabel("n (corners per cell)", fontsize=8)
    ax.set_ylabel("v (junction degree)", fontsize=8)
    ax.set_title("Domokos plane, interior cells and junctions", fontsize=9)
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=6)
    fig.tight_layout()
    return fig


def write_table(table, path: Path) -> None:
    """A DataFrame as CSV, atomically."""
    with atomic.replace(path, "w", newline="") as f:
        table.to_csv(f, index=False)


def write_figure(sets: list[MeasuredSet], path: Path) -> None:
    with atomic.replace(path, "wb") as f:
        figure(sets).savefig(f, format="png")


def flat_table(s: MeasuredSet):
    """The set's table with cell_areas and junction_angles as space-separated lists (for CSV)."""
    t = s.table.copy()
    t["cell_areas"] = [" ".join(f"{x:.6g}" for x in v) for v in s.cell_areas]
    t["junction_angles"] = [" ".join(f"{x:.4g}" for x in v) for v in s.angles]
    return t


def write_measure(s: MeasuredSet, out) -> dict:
    """``torchcrack measure``'s files in ``out``: measure.csv (one row per image; cell_areas and
    junction_angles as space-separated lists) and measure.png. Returns their paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t = flat_table(s)
    write_table(t, out / "measure.csv")
    files = dict(csv=out / "measure.csv")
    if len(t):
        write_figure([s], out / "measure.png")
        files["png"] = out / "measure.png"
    return files


def write_compare(table, a: MeasuredSet, b: MeasuredSet, out) -> dict:
    """``torchcrack compare``'s files in ``out``: compare.csv (the distances), a.csv and b.csv (each
    set's per-image statistics, as measure.csv) and compare.png. Returns their paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for s, stem in ((a, "a"), (b, "b")):
        write_table(flat_table(s), out / f"{stem}.csv")
    write_figure([a, b], out / "compare.png")
    write_table(table, out / "compare.csv")          # last: the table says the comparison is whole
    return dict(csv=out / "compare.csv", png=out / "compare.png", a=out / "a.csv", b=out / "b.csv")
