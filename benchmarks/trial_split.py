"""Per layer-trial time of the cracking window, split by component (process time), for B identical layers.

Usage (a script, run by its path so that ``torchcrack`` may come from another checkout through
PYTHONPATH, for side-by-side runs: ``PYTHONPATH=/path/to/checkout python benchmarks/trial_split.py ...``):

    OMP_NUM_THREADS=1 python benchmarks/trial_split.py 100 1,16 100

n, batches, accepted steps per layer. The window is :func:`torchcrack.bench.speed.window` from the
bench's cracking state (the pass before the first break of the Fig. 7 scene at that n), with B copies
of that layer. Each listed function is wrapped by a timer; a component's time includes the components
it calls ("trial (all)" holds solve, slip and relax; "update (all)" holds downdate). "window" is the
window's wall time per layer-trial (its own clock), "total" the process time of the call, setup included.
"""
import collections
import sys
import time
import warnings

import torch

from torchcrack.loop import locate, stepping
from torchcrack.model import operator
from torchcrack.linalg import precond
from trial_window import cracking, window

clock = time.process_time
acc: dict = collections.defaultdict(float)


def wrap(owner, name: str, key: str) -> None:
    f = getattr(owner, name)

    def timed(*a, **k):
        t = clock()
        try:
            return f(*a, **k)
        finally:
            acc[key] += clock() - t
    setattr(owner, name, timed)


def main(argv: list[str]) -> None:
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    n, Bs, steps = int(argv[1]), [int(b) for b in argv[2].split(",")], int(argv[3])
    for owner, name, key in [(precond._Factors, "__call__", "solve"), (precond.Downdated, "broke", "downdate"),
                             (stepping.slip, "project", "slip"), (stepping.energy, "e1", "e1"),
                             (stepping.energy, "total", "energy.total"), (stepping.breaking, "candidates", "candidates"),
                             (stepping.breaking, "strongest", "strongest"), (stepping.relaxation, "relax", "relax"),
                             (operator.StrainOperator, "strain", "strain product"),
                             (stepping._Relaxation, "trial", "trial (all)"), (stepping._Relaxation, "update", "update (all)"),
                             (locate, "interpolate", "retry dt"), (stepping.MemoryRecorder, "rows", "rec.rows")]:
        wrap(owner, name, key)
    locate.LOCATE["interpolation"] = locate.interpolate      # the dict holds the function itself
    op, crack, p = cracking(n, steps)
    for B in Bs:
        acc.clear()
        t = clock()
        w = window(op, crack, p, B)
        total = clock() - t
        trials = w["solves"]
        print(f"n={n} B={B} trials={trials} total {total * 1e3 / trials:.3f} ms/layer-trial "
              f"(window {w['wall'] * 1e3 / trials:.3f})")
        for k, v in sorted(acc.items(), key=lambda kv: -kv[1]):
            print(f"   {k:16s} {v * 1e3 / trials:.3f}")


if __name__ == "__main__":
    main(sys.argv)
