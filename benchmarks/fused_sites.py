"""Would a compiled kernel pay? A trial's per-site and per-triangle work in C against torch, bit for bit the same.

    OMP_NUM_THREADS=1 python benchmarks/fused_sites.py

``benchmarks/fused_sites.c`` does :func:`torchcrack.slip.project` and both
:func:`torchcrack.relaxation.relax` calls of a trial (u towards U, w towards the new W) in one loop over
the sites, with the same operations in the same order. The script compiles it with the system's ``cc``
(``-O2``, and ``-O3 -mavx2 -mfma`` where the CPU has both; always ``-ffp-contract=off``), checks every
output bit for bit (sign bits included) against the torch code on inputs in the solver's layout
(random U and W: about three quarters of the sites slipping, the share printed; with B > 1 one layer
at phi = 1 and one that cannot slip), and prints microseconds per call, best of 7
repeats of 100 calls with the arrays hot, at n = 100 (11,600 sites, B = 1) and n = 40 (1,880 sites,
B = 16). The same for the per-triangle work on the Fig. 7 lattices of those sizes: the strain product
with S (scipy's CSR kernel, each row summed from 0 in stored order), ``energy.e1`` and
``breaking.candidates`` in one loop over the triangles. Results: docs/performance.md, "A compiled
per-site kernel, measured (round nine)".
"""
import ctypes
import math
import shutil
import subprocess
import sys
import tempfile
import timeit
from pathlib import Path

import numpy as np
import torch

from torchcrack import breaking, energy, make_lattice, relaxation, slip
from torchcrack.bench.speed import FULL
from torchcrack.operator import K2, KAPPA, build, sites

SOURCE = Path(__file__).with_suffix(".c")
_i64, _ptr = ctypes.c_int64, ctypes.c_void_p


def compile_kernel(flags: list[str], where: Path):
    out = where / f"fused{len(list(where.iterdir()))}.so"
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        sys.exit("fused_sites: no C compiler (cc or gcc) on PATH")
    subprocess.run([cc, *flags, "-ffp-contract=off", "-fno-fast-math", "-shared", "-fPIC",
                    str(SOURCE), "-o", str(out), "-lm"], check=True)
    lib = ctypes.CDLL(str(out))
    lib.slip_relax.restype = None
    lib.slip_relax.argtypes = [_i64, _i64] + [_ptr, _i64, _i64, _i64] * 4 + \
        [_ptr, _ptr, _ptr, ctypes.c_int, ctypes.c_double, _ptr, _ptr, _ptr, _i64, _i64, _i64, _ptr, _i64, _i64]
    lib.strain_e1.restype = None
    lib.strain_e1.argtypes = [_i64, _i64] + [_ptr] * 7 + [ctypes.c_double, ctypes.c_double, _ptr, _ptr]
    return lib


def fused(lib, U, W, u, w, site_area, limit, phi):
    """The kernel's (W_new, u_new, w_new, slipping), outputs in the solver's column layout as U."""
    B, N = U.shape[:2]
    kv = (K2 * site_area).contiguous()
    block = lambda: sites(torch.empty(2 * N, B, dtype=U.dtype))
    W_new, u_new, w_new = block(), block(), block()
    slipping = torch.empty(N, B, dtype=torch.bool).T
    arg = lambda x: [x.data_ptr(), *x.stride()]
    lib.slip_relax(B, N, *arg(U), *arg(W), *arg(u), *arg(w), kv.data_ptr(), limit.data_ptr(), phi.data_ptr(), 1,
                   torch.finfo(U.dtype).tiny, W_new.data_ptr(), u_new.data_ptr(), w_new.data_ptr(), *u_new.stride(),
                   slipping.data_ptr(), *slipping.stride())
    return W_new, u_new, w_new, slipping


def reference(U, W, u, w, site_area, Cs, phi):
    W_new, slipping = slip.project(U, W, Cs, site_area)
    return W_new, relaxation.relax(u, U, phi), relaxation.relax(w, W_new, phi), slipping


def same(a: torch.Tensor, b: torch.Tensor) -> bool:
    return torch.equal(a, b) and (a.dtype == torch.bool or torch.equal(torch.signbit(a), torch.signbit(b)))


