"""``dataset/stats.json``: normalization statistics of a dataset, per split, in a fixed schema.

Schema (``schema = "torchcrack.stats"``, ``version = 1``; every number a JSON number, or
null where a split has no sample)::

    {
      "schema": "torchcrack.stats", "version": 1,
      "normalize_with": "train",            # the split to normalize with: the others are reported beside it
      "channels": ["mask", "e1", ...],      # CrackDataset's image channels, in order
      "pixels_per_sample": R * R,
      "parameters": {"mu"|"tau"|"Cs"|"C": {"min", "max", "swept"}},   # the whole dataset
      "splits": {
        "train"|"validation"|"test"[|"holdout"]: {
          "layers", "samples", "uncracked_layers", "uncracked_samples",
          "crack_pixel_fraction",           # mean of the mask channel: crack pixels / all pixels
          "channels": {NAME: {"mean", "std", "min", "max"}},   # over every pixel of every sample
          "parameters": {"mu"|"tau"|"Cs"|"C": {"min", "max"}}
        }
      }
    }

Channels: ``mask`` is 1 on crack pixels and 0 elsewhere (CrackDataset's channel 0); the
fields are as written (0 on crack pixels and outside the lattice, torchcrack.data.writer). The
sums behind mean and std are float64 per sample (each row's ``_moments`` in ``.rows``), so
stats.json costs no second pass over the images. The splits ``train``, ``validation`` and
``test`` are always present (a split without layers has samples 0 and null statistics);
``holdout`` is present when the config holds parameter boxes out. A layer is *uncracked*
when its last snapshot has no broken triangle.
"""
from __future__ import annotations

import math

from . import splits as splits_mod

SCHEMA, VERSION = "torchcrack.stats", 1
PARAMETERS = ("mu", "tau", "Cs", "C")
STAT_KEYS = ("mean", "std", "min", "max")
SPLIT_KEYS = ("layers", "samples", "uncracked_layers", "uncracked_samples", "crack_pixel_fraction", "channels",
              "parameters")


def _num(x) -> float | None:
    return None if x is None or not math.isfinite(float(x)) else float(x)


def compute(meta, moments: list[dict], channels: tuple[str, ...], pixels: int, holdout: bool) -> dict:
    """stats.json's content from the metadata DataFrame ``meta`` (one row per sample, with
    ``split``, ``member``, ``snapshot``, ``cracked`` and the parameters) and ``moments``, row by
    row, ``{channel: [sum, sum of squares, min, max]}`` over the ``pixels`` pixels of a sample."""
    names = list(splits_mod.NAMES) + ([splits_mod.HOLDOUT] if holdout or (meta["split"] == "holdout").any() else [])
    out = dict(schema=SCHEMA, version=VERSION, normalize_with="train", channels=list(channels),
               pixels_per_sample=int(pixels),
               parameters={k: dict(min=_num(meta[k].min()) if len(meta) else None,
                                   max=_num(meta[k].max()) if len(meta) else None,
                                   swept=bool(meta[k].nunique() > 1)) for k in PARAMETERS},
               splits={})
    for name in names:
        idx = [i for i, s in enumerate(meta["split"]) if s == name]
        sub = meta.iloc[idx]
        last = sub.sort_values("snapshot").groupby("member").tail(1)
        chans = {}
        for c in channels:
            ms = [moments[i][c] for i in idx if c in moments[i]]
            n = len(ms) * pixels
            if not n:
                chans[c] = {k: None for k in STAT_KEYS}
                continue
            mean = sum(m[0] for m in ms) / n
            var = max(0.0, sum(m[1] for m in ms) / n - mean * mean)
            chans[c] = dict(mean=_num(mean), std=_num(math.sqrt(var)), min=_num(min(m[2] for m in ms)),
                            max=_num(max(m[3] for m in ms)))
        out["splits"][name] = dict(
            layers=int(sub["member"].nunique()), samples=int(len(sub)),
            uncracked_layers=int((~last["cracked"].astype(bool)).sum()),
            uncracked_samples=int((~sub["cracked"].astype(bool)).sum()),
            crack_pixel_fraction=chans.get("mask", {}).get("mean"), channels=chans,
            parameters={k: dict(min=_num(sub[k].min()) if len(sub) else None,
                                max=_num(sub[k].max()) if len(sub) else None) for k in PARAMETERS})
    return out


def check(stats: dict) -> dict:
    """Raise ValueError naming the first key where ``stats`` departs from the schema; return it."""
    def need(cond, where):
        if not cond:
            raise ValueError(f"stats.json: {where}")

    def number(v, where, nullable=True):
        need((v is None and nullable) or (isinstance(v, (int, float)) and not isinstance(v, bool)
                                          and math.isfinite(v)), f"{where} must be a finite number, got {v!r}")

    need(stats.get("schema") == SCHEMA and stats.get("version") == VERSION,
         f"schema must be {SCHEMA!r} version {VERSION}, got {stats.get('schema')!r} {stats.get('version')!r}")
    need(stats.get("normalize_with") == "train", "normalize_with must be 'train'")
    chans = stats.get("channels")
    need(isinstance(chans, list) and chans[:1] == ["mask"], "channels must be a list starting with 'mask'")
    need(isinstance(stats.get("pixels_per_sample"), int) and stats["pixels_per_sample"] > 0, "pixels_per_sample")
    for k in PARAMETERS:
        p = stats.get("parameters", {}).get(k)
        need(isinstance(p, dict) and set(p) == {"min", "max", "swept"}, f"parameters.{k} must have min, max, swept")
        number(p["min"], f"parameters.{k}.min")
        number(p["max"], f"parameters.{k}.max")
    sp = stats.get("splits")
    need(isinstance(sp, dict) and set(splits_mod.NAMES) <= set(sp) <= set(splits_mod.ALL),
         f"splits must hold {splits_mod.NAMES} (and perhaps holdout), got {list(sp or ())}")
    for name, s in sp.items():
        need(set(s) == set(SPLIT_KEYS), f"splits.{name} must have the keys {SPLIT_KEYS}, got {sorted(s)}")
        for k in ("layers", "samples", "uncracked_layers", "uncracked_samples"):
            need(isinstance(s[k], int) and s[k] >= 0, f"splits.{name}.{k} must be a count")
        number(s["crack_pixel_fraction"], f"splits.{name}.crack_pixel_fraction")
        need(set(s["channels"]) == set(chans), f"splits.{name}.channels must be {chans}")
        for c, st in s["channels"].items():
            need(set(st) == set(STAT_KEYS), f"splits.{name}.channels.{c} must have {STAT_KEYS}")
            for k in STAT_KEYS:
                number(st[k], f"splits.{name}.channels.{c}.{k}")
                need(st[k] is not None or s["samples"] == 0, f"splits.{name}.channels.{c}.{k} is null")
        need(set(s["parameters"]) == set(PARAMETERS), f"splits.{name}.parameters must be {PARAMETERS}")
    return stats
