"""The users' workload (issue 26 item 1): a dataset design run by torchcrack beside the single-layer
expert script on the same parameter points, CPU and wall time per layer.

Rows, each a fresh subprocess (or two) timed from here (wall; user + system CPU of the children):
- ``torchcrack, default executor``: ``torchcrack run CONFIG`` as a user runs it (workers auto);
- ``torchcrack, one process``: the same with ``--set run.workers=1``;
- ``expert, one process``: ``torchcrack.bench.expert.simulate`` (numpy + one CHOLMOD factor, a rank-3
  downdate per break, one solve per trial) on each member's lattice and parameters, one after another;
- ``expert, 2 processes``: the members split in two halves, run side by side (the wall-time bar);
- with ``--baseline CHECKOUT``, first ``baseline checkout, default executor``: the same run with
  another checkout's torchcrack (PYTHONPATH), the before of a change measured beside its after.
``--rows`` picks the rows (``default,one,expert,expert2``: a long design without its slowest). With
``--scaling PNG``, instead of the table, how the cost per layer grows: the design at n = 20, 40 and 60
to its C_end, and at its n to C_end = 1 and 2 (snapshots past C_end dropped), each point the default
executor beside the expert's one and two processes, a table and a log-log plot to PNG. With
``--batches``, the loop alone on the first chunk's layers repeated to each batch size: what a pass
costs whatever its batch, and what a layer adds (its factor solves, its breaks, the rest).
With ``--split``, one more run of one process under cProfile, and where its CPU goes (the loop, the
factor solves, segment writes, dataset samples, their statistics and PNGs, the dataset's finishing,
start-up); the pool's share is the default row's CPU less the one-process row's, printed below the
table. ``--split`` then prints the floor: the run made again in one process with clocks on what no
faster pass can shrink (its factor solves and products with S and K, made again back to back, warm in
the cache; its downdates, segment writes, checkpoints and the dataset's finishing, as they cost in the
run), against the expert row's CPU (its run, timed in the same process and minute, and its process's
start-up); the same floor with the solves and products at their cost in the run (a lockstep batch
takes its B factors in turn each pass, the pass's other traffic between), and with the solves taken in
turn from B factors back to back (nothing between); and the expert's own split: its factor solves and
downdates, timed inside its run, and as many of its strain products, warm. CPU counts
every process of a run: this script makes itself the subreaper of its descendants, so a pool's fork
server (which the run leaves behind as it ends) and its workers are counted too.
torchcrack also writes its snapshots, images and dataset; the expert script only simulates. The
ratio columns compare CPU per layer with the expert's one process, and wall time with the expert's
two processes. Needs scikit-sparse (CHOLMOD) for the expert.

    python benchmarks/dataset_workload.py [CONFIG] [--set KEY=VALUE ...] [--baseline CHECKOUT] [--split]
                                          [--rows default,one,expert,expert2] [--repeat K]
                                                        # default configs/dataset_small.toml
    python benchmarks/dataset_workload.py --split --repeat 0      # the profile and the floor alone
    python benchmarks/dataset_workload.py [CONFIG] --scaling docs/img/dataset_scaling.png
    python benchmarks/dataset_workload.py [CONFIG] --batches 8,16,32   # the loop's CPU against its batch
    python benchmarks/dataset_workload.py -- CMD ...    # wall and CPU of one command, every process counted
"""
from __future__ import annotations

import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time

