"""The dataset of a run: ``RUN/dataset/`` in the Hugging Face ``imagefolder`` layout, split by layer.

Layout (every file written atomically; the tables last, so a row never points at a missing
file). SPLIT is the layer's split (torchcrack.data.splits: train, validation, test, holdout):
  SPLIT/masks/{sample:06d}.png     crack mask, R x R uint8, 255 on crack pixels, 0 elsewhere (torchcrack.data.raster)
  SPLIT/cells/{sample:06d}.png     cell instance labels, R x R uint16: k >= 1 on the pixels of the
                                   cell that torchcrack.statistics.cells counts as cell k - 1 (cells by
                                   descending area), 0 on crack, fragment and outside pixels
  SPLIT/skeleton/{sample:06d}.png  one-pixel crack centre lines, R x R uint8 255 / 0
                                   (skimage.morphology.skeletonize of the mask; only with scikit-image)
  SPLIT/fields/{sample:06d}.npy    float32 (F, R, R), the ``[dataset] fields`` in the order of the row's
                                   ``fields`` column, 0 on crack pixels and outside (the mask is the
                                   validity channel): finite and bounded everywhere
  SPLIT/metadata.parquet           the rows of the split, file names relative to SPLIT/ (what
                                   ``load_dataset("imagefolder", data_dir=...)`` reads per split)
  metadata.parquet                 every row (``metadata.jsonl`` where pyarrow is absent), file names
                                   relative to dataset/, with its ``split``: :data:`COLUMNS` and the
                                   statistics of torchcrack.statistics.snapshot
  stats.json                       normalization statistics per split (torchcrack.data.datastats)
  series.parquet                   the time series of every layer, long format (series.csv's columns),
                                   once the run has completed
  overview.png                     the final masks in a grid ordered by the swept parameters
  config.toml                      the resolved config that regenerates the dataset
  README.md                        dataset card, with the YAML header the Hub reads (torchcrack.data.card)
  .rows/{sample:06d}.json          each row as its snapshot arrives (kept: hidden from loaders)

``sample = member * S + k`` for the k-th of the S snapshots of a member: a running id that
does not depend on chunks, workers or order. While the run goes, the rows are in ``.rows``
and ``manifest.json`` says ``dataset: incomplete``; :func:`finalize` writes the tables, the
statistics, the overview and the card, with status ``complete`` only when every layer completed.
"""
from __future__ import annotations

import json
import math
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from ..base import atomic, paths, rules
from . import raster, splits as splits_mod, statistics
from ..model.lattice import Lattice

# field name -> (where it lives, how it is read from a snapshot)
FIELDS = {
    "e1": ("triangle", "elastic energy density e1 of each triangle (breaking value 1/2)"),
    "slipping": ("site", "1 where the bottom element slips, interpolated linearly (0..1)"),
    "slip": ("site", "|w|, the distance the bottom element has slipped"),
}
# field name -> its image of one snapshot, from the triangles' or the sites' values
_FIELD_IMAGE = {
    "e1": lambda pm, data: raster.triangle_field(pm, data["e1"]),
    "slipping": lambda pm, data: raster.site_field(pm, np.asarray(data["slipping"], np.float64)),
    "slip": lambda pm, data: raster.site_field(pm, np.linalg.norm(np.asarray(data["w"]), axis=-1)),
}
# the [dataset] keys' rules, by argument name in Writer and by TOML key in config.validate
RULES = (rules.RESOLUTION,
         rules.Rule("fields", lambda v, _: v in FIELDS, f"names from {tuple(FIELDS)}", each=True),
         rules.UNIQUE_FIELDS, rules.MIN_TRIANGLES)
COLUMNS = ("file_name", "cells_file_name", "skeleton_file_name", "split", "sample", "member", "snapshot", "C",
           "mu", "tau", "Cs", "seed", "lattice", "n", "L", "jitter", "site_area", "hull_quality", "resolution",
           "fields", "fields_file", "cracked", "status", "first_break_C")
PATH_COLUMNS = ("file_name", "cells_file_name", "skeleton_file_name", "fields_file")   # relative to the table's folder
CHANNELS = ("mask",)         # the image channels before the fields (CrackDataset's order)


def wanted(cfg) -> bool:
    """A run writes dataset/ when ``[dataset] write`` and there are snapshots (the samples)."""
    return bool(cfg.dataset.write and cfg.run.snapshots)


def sample_id(member: int, k: int, n_snapshots: int) -> int:
    return member * n_snapshots + k


