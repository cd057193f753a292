"""A whole run from a config into a run directory: the library calls behind ``torchcrack run``.

A run directory's files are written by torchcrack.run.runfiles (every file atomically but the
series parts, which are appended and cut back to their checkpointed length on resume); their paths
are torchcrack.base.paths', what each holds is docs/rundir.md's, and torchcrack.run.reader reads them.

The sweep is cut into chunks (torchcrack.run.chunk); each runs in segments of about
``checkpoint_seconds`` on an executor (torchcrack.run.executor); after each segment this
process alone appends its rows, writes its snapshots and then its checkpoint. A run
killed at any moment is continued by :func:`resume`; its outputs are then byte for byte
those of a run never stopped (manifest.json aside: times, pids, resumes).
"""
from __future__ import annotations

import dataclasses
import json
import os
import platform
import signal
import sys
import threading
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ..base.version import __version__
from ..base import atomic, faults, paths
from . import budget, checkpoint, chunk as chunk_mod, config as config_mod, executor as executor_mod, runfiles, runlock
from ..data import writer as dataset
from .chunk import Chunk
from ..loop.settings import Status

# keys that say how a run is executed, not what it computes: they may change on resume
HOW_KEYS = {"run.executor", "run.scheduler", "run.threads", "run.checkpoint_seconds", "run.name"}


class RunDirError(RuntimeError):
    """The run directory cannot be written (full, read-only); one line."""


class NotARunError(RunDirError):
    """The directory holds no run that can be continued (bad input, not a failure); one line."""


class Terminated(KeyboardInterrupt):
    """SIGTERM (a job scheduler, ``kill``): unwound like Ctrl-C after the checkpoints are written."""


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def default_out(cfg: config_mod.Config, root: str | Path = "runs") -> Path:
    """runs/<name>_<UTC timestamp>: a new directory per run."""
    return Path(root) / f"{cfg.run.name}_{datetime.now(timezone.utc):%Y%m%d-%H%M%S}"


def _settings_diff(old: config_mod.Config, new: config_mod.Config) -> list[str]:
    """``table.key`` of every value that differs between two configs, less the HOW_KEYS."""
    out = []
    for table in config_mod.TABLES:
        a, b = dataclasses.asdict(getattr(old, table)), dataclasses.asdict(getattr(new, table))
        out += [f"{table}.{k}" for k in a if a[k] != b.get(k) and f"{table}.{k}" not in HOW_KEYS]
    return out


def _set_quietly(token) -> None:
    try:
        token.set()
    except Exception:        # its process is gone too (a SIGTERM to the whole group): nobody to tell
        pass


