"""Issue 10's calm-pass targets against a plain step measured beside them: CPU ms per layer-trial of
torchcrack's calm window (speed.window from C = 0.05, nothing slips or breaks) and per step of the
expert's plain numpy + CHOLMOD script (torchcrack.bench.expert: one solve per step), on the same
lattice, alternating; torchcrack's window the best of REPS. The expert's step is the difference
of two runs (to C = 0.05 and to C = 0.05 + 0.001 STEPS), so its setup and factorization drop out:
the median of REPS such differences (a best-of of a difference would be biased low). Needs
scikit-sparse.

    OMP_NUM_THREADS=1 python benchmarks/calm_plain.py 10,40 1,16 [REPS] [STEPS]

Results: docs/performance.md, "Calm pass against a plain step".
"""
import dataclasses, math, statistics, sys, time, types, warnings

import torch

from torchcrack import make_lattice
from torchcrack.bench import expert, speed
from torchcrack.operator import build

torch.set_num_threads(1)
warnings.simplefilter("ignore")
speed.time = types.SimpleNamespace(perf_counter=time.process_time)    # the windows by CPU time

ns = [int(x) for x in sys.argv[1].split(",")]
Bs = [int(x) for x in sys.argv[2].split(",")]
reps = int(sys.argv[3]) if len(sys.argv) > 3 else 3
steps = int(sys.argv[4]) if len(sys.argv) > 4 else 100
p = dataclasses.replace(speed.FULL, passes=steps)
C0 = speed.CALM_C


def plain_ms(lat) -> float:
    kw = dict(mu=p.mu, tau=p.tau, Cs=p.Cs)
    short, long = expert.simulate(lat, C_end=C0, **kw), expert.simulate(lat, C_end=C0 + 1e-3 * steps, **kw)
    assert long.n_broken == 0 and not long.series["n_slip"].any(), "the window is not calm"
    ms = 1e3 * (long.cpu_s - short.cpu_s) / (long.steps - short.steps)
    if not ms > 0:
        raise SystemExit(f"calm_plain: the plain step timed {ms:.4f} ms (<= 0): raise STEPS")
    return ms


print("| n | sites | B | torchcrack calm ms / layer-trial | plain step ms | ratio |")
print("|---|---|---|---|---|---|")
for n in ns:
    lat = make_lattice("random", n, p.L, 0.5, 0)
    op = build(lat)
    calm, _ = speed.warm_states(lat, op, p)
    best = {B: math.inf for B in Bs}
    plains = []
    for _ in range(reps):
        plains.append(plain_ms(lat))
        for B in Bs:
            w = speed.window(op, speed.spread_layers(p, B), speed.repeat(calm, B), p)
            best[B] = min(best[B], 1e3 * w["wall"] / max(w["solves"], 1))
    plain = statistics.median(plains)
    for B in Bs:
        print(f"| {n} | {lat.n_sites} | {B} | {best[B]:.3f} | {plain:.3f} | {best[B] / plain:.2f} |", flush=True)
