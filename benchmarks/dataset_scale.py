"""A dataset of real size, read back as an ML user would: its size on disk, `datasets.load_dataset`
(cold cache), one epoch of `CrackDataset` in a DataLoader with 2 workers, and the generation's cost
from the run's manifest (wall time; the CPU time and peak memory come from the command that made it,
run under `/usr/bin/time -v`).

    /usr/bin/time -v torchcrack run dataset_2000 --out runs/dataset_2000      # about 1.5 h on 2 cores
    python benchmarks/dataset_scale.py runs/dataset_2000 [--time-log FILE]    # FILE: /usr/bin/time's stderr

Prints a markdown table; the last results are in benchmarks/dataset_scale.md and docs/statistics.md.
"""
import argparse
import json
import os
import re
import sys
import tempfile
import time
from pathlib import Path


def disk(path: Path) -> tuple[int, int]:
    """(files, bytes) under path."""
    files = [p for p in path.rglob("*") if p.is_file()]
    return len(files), sum(p.stat().st_size for p in files)


def from_time_log(text: str) -> dict:
    """User + system CPU seconds and the peak RSS (kB, the largest single process) of /usr/bin/time -v."""
    get = lambda key: float(re.search(re.escape(key) + r":\s*([\d.]+)", text).group(1))
    return dict(cpu_s=get("User time (seconds)") + get("System time (seconds)"),
                peak_rss_mb=get("Maximum resident set size (kbytes)") / 1024)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--time-log", type=Path, help="the stderr of `/usr/bin/time -v torchcrack run ...`")
    ap.add_argument("--batch-size", type=int, default=64)
    a = ap.parse_args(argv)
    import torch
    from torchcrack import data
    ds_dir = a.run / "dataset"
    man = json.loads((a.run / "manifest.json").read_text())
    meta = data.load(a.run)
    rows = {"layers": man["layers"], "samples": len(meta), "generation wall (s)": round(man["wall_seconds"], 1)}
    if a.time_log:
        t = from_time_log(a.time_log.read_text())
        rows.update({"generation CPU (s)": round(t["cpu_s"], 1),
                     "samples per CPU-hour": round(len(meta) / (t["cpu_s"] / 3600)),
                     "CPU per layer (s)": round(t["cpu_s"] / man["layers"], 2),
                     "peak RSS of one process (MB)": round(t["peak_rss_mb"])})
    n, b = disk(a.run)
    rows["run directory on disk"] = f"{b / 1e6:,.1f} MB in {n:,} files"
    n, b = disk(ds_dir)
    rows["dataset/ on disk"] = f"{b / 1e6:,.1f} MB in {n:,} files"
    import datasets
    with tempfile.TemporaryDirectory() as cache:
        t0 = time.perf_counter()
        dd = datasets.load_dataset("imagefolder", data_dir=str(ds_dir), cache_dir=cache)
        rows["load_dataset, cold cache (s)"] = round(time.perf_counter() - t0, 1)
        rows["load_dataset splits"] = ", ".join(f"{k} {len(v)}" for k, v in dd.items())
    from torchcrack.run import config
    fields = config.load(a.run / "config.toml").dataset.fields
    train = data.CrackDataset(a.run, split="train", fields=fields)
    loader = torch.utils.data.DataLoader(train, batch_size=a.batch_size, shuffle=True, num_workers=2)
    t0, seen = time.perf_counter(), 0
    for batch in loader:
        seen += len(next(iter(batch.values())) if isinstance(batch, dict) else batch[0])
    rows[f"one epoch of CrackDataset(train, fields={fields}), DataLoader 2 workers, batch {a.batch_size} (s)"] = \
        round(time.perf_counter() - t0, 1)
    rows["train samples in the epoch"] = seen
    print("| measure | value |\n|---|---|")
    for k, v in rows.items():
        print(f"| {k} | {v} |")
    from torchcrack.run.executor import cpu_model
    print(f"\n{cpu_model()}, {os.cpu_count()} cores; torch {torch.__version__}, datasets {datasets.__version__}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