class _Signals:
    """SIGINT / SIGTERM set a flag (and the executor's stop token) instead of unwinding at once:
    the running segments end at their next pass and are checkpointed. A second signal unwinds."""

    def __init__(self):
        self.got: int | None = None
        self.token = None
        self.executor = None
        self.previous: dict = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self.previous[s] = signal.signal(s, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.got is not None:
            raise Terminated(f"signal {signum}") if signum == signal.SIGTERM else KeyboardInterrupt()
        self.got = signum
        if self.executor is not None:
            self.executor.stopping = True
        if self.token is not None:
            # from another thread: a pool's token is a manager proxy and Dask's a
            # distributed.Event, whose calls must not run inside one this thread was making
            # when the signal came (the connection would be shared, or a lock held)
            threading.Thread(target=_set_quietly, args=(self.token,), name="torchcrack-stop", daemon=True).start()

    def __exit__(self, *exc):
        for s, h in self.previous.items():
            signal.signal(s, h)

    def raise_if_got(self):
        if self.got == signal.SIGTERM:
            raise Terminated(f"signal {self.got}")
        if self.got is not None:
            raise KeyboardInterrupt()


def run(cfg: config_mod.Config, out: str | Path | None = None, *,
        progress: Callable[[dict], None] | None = None) -> Path:
    """Run every member of ``cfg`` and write the run directory; return its path.

    Layers are grouped by lattice seed and cut into chunks of at most ``[run] batch_size``
    (torchcrack.run.chunk); each chunk is one batched :func:`~torchcrack.simulate`, run in
    segments of ``[run] checkpoint_seconds`` on ``[run] executor`` with ``[run] workers``.
    A layer's results do not depend on the chunking or the executor.
    ``progress`` is called with ``{"C": mean C reached, "C_end", "broken": total broken
    triangles, "done": finished layers, "layers", "chunks_done", "chunks"}`` as the run goes.
    Raises budget.BudgetError (before anything is allocated) for a run that cannot fit this machine,
    FileExistsError if ``out`` holds anything but what :func:`vacant` allows (the message says
    what to do), runlock.LockedError while another writer is alive, runlock.LostError when this
    writer was stopped so long that another took the directory over (it then writes nothing
    more). A layer whose state turns non-finite fails with that reason. SIGINT / SIGTERM write the
    running chunks' checkpoints, mark the manifest ``interrupted`` and raise
    KeyboardInterrupt / :class:`Terminated`; :func:`resume` continues such a run.
    """
    budget.check(cfg)                 # before anything is allocated: one line for what cannot fit
    cfg = resolved(cfg)
    out = Path(out) if out is not None else default_out(cfg)
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"run directory {str(out)!r} is an existing file; choose another --out")
    if out.exists() and not vacant(out):
        raise FileExistsError(_occupied(out))
    out.mkdir(parents=True, exist_ok=True)
    lock = runlock.acquire(out)
    try:
        if not vacant(out):           # another writer started here between the look and the lock
            raise FileExistsError(_occupied(out))
        for d in [out, *sorted(p for p in out.rglob("*") if p.is_dir())]:
            atomic.remove_stale_temporaries(d)       # what a kill before the manifest left
        for d in (paths.SNAPSHOTS, paths.REMOVALS, paths.CHECKPOINTS) + ((paths.IMAGES,) if cfg.run.images else ()):
            (out / d).mkdir(exist_ok=True)
        with atomic.replace(paths.config(out), before_rename=lock.check) as f:
            f.write(config_mod.to_toml(cfg))
        manifest = runfiles.Manifest(out, dict(
            torchcrack=__version__, torch=torch.__version__, numpy=np.__version__,
            python=platform.python_version(), platform=platform.platform(), command=" ".join(sys.argv),
            start=_now(), end=None, wall_seconds=None, layers=len(cfg.members()),
            torch_threads=cfg.run.threads or torch.get_num_threads(), status="running",
            writer=dict(pid=os.getpid(), host=runlock.host()), heartbeat=time.time(), resumes=[],
            **(dict(stale_lock=lock.taken_over) if lock.taken_over else {}),
            **config_mod.run_notes(cfg.run.settings(), [m["tau"] for m in cfg.members()]),  # solver, auto choices
            plan=chunk_mod.LAYOUT,          # how members are dealt to chunks (chunk.plan)
            **(dict(dataset=dict(status="incomplete", path="dataset")) if dataset.wanted(cfg) else {})),
            guard=lock.check)
        return _drive(cfg, out, manifest, lock, progress)
    finally:
        lock.release()


# what a run directory may hold before its manifest: a kill between the lock and the manifest
# leaves these (the lock, the resolved config, empty folders, temporary files), nothing of value
_BEFORE_MANIFEST = {paths.LOCK, paths.CONFIG}


def vacant(out: str | Path) -> bool:
    """True when ``out`` holds no run: missing, empty, or only what a kill before its manifest leaves
    (a run lock, the resolved config.toml, empty folders, temporary files). Such a directory is
    started by :func:`run` (its stale lock taken over) and by :func:`resume` given a config."""
    out = Path(out)
    if not out.exists():
        return True
    if not out.is_dir():
        return False
    for p in out.rglob("*"):
        rel = p.relative_to(out)
        if p.is_dir() or p.name.startswith(".") and ".tmp" in p.name:
            continue
        if len(rel.parts) == 1 and p.name in _BEFORE_MANIFEST:
            continue
        return False
    return True


