"""How much of a run torchcrack.loop.ahead takes: calls, steps taken ahead against all accepted steps, and
the CPU those calls cost, for B layers of the Fig. 7 scene (default settings, no snapshots).

    OMP_NUM_THREADS=1 python benchmarks/ahead_share.py [N] [C_END] [B]      # defaults 100 10 1

SLIP_WIDTH=<entries> in the environment sets ``Tuning.ahead_slip_width`` (default ``ahead.SLIP_WIDTH``;
e.g. 65536: the slipping steps of an n = 100 layer run ahead too, as they did before that gate).

Results: docs/performance.md, "Calm steps taken ahead" (whole runs).
"""
import math, os, sys, time, warnings

import torch

import torchcrack as tc
from torchcrack.loop.settings import Tuning
from torchcrack.loop import ahead

torch.set_num_threads(1)
warnings.simplefilter("ignore")
n = int(sys.argv[1]) if len(sys.argv) > 1 else 100
C_end = float(sys.argv[2]) if len(sys.argv) > 2 else 10.0
B = int(sys.argv[3]) if len(sys.argv) > 3 else 1
count = dict(calls=0, taken=0, cpu=0.0)
real = ahead.run_ahead


def counted(*a, **k):
    t = time.process_time()
    got = real(*a, **k)
    count.update(calls=count["calls"] + 1, taken=count["taken"] + int(got.taken.sum()),
                 cpu=count["cpu"] + time.process_time() - t)
    return got


ahead.run_ahead = counted
tuning = Tuning(ahead_slip_width=int(os.environ.get("SLIP_WIDTH", ahead.SLIP_WIDTH)))
lat = tc.make_lattice("random", n, 10 * math.sqrt(2), 0.5, 0)
t = time.process_time()
r = tc.simulate(lat, tc.Layers.of(1.0, 0.01, [0.5] * B), tc.Settings(C_end=C_end), tuning=tuning)
cpu = time.process_time() - t
steps = int(r.state.steps.sum())
print(f"n = {n}, B = {B}, to C = {C_end:g}: {count['taken']} of {steps} accepted steps taken ahead in "
      f"{count['calls']} calls, {count['cpu']:.2f} s of {cpu:.2f} s CPU; broken {r.n_broken.tolist()}")