def per_triangle(lib, op, X, C, mu, alive, csr):
    """The kernel's (e1, candidates) from the solver block X (2N, B)."""
    B, M = X.shape[1], op.n_triangles
    e1, cand = torch.empty(B, M, dtype=X.dtype), torch.empty(B, M, dtype=torch.bool)
    lib.strain_e1(M, B, *(a.ctypes.data for a in csr), X.data_ptr(), C.data_ptr(), mu.data_ptr(), alive.data_ptr(),
                  0.5 * KAPPA, breaking.THRESHOLD, e1.data_ptr(), cand.data_ptr())
    return e1, cand


def per_triangle_reference(op, X, C, mu, alive):
    e1 = energy.e1(op.strain(X), C, mu)
    return e1, breaking.candidates(e1, alive)


def us(f) -> float:
    return min(timeit.repeat(f, number=100, repeat=7)) * 1e4


def main() -> None:
    torch.set_num_threads(1)
    flags = [["-O2"]]
    cpu = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
    if " avx2" in cpu and " fma" in cpu:
        flags.append(["-O3", "-mavx2", "-mfma"])
    g = torch.Generator().manual_seed(0)
    head = "| torch us | " + " | ".join(" ".join(f) + " us" for f in flags) + " |"
    rule = "|---|---|---|---|" + "---|" * len(flags)
    with tempfile.TemporaryDirectory() as tmp:
        libs = [compile_kernel(f, Path(tmp)) for f in flags]
        print("per site: slip.project, then relaxation.relax of u and w\n")
        print("| n | sites | B " + head)
        print(rule)
        for n, N, B in ((100, 11_600, 1), (40, 1_880, 16)):
            U = sites(0.5 * torch.randn(2 * N, B, generator=g, dtype=torch.float64))   # as the solve leaves it
            W, u, w = (sites(torch.randn(2 * N, B, generator=g, dtype=torch.float64)) for _ in range(3))
            W = 0.5 * W
            area = torch.rand(N, generator=g, dtype=torch.float64) + 0.1
            Cs = torch.full((B,), 0.5, dtype=torch.float64)
            Cs[-1] = math.inf if B > 1 else Cs[-1]
            phi = torch.full((B,), 0.1, dtype=torch.float64)
            phi[0] = 1.0 if B > 1 else phi[0]
            limit = Cs * math.sqrt(KAPPA / K2)
            ref = reference(U, W, u, w, area, Cs, phi)
            cells = [us(lambda: reference(U, W, u, w, area, Cs, phi))]
            for lib in libs:
                if not all(same(a, b) for a, b in zip(ref, fused(lib, U, W, u, w, area, limit, phi))):
                    sys.exit(f"per site, n = {n}, B = {B}: the kernel does not give the torch code's bits")
                cells.append(us(lambda: fused(lib, U, W, u, w, area, limit, phi)))
            print(f"| {n} | {N:,} | {B} | " + " | ".join(f"{c:.0f}" for c in cells)
                  + f" |   ({float(ref[3].float().mean()):.0%} of the sites slipping)")
        print("\nper triangle: the strain product, energy.e1, breaking.candidates\n")
        print("| n | triangles | B " + head)
        print(rule)
        for n, B in ((100, 1), (40, 16)):
            op = build(make_lattice("random", n, FULL.L, 0.5, 0))
            S = op.S
            csr = (S.crow_indices().numpy().astype(np.int32), S.col_indices().numpy().astype(np.int32),
                   np.ascontiguousarray(S.values().numpy()))
            X = 0.05 * torch.randn(op.n_unknowns, B, generator=g, dtype=torch.float64)
            C = torch.full((B,), 1.2, dtype=torch.float64)
            mu = torch.linspace(0.5, 1.5, B, dtype=torch.float64)
            alive = torch.rand(B, op.n_triangles, generator=g) < 0.95
            ref = per_triangle_reference(op, X, C, mu, alive)
            cells = [us(lambda: per_triangle_reference(op, X, C, mu, alive))]
            for lib in libs:
                if not all(same(a, b) for a, b in zip(ref, per_triangle(lib, op, X, C, mu, alive, csr))):
                    sys.exit(f"per triangle, n = {n}, B = {B}: the kernel does not give the torch code's bits")
                cells.append(us(lambda: per_triangle(lib, op, X, C, mu, alive, csr)))
            print(f"| {n} | {op.n_triangles:,} | {B} | " + " | ".join(f"{c:.0f}" for c in cells) + " |")
    print("\nevery output bit for bit the torch code's")


if __name__ == "__main__":
    main()