def manifest_of(out: str | Path) -> dict | None:
    """The manifest of run directory ``out`` as a dict; None where it has none; NotARunError where
    it is unreadable or not a run's."""
    out = Path(out)
    try:
        data = json.loads(paths.manifest(out).read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as e:          # a folder, not UTF-8, not JSON
        raise NotARunError(f"{str(out)!r} is not a resumable run directory: its manifest.json is "
                          f"unreadable ({type(e).__name__}: {e})") from None
    if not isinstance(data, dict) or not isinstance(data.get("status"), str):
        raise NotARunError(f"{str(out)!r} is not a resumable run directory: its manifest.json is not a run's")
    return data


def finished(manifest: dict | None) -> bool:
    """A run that has ended for good: complete, or failed with every chunk done (never rerun)."""
    if not manifest or manifest.get("status") not in ("complete", "failed"):
        return False
    chunks = manifest.get("chunks") or {}
    return chunks.get("done") == chunks.get("total")


def _occupied(out: Path) -> str:
    """Why :func:`run` does not start in ``out``, and what to do instead."""
    try:
        man = manifest_of(out)
    except NotARunError:
        man = {}
    if man is None:
        return (f"run directory {str(out)!r} exists and holds files that are not a run's; "
                f"choose another --out")
    if finished(man):
        grow = ""
        try:
            if config_mod.load(paths.config(out)).sweep.samples >= 1:
                grow = (f", or grow its random design in place: `torchcrack run --resume {out} "
                        f"--set sweep.samples=N`")
        except config_mod.ConfigError:
            pass
        return (f"run directory {str(out)!r} holds a finished run ({man['status']}); a finished run is never "
                f"overwritten: choose a new --out{grow}")
    return (f"run directory {str(out)!r} holds an unfinished run ({man.get('status')}); continue it with "
            f"`torchcrack run --resume {out}`, or choose another --out")


# [run] keys where 0 means "chosen by resolved()"; a run directory keeps what it chose. A config.toml
# older than the choice lacks the key (loaded as 0): such a run had the old fixed defaults
AUTO_KEYS = {"workers": 1, "batch_size": 16}


def resolved(cfg: config_mod.Config) -> config_mod.Config:
    """``cfg`` with its automatic choices made; any other value as it is.

    - ``[run] workers = 0``: :func:`torchcrack.run.executor.auto_workers` of its layers, the sites of
      its first seed's lattice, C_end and the cores (this machine's; with ``executor = "dask"``
      and a ``scheduler``, the threads of that cluster's workers).
    - ``[run] batch_size = 0``: :func:`torchcrack.run.chunk.auto_batch` of those sites.

    A run directory keeps the resolved values in its config.toml: the chunks depend on them, so
    a resume (on any machine) cuts the members as the run did."""
    if cfg.run.workers and cfg.run.batch_size:
        return cfg
    members = cfg.members()
    sites = chunk_mod.lattice_of(cfg.lattice, members[0]["seed"]).n_sites
    workers = cfg.run.workers
    if not workers:
        cores = executor_mod.cluster_cores(cfg.run.scheduler) if executor_mod.CLUSTERED[cfg.run.executor] and cfg.run.scheduler else None
        workers = executor_mod.auto_workers(len(members), sites, cfg.run.C_end, cores)
    batch = cfg.run.batch_size or chunk_mod.auto_batch(sites)
    return dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, workers=workers, batch_size=batch))


def recorded_solve(manifest: dict) -> str:
    """The solve method a run directory was made with: its manifest's, CG for a run made before
    ``run.solve`` existed (its manifest has no "solve")."""
    return manifest.get("solve", "cg")


