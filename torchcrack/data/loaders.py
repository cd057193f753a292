"""Reading a run's dataset: the metadata as a DataFrame, the samples as a torch Dataset.

    df = torchcrack.data.load("RUN")                          # pandas, one row per sample, with its split
    ds = torchcrack.data.CrackDataset("RUN", split="train", fields=("e1",))
    loader = torch.utils.data.DataLoader(ds, batch_size=8, shuffle=True, num_workers=2)

Every reader takes a run directory or its ``dataset/`` alike. Files are opened lazily in
``__getitem__`` (the metadata table, small, is read once), so a DataLoader's worker
processes each read only the samples they serve. The paths in the metadata are relative
to the dataset folder and stay inside it: a table naming an absolute path or one with
``..`` is refused (ValueError naming the row and column) before any file is opened.
"""
from __future__ import annotations

import json
from pathlib import Path, PurePosixPath
from typing import Callable

import numpy as np
import torch

from ..base import paths
from .statistics import SCALARS

PARAMETERS = ("mu", "tau", "Cs")
PATH_COLUMNS = ("file_name", "cells_file_name", "skeleton_file_name", "fields_file")
TARGETS = {"cells": "cells_file_name", "skeleton": "skeleton_file_name"}
TABLES = ("metadata.parquet", "metadata.jsonl")


def dataset_dir(path: str | Path) -> Path:
    """The dataset folder of ``path``: ``path`` itself when it holds a metadata table, else
    ``path/dataset`` when that does (a run directory); FileNotFoundError in one line otherwise."""
    root = Path(path)
    for d in (root, paths.dataset(root)):
        if any((d / t).is_file() for t in TABLES):
            return d
    if paths.dataset(root).is_dir() or (root / ".rows").is_dir():
        raise FileNotFoundError(f"{str(root)!r} holds a dataset without its metadata table: the run has not "
                                f"finished (`torchcrack run --resume` it)")
    raise FileNotFoundError(f"{str(root)!r} is neither a dataset folder (with metadata.parquet) nor a run "
                            f"directory with dataset/")


def load(path: str | Path, split: str | None = None):
    """The dataset's metadata table (metadata.parquet, else metadata.jsonl) as a pandas DataFrame,
    one row per sample; ``path``: a run directory or its dataset/; ``split``: only that split's rows."""
    import pandas as pd
    root = dataset_dir(path)
    df = pd.read_parquet(root / TABLES[0]) if (root / TABLES[0]).exists() else pd.read_json(root / TABLES[1], lines=True)
    if split is not None:
        have = sorted(set(df["split"])) if "split" in df else []
        if split not in have:
            raise ValueError(f"split {split!r} is not in {str(root)!r} (it has {have})")
        df = df[df["split"] == split].reset_index(drop=True)
    return df


def check_paths(meta) -> None:
    """ValueError (one line) unless every path in the table is relative and free of ``..``."""
    for c in PATH_COLUMNS:
        if c not in meta:
            continue
        for i, v in enumerate(meta[c]):
            if not isinstance(v, str):
                continue
            p = PurePosixPath(v.replace("\\", "/"))
            if p.is_absolute() or Path(v).is_absolute() or ".." in p.parts or (len(v) > 1 and v[1] == ":"):
                raise ValueError(f"metadata row {i}, {c} = {v!r}: a dataset's paths must be relative to its "
                                 f"folder, without '..'")


def stats(path: str | Path) -> dict:
    """``stats.json`` of a dataset (torchcrack.data.datastats), schema-checked."""
    from .datastats import check
    return check(json.loads((dataset_dir(path) / "stats.json").read_text()))


def _series_table(root: Path):
    import pandas as pd
    if (root / "series.parquet").exists():
        return pd.read_parquet(root / "series.parquet")
    return pd.read_csv(paths.series(root))


