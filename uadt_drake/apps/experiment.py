"""``uadt-drake experiment stability``: the paper's stability experiment in simulation
(uadt_drake.validation.stability)."""

from __future__ import annotations

from uadt_drake.config import ScenarioError
from uadt_drake.validation.stability import run_stability


def main(args) -> int:
    if args.participants < 1:
        raise ScenarioError(f"--participants must be >= 1, got {args.participants}")
    rows = run_stability(args.participants, args.out, seed=args.seed, quick=args.quick, feedback=args.feedback)
    print(f"stability: {len(rows)} trial rows in {args.out}/stability_trials.csv, "
          f"boxplot {args.out}/stability_boxplot.png")
    return 0
