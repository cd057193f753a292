"""Command line: a thin layer over the library calls.

  torchcrack run [CONFIG|SCENE] [--out DIR] [--set section.key=value ...] -> torchcrack.run.rundir.run
  torchcrack scenes [--copy NAME [DEST]]                              -> torchcrack.run.scenes
  torchcrack run [CONFIG] --resume RUN_DIR [--set ...]               -> torchcrack.run.rundir.resume
  torchcrack run CONFIG --out RUN_DIR --resume                       -> torchcrack.run.rundir.resume (starts or continues)
  torchcrack status RUN_DIR                                          -> torchcrack.run.runstatus.read
  torchcrack stats RUN_DIR (or RUN_DIR/dataset)                        -> torchcrack.run.runstats.write
  torchcrack theory1d [--out DIR] [--quick]                           -> torchcrack.oned.report.write_report
  torchcrack bench accuracy|speed|dataset|checkpoint|expert [--quick] [--whole-run] [--pairs N] [--out DIR]
                                                  -> torchcrack.bench.{accuracy,speed,dataset_cost,checkpoint,versus}.run
  torchcrack figures [--quick] [--only FIG ...] [--out DIR] [--set ...] -> torchcrack.paper.figures.make
  torchcrack measure IMAGE_OR_FOLDER... [--pixel-size S] [--out DIR]  -> torchcrack.data.compare.measure_files
  torchcrack compare A B [--out DIR]                                  -> torchcrack.data.compare.compare
Exit codes: 0 success (a complete run resumed: nothing to do), 1 a run failed (or its directory
cannot be written, or this writer lost its lock), 2 bad input (config, arguments, a changed config
on resume, a run that cannot fit, an occupied or live run directory), 141 stdout closed (a pipe),
130 interrupted (Ctrl-C), 143 terminated (SIGTERM); both write checkpoints first.
"""
from __future__ import annotations

import argparse
import signal
import sys
import threading

from . import __version__
from .base import paths


class ProgressBar:
    """The run's progress on stderr through tqdm: mean C reached of C_end, triangles broken,
    layers finished, chunks done, elapsed time and tqdm's ETA (redrawn on a TTY, else a line
    every 10 s). Called with the dicts :func:`torchcrack.run.rundir.run` reports."""

    def __init__(self, stream=sys.stderr):
        from tqdm import tqdm
        tty = stream.isatty()
        self.bar = tqdm(total=1.0, file=stream, mininterval=0.25 if tty else 10.0, leave=True, dynamic_ncols=tty,
                        bar_format="{percentage:3.0f}%|{bar}| {desc} [{elapsed}<{remaining}]")

    def __call__(self, info: dict) -> None:
        chunks = f", chunks {info['chunks_done']}/{info['chunks']}" if info.get("chunks", 1) > 1 else ""
        self.bar.set_description_str(f"C {info['C']:.3f}/{info['C_end']:g}, broken {info['broken']}, "
                                     f"layers {info['done']}/{info['layers']}{chunks}", refresh=False)
        self.bar.update(min(max(info["C"] / info["C_end"], 0.0), 1.0) - self.bar.n)

    def close(self) -> None:
        self.bar.close()


def _layers(n: int) -> str:
    return f"{n} layer" + ("s" if n != 1 else "")


