#!/usr/bin/env bash
# Issue 10's first target, side by side: configs/fig7.toml on the code the issue was filed against
# (edaeed8, 2026-12-13: SuperLU and CG) and on this checkout's defaults, alternating, PAIRS pairs.
#
#     OMP_NUM_THREADS=1 benchmarks/fig7_baseline.sh [PAIRS] [BASE_COMMIT]      # defaults: 2, edaeed8
#
# Each run starts in its own checkout's root, so that `python -m torchcrack` imports that checkout's
# package (it prints which); the base is a temporary git worktree, removed at the end. Uses the active
# Python environment for both. Prints each run's summary line and /usr/bin/time's wall and user seconds.
# CONFIG=<path> runs another config of both checkouts instead (e.g. configs/quick.toml, a smoke test).
# Results: docs/performance.md, "The Fig. 7 target side by side with the code the issue was filed against".
set -euo pipefail
pairs=${1:-2}
base=${2:-edaeed8}
here=$(cd "$(dirname "$0")/.." && pwd)
tmp=$(mktemp -d)
git -C "$here" worktree add -q "$tmp/base" "$base"
trap 'git -C "$here" worktree remove --force "$tmp/base"; rm -rf "$tmp"' EXIT
run() {   # checkout, label
    (cd "$1" && python -c "import torchcrack; print('$2 imports', torchcrack.__file__)" &&
     /usr/bin/time -f "$2: %e s wall, %U s user" python -m torchcrack run "${CONFIG:-configs/fig7.toml}" --out "$tmp/out-$2-$RANDOM" --quiet)
}
for i in $(seq "$pairs"); do
    if (( i % 2 )); then run "$tmp/base" base; run "$here" head; else run "$here" head; run "$tmp/base" base; fi
done
