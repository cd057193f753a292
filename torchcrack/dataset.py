"""The dataset of a run: ``RUN/dataset/`` in the Hugging Face ``imagefolder`` layout.

Layout (every file written atomically; ``metadata`` last, so a row never points at a
missing file):
  masks/{sample:06d}.png     crack mask, R x R uint8 (cracks 255 on 0), see torchcrack.raster
  fields/{sample:06d}.npy    float32 (F, R, R), the ``[dataset] fields`` in the order of the
                             row's ``fields`` column (only when fields are asked for); one file
                             per sample, so a loader reads one sample without the rest
  metadata.parquet           one row per snapshot (``metadata.jsonl`` where pyarrow is absent):
                             :data:`COLUMNS` and the statistics of torchcrack.statistics.snapshot
  series.parquet             the time series of every layer, long format (series.csv's columns)
  overview.png               the final masks in a grid ordered by the swept parameters
  config.toml                the resolved config that regenerates the dataset
  README.md                  dataset card, with the YAML header the Hub reads
  .rows/{sample:06d}.json    each row as its snapshot arrives (kept: hidden from loaders)

``sample = member * S + k`` for the k-th of the S snapshots of a member: a running id that
does not depend on chunks, workers or order. While the run goes, the rows are in ``.rows``
and ``manifest.json`` says ``dataset: incomplete``; :func:`finalize` writes the tables, the
overview and the card, with status ``complete`` only when every layer completed.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from . import atomic, raster, rules, statistics
from .lattice import Lattice

# field name -> (where it lives, how it is read from a snapshot)
FIELDS = {
    "e1": ("triangle", "elastic energy density e1 of each triangle (breaking value 1/2)"),
    "slipping": ("site", "1 where the bottom element slips, interpolated linearly (0..1)"),
    "slip": ("site", "|w|, the distance the bottom element has slipped"),
}
# the [dataset] keys' rules, by argument name in Writer and by TOML key in config.validate
RULES = (rules.RESOLUTION,
         rules.Rule("fields", lambda v, _: v in FIELDS, f"names from {tuple(FIELDS)}", each=True),
         rules.UNIQUE_FIELDS, rules.MIN_TRIANGLES)
COLUMNS = ("file_name", "sample", "member", "snapshot", "C", "mu", "tau", "Cs", "seed", "lattice", "n", "L",
           "jitter", "site_area", "hull_quality", "resolution", "fields", "fields_file", "status",
           "first_break_C")


def wanted(cfg) -> bool:
    """A run writes dataset/ when ``[dataset] write`` and there are snapshots (the samples)."""
    return bool(cfg.dataset.write and cfg.run.snapshots)


def sample_id(member: int, k: int, n_snapshots: int) -> int:
    return member * n_snapshots + k


def field_images(pm: raster.PixelMap, names, data: dict) -> np.ndarray:
    """(F, R, R) float32 images of the named fields of one snapshot."""
    out = []
    for name in names:
        if name == "e1":
            out.append(raster.triangle_field(pm, data["e1"]))
        elif name == "slipping":
            out.append(raster.site_field(pm, np.asarray(data["slipping"], np.float64)))
        elif name == "slip":
            out.append(raster.site_field(pm, np.linalg.norm(np.asarray(data["w"]), axis=-1)))
        else:
            raise ValueError(f"unknown field {name!r}; known: {tuple(FIELDS)}")
    return np.stack(out).astype(np.float32)


def write_png(path: Path, image: np.ndarray) -> None:
    """An (R, R) uint8 image as an 8-bit greyscale PNG, atomically."""
    from PIL import Image
    with atomic.replace(path, "wb") as f:
        Image.fromarray(image, mode="L").save(f, format="PNG")


class Writer:
    """Writes the samples of one lattice group as its snapshots arrive (used by rundir.RunRecorder)."""

    def __init__(self, root: Path, lattice: Lattice, resolution: int, fields=(), min_triangles: int = 5,
                 n_snapshots: int = 1):
        rules.check_all(RULES, SimpleNamespace(resolution=resolution, fields=tuple(fields), min_triangles=min_triangles))
        self.root, self.lattice, self.fields = Path(root), lattice, tuple(fields)
        self.min_triangles, self.n_snapshots = min_triangles, max(1, n_snapshots)
        self.pm = raster.lattice_map(lattice, resolution)
        for d in ("masks", ".rows") + (("fields",) if self.fields else ()):
            (self.root / d).mkdir(parents=True, exist_ok=True)

    def add(self, member: dict, k: int, data: dict) -> dict:
        """Write sample k of ``member`` (a dict member, mu, tau, Cs, seed) from snapshot ``data``; return its row."""
        sid = sample_id(member["member"], k, self.n_snapshots)
        name = f"masks/{sid:06d}.png"
        write_png(self.root / name, raster.mask(self.pm, data["broken"]))
        ffile = ""
        if self.fields:
            ffile = f"fields/{sid:06d}.npy"
            with atomic.replace(self.root / ffile, "wb") as f:
                np.save(f, field_images(self.pm, self.fields, data))
        p = self.lattice.params
        row = dict(file_name=name, sample=sid, member=int(member["member"]), snapshot=int(k), C=float(data["C"]),
                   mu=float(member["mu"]), tau=float(member["tau"]), Cs=float(member["Cs"]), seed=int(member["seed"]),
                   lattice=p["kind"], n=int(p["n"]), L=float(p["L"]), jitter=float(p["jitter"]),
                   site_area=p["site_area"], hull_quality=float(p["hull_quality"]), resolution=self.pm.resolution,
                   fields=",".join(self.fields), fields_file=ffile)
        row.update(statistics.snapshot(self.lattice, data["broken"], data.get("slipping"),
                                       min_triangles=self.min_triangles))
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
        if (root / r["file_name"]).exists() and (not r["fields_file"] or (root / r["fields_file"]).exists()):
            rows.append(r)
    return sorted(rows, key=lambda r: r["sample"])


def finalize(out: Path, cfg, members: list[dict], results: dict, complete: bool, config_text: str = "",
             command: str = "") -> dict:
    """Write metadata, series, overview and card of ``out/dataset``; return the manifest entry.

    ``results`` maps member -> dict(status, first_break_C) for the members that ran;
    ``complete``: every layer completed (the dataset's status is ``complete`` only then).
    """
    import pandas as pd
    root = Path(out) / "dataset"
    root.mkdir(parents=True, exist_ok=True)
    rows = read_rows(root)
    for r in rows:
        res = results.get(r["member"], {})
        r["status"] = res.get("status", "not finished")
        r["first_break_C"] = float(res.get("first_break_C", math.nan))
    stat_cols = [c for c in rows[0] if c not in COLUMNS] if rows else []
    meta = pd.DataFrame(rows, columns=list(COLUMNS) + stat_cols)
    series = _series(Path(out))
    arrow = have_pyarrow()
    if arrow:
        with atomic.replace(root / "series.parquet", "wb") as f:
            series.to_parquet(f, index=False)
    else:
        with atomic.replace(root / "series.csv", "w") as f:
            series.to_csv(f, index=False)
    if config_text:
        with atomic.replace(root / "config.toml") as f:
            f.write(config_text)
    status = "complete" if complete and len(rows) == len(members) * max(1, len(cfg.run.snapshots)) else "incomplete"
    if len(meta):
        from .overview import overview_png
        with atomic.replace(root / "overview.png", "wb") as f:
            overview_png(root, meta, f)
    with atomic.replace(root / "README.md") as f:
        f.write(card(root, cfg, meta, status, arrow, command))
    # the table last: what it lists is on disk
    if arrow:
        with atomic.replace(root / "metadata.parquet", "wb") as f:
            meta.to_parquet(f, index=False)
    else:
        with atomic.replace(root / "metadata.jsonl", "w") as f:
            meta.to_json(f, orient="records", lines=True)
    return dict(status=status, samples=len(meta), path="dataset",
                metadata="metadata.parquet" if arrow else "metadata.jsonl")


def _series(out: Path):
    """series.csv (or, after an interruption, its parts) as one DataFrame sorted by (member, step)."""
    import pandas as pd
    from .recorder import SERIES_COLUMNS
    from . import tables
    frames = [pd.read_csv(out / "series.csv")] if (out / "series.csv").exists() else []
    for p in sorted(out.glob("series.part*.csv")):      # an interrupted run's chunk parts: no header,
        rows = tables.read_rows(p, len(SERIES_COLUMNS))  # perhaps a torn last row
        if rows:
            frames.append(pd.DataFrame(rows, columns=list(SERIES_COLUMNS)).apply(pd.to_numeric))
    if not frames:
        return pd.DataFrame({c: pd.Series(dtype="float64") for c in SERIES_COLUMNS})
    return pd.concat(frames, ignore_index=True).sort_values(["member", "step"], kind="stable").reset_index(drop=True)


_DTYPE = {"int64": "int64", "float64": "float64", "object": "string", "bool": "bool"}


def _features(meta) -> list[dict]:
    feats = [dict(name="image", dtype="image")]
    for c in meta.columns:
        if c == "file_name":
            continue
        if c == "cell_areas":
            feats.append(dict(name=c, sequence="float64"))
        else:
            feats.append(dict(name=c, dtype=_DTYPE.get(str(meta[c].dtype), "string")))
    return feats


def _size_category(n: int) -> str:
    for limit, name in ((1_000, "n<1K"), (10_000, "1K<n<10K"), (100_000, "10K<n<100K")):
        if n < limit:
            return name
    return "100K<n<1M"


def card(root: Path, cfg, meta, status: str, arrow: bool, command: str = "") -> str:
    """The dataset card: YAML header (license, size, features, splits) and a body."""
    lines = ["---", "license: mit", f"pretty_name: torchcrack {cfg.run.name}",
             "task_categories:", "- image-segmentation", "tags:", "- physics", "- simulation", "- crack-patterns",
             "- desiccation", "size_categories:", f"- {_size_category(len(meta))}", "dataset_info:", "  features:"]
    for f in _features(meta):
        lines.append(f"  - name: {f['name']}")
        lines.append(f"    {'sequence' if 'sequence' in f else 'dtype'}: {f.get('sequence', f.get('dtype'))}")
    nbytes = int(sum((root / f).stat().st_size for f in meta["file_name"])) if len(meta) else 0
    lines += ["  splits:", "  - name: train", f"    num_bytes: {nbytes}", f"    num_examples: {len(meta)}",
              f"  download_size: {nbytes}", f"  dataset_size: {nbytes}", "---", ""]
    swept = ", ".join(k for k in ("mu", "tau", "Cs", "seed") if k in meta and meta[k].nunique() > 1) or "none"
    R = cfg.dataset.resolution
    body = f"""# torchcrack {cfg.run.name}: simulated desiccation crack patterns

Status: **{status}** ({len(meta)} samples{'' if status == 'complete' else '; the run did not finish'}).

Each sample is one snapshot of one simulated layer: a {R}x{R} crack mask (`masks/*.png`,
cracks white on black, pixel centres sampling the broken triangles of the layer's square
[0, L]^2){', the fields ' + ', '.join(cfg.dataset.fields) + ' as float32 arrays (`fields/*.npy`)' if cfg.dataset.fields else ''},
and a metadata row (`metadata.{'parquet' if arrow else 'jsonl'}`): the layer's parameters, the snapshot's
shrinking rate C, the layer's status and first-break C, and the pattern statistics of
`torchcrack.statistics.snapshot` (cells, areas, crack length, slip, junctions, Domokos n, v).
`series.{'parquet' if arrow else 'csv'}` holds every layer's time series; `overview.png` the final masks,
ordered by the swept parameters ({swept}).

## Load

```python
import datasets, pandas, torch, torchcrack.data
ds = datasets.load_dataset("imagefolder", data_dir="PATH/dataset")        # image + every metadata column
df = pandas.read_parquet("PATH/dataset/metadata.parquet")                 # the metadata table
dl = torch.utils.data.DataLoader(torchcrack.data.CrackDataset("PATH/dataset"), batch_size=8, num_workers=2)
```

## Model and units

Kitsunezaki's desiccation-crack model (Phys. Rev. E 60, 6449, 1999), simulated by torchcrack:
an elastic layer on a random triangular lattice of n sites per unit side (spacing L/n), tied to
the bottom by springs that slip at the friction threshold Cs; the displacement relaxes with the
Kelvin time tau; mu is the shear / bulk modulus ratio; a triangle whose energy density reaches
1/2 breaks. Scaled units of the paper: lengths in sqrt(kappa/k2) H, the shrinking rate C equals
time. Areas and lengths in the metadata are in these units.

## Regenerate

```
torchcrack run config.toml
```
with `config.toml` of this directory (the resolved config of the run{': ' + command if command else ''}).
"""
    return "\n".join(lines) + body
