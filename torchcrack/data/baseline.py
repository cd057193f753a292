"""A baseline to beat: predict the swept parameters (Cs, log tau) of a dataset from its samples.

Two models, both fitted on the train split alone and scored on every other split:
- ``cnn``: a small convolutional network on the crack mask, average-pooled to ``size`` x ``size``
  pixels, with the snapshot's C beside the pooled features (C is the time: known at inference).
  Three stride-2 3x3 convolutions (16, 32, 64 channels, ReLU), global average pool, then a linear
  layer on [features, C]; Adam (lr 1e-3), mean squared error on targets standardized with the
  train split's mean and std, ``epochs`` passes of batches of 32, seeded (``seed``), CPU.
- ``linear``: least squares on the scalar pattern statistics of the metadata
  (torchcrack.statistics.SCALARS) and C, each standardized with the train split, a NaN
  replaced by the train mean plus a 0/1 column saying it was missing, and an intercept.

Targets: ``Cs`` and ``log_tau`` (natural log), those of them the design sweeps. Scores per
split and target: R^2 = 1 - SSE / SST (SST about the split's own mean) and the mean absolute
error in the target's units (log units for tau).

    python examples/baseline.py RUN_OR_DATASET [--epochs 30] [--card]
    scores = torchcrack.data.baseline.run("RUN/dataset")      # {model: {split: {target: {r2, mae}}}}
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from ..base import atomic
from . import loaders as data, statistics
from .card import with_baseline

TARGETS = ("Cs", "log_tau")


def targets_of(meta) -> list[str]:
    """The targets the design sweeps (a constant target has no R^2)."""
    out = [t for t in TARGETS if (meta["Cs"] if t == "Cs" else meta["tau"]).nunique() > 1]
    if not out:
        raise ValueError("the dataset sweeps neither Cs nor tau: nothing for the baseline to predict")
    return out


def target_values(meta, names) -> np.ndarray:
    """(N, T) float64 targets: Cs, log tau."""
    cols = [meta["Cs"].to_numpy(float) if t == "Cs" else np.log(meta["tau"].to_numpy(float)) for t in names]
    return np.stack(cols, axis=1)


def scores(y: np.ndarray, pred: np.ndarray, names) -> dict:
    """{target: {r2, mae}} of predictions (N, T) against truths (N, T)."""
    out = {}
    for j, t in enumerate(names):
        err = pred[:, j] - y[:, j]
        sst = float(((y[:, j] - y[:, j].mean()) ** 2).sum())
        out[t] = dict(r2=1 - float((err ** 2).sum()) / sst if sst > 0 else math.nan, mae=float(np.abs(err).mean()))
    return out


def _features(meta, ref=None):
    """Standardized statistics + C, NaN-filled with missing indicators; ``ref`` the train's (mean, std, cols)."""
    cols = [c for c in statistics.SCALARS if c in meta] + ["C"]
    x = meta[cols].to_numpy(float)
    if ref is None:
        mean = np.nanmean(np.where(np.isfinite(x), x, np.nan), axis=0)
        mean = np.where(np.isfinite(mean), mean, 0.0)
        filled = np.where(np.isfinite(x), x, mean)
        std = filled.std(axis=0)
        ref = (mean, np.where(std > 0, std, 1.0))
    mean, std = ref
    miss = ~np.isfinite(x)
    z = (np.where(miss, mean, x) - mean) / std
    return np.hstack([z, miss.astype(float), np.ones((len(x), 1))]), ref


def linear(train, others: dict, names) -> dict:
    """The least-squares fit on the statistics: {split: scores}."""
    xt, ref = _features(train)
    w, *_ = np.linalg.lstsq(xt, target_values(train, names), rcond=None)
    out = {"train": scores(target_values(train, names), xt @ w, names)}
    for s, m in others.items():
        out[s] = scores(target_values(m, names), _features(m, ref)[0] @ w, names)
    return out


class SmallCNN(torch.nn.Module):
    """(B, 1, S, S) mask and (B,) C -> (B, T) standardized targets."""

    def __init__(self, n_targets: int):
        super().__init__()
        layers, c = [], 1
        for k in (16, 32, 64):
            layers += [torch.nn.Conv2d(c, k, 3, stride=2, padding=1), torch.nn.ReLU()]
            c = k
        self.body = torch.nn.Sequential(*layers, torch.nn.AdaptiveAvgPool2d(1), torch.nn.Flatten())
        self.head = torch.nn.Linear(c + 1, n_targets)

    def forward(self, x: torch.Tensor, C: torch.Tensor) -> torch.Tensor:
        return self.head(torch.cat([self.body(x), C[:, None]], dim=1))


