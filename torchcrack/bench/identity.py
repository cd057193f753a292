"""Bit-for-bit check of a refactor: every output of eight scenes, saved from one checkout and compared on another.

Usage (a script, run by its path; absolute imports only, so that ``torchcrack`` may come from another
checkout through PYTHONPATH, as for ``benchmarks/passes.py``):

    PYTHONPATH=<old checkout> python torchcrack/bench/identity.py save /tmp/ref.npz
    python torchcrack/bench/identity.py check /tmp/ref.npz          # prints IDENTICAL or the arrays that differ

The scenes cover what a change of the loop can touch: slip, breaks, a tau = 0 cascade and Cs = inf
side by side with snapshots; CG with slip_iters; SuperLU (Woodbury) and cholespy; Jacobi; float32;
bisection with the exact integrator and a tau below its auto-exact bound; an n = 40 batch of 8. Each
is compared on its series, snapshots, removal table, final state, statuses and solve count (NaN equal
to NaN). About 30 s on one core. The backends that are not installed are left out (both sides).
"""
import itertools
import math
import dataclasses
import sys
import warnings

import numpy as np
import torch

import torchcrack as tc
from torchcrack.linalg import solvers
from torchcrack.loop.stepping import MemoryRecorder

_CS8, _TAU8 = zip(*itertools.product([0.2, 0.4, 0.7, 1.0], [0.01, 0.2]))
# name -> (n, L, layer parameters, settings)
SCENES = {
    "mixed": (16, 10.0, dict(mu=[1.0, 0.5, 1.0], tau=[0.01, 0.2, 0.0], Cs=[0.3, 0.6, math.inf]),
              dict(C_end=2.5, snapshots=(1.0, 1.7, 2.5))),
    "sticky_cg_slipiters": (14, 10.0, dict(mu=1.0, tau=[0.01, 0.05], Cs=[math.inf, 0.4]),
                            dict(C_end=2.0, solve="cg", slip_iters=1)),
    "superlu": (14, 10.0, dict(mu=[1.0, 2.0], tau=0.01, Cs=[0.5, 0.3]), dict(C_end=2.0, solver="superlu")),
    "cholespy": (14, 10.0, dict(mu=[1.0, 2.0], tau=0.01, Cs=[0.5, 0.3]), dict(C_end=2.0, solver="cholespy")),
    "jacobi": (12, 10.0, dict(mu=1.0, tau=0.01, Cs=0.5), dict(C_end=1.6, preconditioner="jacobi")),
    "float32": (14, 10.0, dict(mu=1.0, tau=0.01, Cs=0.5), dict(C_end=2.0, dtype="float32")),
    "bisect_exact": (14, 10.0, dict(mu=1.0, tau=[1e-6, 0.3], Cs=[0.5, 0.8]),
                     dict(C_end=2.0, locate="bisection", integrator="exact")),
    "dataset8": (40, 10.0, dict(mu=1.0, tau=list(_TAU8), Cs=list(_CS8)), dict(C_end=1.6, snapshots=(1.2, 1.6))),
}


def outputs(name: str) -> dict[str, np.ndarray]:
    """Every output of scene ``name``, keyed ``"<part>.<field>"``."""
    n, L, lay, s = SCENES[name]
    rec = MemoryRecorder()
    r = tc.simulate(tc.make_lattice("random", n, L, 0.5, 0), tc.Layers.of(**lay), tc.Settings(**s), recorder=rec)
    out = {f"series.{k}": v for k, v in rec.series().items()}
    for m, d in rec.snapshots().items():
        out.update({f"snap{m}.{k}": v for k, v in d.items()})
    out.update({f"removals.{k}": v for k, v in rec.removal_table().items()})
    out.update({f"state.{f.name}": getattr(r.state, f.name).numpy() for f in dataclasses.fields(r.state)})
    out["status"], out["solves"] = np.array(r.status), np.array(r.solves)
    return out


def available() -> list[str]:
    """The scenes whose backend is installed here (cholespy's scene needs cholespy, the rest run anywhere)."""
    return [s for s in SCENES if s != "cholespy" or solvers.installed("cholespy")]


def differences(ref: dict, new: dict) -> list[str]:
    """Keys whose arrays differ in shape, dtype or any value (NaN == NaN), or that one side lacks."""
    bad = sorted(set(ref) ^ set(new))
    for k in set(ref) & set(new):
        a, b = np.asarray(ref[k]), np.asarray(new[k])
        if a.shape != b.shape or a.dtype != b.dtype or not np.array_equal(a, b, equal_nan=a.dtype.kind == "f"):
            bad.append(k)
    return sorted(bad)


def main(argv: list[str]) -> int:
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    mode, path = argv[1], argv[2]
    scenes = argv[3].split(",") if len(argv) > 3 else available()
    res = {f"{s}/{k}": v for s in scenes for k, v in outputs(s).items()}
    if mode == "save":
        np.savez(path, **res)
        print(f"saved {len(res)} arrays of {len(scenes)} scenes to {path}")
        return 0
    with np.load(path) as f:
        ref = {k: f[k] for k in f.files if k.split("/")[0] in scenes}
    bad = differences(ref, res)
    print("IDENTICAL" if not bad else "DIFFER: " + ", ".join(bad[:20]), f"({len(res)} arrays, {len(scenes)} scenes)")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
