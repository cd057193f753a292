"""A baseline to beat on a torchcrack dataset: a small CNN on the masks and a linear fit on the
pattern statistics, both predicting Cs and log tau, fitted on train, scored (R^2, MAE) on every
split (torchcrack.data.baseline has the method).

    python examples/baseline.py runs/dataset_small            # a run directory or its dataset/
    python examples/baseline.py runs/dataset_small --epochs 10 --quiet
"""
import argparse
import json
import sys
import time

from torchcrack.data import baseline


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset", help="a run directory or its dataset/")
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--size", type=int, default=64, help="masks are average-pooled to size x size")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", help="also write the scores to this file")
    ap.add_argument("--card", action="store_true", help="also write the scores into the dataset card (README.md)")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    t = time.perf_counter()
    try:
        res = baseline.run(a.dataset, a.epochs, a.size, a.seed, log=None if a.quiet else print)
    except (FileNotFoundError, ValueError) as e:
        print(f"baseline: error: {e}", file=sys.stderr)
        return 2
    print(baseline.table(res))
    how = f"{time.perf_counter() - t:.1f} s, {a.epochs} epochs, masks at {a.size} x {a.size}"
    print(f"({how})")
    if a.card:
        made = f"`python examples/baseline.py PATH/dataset --epochs {a.epochs} --size {a.size} --seed {a.seed}` ({how})."
        print(f"scores written into {baseline.record(a.dataset, res, made)}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