# what the inline scripts below share: the design's chunks and the expert script over members
PRELUDE = r"""
import collections, sys, time, torch
torch.set_num_threads(1)
from torchcrack.run import config
from torchcrack.run.chunk import lattice_of, plan, auto_batch
from torchcrack.bench import expert


def chunks(cfg):
    # the design's chunks in one process, as `torchcrack run --set run.workers=1` plans them
    members = cfg.members()
    return plan(members, cfg.run.batch_size or auto_batch(lattice_of(cfg.lattice, members[0]["seed"]).n_sites), 1)


def run_expert(cfg, members):
    # expert.simulate on each member's lattice and parameters, one after another: its solves in all
    return sum(expert.simulate(lattice_of(cfg.lattice, m["seed"]), m["mu"], m["tau"], m["Cs"], cfg.run.C_end,
                               dt_max=cfg.run.dt_max, dt_min=cfg.run.dt_min, dt_growth=cfg.run.dt_growth).solves
               for m in members)


def clocked(owner, name, cpu, calls, key, items=lambda args: 1):
    # owner.name (a function, or a method: args then start with self) replaced by one that adds each
    # call's CPU to cpu[key] and items(args) to calls[key]; returns the original, to put back
    fn = getattr(owner, name)
    def call(*a, **k):
        t = time.process_time()
        try:
            return fn(*a, **k)
        finally:
            cpu[key] += time.process_time() - t
            calls[key] += items(a)
    setattr(owner, name, call)
    return fn
"""

# the expert's rows: members k, k + K, ... of the design (argv: CONFIG k K KEY=VALUE ...)
EXPERT = PRELUDE + r"""
cfg = config.load(sys.argv[1], sys.argv[4:])
members = cfg.members()[int(sys.argv[2])::int(sys.argv[3])]
run_expert(cfg, members)
print(len(members))
"""


