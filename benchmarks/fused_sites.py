"""Would a compiled kernel pay? The trial's per-site work in C against torch, bit for bit the same.

    OMP_NUM_THREADS=1 python benchmarks/fused_sites.py

``benchmarks/fused_sites.c`` does :func:`torchcrack.slip.project` and both
:func:`torchcrack.relaxation.relax` calls of a trial (u towards U, w towards the new W) in one loop over
the sites, with the same operations in the same order. The script compiles it with the system's ``cc``
(``-O2``, and ``-O3 -mavx2 -mfma`` where the CPU has both; always ``-ffp-contract=off``), checks every
output bit for bit (sign bits included) against the torch code on inputs in the solver's layout
(about 60 % of the sites slipping, one layer with phi = 1), and prints microseconds per call, best of 7
repeats of 100 calls with the arrays hot, at n = 100 (11,600 sites, B = 1) and n = 40 (1,880 sites,
B = 16). Results: docs/performance.md, "A compiled per-site kernel, measured (round nine)".
"""
import ctypes
import math
import shutil
import subprocess
import sys
import tempfile
import timeit
from pathlib import Path

import torch

from torchcrack import relaxation, slip
from torchcrack.operator import K2, sites

SOURCE = Path(__file__).with_suffix(".c")
_i64, _ptr = ctypes.c_int64, ctypes.c_void_p


def build(flags: list[str], where: Path):
    out = where / f"fused{len(list(where.iterdir()))}.so"
    subprocess.run([shutil.which("cc") or "gcc", *flags, "-ffp-contract=off", "-fno-fast-math", "-shared", "-fPIC",
                    str(SOURCE), "-o", str(out), "-lm"], check=True)
    lib = ctypes.CDLL(str(out))
    lib.slip_relax.restype = None
    lib.slip_relax.argtypes = [_i64, _i64] + [_ptr, _i64, _i64, _i64] * 4 + \
        [_ptr, _ptr, _ptr, ctypes.c_int, ctypes.c_double, _ptr, _ptr, _ptr, _i64, _i64, _i64, _ptr, _i64, _i64]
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


def main() -> None:
    torch.set_num_threads(1)
    flags = [["-O2"]]
    cpu = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
    if " avx2" in cpu and " fma" in cpu:
        flags.append(["-O3", "-mavx2", "-mfma"])
    g = torch.Generator().manual_seed(0)
    print("| n | sites | B | torch us | " + " | ".join(" ".join(f) + " us" for f in flags) + " |")
    print("|---|---|---|---|" + "---|" * len(flags))
    with tempfile.TemporaryDirectory() as tmp:
        libs = [build(f, Path(tmp)) for f in flags]
        for n, N, B in ((100, 11_600, 1), (40, 1_880, 16)):
            U = sites(0.5 * torch.randn(2 * N, B, generator=g, dtype=torch.float64))   # as the solve leaves it
            W, u, w = (sites(torch.randn(2 * N, B, generator=g, dtype=torch.float64)) for _ in range(3))
            W = 0.5 * W
            area = torch.rand(N, generator=g, dtype=torch.float64) + 0.1
            Cs = torch.full((B,), 0.5, dtype=torch.float64)
            Cs[-1] = math.inf if B > 1 else Cs[-1]
            phi = torch.full((B,), 0.1, dtype=torch.float64)
            phi[0] = 1.0 if B > 1 else phi[0]
            limit = Cs * math.sqrt(1.0 / K2)
            ref = reference(U, W, u, w, area, Cs, phi)
            cells = [min(timeit.repeat(lambda: reference(U, W, u, w, area, Cs, phi), number=100, repeat=7)) * 1e4]
            for lib in libs:
                got = fused(lib, U, W, u, w, area, limit, phi)
                if not all(same(a, b) for a, b in zip(ref, got)):
                    sys.exit(f"n = {n}, B = {B}: the kernel does not give the torch code's bits")
                cells.append(min(timeit.repeat(lambda: fused(lib, U, W, u, w, area, limit, phi), number=100,
                                               repeat=7)) * 1e4)
            print(f"| {n} | {N:,} | {B} | " + " | ".join(f"{c:.0f}" for c in cells) + " |")
    print("every output bit for bit the torch code's")


if __name__ == "__main__":
    main()