def solve_method(cfg: config_mod.Config, manifest: dict) -> str:
    """The solve method ``cfg`` asks of the run whose manifest is ``manifest``: its
    ``Settings.linear``, except that ``"auto"`` meant CG for a run made before ``run.solve``
    existed (no "solve" in its manifest, nor in its config.toml)."""
    if "solve" not in manifest and cfg.run.solve == "auto":
        return recorded_solve(manifest)
    return cfg.run.settings().linear


def config_diff(stored: config_mod.Config, cfg: config_mod.Config, manifest: dict) -> list[str]:
    """``table.key`` of every value ``cfg`` changes against the run's own config.toml (``stored``),
    less the HOW_KEYS; ``run.solve`` as the method each means (the manifest records the run's,
    like its solver backend), so that "auto" and the method it resolves to are one; a key of
    AUTO_KEYS at 0 (auto) asks for whatever value the run resolved to."""
    auto = {f"run.{k}" for k in AUTO_KEYS if not getattr(cfg.run, k)}
    out = [k for k in _settings_diff(stored, cfg) if k != "run.solve" and k not in auto]
    if solve_method(cfg, manifest) != recorded_solve(manifest):
        out.append("run.solve")
    return out


def resume(out: str | Path, cfg: config_mod.Config | None = None, *,
           progress: Callable[[dict], None] | None = None) -> Path:
    """Continue the run in ``out``, or start it: one call for every requeue of a batch job.

    - A run that has finished (complete, or failed with every chunk done) is left as it is:
      nothing is written, and ``out`` is returned (:func:`finished` of its manifest tells which).
    - An interrupted or killed run is continued; finished chunks are not rerun.
    - A random design is grown in place by a ``cfg`` whose only change is a larger ``[sweep]
      samples``: the first layers' files stay byte for byte, the new layers are those a fresh run
      of the larger design makes, and the tables, splits, statistics and card are rewritten.
    - A directory that holds no run yet (missing, empty, or what a kill before the manifest
      leaves: :func:`vacant`) is started by :func:`run`, from ``cfg`` or else from the
      config.toml the kill left.

    ``cfg``, when given, must equal the run's config.toml but for the keys that only say
    how the run executes (HOW_KEYS: executor, scheduler, threads, checkpoint_seconds, name);
    those are taken from ``cfg``. Raises config.ConfigError naming the first changed key,
    NotARunError for a directory that is no run directory, runlock.LockedError while another
    writer is alive, budget.BudgetError for a run that cannot fit (when it starts one).
    """
    out = Path(out)
    data = manifest_of(out) if out.is_dir() else None
    if data is None:
        if not vacant(out):
            raise NotARunError(f"{str(out)!r} is not a run directory (no manifest.json, and files that are "
                              f"not a run's)")
        if cfg is None:
            if not paths.config(out).exists():
                raise NotARunError(f"{str(out)!r} holds no run yet: start it with `torchcrack run CONFIG "
                                  f"--out {out} --resume`")
            cfg = config_mod.load(paths.config(out))
        return run(cfg, out, progress=progress)
    try:
        stored = config_mod.load(paths.config(out))
        old = {k: v for k, v in AUTO_KEYS.items() if not getattr(stored.run, k)}
        stored = dataclasses.replace(stored, run=dataclasses.replace(stored.run, **old)) if old else stored
    except config_mod.ConfigError as e:
        raise NotARunError(f"{str(out)!r} is not a resumable run directory ({e})") from None
    if cfg is not None:
        changed = config_diff(stored, cfg, data)
        if _growth(stored, cfg, changed):
            changed = []
        if changed:
            key = changed[0]
            t, k = key.split(".")
            has = recorded_solve(data) if key == "run.solve" else getattr(getattr(stored, t), k)
            raise config_mod.ConfigError(
                f"config changed since the run started: [{t}] {k} = {getattr(getattr(cfg, t), k)!r}, "
                f"the run directory has {has!r}" +
                (f" (and {len(changed) - 1} more)" if len(changed) > 1 else ""))
        # automatic keys: what the run resolved to (its chunks), not what this machine would choose
        kept = {k: getattr(stored.run, k) for k in AUTO_KEYS if not getattr(cfg.run, k)}
        stored = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, **kept)) if kept else cfg
    layers = len(stored.members())
    if finished(data) and layers == data.get("layers"):
        return out                    # a requeue of a finished run: nothing to do, nothing written
    try:
        solver = config_mod.run_notes(stored.run.settings(), [m["tau"] for m in stored.members()])["solver"]
    except ValueError as e:
        raise config_mod.ConfigError(str(e)) from None
    if data.get("solver", solver) != solver:     # "auto" picks the best installed backend: not the same here
        raise config_mod.ConfigError(f"[run] solver = {stored.run.solver!r} is {solver!r} here, the run used "
                                     f"{data['solver']!r}; install it or resume with --set run.solver=...")
    lock = runlock.acquire(out)
    try:
        data = manifest_of(out)           # as the last writer left it, now that none is live
        if finished(data) and layers == data.get("layers"):
            return out
        if layers != data.get("layers"):  # a design grown: its config first, then the stage it adds
            with atomic.replace(paths.config(out), before_rename=lock.check) as f:
                f.write(config_mod.to_toml(stored))
            data["stages"] = plan_stages(data, layers)
        # every folder: the dataset's rows, masks and fields are written atomically too
        for d in [out, *sorted(p for p in out.rglob("*") if p.is_dir())]:
            atomic.remove_stale_temporaries(d)
        for d in (paths.SNAPSHOTS, paths.REMOVALS, paths.CHECKPOINTS) + ((paths.IMAGES,) if stored.run.images else ()):
            (out / d).mkdir(exist_ok=True)
        note = dict(at=_now(), pid=os.getpid(), host=runlock.host(), previous_status=data.get("status"),
                    previous_wall_seconds=data.get("wall_seconds"))
        if lock.taken_over:
            note["stale_lock"] = lock.taken_over
        if layers != data.get("layers"):
            note["grown"] = [data.get("layers"), layers]
        data.update(status="running", end=None, error=None, writer=dict(pid=os.getpid(), host=runlock.host()),
                    heartbeat=time.time(), resumes=data.get("resumes", []) + [note], layers=layers)
        return _drive(stored, out, runfiles.Manifest(out, data, guard=lock.check), lock, progress)
    finally:
        lock.release()