def _subreaper() -> bool:
    """Make this process the reaper of its orphaned descendants (Linux prctl PR_SET_CHILD_SUBREAPER),
    so that their CPU reaches RUSAGE_CHILDREN. A pool's processes are forked by a fork server whose
    parent is the run, which ends before its server: the server, with its reaped workers' CPU, is then
    this process's to wait for, instead of init's."""
    import ctypes
    try:
        return ctypes.CDLL(None, use_errno=True).prctl(36, 1, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


SUBREAPER = sys.platform == "linux" and _subreaper()


def timed(commands: list[list[str]], env: dict | None = None, cwd: str | None = None) -> tuple[float, float]:
    """(wall, CPU) seconds of the commands run side by side, CPU summed over their process trees
    (every descendant, the orphans this subreaper adopts included)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    procs = [subprocess.Popen(c, stdout=subprocess.DEVNULL, env=env, cwd=cwd) for c in commands]
    for p in procs:
        if p.wait() != 0:
            raise SystemExit(f"failed: {' '.join(p.args)}")
    wall = time.perf_counter() - t0
    while True:                        # the adopted orphans (a fork server, a resource tracker) end
        try:
            os.waitpid(-1, 0)
        except ChildProcessError:
            break
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main() -> None:
    import argparse
    from torchcrack.run import config
    if not SUBREAPER:
        print("note: not a subreaper here (Linux only): a pool's CPU may be undercounted", file=sys.stderr)
    if sys.argv[1:2] == ["--"]:           # time one command: python benchmarks/dataset_workload.py -- CMD ...
        wall, cpu = timed([sys.argv[2:]])
        print(f"wall {wall:.1f} s, CPU {cpu:.1f} s (user + system, every process)")
        return
    ap = argparse.ArgumentParser(description="a dataset design by torchcrack beside the expert script")
    ap.add_argument("config", nargs="?", default="configs/dataset_small.toml")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="config overrides for every row (e.g. lattice.n=20)")
    ap.add_argument("--repeat", type=int, default=2,
                    help="times each row runs, alternating the order (default 2; 0: no table, with --split)")
    ap.add_argument("--split", action="store_true", help="also profile one process and print where its CPU goes")
    ap.add_argument("--baseline", metavar="CHECKOUT",
                    help="another checkout of torchcrack: its default executor as one more row (PYTHONPATH)")
    ap.add_argument("--rows", default=",".join(ROWS), help=f"the rows to run, of {','.join(ROWS)} (default all)")
    ap.add_argument("--scaling", metavar="PNG", help="the cost per layer against n and C_end, plotted to PNG")
    ap.add_argument("--batches", metavar="B,B,...",
                    help="the first chunk's layers repeated to each batch size, one process each: the CPU "
                         "a pass costs whatever its batch and what each layer adds (e.g. 8,16,32)")
    args = ap.parse_args()
    rows = args.rows.split(",")
    if unknown := [r for r in rows if r not in ROWS]:
        raise SystemExit(f"--rows: unknown row {unknown[0]!r}; the rows are {','.join(ROWS)}")
    if args.scaling:
        scaling(args.config, args.set, args.scaling)
        return
    if args.batches:
        batches(args.config, args.set, [int(b) for b in args.batches.split(",")])
        return
    path, sets = args.config, [a for kv in args.set for a in ("--set", kv)]
    layers = len(config.load(path, args.set).members())
    tc = [sys.executable, "-m", "torchcrack", "run", path, "--quiet", *sets]
    expert = [sys.executable, "-c", EXPERT, path]
    runs = []
    if args.baseline:
        # run from the checkout: python -m puts the working directory before PYTHONPATH
        base = os.path.abspath(args.baseline)
        cmd = [sys.executable, "-m", "torchcrack", "run", os.path.abspath(path), "--quiet", *sets]
        runs.append(("baseline checkout, default executor",
                     lambda out: timed([cmd + ["--out", out]], dict(os.environ, PYTHONPATH=base), base)))
    every = {"default": ("torchcrack, default executor", lambda out: timed([tc + ["--out", out]])),
             "one": ("torchcrack, one process", lambda out: timed([tc + ["--out", out, "--set", "run.workers=1"]])),
             "expert": ("expert, one process", lambda out: timed([expert + ["0", "1", *args.set]])),
             "expert2": ("expert, 2 processes", lambda out: timed([expert + [str(k), "2", *args.set] for k in (0, 1)]))}
    runs += [every[r] for r in ROWS if r in rows]
    # the rows forward, then backward: a machine whose speed drifts within minutes shows it in the pairs
    results: dict[str, list] = {name: [] for name, _ in runs}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeat):
            for i, (name, fn) in enumerate(runs if r % 2 == 0 else runs[::-1]):
                out = os.path.join(tmp, f"r{r}-{i}")
                results[name].append(fn(out))
                shutil.rmtree(out, ignore_errors=True)
    if args.repeat:                   # --repeat 0 --split: the profile and the floor alone
        print(f"{path} {' '.join(args.set)}: {layers} layers; CPU ratio against the expert's one process, "
              f"wall ratio against its two, of the same repetition (rows forward, then backward: a / b / ...)")
        print("| run | wall s | CPU s | wall s per layer | CPU s per layer | CPU ratio | wall ratio |")
        print("|---|---|---|---|---|---|---|")
        nan = [float("nan")] * args.repeat
        cpu_bar = [c / layers for _, c in results["expert, one process"]] if "expert" in rows else nan
        wall_bar = [w / layers for w, _ in results["expert, 2 processes"]] if "expert2" in rows else nan
        j = lambda xs, f: " / ".join(f"{x:{f}}" for x in xs)
        for name, got in results.items():
            wall, cpu = [w for w, _ in got], [c for _, c in got]
            print(f"| {name} | {j(wall, '.1f')} | {j(cpu, '.1f')} | {j([w / layers for w in wall], '.2f')} | "
                  f"{j([c / layers for c in cpu], '.2f')} | "
                  f"{j([c / layers / b for c, b in zip(cpu, cpu_bar)], '.2f')} | "
                  f"{j([w / layers / b for w, b in zip(wall, wall_bar)], '.2f')} |")
        if "default" in rows and "one" in rows:
            pool = [d[1] - o[1] for d, o in zip(results["torchcrack, default executor"],
                                                results["torchcrack, one process"])]
            print(f"\nThe pool's CPU over one process: {j(pool, '.1f')} s")
    if args.split:
        split(path, sets)


ROWS = ("default", "one", "expert", "expert2")
# the points of --scaling: n at the design's C_end, and C_end at the design's n
NS, C_ENDS = (20, 40, 60), (1.0, 2.0)


def scaling(path: str, sets: list[str], png: str) -> None:
    """CPU and wall per layer of the default executor and the expert at n = NS (the design's C_end) and
    at C_end = C_ENDS (its n): a table and a plot to ``png``."""
    from torchcrack.run import config
    from torchcrack.run.chunk import lattice_of
    base = config.load(path, sets)
    points = [(n, base.run.C_end) for n in NS] + [(base.lattice.n, c) for c in C_ENDS if c < base.run.C_end]
    got = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, (n, C_end) in enumerate(points):
            snaps = [c for c in base.run.snapshots if c <= C_end] or [C_end]
            pt = sets + [f"lattice.n={n}", f"run.C_end={C_end}", f"run.snapshots={snaps}"]
            cfg = config.load(path, pt)
            layers = len(cfg.members())
            sites = lattice_of(cfg.lattice, cfg.members()[0]["seed"]).n_sites
            args = [a for kv in pt for a in ("--set", kv)]
            ours = timed([[sys.executable, "-m", "torchcrack", "run", path, "--quiet", *args,
                           "--out", os.path.join(tmp, f"p{i}")]])
            one = timed([[sys.executable, "-c", EXPERT, path, "0", "1", *pt]])
            two = timed([[sys.executable, "-c", EXPERT, path, str(k), "2", *pt] for k in (0, 1)])
            got.append(dict(n=n, sites=sites, C_end=C_end, layers=layers, wall=ours[0] / layers,
                            cpu=ours[1] / layers, expert_cpu=one[1] / layers, expert_wall2=two[0] / layers))
    print(f"{path} {' '.join(sets)}: CPU and wall s per layer, default executor against the expert")
    print("| n | sites | C_end | layers | CPU s per layer | expert CPU s per layer | CPU ratio | "
          "wall s per layer | expert, 2 processes, wall s per layer | wall ratio |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for g in got:
        print(f"| {g['n']} | {g['sites']} | {g['C_end']:g} | {g['layers']} | {g['cpu']:.2f} | {g['expert_cpu']:.2f} | "
              f"{g['cpu'] / g['expert_cpu']:.2f} | {g['wall']:.2f} | {g['expert_wall2']:.2f} | "
              f"{g['wall'] / g['expert_wall2']:.2f} |")
    plot_scaling(got, base.lattice.n, base.run.C_end, png)
    print(f"\nplot: {png}")


def plot_scaling(got: list[dict], n: int, C_end: float, png: str) -> None:
    """The points of :func:`scaling` (dicts of n, sites, C_end, cpu, wall, expert_cpu, expert_wall2; s per
    layer) as two log-log panels: against sites at ``C_end``, against C_end at ``n``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter, NullFormatter, ScalarFormatter
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for ax, key, pick, label in ((axes[0], "sites", lambda g: g["C_end"] == C_end, f"C_end = {C_end:g}"),
                                 (axes[1], "C_end", lambda g: g["n"] == n, f"n = {n}")):
        pts = sorted((g for g in got if pick(g)), key=lambda g: g[key])
        x = [g[key] for g in pts]
        ax.loglog(x, [g["cpu"] for g in pts], "o-", label="torchcrack, default executor (CPU)")
        ax.loglog(x, [g["expert_cpu"] for g in pts], "s--", label="expert, one process (CPU)")
        ax.loglog(x, [g["wall"] for g in pts], "o:", label="torchcrack, default executor (wall)")
        ax.loglog(x, [g["expert_wall2"] for g in pts], "s:", label="expert, 2 processes (wall)")
        ax.set_xlabel("sites" if key == "sites" else "C_end")
        ax.set_ylabel("s per layer")
        ax.set_title(label)
        ax.grid(True, which="both", alpha=0.3)
        ax.set_xticks(x, [f"{v:g}" for v in x])       # the points themselves, not the decades
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.yaxis.set_major_formatter(ScalarFormatter())
        ax.yaxis.set_minor_formatter(FuncFormatter(lambda v, _: f"{v:g}" if f"{v:.0e}"[0] in "25" else ""))
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(png, dpi=120)


# (label, pstats function key: file suffix, function name) of the one-process split; cumulative times
SPLIT = [("simulate (the loop)", ("loop/stepping.py", "simulate")),
         ("  factor solves", ("linalg/solvers.py", "solve")),
         ("segment writes (rows, snapshots, images, samples)", ("run/rundir.py", "_record")),
         ("  dataset samples (writer.add)", ("data/writer.py", "add")),
         ("    statistics of a snapshot", ("data/statistics.py", "snapshot")),
         ("    PNG images", ("data/writer.py", "write_png")),
         ("dataset finishing (metadata, series, overview, card)", ("run/rundir.py", "_finish")),
         ("the run in all (rundir.run)", ("run/rundir.py", "run"))]


def batches(path: str, sets: list[str], sizes: list[int]) -> None:
    """The loop's CPU against its batch size: the design's first chunk, its layers repeated to B, run by
    ``simulate`` alone in a fresh process per B, with its factor solves and breaks timed inside; then
    the fit CPU = F + B v (least squares): F, what a pass costs whatever its batch, v, what a layer adds.
    Every B runs ahead as the smallest does (``Tuning.ahead_max_width`` raised to the largest batch; by
    default a batch wider than ``ahead.MAX_WIDTH`` never runs ahead), so each takes the same steps.
    The expert runs the chunk's layers (once, not repeated) before and after, as the bar of F and v."""
    import json
    import numpy as np
    got, bar = [], []
    run = lambda *a: json.loads(subprocess.run([sys.executable, "-c", BATCH, path, *a, *sets], check=True,
                                               capture_output=True, text=True).stdout.splitlines()[-1])
    bar.append(run("expert", "0"))                  # the expert on the same layers, before and after
    for B in sizes:
        got.append(run(str(B), str(max(sizes))))
    bar.append(run("expert", "0"))
    print(f"{path} {' '.join(sets)}: the first chunk's layers repeated to B, simulate alone, one process each")
    print("| B | CPU s | CPU s per layer | passes | factor solves | their CPU s | breaks | their CPU s | "
          "the rest, s per layer |")
    print("|---|---|---|---|---|---|---|---|---|")
    for g in got:
        rest = (g["cpu"] - g["solve_s"] - g["break_s"]) / g["B"]
        print(f"| {g['B']} | {g['cpu']:.1f} | {g['cpu'] / g['B']:.2f} | {g['passes']:,} | {g['solves']:,} | "
              f"{g['solve_s']:.1f} | {g['breaks']:,} | {g['break_s']:.1f} | {rest:.2f} |")
    if len(got) > 1:
        Bs = np.array([g["B"] for g in got], float)
        (v, F), *_ = np.linalg.lstsq(np.stack([Bs, np.ones_like(Bs)], 1), np.array([g["cpu"] for g in got]),
                                     rcond=None)
        passes = np.mean([g["passes"] for g in got])
        solve = np.mean([g["solve_s"] / g["B"] for g in got])
        brk = np.mean([g["break_s"] / g["B"] for g in got])
        print(f"\nFit CPU = F + B v: F = {F:.1f} s (about {1e3 * F / passes:.2f} ms a pass whatever its batch), "
              f"v = {v:.2f} s a layer, of which its factor solves {solve:.2f} s, its breaks {brk:.2f} s and "
              f"the rest {v - solve - brk:.2f} s")
        per = [b["cpu"] / b["layers"] for b in bar]
        mean = sum(per) / len(per)
        print(f"The expert on the chunk's {bar[0]['layers']} layers, before and after: {per[0]:.2f} / {per[1]:.2f} s "
              f"a layer. Against their mean: v = {v / mean:.2f}x, F / B = {F / sizes[0] / mean:.2f}x at B = "
              f"{sizes[0]} and {F / sizes[-1] / mean:.2f}x at B = {sizes[-1]}")


def split(path: str, sets: list[str]) -> None:
    """Where one process's CPU goes (cProfile of ``torchcrack run --set run.workers=1``), as shares."""
    import pstats
    with tempfile.TemporaryDirectory() as tmp:
        prof = os.path.join(tmp, "run.prof")
        subprocess.run([sys.executable, "-m", "cProfile", "-o", prof, "-m", "torchcrack", "run", path, "--quiet",
                        *sets, "--set", "run.workers=1", "--out", os.path.join(tmp, "run")],
                       check=True, stdout=subprocess.DEVNULL)
        st = pstats.Stats(prof)
        total = st.total_tt
        cum: dict = {}
        for (file, _, name), (_, _, _, ct, _) in st.stats.items():
            for label, (suffix, fn) in SPLIT:
                if name == fn and file.replace(os.sep, "/").endswith(suffix):
                    cum[label] = cum.get(label, 0.0) + ct
    print(f"\nWhere one process's CPU goes (cProfile, {total:.1f} s under the profiler):")
    print("| part | s | share |")
    print("|---|---|---|")
    for label, _ in SPLIT:
        v = cum.get(label, 0.0)
        print(f"| {label} | {v:.1f} | {v / total:.0%} |")
    rest = total - cum.get("the run in all (rundir.run)", 0.0)
    print(f"| start-up (imports, config, the command line) | {rest:.1f} | {rest / total:.0%} |")
    subprocess.run([sys.executable, "-c", FLOOR, path, *sets[1::2]], check=True)


# one batch size of --batches: simulate alone on the first chunk's layers, repeated to B; prints a JSON line
BATCH = PRELUDE + r"""
import itertools, json
from torchcrack.run.chunk import _operator
from torchcrack.model.state import Layers
from torchcrack.loop.stepping import simulate, MemoryRecorder
from torchcrack.loop.settings import Tuning
from torchcrack.linalg import precond
cfg = config.load(sys.argv[1], sys.argv[4:])
first = chunks(cfg)[0]
if sys.argv[2] == "expert":
    t = time.process_time()
    run_expert(cfg, first.members)
    print(json.dumps(dict(cpu=time.process_time() - t, layers=len(first.members))))
    sys.exit()
B = int(sys.argv[2])
ms = list(itertools.islice(itertools.cycle(first.members), B))
settings = cfg.run.settings()
layers = Layers.of([m["mu"] for m in ms], [m["tau"] for m in ms], [m["Cs"] for m in ms], dtype=settings.torch_dtype)
op = _operator(cfg, first.seed)
cpu, calls = collections.Counter(), collections.Counter()
for cls in (precond._Factors, precond.Woodbury):
    if "_solve" in cls.__dict__:
        clocked(cls, "_solve", cpu, calls, "solve")
for cls in (precond.Downdated, precond.Woodbury):
    clocked(cls, "broke", cpu, calls, "break", lambda a: len(a[1]))     # a: (self, layers, ...)
passes = [0]
# every B runs ahead as the smallest would (ahead.MAX_WIDTH stops a wide batch): the same steps in the loop
width = max(op.n_triangles, op.n_unknowns)
tuning = Tuning(ahead_max_width=max(Tuning().ahead_max_width, int(sys.argv[3]) * width))
t = time.process_time()
simulate(op, layers, settings, recorder=MemoryRecorder(), tuning=tuning,
         progress=lambda st: passes.__setitem__(0, passes[0] + 1))
print(json.dumps(dict(B=B, cpu=time.process_time() - t, passes=passes[0], solve_s=cpu["solve"],
                      solves=calls["solve"], break_s=cpu["break"], breaks=calls["break"])))
"""


# the floor (--split): what this run cannot do without, timed, against the expert's whole run in the same
# process and minute. The run itself first, one process (run.workers = 1), in this process, with clocks on
# its factor solves, downdates, products with S and K, segment writes, checkpoints and the dataset's
# finishing; then the expert's run with clocks on its solves and downdates; then the run's factor solves
# and products again, back to back (warm in the cache: what they cost at the least). CHOLMOD.
FLOOR = PRELUDE + r"""
startup = time.process_time()        # the expert row's start-up: its process's interpreter and imports
import os, tempfile
import numpy as np
from torchcrack.run import rundir, checkpoint
from torchcrack.model import breaking, operator, stiffness
from torchcrack.linalg import solvers
path = sys.argv[1]
cfg = config.load(path, [*sys.argv[2:], "run.workers=1"])
members = cfg.members()
lat = lattice_of(cfg.lattice, members[0]["seed"])
cpu, calls = collections.Counter(), collections.Counter()
kept = [(owner, name, clocked(owner, name, cpu, calls, key)) for owner, name, key in (
    (solvers.Cholmod, "solve", "solves"), (solvers.Cholmod, "downdate", "downdates"),
    (checkpoint, "save", "checkpoints"), (rundir, "_record", "segment writes"), (rundir, "_finish", "finishing"),
    (breaking, "strongest", "passes"))]     # breaking.strongest: once a pass
# each product's matrix and column count, to make them again back to back
shapes, mats, spmm = collections.Counter(), {}, operator.spmm
def counted(A, X):
    mats[id(A)] = A
    shapes[(id(A), X.shape[1])] += 1
    t = time.process_time()
    try:
        return spmm(A, X)
    finally:
        cpu["products"] += time.process_time() - t
operator.spmm = stiffness.spmm = counted
with tempfile.TemporaryDirectory() as tmp:
    t = time.process_time()
    rundir.run(cfg, os.path.join(tmp, "run"))
    ours = time.process_time() - t
operator.spmm = stiffness.spmm = spmm
for owner, name, fn in kept:
    setattr(owner, name, fn)
# the expert's own factor solves and downdates, timed inside its run
spent = {"solve_A": 0.0, "update_inplace": 0.0}
make = expert._factor
def timed(K, name):
    F = make(K, name)
    def clock(fn):
        def call(*a, **k):
            t = time.process_time()
            out = getattr(F, fn)(*a, **k)
            spent[fn] += time.process_time() - t
            return out
        return call
    return type("Timed", (), {fn: staticmethod(clock(fn)) for fn in spent})()
expert._factor = timed
t = time.process_time()
own_solves = run_expert(cfg, members)
whole = time.process_time() - t
bar = whole + startup                # the expert row's CPU: its run and its process's start-up
expert._factor = make
md = expert.model(np.asarray(lat.points), np.asarray(lat.triangles), np.asarray(lat.tri_area),
                  np.asarray(lat.site_area))
# the run's solves and products again, back to back: one factor of the unbroken K, the recorded matrices
op = operator.build(lat, torch.float64)
Fk = solvers.Cholmod(stiffness.assemble(op, float(members[0]["mu"])))
b = np.random.default_rng(0).standard_normal(op.n_unknowns)
t = time.process_time()
for _ in range(calls["solves"]):
    Fk.solve(b)
warm_solves = time.process_time() - t
# the same solves taken in turn from B factors (copies: a batch's B layers each own one), nothing between
B = max(len(c.members) for c in chunks(cfg))
ring = [Fk.copy() for _ in range(B)]
t = time.process_time()
for i in range(calls["solves"]):
    ring[i % B].solve(b)
ring_solves = time.process_time() - t
del ring
rng = np.random.default_rng(1)
# by shape, whatever the chunk's lattice: S is (3M, 2N), K (2N, 2N), S^T (2N, 3M), and 3M > 2N
kind = lambda A: "S" if A.shape[0] > A.shape[1] else "K" if A.shape[0] == A.shape[1] else "S^T"
warm = collections.Counter()       # by matrix: S (the trials' strains), K (the guess tests), S^T (loads)
made = collections.Counter()
for (key, k), n in shapes.items():
    X = torch.from_numpy(rng.standard_normal((mats[key].shape[1], k)))
    t = time.process_time()
    for _ in range(n):
        spmm(mats[key], X)
    warm[kind(mats[key])] += time.process_time() - t
    made[kind(mats[key])] += n
warm_products = sum(warm.values())
t = time.process_time()
for _ in range(own_solves):
    md.S @ b
tq = time.process_time() - t
writes = cpu["segment writes"] - cpu["checkpoints"]
floor = {f"its {calls['solves']:,} factor solves, back to back (warm in the cache)": warm_solves,
         f"its {made['S']:,} products with S (the trials' strains), back to back": warm["S"],
         f"its {made['K'] + made['S^T']:,} products with K (the guess tests) and S^T (loads), back to back":
             warm["K"] + warm["S^T"],
         f"its {calls['downdates']:,} downdates (in the run)": cpu["downdates"],
         "segment writes: rows, snapshots, removals, dataset samples (in the run)": writes,
         f"its {calls['checkpoints']:,} checkpoints (in the run)": cpu["checkpoints"],
         "the dataset's finishing (in the run)": cpu["finishing"]}
total = sum(floor.values())
print(f"\nThe floor: what this run does that a faster pass cannot shrink, against the expert row's CPU in this "
      f"process ({bar:.1f} s: its run {whole:.1f} s and its start-up {startup:.1f} s)")
print("| part | CPU s | x the expert |")
print("|---|---|---|")
for name, v in floor.items():
    print(f"| {name} | {v:.1f} | {v / bar:.2f} |")
print(f"| **the floor** | **{total:.1f}** | **{total / bar:.2f}** |")
# the solves and products as the run paid for them: its B factors taken in turn, the pass's traffic between
cold = total - warm_solves - warm_products + cpu["solves"] + cpu["products"]
print(f"| the floor with the solves and products at their cost in the run ({1e6 * cpu['solves'] / calls['solves']:.0f} "
      f"µs a solve, against {1e6 * warm_solves / calls['solves']:.0f} back to back) | {cold:.1f} | {cold / bar:.2f} |")
print(f"| the floor with the solves taken in turn from {B} factors, back to back ({1e6 * ring_solves / calls['solves']:.0f} "
      f"µs a solve) | {total - warm_solves + ring_solves:.1f} | {(total - warm_solves + ring_solves) / bar:.2f} |")
print(f"| the run (one process, in this one, its start-up not counted; in it the solves took {cpu['solves']:.1f} s "
      f"and the products {cpu['products']:.1f} s) | {ours:.1f} | {ours / bar:.2f} |")
a, d = spent["solve_A"], spent["update_inplace"]
rest = whole - a - d - tq
left = 0.6 * bar - total
print(f"\n0.6x the expert leaves {left:.1f} s ({0.6 - total / bar:.2f}x) above the floor for the rest: "
      f"the trial's arithmetic, the step control, the series rows and the calm chain, on which the run spends "
      f"{ours - total:.1f} s ({(ours - total) / bar:.2f}x): over its {calls['passes']:,} passes, {1e3 * left / calls['passes']:.2f} "
      f"ms a pass left, against {1e3 * (ours - total) / calls['passes']:.2f} ms spent.")
print(f"Inside the expert's run: its {own_solves:,} factor solves {a:.1f} s ({a / bar:.2f}x), its downdates "
      f"{d:.1f} s ({d / bar:.2f}x); as many one-column strain products, warm, {tq:.1f} s ({tq / bar:.2f}x); "
      f"its numpy arithmetic, step control and downdate matrices {rest:.1f} s ({rest / bar:.2f}x)")
"""


if __name__ == "__main__":
    main()