def have_skimage() -> bool:
    try:
        import skimage.morphology  # noqa: F401
        return True
    except ImportError:
        return False


def skeleton(mask: np.ndarray) -> np.ndarray:
    """(R, R) uint8 one-pixel centre lines (255) of a crack mask (R, R) (nonzero = crack):
    ``skimage.morphology.skeletonize`` (Zhang's method)."""
    from skimage.morphology import skeletonize
    return (skeletonize(np.asarray(mask) > 0) * np.uint8(255)).astype(np.uint8)


def cell_labels(pm: raster.PixelMap, labels: np.ndarray) -> np.ndarray:
    """(R, R) uint16 instance image of :attr:`torchcrack.statistics.CellStats.labels` (M,): cell k
    (0-based) -> k + 1, crack / fragment triangles (label -1) and outside pixels -> 0."""
    lab = np.asarray(labels, np.int64)
    if lab.max(initial=-1) + 1 > np.iinfo(np.uint16).max:
        raise ValueError(f"{lab.max() + 1} cells do not fit a uint16 label image")
    lut = np.r_[np.where(lab >= 0, lab + 1, 0), 0]             # index -1 (outside) -> the appended 0
    return lut[pm.triangle].astype(np.uint16)


def field_images(pm: raster.PixelMap, names, data: dict, mask: np.ndarray | None = None) -> np.ndarray:
    """(F, R, R) float32 images of the named fields of one snapshot, 0 on crack pixels (``mask``
    (R, R) nonzero; None: the broken triangles') and outside: every pixel finite (a non-finite
    value, which only a failed layer can leave, is written 0), e1 in [0, 1/2), slipping in [0, 1],
    slip >= 0."""
    unknown = [n for n in names if n not in _FIELD_IMAGE]
    if unknown:
        raise ValueError(f"unknown field {unknown[0]!r}; known: {tuple(FIELDS)}")
    img = np.stack([_FIELD_IMAGE[name](pm, data) for name in names]).astype(np.float32)
    if len(img):
        img[:, (raster.mask(pm, data["broken"]) if mask is None else np.asarray(mask)) > 0] = 0.0
    return np.nan_to_num(img, nan=0.0, posinf=0.0, neginf=0.0)


def write_png(path: Path, image: np.ndarray) -> None:
    """An (R, R) uint8 (8-bit greyscale) or uint16 (16-bit greyscale) image as a PNG, atomically."""
    from PIL import Image
    with atomic.replace(path, "wb") as f:
        Image.fromarray(image).save(f, format="PNG")


def moments(image: np.ndarray) -> list[float]:
    """[sum, sum of squares, min, max] of an image (float64 sums): a row's share of stats.json."""
    x = np.asarray(image, np.float64)
    return [float(x.sum()), float((x * x).sum()), float(x.min()), float(x.max())]


