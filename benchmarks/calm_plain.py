"""Issue 10's calm-pass targets against a plain step measured beside them, by CPU time: a thin command
over :func:`torchcrack.bench.calm.calm_vs_plain` (``torchcrack bench speed`` runs it too, by wall time,
at n = 10 and 40 in its full mode). The plain step is the issue's (the expert's script with scipy's
splu, one solve per step); the same script with splu in symmetric mode and with CHOLMOD (where
scikit-sparse imports, NaN otherwise), stricter bars, are timed beside it.

    OMP_NUM_THREADS=1 python benchmarks/calm_plain.py 10,40 1,16 [REPS] [STEPS]

Results: docs/performance.md, "Calm pass against a plain step".
"""
import sys, time, types, warnings

import torch

from torchcrack.bench import calm, speed

torch.set_num_threads(1)
warnings.simplefilter("ignore")
speed.time = types.SimpleNamespace(perf_counter=time.process_time)    # the windows by CPU time

ns = [int(x) for x in sys.argv[1].split(",")]
Bs = [int(x) for x in sys.argv[2].split(",")]
reps = int(sys.argv[3]) if len(sys.argv) > 3 else 3
steps = int(sys.argv[4]) if len(sys.argv) > 4 else 100
rows = calm.calm_vs_plain(ns, Bs, reps, steps, cpu=True, say=lambda *_: None)
print("| n | sites | B | torchcrack calm ms / layer-trial | plain step (splu) ms | ratio | plain step (splu, "
      "symmetric) ms | ratio | plain step (CHOLMOD) ms | ratio |")
print("|---|---|---|---|---|---|---|---|---|---|")
for r in rows:
    print(f"| {r['n']} | {r['sites']} | {r['batch']} | {r['calm_ms']:.3f} | {r['plain_ms']:.3f} | {r['ratio']:.2f} | "
          f"{r['symmetric_ms']:.3f} | {r['symmetric_ratio']:.2f} | {r['cholmod_ms']:.3f} | {r['cholmod_ratio']:.2f} |")
