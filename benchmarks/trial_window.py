"""The cracking window that the trial benchmarks share (imported by ``trial_split.py`` and ``torch_calls.py``;
not a script of its own).

One layer of the Fig. 7 scene at n is taken to the pass before its first break
(:func:`torchcrack.bench.speed.warm_states`), then B copies of it are continued for ``steps`` accepted
steps per layer (:func:`torchcrack.bench.speed.window`). Only ``speed.FULL``, ``warm_states``, ``repeat``
and ``window`` are used, which older checkouts have too, so that a script importing this module runs
against another checkout through ``PYTHONPATH`` (side-by-side runs).
"""
import dataclasses

import torchcrack as tc
from torchcrack.bench import speed
from torchcrack.model.operator import build


def cracking(n: int, steps: int):
    """(operator, cracking state of one layer, plan with ``passes = steps``) at lattice size n."""
    p = dataclasses.replace(speed.FULL, passes=steps)
    lat = tc.make_lattice("random", n, p.L, 0.5, 0)
    op = build(lat)
    _, crack = speed.warm_states(lat, op, p)
    return op, crack, p


def window(op, crack, p, B: int) -> dict:
    """The window of B copies of ``crack`` (``speed.window``'s dict: wall, steps, solves, ...)."""
    return speed.window(op, tc.Layers.of([p.mu] * B, p.tau, p.Cs), speed.repeat(crack, B), p)
