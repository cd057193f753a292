"""Wall ms per layer-trial of bench speed's calm and cracking windows at each torch thread count, twice,
one JSON line per window. Run without OMP_NUM_THREADS. Results: docs/performance.md, "Workers and threads".

    python benchmarks/threads_passes.py 1,2 40,100 1,16        # threads, ns, batches
"""
import sys, os, dataclasses, json, math, time, warnings
import torch
from torchcrack import make_lattice
from torchcrack.operator import build
from torchcrack.bench import speed
warnings.simplefilter("ignore")
th = [int(x) for x in sys.argv[1].split(",")]
for n in [int(x) for x in sys.argv[2].split(",")]:
    p = dataclasses.replace(speed.FULL, passes=60)
    lat = make_lattice("random", n, p.L, 0.5, 0); op = build(lat)
    calm, crack = speed.warm_states(lat, op, p)
    for B in [int(x) for x in sys.argv[3].split(",")]:
        for kind, st, passes in (("calm", calm, 60), ("crack", crack, 12)):
            pp = dataclasses.replace(p, passes=passes)
            for rep in range(2):
                for t in th:
                    torch.set_num_threads(t)
                    w = speed.window(op, speed.spread_layers(pp, B), speed.repeat(st, B), pp)
                    print(json.dumps(dict(n=n, B=B, kind=kind, threads=t, ms=round(1e3 * w["wall"] / max(w["solves"], 1), 3))), flush=True)
