"""Issue 10 item 3: a long run on a small lattice with the default settings, and whether a pass keeps its cost.

One layer of the Fig. 7 parameters (mu = 1, tau = TAU, default 0.01, Cs = 0.5) on the random lattice
at n and side L (default: n = 10, L = 7, seed 5, the lattice of ``tests/test_extremes.py``), with
``Settings(C_end=C_END)`` and nothing else changed, timed by segments of C: the wall time, the
accepted steps and the ms per step of each segment, how many of those steps kept their extrapolated
guess (no solve: ``cg_iters`` 0) and in how many every site slipped (the layer slides), and the whole
run's wall time (the loop, ``Result.wall_seconds``) and peak RSS. A per-step cost that grows along the run (a recorder that
copies what it holds, a mask that grows) shows as a rising last column.

    OMP_NUM_THREADS=1 python benchmarks/long_run.py [N] [C_END] [SEGMENT] [L] [SEED] [TAU]
    # defaults 10 100 10 7 5 0.01; tau = 1e-6: ... 10 2 1 7 5 1e-6

Results: docs/performance.md, "Long runs and tiny tau".
"""
import resource
import sys
import time
import warnings

import torch

import torchcrack as tc

torch.set_num_threads(1)
n = int(sys.argv[1]) if len(sys.argv) > 1 else 10
C_end = float(sys.argv[2]) if len(sys.argv) > 2 else 100.0
segment = float(sys.argv[3]) if len(sys.argv) > 3 else 10.0
L = float(sys.argv[4]) if len(sys.argv) > 4 else 7.0
seed = int(sys.argv[5]) if len(sys.argv) > 5 else 5
tau = float(sys.argv[6]) if len(sys.argv) > 6 else 0.01
lat = tc.make_lattice("random", n, L, 0.5, seed)
marks = []          # (C reached, wall, steps) at each segment boundary crossed
edge = [segment]
t0 = time.perf_counter()


def progress(st):
    C = float(st.C[0])
    while C >= edge[0] - 1e-12:
        marks.append((edge[0], time.perf_counter() - t0, int(st.steps[0])))
        edge[0] += segment


with warnings.catch_warnings():      # tiny tau: the automatic exact factor says so; the run is the point here
    warnings.simplefilter("ignore", tc.TorchcrackWarning)
    res = tc.simulate(lat, tc.Layers.of(1.0, tau, 0.5), tc.Settings(C_end=C_end), progress=progress)
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(f"n = {n}, L = {L:g}, seed {seed}, tau = {tau:g} ({lat.n_sites} sites, {lat.n_triangles} triangles), default Settings(C_end={C_end:g}): "
      f"{res.wall_seconds:.1f} s in the loop, {int(res.state.steps[0])} accepted steps, {res.solves} solves, "
      f"{int(res.n_broken[0])} broken, status {res.status[0]}, peak RSS {rss:.0f} MiB")
print("| C | wall s | steps | ms per step | guess kept | every site slipping |")
print("|---|---|---|---|---|---|")
ser = res.series
prev = (0.0, 0.0, 0)
for C, wall, steps in marks:
    dw, ds = wall - prev[1], steps - prev[2]
    seg = (ser["C"] > prev[0]) & (ser["C"] <= C)
    kept, sliding = int((ser["cg_iters"][seg] == 0).sum()), int((ser["n_slip"][seg] == lat.n_sites).sum())
    print(f"| {prev[0]:g}-{C:g} | {dw:.1f} | {ds} | {1e3 * dw / max(ds, 1):.3f} | {kept} | {sliding} |")
    prev = (C, wall, steps)
