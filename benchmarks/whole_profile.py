"""cProfile of one whole run of the Fig. 7 scene (one layer, default settings, no snapshots).

    OMP_NUM_THREADS=1 python benchmarks/whole_profile.py [N] [C_END] [LINES]     # defaults: 100 10 45

Prints the accepted steps, trials and broken count, then the profile sorted by own time.
Results: docs/performance.md, "The whole Fig. 7 scene to C = 10".
"""
import cProfile
import pstats
import sys

import torch

from torchcrack import Layers, Settings, make_lattice, simulate
from torchcrack.bench import versus


def main(argv: list[str]) -> None:
    torch.set_num_threads(1)
    n = int(argv[1]) if len(argv) > 1 else 100
    C_end = float(argv[2]) if len(argv) > 2 else 10.0
    lines = int(argv[3]) if len(argv) > 3 else 45
    lat = make_lattice("random", n, versus.FULL["L"], 0.5, 0)
    pr = cProfile.Profile()
    pr.enable()
    r = simulate(lat, Layers.of(versus.SCENE["mu"], versus.SCENE["tau"], versus.SCENE["Cs"]), Settings(C_end=C_end))
    pr.disable()
    print(f"{len(r.series['C'])} accepted steps, {r.solves} trials, {int(r.n_broken[0])} broken at C = {C_end:g}")
    pstats.Stats(pr).sort_stats("tottime").print_stats(lines)


if __name__ == "__main__":
    main(sys.argv)
