"""K layers of the Fig. 7 scene (Cs 0.4, 0.48, ...) to C_end at n, in batches of each size given, in
one process, twice in alternating order: CPU s per layer, and whether the broken counts agree (they
must: a layer does not depend on its batch mates). Results: docs/performance.md, "Batch size and the cache".

    OMP_NUM_THREADS=1 python benchmarks/batch_cache.py N K C_END B1,B2,...
    OMP_NUM_THREADS=1 python benchmarks/batch_cache.py 100 8 2.0 8,4,1
"""
import math, sys, time, warnings
import torch
import torchcrack as tc

torch.set_num_threads(1)
warnings.simplefilter("ignore")
n, K, C_end = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
sizes = [int(b) for b in sys.argv[4].split(",")]
lat = tc.make_lattice("random", n, 10 * math.sqrt(2), 0.5, 0)
Cs = [0.4 + 0.08 * k for k in range(K)]
ref = None
print(f"n = {n} ({lat.n_sites} sites), {K} layers to C = {C_end:g}")
for order in (sizes, sizes[::-1]):
    for B in order:
        c = time.process_time()
        broken = []
        for i in range(0, K, B):
            r = tc.simulate(lat, tc.Layers.of(1.0, 0.01, Cs[i:i + B]), tc.Settings(C_end=C_end))
            broken += [int(x) for x in r.n_broken]
        t = time.process_time() - c
        ref = ref or broken
        print(f"batch {B}: {t:.1f} s CPU, {t / K:.2f} s per layer, broken {broken}, same as the first: {broken == ref}",
              flush=True)