def masks(root: Path, meta, size: int) -> torch.Tensor:
    """(N, 1, size, size) float32 masks (1 crack), average-pooled from the dataset's resolution."""
    from PIL import Image
    out = []
    for f in meta["file_name"]:
        with Image.open(root / f) as im:
            a = torch.from_numpy(np.asarray(im, dtype=np.float32) / 255.0)[None, None]
        out.append(torch.nn.functional.adaptive_avg_pool2d(a, size))
    return torch.cat(out) if out else torch.zeros(0, 1, size, size)


def cnn(root: Path, train, others: dict, names, epochs: int = 30, size: int = 64, seed: int = 0,
        log=None) -> dict:
    """The CNN on the masks: {split: scores}."""
    torch.manual_seed(seed)
    g = torch.Generator().manual_seed(seed)
    x = masks(root, train, size)
    C = torch.tensor(train["C"].to_numpy(float), dtype=torch.float32)
    y = target_values(train, names)
    mu, sd = y.mean(0), np.where(y.std(0) > 0, y.std(0), 1.0)
    yt = torch.tensor((y - mu) / sd, dtype=torch.float32)
    model = SmallCNN(len(names))
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    for epoch in range(epochs):
        perm = torch.randperm(len(x), generator=g)
        total = 0.0
        for i in range(0, len(x), 32):
            b = perm[i:i + 32]
            opt.zero_grad()
            loss = torch.nn.functional.mse_loss(model(x[b], C[b]), yt[b])
            loss.backward()
            opt.step()
            total += loss.item() * len(b)
        if log is not None:
            log(f"epoch {epoch + 1}/{epochs}: train loss {total / max(1, len(x)):.4f}")

    def predict(m):
        with torch.no_grad():
            p = model(masks(root, m, size), torch.tensor(m["C"].to_numpy(float), dtype=torch.float32)).numpy()
        return p * sd + mu

    out = {"train": scores(y, predict(train), names)}
    for s, m in others.items():
        out[s] = scores(target_values(m, names), predict(m), names)
    return out


def run(path: str | Path, epochs: int = 30, size: int = 64, seed: int = 0, log=None) -> dict:
    """Fit both baselines on the train split of the dataset at ``path`` (a run directory or its
    dataset/); return ``{"targets": [...], "linear": {split: {target: {r2, mae}}}, "cnn": {...}}``
    for train and every other split with samples."""
    root = data.dataset_dir(path)
    meta = data.load(root)
    train = meta[meta["split"] == "train"].reset_index(drop=True)
    if not len(train):
        raise ValueError(f"{str(root)!r} has no train split")
    others = {s: meta[meta["split"] == s].reset_index(drop=True) for s in ("validation", "test", "holdout")
              if (meta["split"] == s).any()}
    names = targets_of(train)
    return dict(targets=names, samples={s: len(m) for s, m in dict(train=train, **others).items()},
                linear=linear(train, others, names), cnn=cnn(root, train, others, names, epochs, size, seed, log))


def record(path: str | Path, result: dict, note: str = "") -> Path:
    """Write ``result``'s scores (:func:`table`, then ``note``: how they were made) into the baseline
    section of the dataset's card (``dataset/README.md``), atomically; return the card's path."""
    root = data.dataset_dir(path)
    text = with_baseline((root / "README.md").read_text(), table(result) + ("\n\n" + note if note else ""))
    with atomic.replace(root / "README.md") as f:
        f.write(text)
    return root / "README.md"


def table(result: dict) -> str:
    """The scores as a markdown table."""
    lines = ["| model | split | samples | " + " | ".join(f"{t} R^2 | {t} MAE" for t in result["targets"]) + " |",
             "|---|---|---|" + "---|---|" * len(result["targets"])]
    for model in ("linear", "cnn"):
        for s, sc in result[model].items():
            lines.append(f"| {model} | {s} | {result['samples'][s]} | " + " | ".join(
                f"{sc[t]['r2']:.3f} | {sc[t]['mae']:.4f}" for t in result["targets"]) + " |")
    return "\n".join(lines)