class Writer:
    """Writes the samples of one lattice group as its snapshots arrive (used by runfiles.Snapshots).

    ``split_of(member) -> str``: the member's split (:func:`torchcrack.data.splits.assign`); None puts
    every sample in ``train``. ``skeletons``: write the centre-line masks (None: when scikit-image
    is installed)."""

    def __init__(self, root: Path, lattice: Lattice, resolution: int, fields=(), min_triangles: int = 5,
                 n_snapshots: int = 1, split_of=None, skeletons: bool | None = None):
        rules.check_all(RULES, SimpleNamespace(resolution=resolution, fields=tuple(fields), min_triangles=min_triangles))
        self.root, self.lattice, self.fields = Path(root), lattice, tuple(fields)
        self.min_triangles, self.n_snapshots = min_triangles, max(1, n_snapshots)
        self.split_of = split_of or (lambda m: "train")
        self.skeletons = have_skimage() if skeletons is None else skeletons
        self.pm = raster.lattice_map(lattice, resolution)
        (self.root / ".rows").mkdir(parents=True, exist_ok=True)

    def add(self, member: dict, k: int, data: dict) -> dict:
        """Write sample k of ``member`` (a dict member, mu, tau, Cs, seed) from snapshot ``data``; return its row."""
        sid = sample_id(member["member"], k, self.n_snapshots)
        split = self.split_of(member)
        if split not in splits_mod.ALL:
            raise ValueError(f"split {split!r} of member {member['member']} is not one of {splits_mod.ALL}")
        broken = np.asarray(data["broken"], bool)
        names = {d: f"{split}/{d}/{sid:06d}.{'npy' if d == 'fields' else 'png'}"
                 for d in ("masks", "cells", "skeleton", "fields")}
        for d in ("masks", "cells") + (("skeleton",) if self.skeletons else ()) + (("fields",) if self.fields else ()):
            (self.root / split / d).mkdir(parents=True, exist_ok=True)
        # the mask keeps the lattice's separations (raster, "Topology"): its intact regions are the cells
        mask = raster.mask(self.pm, broken, statistics.components(self.lattice, broken))
        write_png(self.root / names["masks"], mask)
        cs = statistics.cells(self.lattice, broken, self.min_triangles)
        write_png(self.root / names["cells"], np.where(mask > 0, 0, cell_labels(self.pm, cs.labels)).astype(np.uint16))
        if self.skeletons:
            write_png(self.root / names["skeleton"], skeleton(mask))
        mom = {"mask": moments(mask > 0)}
        if self.fields:
            img = field_images(self.pm, self.fields, data, mask)
            with atomic.replace(self.root / names["fields"], "wb") as f:
                np.save(f, img)
            mom.update({name: moments(img[i]) for i, name in enumerate(self.fields)})
        p = self.lattice.params
        row = dict(file_name=names["masks"], cells_file_name=names["cells"],
                   skeleton_file_name=names["skeleton"] if self.skeletons else "", split=split,
                   sample=sid, member=int(member["member"]), snapshot=int(k), C=float(data["C"]),
                   mu=float(member["mu"]), tau=float(member["tau"]), Cs=float(member["Cs"]), seed=int(member["seed"]),
                   lattice=p["kind"], n=int(p["n"]), L=float(p["L"]), jitter=float(p["jitter"]),
                   site_area=p["site_area"], hull_quality=float(p["hull_quality"]), resolution=self.pm.resolution,
                   fields=",".join(self.fields), fields_file=names["fields"] if self.fields else "",
                   cracked=bool(broken.any()))
        row.update(statistics.snapshot(self.lattice, broken, data.get("slipping"), min_triangles=self.min_triangles))
        row["_moments"] = mom                # stats.json's sums (torchcrack.data.datastats); not a column
        with atomic.replace(self.root / ".rows" / f"{sid:06d}.json") as f:
            json.dump(row, f, allow_nan=True)
        return row


def have_pyarrow() -> bool:
    try:
        import pyarrow  # noqa: F401
        return True
    except ImportError:
        return False


def read_rows(root: Path) -> list[dict]:
    """The rows in ``.rows`` whose files exist, sorted by sample."""
    rows = []
    for p in sorted((root / ".rows").glob("*.json")):
        r = json.loads(p.read_text())
        if all(not r.get(c) or (root / r[c]).exists() for c in PATH_COLUMNS) and "split" in r:
            rows.append(r)
    return sorted(rows, key=lambda r: r["sample"])


