"""ms per layer-trial of the calm and cracking windows of :mod:`torchcrack.bench.speed`, one JSON line per case.

Usage (a script, run by its path so that ``torchcrack`` may come from another checkout, for
side-by-side runs against main: ``PYTHONPATH=/path/to/main python benchmarks/passes.py ...``;
absolute imports only, and only ``speed.warm_states`` / ``speed.window``, which main has too):

    OMP_NUM_THREADS=1 CLOCK=cpu REPS=2 python benchmarks/passes.py 10,40,100 1,16 100 12 [--profile]

ns, batches, calm passes, cracking passes; CLOCK=cpu times the windows by process time instead
of the wall clock (steadier on a shared machine); REPS: best of that many windows; THREADS: torch
threads (default 1; with CLOCK=cpu more threads add up their CPU); --profile prints a cProfile of
one window per case instead (PLINES: how many of its lines, default 18).
"""
import sys, dataclasses, json, math, time, warnings
import torch
from torchcrack import make_lattice, Layers, Settings, simulate
from torchcrack.model.operator import build
from torchcrack.bench import speed
import os, types


def main(argv):
    torch.set_num_threads(int(os.environ.get("THREADS", "1")))
    warnings.simplefilter("ignore")
    if os.environ.get("CLOCK") == "cpu":        # the windows' clock: process time
        speed.time = types.SimpleNamespace(perf_counter=time.process_time)
    ns = [int(x) for x in argv[1].split(",")]; Bs = [int(x) for x in argv[2].split(",")]
    cp = int(argv[3]) if len(argv) > 3 else 100; kp = int(argv[4]) if len(argv) > 4 else 24
    prof = "--profile" in argv
    out = []
    for n in ns:
        p = dataclasses.replace(speed.FULL, passes=cp)
        lat = make_lattice("random", n, p.L, 0.5, 0); op = build(lat)
        calm, crack = speed.warm_states(lat, op, p)
        for B in Bs:
            for kind, st, passes in (("calm", calm, cp), ("crack", crack, kp)):
                pp = dataclasses.replace(p, passes=passes)
                best = math.inf
                for _ in range(1 if prof else int(os.environ.get("REPS", "2"))):
                    if prof:
                        import cProfile, pstats
                        pr = cProfile.Profile(); pr.enable()
                    w = speed.window(op, speed.spread_layers(pp, B), speed.repeat(st, B), pp)
                    if prof:
                        pr.disable(); print(f"=== n={n} B={B} {kind}"); pstats.Stats(pr).sort_stats("tottime").print_stats(int(os.environ.get("PLINES", "18")))
                    best = min(best, 1e3 * w["wall"] / max(w["solves"], 1))
                out.append(dict(n=n, B=B, kind=kind, ms=best, solves=w["solves"]))
                print(json.dumps(out[-1]), flush=True)


if __name__ == "__main__":
    main(sys.argv)
