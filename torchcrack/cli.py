"""Command line: a thin layer over the library calls.

  torchcrack run CONFIG [--out DIR] [--set section.key=value ...]   -> torchcrack.rundir.run
  torchcrack run [CONFIG] --resume RUN_DIR [--set ...]               -> torchcrack.rundir.resume
  torchcrack status RUN_DIR                                          -> torchcrack.runstatus.read
  torchcrack stats RUN_DIR (or RUN_DIR/dataset)                        -> torchcrack.runstats.write
  torchcrack theory1d [--out DIR] [--quick]                           -> torchcrack.oned.report.write_report
  torchcrack bench accuracy|speed|dataset|checkpoint|expert [--quick] [--whole-run] [--pairs N] [--out DIR]
                                                  -> torchcrack.bench.{accuracy,speed,dataset_cost,checkpoint,versus}.run
  torchcrack figures [--quick] [--only FIG ...] [--out DIR] [--set ...] -> torchcrack.figures.make
Exit codes: 0 success, 1 a run failed (or its directory cannot be written), 2 bad input
(config, arguments, a changed config on resume, a finished or live run directory),
130 interrupted (Ctrl-C), 143 terminated (SIGTERM); both write checkpoints first.
"""
from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

from . import __version__


class ProgressBar:
    """C reached of C_end, triangles broken and ETA, on stderr (redrawn on a TTY, else a line every 10 s)."""

    def __init__(self, stream=sys.stderr, width: int = 30):
        self.stream, self.width = stream, width
        self.tty = stream.isatty()
        self.t0 = time.monotonic()
        self.last = 0.0

    def __call__(self, info: dict) -> None:
        now = time.monotonic()
        if now - self.last < (0.25 if self.tty else 10.0):
            return
        self.last = now
        frac = min(max(info["C"] / info["C_end"], 0.0), 1.0)
        elapsed = now - self.t0
        eta = elapsed * (1 - frac) / frac if frac > 0 else float("nan")
        chunks = f" (chunks {info['chunks_done']}/{info['chunks']})" if info.get("chunks", 1) > 1 else ""
        bar = "#" * int(frac * self.width) + "." * (self.width - int(frac * self.width))
        line = (f"[{bar}] C {info['C']:.3f}/{info['C_end']:g}  broken {info['broken']}  "
                f"layers {info['done']}/{info['layers']}{chunks}  elapsed {_fmt(elapsed)}  ETA {_fmt(eta)}")
        self.stream.write(("\r" + line) if self.tty else line + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")


def _fmt(seconds: float) -> str:
    if seconds != seconds:
        return "?"
    m, s = divmod(int(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else f"{m}m{s:02d}s"


def _cmd_run(args) -> int:
    from . import config, rundir, runlock
    if args.config is None and args.resume is None:
        print("torchcrack: error: run needs a CONFIG (or --resume RUN_DIR)", file=sys.stderr)
        return 2
    try:
        cfg = config.load(args.config, args.set or []) if args.config is not None else None
        if cfg is None and args.set:
            from pathlib import Path
            cfg = config.load(Path(args.resume) / "config.toml", args.set)
    except config.ConfigError as e:
        print(f"torchcrack: error: {e}", file=sys.stderr)
        return 2
    bar = ProgressBar() if not args.quiet else None
    try:
        if args.resume is not None:
            out = rundir.resume(args.resume, cfg, progress=bar)
        else:
            out = rundir.run(cfg, args.out, progress=bar)
    except (FileExistsError, config.ConfigError, runlock.LockedError) as e:
        print(f"torchcrack: error: {e}", file=sys.stderr)
        return 2
    except (rundir.RunDirError, OSError) as e:       # a full or unwritable run directory
        print(f"torchcrack: error: {e}", file=sys.stderr)
        return 1
    finally:
        if bar:
            bar.close()
    import json
    manifest = json.loads((out / "manifest.json").read_text())
    for note in manifest.get("resumes", [])[-1:]:
        if args.resume is not None and note.get("stale_lock"):
            print(f"torchcrack: note: took over a stale lock ({note['stale_lock']})", file=sys.stderr)
    ds = manifest.get("dataset") or {}
    data = (f"; dataset: {ds['samples']} samples ({', '.join(f'{k} {v}' for k, v in ds['splits'].items())}), "
            f"{ds['uncracked_layers']} layers uncracked at their last snapshot, {ds['rows_missing_stats']} rows "
            f"missing a statistic (see the card)") if "splits" in ds else ""
    print(f"{out}: {manifest['status']} in {manifest['wall_seconds']:.1f} s ({manifest['layers']} layers){data}")
    if manifest["status"] != "complete":
        print(f"torchcrack: error: {manifest.get('error')}", file=sys.stderr)
        return 1
    return 0


def _cmd_status(args) -> int:
    from . import runstatus
    try:
        st = runstatus.read(args.run_dir)
    except (FileNotFoundError, NotADirectoryError, ValueError) as e:
        print(f"torchcrack: error: {args.run_dir!r} is not a run directory ({e})", file=sys.stderr)
        return 2
    print("\n".join(st.lines()))
    return 0


def _summary(out, summary: dict) -> str:
    """One line: scalars as they are, tables (dicts) by their largest value."""
    def fmt(v):
        if isinstance(v, dict):
            return f"max {max(v.values()):.3g}" if v else "-"
        return f"{v:.4g}" if isinstance(v, float) else str(v)
    return f"{out}: " + ", ".join(f"{k} = {fmt(v)}" for k, v in summary.items())


def _cmd_stats(args) -> int:
    from . import runstats
    try:
        df = runstats.write(args.run_dir)
    except FileNotFoundError as e:
        print(f"torchcrack: error: {e}", file=sys.stderr)
        return 2
    print(runstats.summary(df))
    print(f"{runstats.run_dir_of(args.run_dir)}: stats.csv ({len(df)} snapshots), stats.png")
    return 0


def _cmd_theory1d(args) -> int:
    from .oned.report import write_report
    print(_summary(args.out, write_report(args.out, quick=args.quick, progress=not args.quiet)))
    return 0


def _cmd_bench(args) -> int:
    import importlib
    mod = importlib.import_module(f"torchcrack.bench.{ {'dataset': 'dataset_cost', 'expert': 'versus'}.get(args.which, args.which)}")
    out = args.out or f"runs/bench-{args.which}"
    extra = dict(whole_run=True) if getattr(args, "whole_run", False) else {}
    if args.pairs is not None:
        if args.which != "expert":
            print("torchcrack: error: --pairs is an option of 'bench expert' only", file=sys.stderr)
            return 2
        extra["pairs"] = args.pairs
    from .bench.versus import MissingBackend, check_pairs
    try:
        if "pairs" in extra:
            check_pairs(extra["pairs"])
    except ValueError as e:
        print(f"torchcrack: error: --{e}", file=sys.stderr)
        return 2
    try:
        summary = mod.run(out, quick=args.quick, progress=not args.quiet, **extra)
    except MissingBackend as e:       # an optional package the benchmark needs
        print(f"torchcrack: error: {e}", file=sys.stderr)
        return 2
    print(_summary(out, summary))
    return 0


def _cmd_figures(args) -> int:
    from . import config, figures
    log = (lambda line: print(line, file=sys.stderr)) if not args.quiet else (lambda line: None)
    try:
        made = figures.make(args.out, quick=args.quick, only=args.only, overrides=tuple(args.set or ()), log=log)
    except (config.ConfigError, ValueError, FileExistsError) as e:
        print(f"torchcrack: error: {e}", file=sys.stderr)
        return 2
    print(f"{args.out}: " + ", ".join(f"{k} ({len(v['images'])} images)" for k, v in made.items()))
    return 0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="torchcrack", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"torchcrack {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="simulate the layers of a config into a run directory")
    r.add_argument("config", nargs="?", help="TOML config file (see configs/); with --resume, checked "
                   "against the run's own config.toml")
    r.add_argument("--resume", metavar="RUN_DIR", help="continue the interrupted run in RUN_DIR")
    r.add_argument("--out", help="run directory (default runs/<name>_<UTC time>)")
    r.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                   help="override a config value (TOML syntax), repeatable")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=_cmd_run)
    st = sub.add_parser("status", help="complete / running / interrupted / failed, chunks and layers done")
    st.add_argument("run_dir")
    st.set_defaults(func=_cmd_status)
    s = sub.add_parser("stats", help="pattern statistics of a run directory: stats.csv, stats.png")
    s.add_argument("run_dir", help="a run directory (runs/<name>_<time>) or its dataset/")
    s.set_defaults(func=_cmd_stats)
    t = sub.add_parser("theory1d", help="1D model: closed forms vs the spring chain, Figs. 3-4")
    t.add_argument("--out", default="runs/theory1d", help="output directory (default runs/theory1d)")
    t.add_argument("--quick", action="store_true", help="fewer spacings (for a smoke test)")
    t.add_argument("--quiet", action="store_true")
    t.set_defaults(func=_cmd_theory1d)
    b = sub.add_parser("bench", help="measure the speed/accuracy trade of the numerical settings")
    b.add_argument("which", choices=["accuracy", "speed", "dataset", "checkpoint", "expert"])
    b.add_argument("--out", help="output directory (default runs/bench-<which>)")
    b.add_argument("--quick", action="store_true", help="small sizes, for CI")
    b.add_argument("--whole-run", action="store_true",
                   help="speed: also run the Fig. 7 scene to C = 10 once per solver backend, and whole runs of "
                        "a batch against its layers alone at n = 40, 60, 100 (full mode; minutes)")
    b.add_argument("--pairs", type=int, help="expert: torchcrack/expert pairs of whole runs (default 2; quick 1)")
    b.add_argument("--quiet", action="store_true")
    b.set_defaults(func=_cmd_bench)
    f = sub.add_parser("figures", help="the paper's 2D figures, first breaks and crack speeds (runs what is missing)")
    f.add_argument("--out", default="runs/figures", help="output directory (default runs/figures)")
    f.add_argument("--quick", action="store_true", help="reduced lattices and C_end (minutes; for CI)")
    f.add_argument("--only", nargs="+", metavar="FIG", help="figures to make (default all): fig07 fig08_10 fig09 "
                   "fig11 fig12_15 fig16_17 fig18 firstbreak crackspeed")
    f.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="override every run's config, repeatable")
    f.add_argument("--quiet", action="store_true")
    f.set_defaults(func=_cmd_figures)
    return p


def _on_sigterm(signum, frame):
    from .rundir import Terminated
    raise Terminated(f"signal {signum}")


def main(argv: list[str] | None = None) -> int:
    from . import rundir
    args = parser().parse_args(argv)
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        return args.func(args)
    except rundir.Terminated:
        print("torchcrack: terminated", file=sys.stderr)
        return 128 + signal.SIGTERM
    except KeyboardInterrupt:
        print("torchcrack: interrupted", file=sys.stderr)
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