def finalize(out: Path, cfg, members: list[dict], results: dict, complete: bool, config_text: str = "",
             provenance: dict | None = None) -> dict:
    """Write the tables, stats.json, series, overview and card of ``out/dataset``; return the manifest entry.

    ``results`` maps member -> dict(status, first_break_C) for the members that ran;
    ``complete``: every layer completed (the dataset's status is ``complete`` only then);
    ``provenance``: the run's manifest (versions, solver, wall_seconds, hardware) for the card.
    """
    import pandas as pd
    from . import card as card_mod, datastats
    root = paths.dataset(Path(out))
    root.mkdir(parents=True, exist_ok=True)
    rows = read_rows(root)
    moments_ = [r.pop("_moments", {}) for r in rows]
    for r in rows:
        res = results.get(r["member"], {})
        r["status"] = res.get("status", "not finished")
        r["first_break_C"] = float(res.get("first_break_C", math.nan))
    stat_cols = [c for c in rows[0] if c not in COLUMNS] if rows else []
    meta = pd.DataFrame(rows, columns=list(COLUMNS) + stat_cols)
    if len(meta) == 0 or not meta["skeleton_file_name"].astype(bool).all():
        meta = meta.drop(columns=["skeleton_file_name"])        # no scikit-image (somewhere): no skeletons
    arrow = have_pyarrow()
    write_series(Path(out), root, arrow)
    if config_text:
        with atomic.replace(paths.config(root)) as f:
            f.write(config_text)
    status = "complete" if complete and len(rows) == len(members) * max(1, len(cfg.run.snapshots)) else "incomplete"
    if len(meta):
        from .overview import overview_png
        with atomic.replace(root / "overview.png", "wb") as f:
            overview_png(root, meta, f)
    # the tables after the files they list: each split's (what `datasets` reads), then the whole
    write_tables(root, meta, arrow)
    stats = datastats.compute(meta, moments_, CHANNELS + tuple(cfg.dataset.fields), cfg.dataset.resolution ** 2,
                              bool(cfg.dataset.holdout))
    with atomic.replace(root / "stats.json") as f:
        json.dump(stats, f, indent=1)
    # the data's size: every file but the card and the config copy (whose executor keys may differ
    # between two runs of the same samples)
    files = [p for p in root.rglob("*") if p.is_file() and p.name not in ("README.md", paths.CONFIG)
             and not p.name.endswith(".tmp")]
    stat = [p.stat() for p in files]
    size = (len(files), sum(st.st_size for st in stat), sum(getattr(st, "st_blocks", 0) * 512 for st in stat))
    with atomic.replace(root / "README.md") as f:       # last: it measures the others
        f.write(card_mod.card(root, cfg, meta, stats, status, arrow, provenance, size))
    last = meta.sort_values("snapshot").groupby("member").tail(1) if len(meta) else meta
    missing = meta[[c for c in statistics.SCALARS if c in meta]].isna().any(axis=1) if len(meta) else meta
    return dict(status=status, samples=len(meta), path="dataset",
                metadata="metadata.parquet" if arrow else "metadata.jsonl",
                splits={s: int((meta["split"] == s).sum()) for s in splits_mod.ALL if (meta["split"] == s).any()},
                uncracked_layers=int((~last["cracked"].astype(bool)).sum()) if len(meta) else 0,
                rows_missing_stats=int(missing.sum()) if len(meta) else 0)


def write_tables(root: Path, meta, arrow: bool) -> None:
    """``SPLIT/metadata.parquet`` per split (file names relative to SPLIT/, one schema for all),
    then ``metadata.parquet`` (file names relative to ``root``); jsonl without pyarrow."""
    paths = [c for c in PATH_COLUMNS if c in meta]
    name = "metadata.parquet" if arrow else "metadata.jsonl"
    schema = None
    if arrow:
        import pyarrow as pa
        schema = pa.Table.from_pandas(meta, preserve_index=False).schema
    for split in splits_mod.ALL:
        sub = meta[meta["split"] == split].copy()
        folder = root / split
        if not len(sub):
            for old in ("metadata.parquet", "metadata.jsonl"):
                (folder / old).unlink(missing_ok=True)
            continue
        for c in paths:
            sub[c] = [v[len(split) + 1:] if v.startswith(split + "/") else v for v in sub[c]]
        _write_table(folder / name, sub, schema)
    _write_table(root / name, meta, schema)


def _write_table(path: Path, df, schema) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if schema is not None:
        import pyarrow as pa
        import pyarrow.parquet as pq
        with atomic.replace(path, "wb") as f:
            pq.write_table(pa.Table.from_pandas(df, schema=schema, preserve_index=False), f)
    else:
        with atomic.replace(path, "w") as f:
            df.to_json(f, orient="records", lines=True)


SERIES_INTEGERS = ("member", "step", "n_broken", "n_slip", "cg_iters", "rejected")


def write_series(out: Path, root: Path, arrow: bool) -> None:
    """The run's series.csv as ``root/series.parquet`` (or a CSV copy without pyarrow), streamed in
    blocks so that memory stays flat in the rows. Only a run that has ended has series.csv; an
    interrupted one's rows are in its parts until it completes, and its dataset has no series yet."""
    src = paths.series(out)
    if not src.exists():
        return
    if not arrow:
        with open(src, "rb") as i, atomic.replace(paths.series(root), "wb") as o:
            shutil.copyfileobj(i, o)
        return
    import pyarrow as pa
    import pyarrow.csv as pcsv
    import pyarrow.parquet as pq
    from ..loop.recorder import SERIES_COLUMNS
    types = {c: pa.int64() if c in SERIES_INTEGERS else pa.float64() for c in SERIES_COLUMNS}
    reader = pcsv.open_csv(src, convert_options=pcsv.ConvertOptions(column_types=types))
    with atomic.replace(root / "series.parquet", "wb") as f, pq.ParquetWriter(f, reader.schema) as w:
        for batch in reader:
            w.write_batch(batch)