class CrackDataset(torch.utils.data.Dataset):
    """The samples of a dataset (a run directory or its ``dataset/``), or of one ``split``.

    Item ``i`` is a dict:
      image (1 + F, R, R) float32: the crack mask (1 on cracks, 0 elsewhere), then the
            requested ``fields`` (names of ``[dataset] fields`` the run wrote) in that order,
            0 on crack pixels; with ``normalize=True`` each field channel is standardized with
            the train split's mean and std (stats.json), crack pixels staying 0;
      params (3,) float64: mu, tau, Cs;  C: the snapshot's shrinking rate;  member, sample; split;
      stats: dict of the scalar statistics (torchcrack.statistics.SCALARS);
      cells (with "cells" in ``targets``): (R, R) int64 instance labels, 0 crack, k >= 1 cell k;
      skeleton (with "skeleton" in ``targets``): (R, R) float32 crack centre lines, 1 / 0;
      series (with ``series=True``): dict of 1-D tensors, the layer's time series (lengths
            differ between layers: use batch_size=1 or your own collate_fn).
    ``transform``, if given, is applied to the item dict and returns the item.
    """

    def __init__(self, path: str | Path, fields=(), transform: Callable | None = None, series: bool = False,
                 split: str | None = None, targets=(), normalize: bool = False):
        self.root = dataset_dir(path)
        self.meta = load(self.root, split)
        check_paths(self.meta)
        self.fields, self.transform, self.series = tuple(fields), transform, series
        self.targets = tuple(targets)
        for t in self.targets:
            if t not in TARGETS:
                raise ValueError(f"targets: {t!r} is not one of {tuple(TARGETS)}")
            if TARGETS[t] not in self.meta:
                raise ValueError(f"targets: this dataset has no {t} images (skeletons need scikit-image "
                                 f"when the run writes them: pip install torchcrack[data])")
        self._series = None
        self._norm = None
        if normalize and self.fields:
            st = stats(self.root)["splits"]["train"]["channels"]
            mean = [st[f]["mean"] for f in self.fields]
            std = [st[f]["std"] or 1.0 for f in self.fields]
            self._norm = (torch.tensor(mean, dtype=torch.float32)[:, None, None],
                          torch.tensor(std, dtype=torch.float32)[:, None, None])
        if self.fields and len(self.meta):
            have = str(self.meta["fields"].iloc[0]).split(",") if self.meta["fields"].iloc[0] else []
            missing = [f for f in self.fields if f not in have]
            if missing:
                raise ValueError(f"fields {missing} are not in this dataset (it has {have}); "
                                 f"set [dataset] fields when running")
            self._index = [have.index(f) for f in self.fields]

    def __len__(self) -> int:
        return len(self.meta)

    def __getitem__(self, i: int) -> dict:
        from PIL import Image
        row = self.meta.iloc[int(i)]
        with Image.open(self.root / row["file_name"]) as im:
            mask = np.asarray(im, dtype=np.float32) / 255.0
        channels = [mask[None]]
        if self.fields:
            arr = np.load(self.root / row["fields_file"], mmap_mode="r")
            f = torch.from_numpy(np.asarray(arr[self._index], dtype=np.float32))
            if self._norm is not None:
                f = torch.where(torch.from_numpy(mask > 0)[None], 0.0, (f - self._norm[0]) / self._norm[1])
            channels.append(f.numpy())
        item = dict(image=torch.from_numpy(np.concatenate(channels)),
                    params=torch.tensor([float(row[k]) for k in PARAMETERS], dtype=torch.float64),
                    C=float(row["C"]), member=int(row["member"]), sample=int(row["sample"]),
                    split=str(row.get("split", "")), stats={k: float(row[k]) for k in SCALARS if k in row})
        for t in self.targets:
            with Image.open(self.root / row[TARGETS[t]]) as im:
                a = np.asarray(im)
            item[t] = torch.from_numpy(a.astype(np.int64)) if t == "cells" else torch.from_numpy((a > 0).astype(np.float32))
        if self.series:
            if self._series is None:                  # per worker, on first use
                self._series = _series_table(self.root)
            s = self._series[self._series["member"] == item["member"]]
            item["series"] = {c: torch.as_tensor(s[c].to_numpy().copy()) for c in s.columns if c != "member"}
        return self.transform(item) if self.transform is not None else item
