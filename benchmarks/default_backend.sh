#!/usr/bin/env bash
# The default install's factor backend against SuperLU forced (issue 24 item 11): configs/fig7.toml
# and configs/dataset_small.toml with [run] solver = "cholespy" (what `pip install torchcrack` resolves
# "auto" to where cholespy's wheels exist) and "superlu", two pairs each, alternating. One line per
# run: the run's summary line, wall and user CPU of the process tree (/usr/bin/time).
# Results: README's speed line and docs/performance.md, "The default install". About 15 minutes.
set -euo pipefail
cd "$(dirname "$0")/.."
out=runs/bench-default-backend
for scene in fig7 dataset_small; do
  for pair in 1 2; do
    for solver in cholespy superlu; do
      d=$out/$scene-$pair-$solver; rm -rf "$d"
      /usr/bin/time -f "$scene pair $pair $solver: %e s wall %U s user" \
        torchcrack run configs/$scene.toml --set run.solver=\"$solver\" --out "$d" --quiet 2>&1 | grep -E "pair|complete"
    done
  done
done