def _drive(cfg: config_mod.Config, out: Path, manifest: runfiles.Manifest, lock: runlock.Lock,
           progress: Callable[[dict], None] | None) -> Path:
    """Run (or continue) every chunk of ``cfg`` in ``out``; the one writer of the directory."""
    members, asked = cfg.members(), cfg
    if cfg.run.factored and manifest.data.get("solver"):
        # tasks run with the backend this run resolved: a worker with another "best installed"
        # one fails loudly (not installed) instead of computing other numbers
        cfg = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, solver=manifest.data["solver"]))
    # the solve method the run started with, as its solver (a run older than run.solve used CG)
    cfg = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, solve=recorded_solve(manifest.data)))
    chunks = plan(members, cfg, manifest.data)
    n_layers, C_end = len(members), cfg.run.C_end
    results: dict[int, dict] = {}
    ckpts: dict[int, dict | None] = {}
    sizes = {}                            # seed -> (sites, triangles), from the run's lattice files
    final = runfiles.read_results(out)    # members.csv's finished layers: their chunk's last checkpoint was saved
    for c in chunks:                      # what a previous writer left: finished chunks and checkpoints
        if c.seed not in sizes:
            sizes[c.seed] = runfiles.lattice_sizes(out, c.seed, members[0]["seed"])
        if all(m["member"] in final for m in c.members):
            # finished (its checkpoints are gone once a run completes: a grown design, or a kill
            # after they were removed); its rows are in series.csv or its part
            results.update({m["member"]: final[m["member"]] for m in c.members})
            continue
        ck = _checkpoint(out, c, cfg, manifest, *sizes[c.seed])
        part = paths.series_part(out, c.index)
        if ck is not None and ck["done"]:
            results.update(ck["results"])
            continue
        ckpts[c.index] = ck
        if part.exists() or ck is not None:       # rows after the checkpoint are made again
            with open(part, "ab") as f:
                f.truncate(ck["series_bytes"] if ck is not None else 0)
    manifest.update(chunks=dict(total=len(chunks), done=len(chunks) - len(ckpts)))
    lock.start(also=manifest.beat)
    seeds = list(dict.fromkeys(m["seed"] for m in members))
    snaps = runfiles.Snapshots(out, cfg)
    summary: dict[int, tuple] = {c.index: (C_end * len(c.members), sum(r["n_broken_final"] for m in c.members
                                  for r in [results[m["member"]]]), len(c.members))
                                 for c in chunks if c.index not in ckpts}

    def tell():
        if progress is None:
            return
        live = dict(summary)
        live.update({k: v for k, v in ex.progress().items() if k in ckpts})
        progress(dict(C=sum(v[0] for v in live.values()) / max(1, n_layers), C_end=C_end,
                      broken=sum(v[1] for v in live.values()), done=sum(v[2] for v in live.values()),
                      layers=n_layers, chunks_done=len(chunks) - len(ckpts), chunks=len(chunks)))

    by_index = {c.index: c for c in chunks}
    try:
        with _Signals() as sig, executor_mod.make(cfg.run.executor, cfg.run.workers, cfg.run.scheduler) as ex:
            sig.token, sig.executor = ex.stop, ex
            if isinstance(ex, executor_mod.InProcess):
                ex.listener = tell
            # built by the snapshot writer, which keeps one seed's (memory stays flat): in
            # reverse, so that it keeps the first seed's, whose snapshots come first; every
            # file is written here, before any chunk runs, for readers of an unfinished run
            for seed in reversed(seeds):
                lat = snaps.lattice(seed)
                if seed == seeds[0]:
                    runfiles.save_lattice(paths.lattice(out, seed, seed), lat)
                if len(seeds) > 1:
                    runfiles.save_lattice(paths.lattice_seed(out, seed), lat)
            runfiles.write_members(out, members, results)
            # at most ex.capacity chunks in flight, so that each keeps its process (and its factors)
            waiting = list(ckpts)

            def start_next():
                if waiting and sig.got is None:
                    k = waiting.pop(0)
                    ex.submit(k, chunk_mod.advance, cfg, by_index[k], ckpts[k], cfg.run.checkpoint_seconds,
                              ex.stop, ex.report(k))

            for _ in range(ex.capacity):
                start_next()
            interrupt = None
            for k, res in ex.completed():
                if isinstance(res, BaseException):
                    if sig.got is not None:
                        continue           # a segment cut by the signal: its last checkpoint stands
                    raise res
                c = by_index[k]
                ex.progress().pop(k, None)         # the segment's end is newer than its reports
                interrupt = interrupt or res.pop("interrupt", None)
                finished = chunk_mod.results(c, res) if res["done"] else None
                _record(out, c, res, snaps, finished, lock.check)
                if finished is not None:
                    results.update(finished)
                    summary[k] = (C_end * len(c.members), sum(r["n_broken_final"] for r in finished.values()),
                                  len(c.members))
                    del ckpts[k]
                    runfiles.write_members(out, members, results)
                    manifest.update(chunks=dict(total=len(chunks), done=len(chunks) - len(ckpts)))
                    faults.point("chunk-done")
                    if interrupt is None:
                        start_next()
                else:
                    ckpts[k] = res
                    st = checkpoint.state_from(res["state"])
                    summary[k] = chunk_mod.progress_of(st, len(cfg.run.settings().targets()))
                    if sig.got is None and interrupt is None:
                        ex.submit(k, chunk_mod.advance, cfg, c, res, cfg.run.checkpoint_seconds, ex.stop,
                                  ex.report(k))
                tell()
            if interrupt is not None:
                raise interrupt
            sig.raise_if_got()
        lock.check()                    # the finishing writes below are this writer's only
        runfiles.merge_series([paths.series_part(out, c.index) for c in chunks if paths.series_part(out, c.index).exists()],
                      paths.series(out))
        failed = sorted(m for m, r in results.items() if not Status.parse(r["status"]).complete)
        for c in chunks:                 # the checkpoints, their .prev and any set aside (the manifest notes why)
            ck = paths.checkpoint(out, c.index)
            for p in (ck, checkpoint.previous_of(ck)):
                p.unlink(missing_ok=True)
                p.with_name(p.name + ".rejected").unlink(missing_ok=True)
        (out / paths.CHECKPOINTS).rmdir()
        # written by _finish, after the dataset's tables: a kill while they are written must not
        # leave a manifest that says "complete" beside a half-written dataset
        ended = dict(status="complete" if not failed else "failed",
                     error=None if not failed else f"members {failed} failed: {results[failed[0]]['status']}")
    except runlock.LostError:
        raise                            # another writer owns the directory now: write nothing more
    except KeyboardInterrupt as e:
        _finish(out, asked, members, results, manifest, status="interrupted",
                error=f"{type(e).__name__}: {e}".rstrip(": "))
        raise
    except OSError as e:
        _finish(out, asked, members, results, manifest, status="interrupted", error=f"{type(e).__name__}: {e}")
        raise RunDirError(f"cannot write the run directory {str(out)!r}: {e}; its last checkpoints are "
                          f"kept: free space and continue with `torchcrack run --resume {out}`") from e
    except BaseException as e:
        _finish(out, asked, members, results, manifest, status="failed", error=f"{type(e).__name__}: {e}")
        raise
    _finish(out, asked, members, results, manifest, **ended)
    return out


