"""The loop's direct solve call with row-major blocks against column-major ones, timed inside the loop.

    OMP_NUM_THREADS=1 python benchmarks/solve_blocks.py [B,B,...] [CONFIG]   # default 8,32 and
                                                                             # configs/dataset_small.toml

The first chunk's layers of CONFIG, repeated to B, run by ``simulate`` to C_end; every call of
``_Relaxation.solve`` (the right-hand side, the guess test and the factor's column solves) is made
twice on the same operands, once with its blocks (``_Relaxation.block``) copied to row-major
(``operator.columns``, what CG takes) and once as column-major views of the sites
(``operator.site_columns``, what a direct solve takes), the order alternating from call to call so
that neither always finds the other's data in the cache; the loop goes on with the column-major
result. Prints the mean wall time of a call each way.
Results: docs/performance.md, "The trial's mask tests and slip copies".
"""
import itertools
import sys
import time

import torch

from torchcrack.loop import stepping
from torchcrack.model.operator import columns, site_columns
from torchcrack.model.state import Layers
from torchcrack.run import config
from torchcrack.run.chunk import _operator, plan


def main(argv: list[str]) -> None:
    torch.set_num_threads(1)
    sizes = [int(b) for b in (argv[1] if len(argv) > 1 else "8,32").split(",")]
    path = argv[2] if len(argv) > 2 else "configs/dataset_small.toml"
    cfg = config.load(path, [])
    members = cfg.members()
    first = plan(members, 8, 1)[0]
    settings = cfg.run.settings()
    op = _operator(cfg, first.seed)
    ways = {"row-major (columns)": columns, "column-major (site_columns)": site_columns}
    print(f"{path}: the first chunk's layers repeated to B, every solve call made both ways in turn")
    print("| B | calls | " + " | ".join(f"{k}, ms a call" for k in ways) + " | column-major / row-major |")
    print("|---|---|" + "---|" * len(ways) + "---|")
    original = stepping._Relaxation.solve
    for B in sizes:
        ms = list(itertools.islice(itertools.cycle(first.members), B))
        layers = Layers.of([m["mu"] for m in ms], [m["tau"] for m in ms], [m["Cs"] for m in ms],
                           dtype=settings.torch_dtype)
        spent = dict.fromkeys(ways, 0.0)
        calls = [0]

        def solve(self, *a):
            calls[0] += 1
            order = list(ways.items()) if calls[0] % 2 else list(ways.items())[::-1]
            for name, block in order:
                self.block = block            # the loop's own solve, with its blocks made by block
                t = time.perf_counter()
                got = original(self, *a)
                spent[name] += time.perf_counter() - t
                if block is site_columns:
                    out = got
            self.block = site_columns
            return out

        stepping._Relaxation.solve = solve
        try:
            stepping.simulate(op, layers, settings, recorder=stepping.MemoryRecorder())
        finally:
            stepping._Relaxation.solve = original
        per = [1e3 * v / calls[0] for v in spent.values()]
        print(f"| {B} | {calls[0]:,} | " + " | ".join(f"{p:.2f}" for p in per) + f" | {per[1] / per[0]:.2f} |")


if __name__ == "__main__":
    main(sys.argv)
