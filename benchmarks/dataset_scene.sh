#!/usr/bin/env bash
# The Fig. 7 scene to C = 10 with and without the dataset (torchcrack bench dataset's scene), each in a
# fresh process, alternating: without, with, with, without. Prints wall and CPU seconds of each run.
# Results: docs/performance.md, "Dataset cost". About 4 minutes.
set -euo pipefail
cd "$(dirname "$0")/.."
for w in False True True False; do
  d=runs/bench-dataset-scene/write_$w; rm -rf "$d"
  OMP_NUM_THREADS=1 python - "$w" "$d" <<'PY'
import sys, time, warnings
from pathlib import Path
from torchcrack import rundir
from torchcrack.bench import dataset_cost as d
warnings.simplefilter("ignore")
write, out = sys.argv[1] == "True", Path(sys.argv[2])
sc = d.FIG7
cfg = d._config(sc["n"], sc["L"], sc["C_end"], sc["snapshots"], write)
t, c = time.perf_counter(), time.process_time()
rundir.run(cfg, out)
print(f"dataset {write}: {time.perf_counter() - t:.1f} s wall, {time.process_time() - c:.1f} s cpu, "
      f"load {open('/proc/loadavg').read().split()[0]}")
PY
done
