"""Datasets and pattern statistics, and the loaders of a run's dataset (this package's own names).

    df = torchcrack.data.load("RUN")                          # pandas, one row per sample, with its split
    ds = torchcrack.data.CrackDataset("RUN", split="train", fields=("e1",))

Rooms: the parameter designs (design) and splits of a sweep; the dataset writer (writer) with its
raster, card, overview, normalization statistics (datastats) and rendered images (render); the
loaders (loaders: load, CrackDataset, stats, dataset_dir, check_paths, re-exported here); the
statistics of a lattice snapshot (statistics), of any crack image (imagestats) and of a snapshot's
fields (observables); two sets of patterns compared (compare); the baseline to beat (baseline).
"""
from .loaders import CrackDataset, check_paths, dataset_dir, load, stats  # noqa: F401

__all__ = ["CrackDataset", "check_paths", "dataset_dir", "load", "stats"]