def _cmd_run(args) -> int:
    from pathlib import Path

    from .run import budget, config, rundir, runlock, scenes
    resume = args.resume if isinstance(args.resume, str) else args.out if args.resume else None
    if args.resume is True and args.out is None:
        print("torchcrack: error: --resume without a RUN_DIR needs --out RUN_DIR", file=sys.stderr)
        return 2
    if args.config is None and resume is None:
        args.config = scenes.DEFAULT          # `torchcrack run` alone: the default scene
    if args.config is not None:
        args.config = str(scenes.find(args.config))     # a file, or a shipped scene by name
    if isinstance(args.resume, str) and args.out is not None and Path(args.out) != Path(args.resume):
        print(f"torchcrack: error: --out {args.out} and --resume {args.resume} name two directories",
              file=sys.stderr)
        return 2
    try:
        cfg = config.load(args.config, args.set or []) if args.config is not None else None
        if cfg is None and args.set and paths.config(Path(resume)).exists():
            cfg = config.load(paths.config(Path(resume)), args.set)
        if cfg is not None:
            est = budget.check(cfg)
            if est.work >= budget.LARGE_WORK and not args.quiet:
                print(f"torchcrack: {est.line()}", file=sys.stderr)
        before = rundir.manifest_of(resume) if resume is not None and Path(resume).is_dir() else None
    except (config.ConfigError, budget.BudgetError, rundir.NotARunError) as e:
        print(f"torchcrack: error: {e}", file=sys.stderr)
        return 2
    bar = ProgressBar() if not args.quiet else None
    try:
        if resume is not None:
            out = rundir.resume(resume, cfg, progress=bar)
        else:
            out = rundir.run(cfg, args.out, progress=bar)
    except (FileExistsError, config.ConfigError, runlock.LockedError, budget.BudgetError,
            rundir.NotARunError) as e:
        print(f"torchcrack: error: {e}", file=sys.stderr)
        return 2
    except (runlock.LostError, rundir.RunDirError, OSError) as e:    # another writer's now; full or unwritable
        print(f"torchcrack: error: {e}", file=sys.stderr)
        return 1
    finally:
        if bar:
            bar.close()
    manifest = rundir.manifest_of(out)
    if rundir.finished(before) and manifest.get("resumes") == before.get("resumes"):   # a requeue: nothing done
        print(f"{out}: {manifest['status']} already ({_layers(manifest['layers'])}); nothing to do")
    else:
        for note in manifest.get("resumes", [])[-1:]:
            if resume is not None and note.get("stale_lock"):
                print(f"torchcrack: note: took over a stale lock ({note['stale_lock']})", file=sys.stderr)
        ds = manifest.get("dataset") or {}
        data = (f"; dataset: {ds['samples']} samples ({', '.join(f'{k} {v}' for k, v in ds['splits'].items())}), "
                f"{ds['uncracked_layers']} layers uncracked at their last snapshot, {ds['rows_missing_stats']} rows "
                f"missing a statistic (see the card)") if "splits" in ds else ""
        print(f"{out}: {manifest['status']} in {manifest['wall_seconds']:.1f} s ({_layers(manifest['layers'])}){data}")
    if manifest["status"] != "complete":
        print(f"torchcrack: error: {manifest.get('error')}", file=sys.stderr)
        return 1
    return 0


def _cmd_scenes(args) -> int:
    from .run import scenes
    if args.copy:
        name, dest = args.copy[0], args.copy[1] if len(args.copy) > 1 else "."
        try:
            print(scenes.copy(name, dest))
        except (FileNotFoundError, FileExistsError) as e:
            print(f"torchcrack: error: {e}", file=sys.stderr)
            return 2
        return 0
    width = max(len(n) for n in scenes.names())
    for n in scenes.names():
        print(f"{n:<{width}}  {scenes.summary(n)}{'  (the default)' if n == scenes.DEFAULT else ''}")
    return 0


def _cmd_status(args) -> int:
    from .run import runstatus
    try:
        st = runstatus.read(args.run_dir)
    except (OSError, ValueError) as e:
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
    from .run import reader, runstats
    try:
        df = runstats.write(args.run_dir)
    except FileNotFoundError as e:
        print(f"torchcrack: error: {e}", file=sys.stderr)
        return 2
    print(runstats.summary(df))
    print(f"{reader.run_dir_of(args.run_dir)}: stats.csv ({len(df)} snapshots), stats.png")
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
    from .run import config
    from .paper import figures
    log = (lambda line: print(line, file=sys.stderr)) if not args.quiet else (lambda line: None)
    try:
        made = figures.make(args.out, quick=args.quick, only=args.only, overrides=tuple(args.set or ()), log=log)
    except (config.ConfigError, ValueError, FileExistsError) as e:
        print(f"torchcrack: error: {e}", file=sys.stderr)
        return 2
    print(f"{args.out}: " + ", ".join(f"{k} ({len(v['images'])} images)" for k, v in made.items()))
    return 0


def _image_options(args) -> dict:
    return dict(threshold=args.threshold, invert=args.invert, min_area=args.min_area, close=args.close,
                separate=args.separate)


def _cmd_measure(args) -> int:
    from .data import compare
    files, missing = compare.expand(args.images)
    for msg in missing:
        print(f"torchcrack: error: {msg}", file=sys.stderr)
    try:
        s = compare.measure_files(files, 1.0 if args.pixel_size is None else args.pixel_size, progress=not args.quiet and len(files) > 1,
                                  **_image_options(args))
    except (ValueError, ImportError) as e:
        print(f"torchcrack: error: {e}", file=sys.stderr)
        return 2
    for _, msg in s.errors:
        print(f"torchcrack: error: {msg}", file=sys.stderr)
    written = compare.write_measure(s, args.out)
    print(f"{args.out}: {', '.join(p.name for p in written.values())} ({len(s.table)} images measured"
          f"{f', {len(s.errors) + len(missing)} failed' if s.errors or missing else ''})")
    return 2 if s.errors or missing else 0


