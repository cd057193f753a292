"""Torch calls per pass of the loop in a cracking window, counted by the torchcrack source line that makes them.

    OMP_NUM_THREADS=1 python benchmarks/torch_calls.py [N] [B] [STEPS] [LINES]     # defaults: 100 1 30 30

The window is :func:`torchcrack.bench.speed.window` from the bench's cracking state (B identical
layers, STEPS accepted steps per layer). A ``TorchFunctionMode`` counts every torch function, method
and operator call made from torchcrack's code: the fixed cost per pass of the loop (a trial of every
layer) that does not shrink with the lattice. Prints calls per pass by file, then the LINES busiest lines.
Results: docs/performance.md, "The whole Fig. 7 scene to C = 10".
"""
import collections
import sys
import warnings

import torch
from torch.overrides import TorchFunctionMode

from trial_window import cracking, window


class Count(TorchFunctionMode):
    """Counts calls by the innermost torchcrack frame (file:line) below the call."""

    def __init__(self):
        super().__init__()
        self.calls = collections.Counter()

    def __torch_function__(self, func, types, args=(), kwargs=None):
        f = sys._getframe(1)
        while f is not None and "torchcrack" not in f.f_code.co_filename:
            f = f.f_back
        self.calls[f"{f.f_code.co_filename.split('torchcrack/')[-1]}:{f.f_lineno}" if f else "?"] += 1
        return func(*args, **(kwargs or {}))


def main(argv: list[str]) -> None:
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    n, B, steps, lines = (int(argv[i]) if len(argv) > i else d for i, d in ((1, 100), (2, 1), (3, 30), (4, 30)))
    op, crack, p = cracking(n, steps)
    count = Count()
    with count:
        w = window(op, crack, p, B)
    trials = w["solves"] / B       # per layer: one pass of the loop makes a trial of every layer
    print(f"n = {n}, B = {B}: {trials:.0f} trials per layer, {sum(count.calls.values()) / trials:.0f} torch calls "
          "per pass (a trial of each layer)")
    by_file = collections.Counter()
    for k, v in count.calls.items():
        by_file[k.split(":")[0]] += v
    for k, v in by_file.most_common():
        print(f"{v / trials:7.1f}  {k}")
    print()
    for k, v in count.calls.most_common(lines):
        print(f"{v / trials:7.1f}  {k}")


if __name__ == "__main__":
    main(sys.argv)
