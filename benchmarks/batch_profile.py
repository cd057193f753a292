"""cProfile of B layers of the Fig. 7 scene at n from C = 0 to C_END in one simulate call (the first B
of speed.spread_layers(p, 2): B = 1 is the first layer alone, B = 2 both in one batch), top 28 by
own time. Run the two side by side to see where a batch's extra cost goes.

    OMP_NUM_THREADS=1 python benchmarks/batch_profile.py 1 1.5 [n] & OMP_NUM_THREADS=1 python benchmarks/batch_profile.py 2 1.5 [n]

Results: docs/performance.md, "Batch size and the cache" (where a batch of 2 at n = 100 loses).
"""
import cProfile, pstats, sys, time, warnings

import torch

from torchcrack import Layers, Settings, make_lattice, simulate
from torchcrack.bench import speed

warnings.simplefilter("ignore")
torch.set_num_threads(1)
B, C_end = int(sys.argv[1]), float(sys.argv[2])
n = int(sys.argv[3]) if len(sys.argv) > 3 else 100
p = speed.FULL
lat = make_lattice("random", n, p.L, 0.5, 0)
both = speed.spread_layers(p, 2)
layers = Layers.of(*([float(x) for x in getattr(both, k)[:B]] for k in ("mu", "tau", "Cs")))
pr = cProfile.Profile()
c = time.process_time()
pr.enable()
r = simulate(lat, layers, Settings(C_end=C_end))
pr.disable()
print(f"B = {B}, n = {n}, C_end = {C_end:g}: {time.process_time() - c:.1f} s CPU, steps {r.state.steps.tolist()}, "
      f"solves {r.solves}, broken {r.n_broken.tolist()}")
pstats.Stats(pr).sort_stats("tottime").print_stats(28)