def _cmd_compare(args) -> int:
    from .data import compare
    opts = _image_options(args)
    try:
        sets = [compare.measure_set(src, args.pixel_size, progress=not args.quiet, **opts) for src in (args.a, args.b)]
    except (FileNotFoundError, ValueError, ImportError) as e:
        print(f"torchcrack: error: {e}", file=sys.stderr)
        return 2
    failed = [msg for s in sets for _, msg in s.errors]
    for msg in failed:
        print(f"torchcrack: error: {msg}", file=sys.stderr)
    if not all(len(s.table) for s in sets):
        print(f"torchcrack: error: nothing measured in {' and '.join(s.name for s in sets if not len(s.table))}",
              file=sys.stderr)
        return 2
    table = compare.compare(*sets)
    compare.write_compare(table, *sets, args.out)
    print(table[["statistic", "kind", "distance", "mean_a", "mean_b"]].to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print(f"{args.out}: compare.csv, compare.png, a.csv ({len(sets[0].table)} images), b.csv ({len(sets[1].table)} images)")
    return 2 if failed else 0


def _add_image_options(q) -> None:
    q.add_argument("--pixel-size", type=float, help="side of a pixel in the units of areas and lengths "
                   "(default 1; a dataset's own L / resolution for compare)")
    q.add_argument("--threshold", type=float, help="crack = pixel value > THRESHOLD (default: nonzero)")
    q.add_argument("--invert", action="store_true", help="cracks are the dark pixels")
    q.add_argument("--min-area", type=int, default=16, help="smallest cell, pixels (default 16)")
    q.add_argument("--close", type=int, default=0, help="close crack gaps up to 2 CLOSE pixels first (default 0)")
    q.add_argument("--separate", type=int, default=0,
                   help="cells joined only through a neck under 2 SEPARATE + 1 pixels are two (default 0)")
    q.add_argument("--quiet", action="store_true", help="no progress bar")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="torchcrack", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"torchcrack {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="simulate the layers of a config into a run directory")
    r.add_argument("config", nargs="?", help="TOML config file, or a shipped scene by name (torchcrack scenes; "
                   "default: quick); with --resume, checked against the run's own config.toml")
    r.add_argument("--resume", metavar="RUN_DIR", nargs="?", const=True,
                   help="continue the run in RUN_DIR (or in --out): a finished run is left as it is (exit 0 "
                        "if complete), a directory with no run yet is started from CONFIG; so one command line "
                        "serves every requeue: torchcrack run CONFIG --out DIR --resume")
    r.add_argument("--out", help="run directory (default runs/<name>_<UTC time>)")
    r.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                   help="override a config value (TOML syntax), repeatable")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=_cmd_run)
    sc = sub.add_parser("scenes", help="list the shipped scenes (ready configs), or copy one to edit it")
    sc.add_argument("--copy", nargs="+", metavar=("NAME", "DEST"), help="copy scene NAME to DEST (default: here)")
    sc.set_defaults(func=_cmd_scenes)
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
    me = sub.add_parser("measure", help="pattern statistics of crack images: measure.csv, measure.png")
    me.add_argument("images", nargs="+", metavar="IMAGE_OR_FOLDER")
    me.add_argument("--out", default="runs/measure", help="output directory (default runs/measure)")
    _add_image_options(me)
    me.set_defaults(func=_cmd_measure)
    co = sub.add_parser("compare", help="two sets of patterns (datasets, run dirs, image folders) compared")
    co.add_argument("a")
    co.add_argument("b")
    co.add_argument("--out", default="runs/compare", help="output directory (default runs/compare)")
    _add_image_options(co)
    co.set_defaults(func=_cmd_compare)
    return p


def _on_sigterm(signum, frame):
    from .run.rundir import Terminated
    raise Terminated(f"signal {signum}")


def main(argv: list[str] | None = None) -> int:
    from .run import config, rundir
    args = parser().parse_args(argv)
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        code = args.func(args)
        sys.stdout.flush()               # here, where a closed pipe is caught, not at the interpreter's exit
        return code
    except BrokenPipeError:              # `torchcrack status DIR | head -1`: the reader has gone
        import os
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())    # no second error at exit
        return 128 + signal.SIGPIPE
    except config.ConfigError as e:      # a run directory's own config.toml, read by any command
        print(f"torchcrack: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:                 # an output folder that cannot be made or written, by any command
        print(f"torchcrack: error: {e}", file=sys.stderr)
        return 1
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