def _finish(out: Path, cfg: config_mod.Config, members: list[dict], results: dict, manifest: runfiles.Manifest,
            **changes) -> None:
    """The last manifest of this writer (and the dataset's tables, complete or not)."""
    try:
        final = dict(manifest.data, **changes)      # on disk only once the dataset is written too
        faults.point("finishing")
        if dataset.wanted(cfg):
            final["wall_seconds"] = manifest.elapsed()     # the card's time to generate
            _finish_dataset(out, cfg, members, results, final)
        keys = dict.fromkeys((*changes, "status", "error", "dataset"))      # in a fixed order
        manifest.update(**{k: final[k] for k in keys if k in final}, end=_now())
    except (OSError, runlock.LostError):
        pass                         # the directory is full (the error says so already), or not ours


def _finish_dataset(out: Path, cfg: config_mod.Config, members: list[dict], results: dict, manifest: dict) -> None:
    """Write the dataset's tables and card; a failure here fails a run that had completed."""
    try:
        prov = dict(manifest, hardware=_hardware())
        manifest["dataset"] = dataset.finalize(out, cfg, members, results, manifest["status"] == "complete",
                                               config_mod.to_toml(cfg), prov)
    except Exception as e:
        manifest["dataset"] = dict(status="incomplete", path="dataset", error=f"{type(e).__name__}: {e}")
        if manifest["status"] == "complete":
            manifest.update(status="failed", error=f"dataset: {type(e).__name__}: {e}")


