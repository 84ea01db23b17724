"""``uadt-drake faults [NAME ...]``: the fault-injection suite (uadt_drake.validation.faults)
and its table; exit 0 if every row survived, 1 if not."""

from __future__ import annotations

from uadt_drake.config import ScenarioError
from uadt_drake.validation.faults import FAULTS, run_faults


def main(args) -> int:
    unknown = [name for name in args.only or [] if name not in FAULTS]
    if unknown:
        raise ScenarioError(f"unknown fault {', '.join(unknown)}; allowed: {', '.join(FAULTS)}")
    results = run_faults(args.only or None, out=lambda line: print(line, flush=True))
    survived = sum(r.survived for r in results)
    print(f"{survived} survived, {len(results) - survived} failed")
    return 0 if survived == len(results) else 1
