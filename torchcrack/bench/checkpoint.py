"""What checkpoints cost: one sweep run with one segment per chunk and with a checkpoint every second.

Each segment rebuilds the stiffness, the factors and the shrink load from the removal
history before stepping (that is what makes a resumed run bit-for-bit), and writes its
rows, snapshots and checkpoint. The table gives both wall times side by side (best of
``repeats``, same process, alternating), the segments run, the cost per segment, and the
checkpoint size of a chunk of 16 layers at n = 100 (``torch.save`` of the State).
"""
from __future__ import annotations

import dataclasses
import io
import tempfile
import time
from pathlib import Path

import torch

from ..run import checkpoint, config, rundir
from ..model.lattice import make_lattice
from ..model.state import State
from . import report

SCENE = """
[lattice]
n = {n}
[run]
C_end = {C_end}
images = false
batch_size = 4
[sweep]
Cs = [0.3, 0.5, 0.7, 1.0]
"""


REPLAY_BROKEN, REPLAY_PENDING = 1500, 20


def _replay_seconds(lat) -> float:
    """Wall seconds to rebuild the relaxation of 16 layers from a removal history (random order)."""
    from ..model.operator import build
    from ..model.state import Layers
    from ..loop.stepping import Settings, _Relaxation
    op = build(lat)
    B, M = 16, op.n_triangles
    g = torch.Generator().manual_seed(0)
    broke_step = torch.full((B, M), -1, dtype=torch.int64)
    for b in range(B):
        broke_step[b, torch.randperm(M, generator=g)[:REPLAY_BROKEN]] = torch.arange(REPLAY_BROKEN)
    layers = Layers.of(torch.ones(B), torch.full((B,), 0.01), torch.full((B,), 0.5))
    t = time.perf_counter()
    _Relaxation(op, layers, Settings(), broke_step < 0, broke_step=broke_step,
                factor_base=torch.full((B,), REPLAY_BROKEN - REPLAY_PENDING))
    return time.perf_counter() - t


def run(out_dir: str | Path, *, quick: bool = False, progress: bool = True) -> dict:
    """Write checkpoint.csv and checkpoint.md in ``out_dir``; return a summary."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    say = report.Progress(progress, "bench checkpoint")
    n, C_end, repeats = (12, 1.3, 1) if quick else (40, 1.5, 3)
    (out / "scene.toml").write_text(SCENE.format(n=n, C_end=C_end))
    base = config.load(out / "scene.toml")
    best: dict[float, float] = {}
    cpu: dict[float, float] = {}
    for _ in range(repeats):
        for every in (600.0, 1.0):
            cfg = dataclasses.replace(base, run=dataclasses.replace(base.run, checkpoint_seconds=every))
            with tempfile.TemporaryDirectory(dir=out) as tmp:
                t, c = time.perf_counter(), time.process_time()
                rundir.run(cfg, Path(tmp) / "run")
                wall, used = time.perf_counter() - t, time.process_time() - c
            best[every] = min(best.get(every, float("inf")), wall)
            cpu[every] = min(cpu.get(every, float("inf")), used)
            say(f"checkpoint_seconds = {every:g}: {wall:.1f} s wall, {used:.1f} s CPU")
    lat = make_lattice("random", 100, 10 * 2 ** 0.5)
    replay = None if quick else _replay_seconds(lat)
    if replay is not None:
        say(f"replay of a late n = 100 chunk of 16: {replay:.1f} s")
    buf = io.BytesIO()
    torch.save(dict(state=checkpoint.state_dict(State.initial(16, lat.n_sites, lat.n_triangles, 1e-3))), buf)
    rows = [dict(checkpoint_seconds=600.0, wall_s=best[600.0], cpu_s=cpu[600.0], cpu_ratio=1.0),
            dict(checkpoint_seconds=1.0, wall_s=best[1.0], cpu_s=cpu[1.0], cpu_ratio=cpu[1.0] / cpu[600.0],
                 cpu_s_per_segment=(cpu[1.0] - cpu[600.0]) / best[1.0])]
    cols = ["checkpoint_seconds", "wall_s", "cpu_s", "cpu_ratio", "cpu_s_per_segment"]
    report.write_csv(out / "checkpoint.csv", rows, cols)
    text = "\n".join([
        "# What checkpoints cost", "", report.machine(), "",
        f"Scene: 4 layers (Cs = 0.3 ... 1.0), n = {n}, C_end = {C_end}, one chunk; best of {repeats}, "
        "same process, alternating. CPU time (this process: the in-process executor does all the work) "
        "is the number to read on a shared machine; CPU s per segment: the extra CPU time over the "
        "segments of the second run (about one per wall second).", "",
        *report.md_table(rows, [("checkpoint_seconds", "checkpoint_seconds"), ("wall_s", "wall s"),
                                ("cpu_s", "CPU s"), ("cpu_ratio", "CPU vs one segment"),
                                ("cpu_s_per_segment", "CPU s per segment")]), "",
        f"Checkpoint of a chunk of 16 layers at n = 100: {len(buf.getvalue()) / 1e6:.1f} MB.", "",
        *([] if replay is None else [
            f"Replay in a fresh process (a resume, or a segment moved to another process) of a chunk of 16 "
            f"layers at n = 100 with {REPLAY_BROKEN} removals each, {REPLAY_PENDING} since the last refactor: "
            f"{replay:.1f} s (the factor of each layer and its pending low-rank terms are made again; "
            "a continued segment in the same process reuses them).", ""])])
    report.write_text(out / "checkpoint.md", text)
    return dict(cpu_ratio_1s=rows[1]["cpu_ratio"], cpu_s_per_segment=rows[1]["cpu_s_per_segment"],
                checkpoint_MB_n100_B16=len(buf.getvalue()) / 1e6,
                **({} if replay is None else dict(replay_s_n100_B16=replay)))
