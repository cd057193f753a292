#!/usr/bin/env bash
# [run] workers x [run] threads on configs/dataset_small.toml: each combination twice, alternating,
# without OMP_NUM_THREADS (so threads = 0 is torch's own default). Prints one line per run:
# the run's summary line, then wall and user CPU of the process tree (/usr/bin/time).
# Results: docs/performance.md, "Workers and threads". About 8 minutes on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/.."
out=runs/bench-workers-threads
for pair in 1 2; do
  for w in 2 1; do
    for t in 0 1; do
      d=$out/$pair-w$w-t$t; rm -rf "$d"
      env -u OMP_NUM_THREADS /usr/bin/time -f "pair $pair workers $w threads $t: %e s wall %U s user" \
        torchcrack run configs/dataset_small.toml --set run.workers=$w --set run.threads=$t --out "$d" 2>&1 | grep -E "^pair|complete"
    done
  done
done