def plan_stages(manifest: dict, layers: int) -> list[int]:
    """The manifest's ``stages`` with a last one of ``layers`` samples (see :func:`plan`)."""
    stages = list(manifest.get("stages") or [int(manifest.get("layers") or layers)])
    return stages + [layers] if stages[-1] < layers else stages


def plan(members: list[dict], cfg: config_mod.Config, manifest: dict) -> list[Chunk]:
    """The run's chunks (torchcrack.run.chunk.plan), numbered on across the stages of its design.

    A random design grown from N1 to N2 samples (:func:`resume` with a larger ``[sweep] samples``)
    keeps the chunks of its first N1 members and plans members N1 .. N2 - 1 apart, so that no
    finished layer is run again; the manifest's ``stages`` lists each stage's sample count. A run
    directory made before the layout was recorded keeps its contiguous chunks."""
    stages = plan_stages(manifest, len(members))     # config.toml grown, the manifest not yet: a kill between
    out, start = [], 0
    for end in stages:
        for c in chunk_mod.plan(members[start:end], cfg.run.batch_size, cfg.run.workers,
                                manifest.get("plan", "contiguous")):
            out.append(dataclasses.replace(c, index=len(out)))
        start = end
    return out


def _growth(stored: config_mod.Config, cfg: config_mod.Config, changed: list[str]) -> bool:
    """Whether the only change ``cfg`` makes to the run's config is a random design's larger
    ``[sweep] samples`` (a design grown in place); ConfigError for one made smaller."""
    if changed != ["sweep.samples"] or stored.sweep.samples < 1 or cfg.sweep.samples < 1:
        return False
    if cfg.sweep.samples < stored.sweep.samples:
        raise config_mod.ConfigError(f"[sweep] samples = {cfg.sweep.samples} is fewer than the run's "
                                     f"{stored.sweep.samples}: a design grows, never shrinks")
    return True


