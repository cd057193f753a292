"""Peak memory per site: what torchcrack.run.budget's constants rest on.

Each row is a fresh process (``/usr/bin/time``'s peak RSS would do too; here the process reads its
own ``ru_maxrss``): after importing torchcrack, after building the lattice, and after simulating
B layers to a small C (operator, factors, fields). Prints the table and the bytes per site that
budget.LATTICE_BYTES, LAYER_BYTES and MORE_LAYER_BYTES stand for.

    python benchmarks/memory_per_site.py            # n = 200, 300, 400 one layer; n = 200 four layers
"""
from __future__ import annotations

import subprocess
import sys

PROBE = r"""
import resource, sys, torch
torch.set_num_threads(1)
import torchcrack as tc
n, B, C = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
rss = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
r0 = rss()
lat = tc.make_lattice("random", n=n, L=10.0, seed=0)
r1 = rss()
tc.simulate(lat, tc.Layers.of([1.0] * B, [0.01] * B, [0.5] * B), tc.Settings(C_end=C, snapshots=()))
print(lat.n_sites, r0, r1 - r0, rss() - r1)
"""


def probe(n: int, B: int, C: float) -> tuple[int, int, int, int]:
    out = subprocess.run([sys.executable, "-c", PROBE, str(n), str(B), str(C)], capture_output=True,
                         text=True, check=True).stdout.split()
    return tuple(int(x) for x in out)


def main() -> None:
    rows = [(n, B, *probe(n, B, C)) for n, B, C in ((200, 1, 0.05), (300, 1, 0.05), (400, 1, 0.02), (200, 4, 0.05))]
    print("| n | layers | sites | import MB | lattice B/site | simulate B/site |")
    print("|---|---|---|---|---|---|")
    for n, B, N, imp, lat, sim in rows:
        print(f"| {n} | {B} | {N:,} | {imp / 1e6:.0f} | {lat / N:.0f} | {sim / N:.0f} |")
    one = {n: sim / N for n, B, N, _, _, sim in rows if B == 1}
    four = next(sim for n, B, N, _, _, sim in rows if B == 4)
    N200 = next(N for n, B, N, *_ in rows if n == 200)
    print(f"\none layer: {min(one.values()):.0f}-{max(one.values()):.0f} B/site; each more layer of a batch "
          f"(n = 200, 4 against 1): {(four - one[200] * N200) / 3 / N200:.0f} B/site")


if __name__ == "__main__":
    main()
