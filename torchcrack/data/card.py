"""The dataset card ``dataset/README.md``, modelled on The Well's per-dataset cards.

:func:`card` writes a YAML header that the Hugging Face Hub reads (license, task categories,
size category, ``configs`` with one data-files pattern per split, ``dataset_info`` with the
features and split sizes) and a body: what the data is, the model, every parameter with its
range and the design, every channel with units and range, every metadata column
(:data:`COLUMN_DOCS`), the splits and their leakage rule, empty and partial samples, how to
load and evaluate, how it was made, size on disk, license and citation.

The card holds no path of the machine that made it, and apart from the lines between
``<!-- provenance -->`` and ``<!-- /provenance -->`` (time to generate, hardware) two runs of
one config give the same card.
"""
from __future__ import annotations

import math
from pathlib import Path

from ..base.version import __version__
from . import design, splits as splits_mod, statistics

LENGTH = "l"         # the paper's scaled length unit sqrt(kappa / k2) H (SPEC 1)
# column -> (meaning, units); a test checks that every metadata column is here
COLUMN_DOCS = {
    "file_name": ("crack mask PNG, relative to the table's folder (Hub / `datasets`: the `image` column)", "path"),
    "cells_file_name": ("cell instance labels, uint16 PNG (`datasets`: the `cells` column)", "path"),
    "skeleton_file_name": ("crack centre lines, 8-bit PNG (`datasets`: the `skeleton` column)", "path"),
    "split": ("the layer's split: train, validation, test or holdout", "-"),
    "sample": ("running id, member x snapshots + snapshot", "-"),
    "member": ("the layer's index in the design (all its snapshots share it)", "-"),
    "snapshot": ("index of the snapshot within the layer, 0 first", "-"),
    "C": ("shrinking rate at the snapshot; C equals the time", "1"),
    "mu": ("shear / bulk modulus ratio of the layer", "1"),
    "tau": ("Kelvin relaxation time of the displacement", "time (units of C)"),
    "Cs": ("friction threshold of the bottom springs (inf: sticky bottom)", "1"),
    "seed": ("lattice seed (layers with one seed share their lattice)", "-"),
    "lattice": ("lattice kind", "-"),
    "n": ("sites per side of the lattice (spacing a = L / n)", "-"),
    "L": ("side of the square layer", LENGTH),
    "jitter": ("random displacement of the sites, in spacings", "a"),
    "site_area": ("how the sites' areas are computed (voronoi / lumped)", "-"),
    "hull_quality": ("smallest triangle quality kept on the hull", "1"),
    "resolution": ("pixels per side of every image", "px"),
    "fields": ("names of the channels in fields_file, in order (empty: no fields)", "-"),
    "fields_file": ("float32 (F, R, R) .npy of the fields, relative to the table's folder", "path"),
    "cracked": ("the snapshot has at least one broken triangle", "bool"),
    "status": ("the layer's status at the end of the run (complete; or why not)", "-"),
    "first_break_C": ("C of the layer's first broken triangle (NaN: it never broke)", "1"),
    "n_cells": ("cells: components of >= min_triangles unbroken triangles joined across edges", "-"),
    "n_fragments": ("components below min_triangles (counted as crack)", "-"),
    "area_mean": ("mean cell area (NaN without a cell)", LENGTH + "^2"),
    "area_median": ("median cell area (NaN without a cell)", LENGTH + "^2"),
    "area_cv": ("std / mean of the cell areas (NaN without a cell)", "1"),
    "crack_length": ("length of the edges between broken and unbroken triangles (both faces)", LENGTH),
    "crack_area_fraction": ("broken area / layer area", "1"),
    "slipping_fraction": ("site area of the slipping sites / layer area", "1"),
    "sticky_area": ("site area of the sites that do not slip", LENGTH + "^2"),
    "n_junctions": ("junctions of the crack network", "-"),
    "n_T": ("T-like junctions (degree 3, largest angle >= 150 degrees)", "-"),
    "n_Y": ("Y-like junctions (degree 3, largest angle < 150 degrees)", "-"),
    "n_X": ("junctions of degree >= 4", "-"),
    "junction_degree": ("mean junction degree, edge junctions included (NaN without a junction)", "1"),
    "domokos_n": ("mean corners per cell, cells off the layer's edge (NaN without such a cell)", "1"),
    "domokos_n_star": ("mean junctions per cell boundary, same cells (NaN without such a cell)", "1"),
    "domokos_v": ("mean junction degree, junctions off the layer's edge (NaN without such a junction)", "1"),
    "cell_areas": ("every cell's area, descending", LENGTH + "^2"),
}
# why a statistic can be missing (NaN): the card's "Empty and partial samples"
WHY_MISSING = {
    "area_mean": "no cell (every unbroken component below min_triangles)",
    "area_median": "no cell", "area_cv": "no cell",
    "junction_degree": "no junction: an uncracked layer, or cracks that meet nothing",
    "domokos_n": "no cell off the layer's edge: few cracks, so every cell touches the edge",
    "domokos_n_star": "no cell off the layer's edge", "domokos_v": "no junction off the layer's edge",
    "slipping_fraction": "the snapshot has no slip record", "sticky_area": "the snapshot has no slip record",
    "first_break_C": "the layer never broke",
}
FIELD_DOCS = {
    "mask": ("masks/*.png, uint8 255 / 0 (CrackDataset: 1 / 0)", "1 on crack pixels (broken triangles)", "-"),
    "e1": ("fields/*.npy", "elastic energy density of the pixel's triangle; breaks at 1/2", "energy / area (scaled)"),
    "slipping": ("fields/*.npy", "1 where the bottom element slips, linear inside a triangle", "1"),
    "slip": ("fields/*.npy", "length of w, the distance the bottom element has slipped, linear inside a triangle", LENGTH),
}
BIBTEX_PAPER = """@article{kitsunezaki1999,
  author  = {Kitsunezaki, So},
  title   = {Fracture patterns induced by desiccation in a thin layer},
  journal = {Physical Review E},
  volume  = {60},
  number  = {6},
  pages   = {6449},
  year    = {1999},
  doi     = {10.1103/PhysRevE.60.6449}
}"""