def _checkpoint(out: Path, c: Chunk, cfg: config_mod.Config, manifest: runfiles.Manifest,
                sites: int | None, triangles: int | None) -> dict | None:
    """The chunk's checkpoint that passes its digest and schema (the last, else ``.prev``), or None
    (the chunk starts from the beginning). A rejected file is set aside as ``<name>.rejected``
    (until the run completes) and the manifest notes it, and what was done instead."""
    path = paths.checkpoint(out, c.index)
    ck, rejected = checkpoint.load_checked(path, [m["member"] for m in c.members], sites=sites,
                                           triangles=triangles, dtype=cfg.run.settings().torch_dtype)
    for p, reason in rejected:
        aside = p.with_name(p.name + ".rejected")
        os.replace(p, aside)
        manifest.note(at=_now(), chunk=c.index, rejected=str(aside.relative_to(out)), reason=reason,
                      then="took the previous checkpoint" if ck is not None else
                      "started the chunk again from its beginning")
    return ck


def _hardware() -> str:
    """CPU model and cores of this machine, for the dataset card (no path, no host name)."""
    return f"{executor_mod.cpu_model()}, {os.cpu_count()} cores, {platform.system()} {platform.machine()}"


def _record(out: Path, c: Chunk, res: dict, snaps: runfiles.Snapshots, finished: dict | None,
            guard: Callable[[], None]) -> None:
    """Write one segment: its rows, its snapshots, then its checkpoint (the commit point).
    ``finished``: the chunk's :func:`chunk.results` when its last segment, else None. ``guard``
    (the lock's check) runs first and again before the checkpoint's rename."""
    guard()
    part = paths.series_part(out, c.index)
    rows, shots, removed = res.pop("rows"), res.pop("snapshots"), res.pop("removals")
    res["series_bytes"] = runfiles.append_rows(part, c, rows)
    faults.point("rows-written")
    for local, data in shots:
        snaps.write(c.members[local], data)
    runfiles.write_removals(out, c, removed, (res["state"]["broke_step"] >= 0).sum(-1).numpy())
    res["members"] = [m["member"] for m in c.members]
    payload = res
    if finished is not None:         # a finished chunk keeps its results, not its state
        payload = dict(chunk=res["chunk"], done=True, status=res["status"], members=res["members"],
                       series_bytes=res["series_bytes"], segment=res["segment"], results=finished)
    checkpoint.save(paths.checkpoint(out, c.index), payload, guard=guard)
    faults.point("checkpoint-saved")
