"""Peak RSS and CPU of one in-memory ``simulate`` (n = 100, Fig. 7 scene, Cs 0.4, 0.48, ...) with the
default MemoryRecorder or with a recorder that keeps nothing (its own peak is the loop's working set).
Linux (reads /proc/self/status).
Results: docs/performance.md, "Memory of an in-memory simulate".

    OMP_NUM_THREADS=1 python benchmarks/recorder_memory.py B C_END default|null
"""
import math, sys, time, warnings
import torch
import torchcrack as tc

torch.set_num_threads(1)
warnings.simplefilter("ignore")


class Null:
    def rows(self, table): pass
    def snapshot(self, member, data): pass
    def removals(self, member, triangle, C): pass


def peak_mb() -> int:
    return next(int(l.split()[1]) // 1024 for l in open("/proc/self/status") if l.startswith("VmHWM"))


B, C_end, mode = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
lat = tc.make_lattice("random", 100, 10 * math.sqrt(2), 0.5, 0)
before = peak_mb()
c = time.process_time()
r = tc.simulate(lat, tc.Layers.of(1.0, 0.01, [0.4 + 0.08 * k for k in range(B)]), tc.Settings(C_end=C_end),
                recorder=Null() if mode == "null" else None)
print(f"B = {B}, C_end = {C_end:g}, {mode} recorder: {time.process_time() - c:.1f} s CPU, peak RSS {peak_mb()} MB "
      f"({before} MB before simulate), broken {[int(x) for x in r.n_broken]}")