def bibtex_software() -> str:
    return ("@software{torchcrack,\n  title   = {torchcrack: a batched PyTorch simulator of desiccation crack "
            f"patterns}},\n  version = {{{__version__}}},\n  note    = {{see CITATION.cff in the repository}}\n}}")


def size_category(n: int) -> str:
    for limit, name in ((1_000, "n<1K"), (10_000, "1K<n<10K"), (100_000, "10K<n<100K")):
        if n < limit:
            return name
    return "100K<n<1M"


_DTYPE = {"int64": "int64", "float64": "float64", "object": "string", "bool": "bool"}
IMAGE_COLUMNS = {"file_name": "image", "cells_file_name": "cells", "skeleton_file_name": "skeleton"}


def features(meta) -> list[dict]:
    """The features ``datasets`` builds from a split's metadata table (``*file_name`` -> images)."""
    feats = []
    for c in meta.columns:
        if c in IMAGE_COLUMNS:
            feats.append(dict(name=IMAGE_COLUMNS[c], dtype="image"))
        elif c == "cell_areas":
            feats.append(dict(name=c, sequence="float64"))
        else:
            feats.append(dict(name=c, dtype=_DTYPE.get(str(meta[c].dtype), "string")))
    return feats


def _g(v) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.4g}"


def _design_rows(cfg) -> list[str]:
    sw, rows = cfg.sweep, []
    for k in design.PARAMS:
        v = getattr(sw, k)
        if isinstance(v, design.Range):
            rows.append(f"| `{k}` | {v.min:g} .. {v.max:g} | random, uniform{' in log' if v.log else ''} |")
        elif len(v):
            rows.append(f"| `{k}` | {', '.join(f'{x:g}' for x in v)} | list (cartesian product) |")
        else:
            rows.append(f"| `{k}` | {getattr(cfg.model, k):g} | fixed ([model]) |")
    seeds = sw.seed or (cfg.lattice.seed,)
    rows.append(f"| lattice `seed` | {', '.join(str(s) for s in seeds)} | "
                f"{'dealt round robin' if sw.samples and sw.seed else 'list' if sw.seed else 'one lattice for all'} |")
    return rows


BASELINE_MARKS = ("<!-- baseline -->", "<!-- /baseline -->")


