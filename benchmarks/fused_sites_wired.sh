#!/usr/bin/env bash
# fused_sites.c's per-site kernel wired into the trial (benchmarks/fused_sites_trial.patch, not shipped), in a
# temporary worktree of this checkout, against the same worktree with the kernel off:
#
#     benchmarks/fused_sites_wired.sh PAIRS COMMAND...
#
# builds the kernel with cc -O2 -ffp-contract=off, then runs COMMAND in the worktree's root PAIRS times with
# TORCHCRACK_NATIVE=0 and =1 (order alternating by pair; PYTHONPATH names the worktree, so that scripts run by
# their path import its package). The worktree is removed at the end. E.g.
#     OMP_NUM_THREADS=1 benchmarks/fused_sites_wired.sh 3 python benchmarks/calm_plain.py 40 16 5 100
#     OMP_NUM_THREADS=1 benchmarks/fused_sites_wired.sh 2 python benchmarks/trial_split.py 100 1 100
#     OMP_NUM_THREADS=1 benchmarks/fused_sites_wired.sh 1 python torchcrack/bench/identity.py check REF.npz
# (REF.npz: `python torchcrack/bench/identity.py save REF.npz` on the reference checkout.)
# Results: docs/performance.md, "A compiled per-site kernel, measured".
set -euo pipefail
pairs=$1
shift
here=$(cd "$(dirname "$0")/.." && pwd)
tmp=$(mktemp -d)
git -C "$here" worktree add -q "$tmp/w" HEAD
trap 'git -C "$here" worktree remove --force "$tmp/w"; rm -rf "$tmp"' EXIT
cd "$tmp/w"
git apply "$here/benchmarks/fused_sites_trial.patch"
so=$(python -c "import importlib.machinery as m; print('torchcrack/_native' + m.EXTENSION_SUFFIXES[0])")
"$(command -v cc || command -v gcc)" -O2 -ffp-contract=off -fno-fast-math -shared -fPIC "$here/benchmarks/fused_sites.c" -o "$so" -lm
for i in $(seq "$pairs"); do
    order="0 1"; (( i % 2 )) || order="1 0"
    for nat in $order; do
        echo "== pair $i, TORCHCRACK_NATIVE=$nat"
        TORCHCRACK_NATIVE=$nat PYTHONPATH="$tmp/w" "$@"
    done
done