def with_baseline(text: str, scores_md: str) -> str:
    """The card ``text`` with ``scores_md`` between its baseline marks (what was there before replaced).
    A card written before cards had the section gets one, before "How it was made" (else at its end)."""
    begin, end = BASELINE_MARKS
    a, b = text.find(begin), text.find(end)
    if a < 0 or b < a:
        section = f"## Baseline scores\n\n{begin}\n{end}\n\n"
        at = text.find("## How it was made")
        text = text[:at] + section + text[at:] if at >= 0 else text.rstrip("\n") + "\n\n" + section
        a, b = text.find(begin), text.find(end)
    return text[:a + len(begin)] + "\n" + scores_md.strip() + "\n" + text[b:]


def card(root: Path, cfg, meta, stats: dict, status: str, arrow: bool, provenance: dict | None = None,
         size: tuple[int, int, int] = (0, 0, 0)) -> str:
    """The card's text. ``meta``: the full metadata DataFrame (file names relative to dataset/);
    ``stats``: stats.json's content; ``provenance``: the run's manifest (torchcrack version,
    solver, wall_seconds, hardware notes) or None; ``size``: (files, bytes, bytes allocated on the file
    system) of the dataset without the card."""
    prov = provenance or {}
    table = "metadata.parquet" if arrow else "metadata.jsonl"
    sp = stats["splits"]
    present = [s for s in splits_mod.ALL if s in sp and sp[s]["samples"]]
    cols = list(meta.columns)
    S = max(1, len(cfg.run.snapshots))
    layers = int(meta["member"].nunique()) if len(meta) else 0
    R = cfg.dataset.resolution
    head = ["---", "license: mit", f"pretty_name: torchcrack {cfg.run.name}", "task_categories:",
            "- image-segmentation", "- tabular-regression", "tags:", "- physics", "- simulation", "- crack-patterns",
            "- desiccation", "size_categories:", f"- {size_category(len(meta))}", "configs:", "- config_name: default",
            "  data_files:"]
    for s in present:
        head += [f"  - split: {s}", f"    path: {s}/**"]
    head += ["dataset_info:", "  features:"]
    for f in features(meta):
        head.append(f"  - name: {f['name']}")
        head.append(f"    {'sequence' if 'sequence' in f else 'dtype'}: {f.get('sequence', f.get('dtype'))}")
    head.append("  splits:")
    for s in present:
        nbytes = sum(p.stat().st_size for p in (Path(root) / s).rglob("*") if p.is_file())
        head += [f"  - name: {s}", f"    num_bytes: {nbytes}", f"    num_examples: {sp[s]['samples']}"]
    head += ["---", ""]

    uncracked = sum(sp[s]["uncracked_layers"] for s in sp)
    missing = {c: int(meta[c].isna().sum()) for c in cols if c in WHY_MISSING and meta[c].dtype.kind == "f"}
    rows_missing = int(meta[[c for c in statistics.SCALARS if c in meta]].isna().any(axis=1).sum()) if len(meta) else 0
    chans = stats["channels"]
    tr = sp["train"]["channels"]
    snaps = ", ".join(f"{c:g}" for c in sorted(cfg.run.snapshots))
    b = [f"# torchcrack {cfg.run.name}: simulated desiccation crack patterns", "",
         f"Status: **{status}** ({len(meta)} samples from {layers} layers"
         f"{'' if status == 'complete' else '; the run did not finish'}).", "",
         "## What the data is", "",
         f"Each sample is one snapshot of one simulated drying layer: a {R}x{R} crack mask, its one-pixel crack "
         f"centre lines and its cell instance labels{', the fields ' + ', '.join(cfg.dataset.fields) if cfg.dataset.fields else ''}, "
         f"and a metadata row with the layer's parameters and the pattern statistics of the snapshot. "
         f"Every layer has {S} snapshots (at C = {snaps}); all of a layer's snapshots are in one split. "
         f"Tasks: segmentation and instance segmentation of the crack pattern, regression of the physical "
         f"parameters (Cs, tau, mu) and of the shrinking rate C from the pattern, the statistics from the image.", "",
         "## The model", "",
         "Kitsunezaki's desiccation-crack model (S. Kitsunezaki, Phys. Rev. E 60, 6449, 1999), simulated by "
         "torchcrack: an elastic layer on a random triangular lattice of n sites per side (spacing a = L / n), tied "
         "to the bottom by springs that slip when their force passes the friction threshold Cs; the displacement "
         "relaxes with the Kelvin time tau; mu is the shear / bulk modulus ratio. The layer's natural size shrinks "
         "by C, which grows linearly in time (C equals the time); a triangle whose elastic energy density e1 reaches 1/2 breaks, one at a "
         "time, the layer relaxing in between. Scaled units of the paper: lengths in l = sqrt(kappa/k2) H, areas "
         "in l^2; C, mu, Cs are dimensionless.", "",
         "## Parameters and design", "",
         f"Lattice: {cfg.lattice.kind}, n = {cfg.lattice.n}, L = {cfg.lattice.L:g}, jitter = {cfg.lattice.jitter:g}. "
         f"Run to C = {cfg.run.C_end:g}. "
         + (f"Random design: {cfg.sweep.samples} layers, root_seed = {cfg.sweep.root_seed} (member i's values depend "
            "on root_seed and i alone)." if cfg.sweep.samples else "Cartesian design: the product of the lists."), "",
         "| parameter | range | design |", "|---|---|---|", *_design_rows(cfg), "",
         "Ranges in the data (all splits): " + ", ".join(
             f"{k} {_g(stats['parameters'][k]['min'])} .. {_g(stats['parameters'][k]['max'])}" for k in stats["parameters"]) + ".", "",
         "## Channels", "",
         "Every channel is finite and bounded on every pixel. Pixels outside the triangulated domain (a thin "
         "margin: the lattice's last sites lie half a spacing inside the square) are 0 in every image. Field "
         "channels are **0 on crack pixels**: the mask is their validity channel (a broken triangle's e1 grows "
         "without bound and means nothing). Range and mean over the train split (`stats.json`):", "",
         "| channel | file | meaning | units | train min .. max | train mean (std) |", "|---|---|---|---|---|---|"]
    for c in chans:
        f, meaning, unit = FIELD_DOCS.get(c, ("fields/*.npy", c, "-"))
        t = tr.get(c, {})
        b.append(f"| `{c}` | {f} | {meaning} | {unit} | {_g(t.get('min'))} .. {_g(t.get('max'))} | "
                 f"{_g(t.get('mean'))} ({_g(t.get('std'))}) |")
    b += ["| `cells` | cells/*.png, uint16 | k >= 1 on the pixels of cell k of `torchcrack.statistics.cells` "
          "(cells by descending area: 1 the largest), 0 on crack, fragment and outside pixels; max = `n_cells` | - | "
          "0 .. n_cells | - |"]
    if "skeleton_file_name" in cols:
        b += ["| `skeleton` | skeleton/*.png, uint8 255 / 0 | one-pixel crack centre lines "
              "(`skimage.morphology.skeletonize` of the mask) | - | 0 / 255 | - |"]
    b += ["", "Images: row 0 is the top (y near L), column 0 the left; pixel (r, c) samples the triangle under its "
          "centre, and the mask keeps the lattice's separations: no two 4-adjacent intact pixels lie in two cells "
          "(where they would, across a vertex pinch or a crack thinner than a pixel, one is crack; "
          "torchcrack.data.raster). So the mask's 4-connected intact regions are the cells.", "",
          "## Metadata columns", "",
          f"`{table}` holds every row (file names relative to this folder); `SPLIT/{table}` the "
          "rows of one split (file names relative to SPLIT/).", "",
          "| column | meaning | units |", "|---|---|---|"]
    for c in cols:
        meaning, unit = COLUMN_DOCS.get(c, ("(undocumented)", "?"))
        b.append(f"| `{c}` | {meaning} | {unit} |")
    b += ["", "## Splits", "",
          "Splits are by layer, never by snapshot, so no layer's pattern is seen in two splits (the leakage rule). "
          f"Rule: {splits_mod.describe(cfg)}. A layer keeps its split when the design grows: the split depends on "
          "root_seed, the layer's index and its parameters alone (torchcrack.data.splits). Layers of one lattice seed "
          "share the lattice across splits: a split holds new parameters and new patterns, not new lattices. "
          "Normalize with the train split's statistics (`stats.json`, `normalize_with`).", "",
          "| split | layers | samples | uncracked layers | crack pixel fraction |", "|---|---|---|---|---|"]
    for s, v in sp.items():
        b.append(f"| {s} | {v['layers']} | {v['samples']} | {v['uncracked_layers']} | {_g(v['crack_pixel_fraction'])} |")
    b += ["", "`datasets.load_dataset(\"imagefolder\", data_dir=...)` finds the split folders train, validation and "
          "test; a `holdout` split (held-out parameter boxes) loads with `data_dir=\".../holdout\"` or "
          "through this card's `configs` (`load_dataset(\".../dataset\")`). A split without layers has no folder.", "",
          "## Empty and partial samples", "",
          f"{uncracked} of {layers} layers are uncracked at their last snapshot; "
          f"{int((~meta['cracked'].astype(bool)).sum()) if len(meta) else 0} of {len(meta)} samples have no crack "
          f"(`cracked` false: a blank mask). {rows_missing} of {len(meta)} rows miss at least one statistic (NaN). "
          "A statistic is missing when what it averages does not exist:", ""]
    for c, why in WHY_MISSING.items():
        if c in missing:
            b.append(f"- `{c}` ({missing[c]} rows): {why}")
    b += ["", "## Load", "", "```python",
          "import datasets, pandas, torch, torchcrack.data",
          'ds = datasets.load_dataset("imagefolder", data_dir="PATH/dataset")   # DatasetDict: ' + ", ".join(
              s for s in present if s != "holdout"),
          ('df = pandas.read_parquet("PATH/dataset/metadata.parquet")            # every row, with its split' if arrow
           else 'df = pandas.read_json("PATH/dataset/metadata.jsonl", lines=True)  # every row, with its split'),
          'train = torchcrack.data.CrackDataset("PATH/dataset", split="train"' +
          (f', fields={tuple(cfg.dataset.fields)!r}' if cfg.dataset.fields else '') + ")",
          "dl = torch.utils.data.DataLoader(train, batch_size=8, shuffle=True, num_workers=2)", "```", "",
          "## How to evaluate", "",
          "Fit on train, choose on validation, report on test (and holdout, when there is one, for "
          "out-of-distribution generalization). Regression of Cs and log tau from the masks: R^2 and MAE per "
          "split. Generative models: compare the distributions of the pattern statistics of the metadata "
          "(n_cells, area_mean, area_cv, crack_length, n_T / n_Y, domokos_n and domokos_v) between generated and "
          "test patterns, computed with `torchcrack.statistics.snapshot`. A baseline to beat: "
          "`python examples/baseline.py PATH/dataset` (a small CNN on the masks and a linear fit on the "
          "statistics; `--card` writes its scores into the section below; those on configs/dataset_random.toml "
          "and configs/dataset_2000.toml are in the repository's docs/statistics.md, 'A random dataset and a "
          "baseline to beat'). R^2 is about each split's own mean: on a narrow holdout box "
          "read the MAE.", "",
          "## Baseline scores", "",
          BASELINE_MARKS[0],
          "Not fitted on this dataset yet: `python examples/baseline.py PATH/dataset --card` fits the baseline and "
          "writes its scores here.",
          BASELINE_MARKS[1], "",
          "## How it was made", "",
          "```", "torchcrack run config.toml --out NEW_RUN_DIR", "```",
          "with `config.toml` of this folder (the run's resolved config, every default filled in); the new "
          "run's `dataset/` holds the same files. "
          f"torchcrack {prov.get('torchcrack', __version__)}, torch {prov.get('torch', '?')}, solve "
          f"`{prov.get('solve', cfg.run.solve)}`, preconditioner `{cfg.run.preconditioner}`, solver backend "
          f"`{prov.get('solver', cfg.run.solver)}`.", "",
          "<!-- provenance -->",
          f"Generated in {_g(prov.get('wall_seconds'))} s wall time on {prov.get('hardware', '?')} "
          f"({cfg.run.workers} worker process(es), batch size {cfg.run.batch_size}, {cfg.run.threads} torch "
          f"thread(s) each; none of them changes a sample); {size[2]:,} bytes allocated on its file system.",
          "<!-- /provenance -->", "",
          "## Size", "",
          f"{size[1]:,} bytes in {size[0]:,} files on disk (measured: every file of this folder but this card and config.toml).", "",
          "## License", "",
          "MIT, as the software that made it (change the header's `license` if you publish under other terms).", "",
          "## Citation", "",
          "Cite the model and the software (CITATION.cff in the torchcrack repository):", "",
          "```bibtex", BIBTEX_PAPER, "", bibtex_software(), "```", ""]
    return "\n".join(head) + "\n".join(b)
