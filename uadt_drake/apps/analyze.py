"""``uadt-drake analyze emg|sus|ueq``: the study analysis of real or example data
(uadt_drake.analysis)."""

from __future__ import annotations

import sys

from uadt_drake.analysis.errors import DataError
from uadt_drake.config import ScenarioError


def main(args) -> int:
    try:
        if args.what == "emg":
            from uadt_drake.analysis.emg import analyze_emg

            result = analyze_emg(args.files, args.out, normalisation=args.normalisation)
        else:
            if len(args.files) != 1:
                raise ScenarioError(f"analyze {args.what} takes one CSV file, got {len(args.files)}")
            from uadt_drake.analysis import questionnaires

            result = getattr(questionnaires, f"analyze_{args.what}")(args.files[0], args.out)
    except DataError as e:
        print(f"uadt-drake: error: {e}", file=sys.stderr)
        return 2
    written = result.get("written", result.get("outputs", [])) if isinstance(result, dict) else []
    print(f"analyze {args.what}: wrote {len(written) if written else 'the outputs'} to {args.out}")
    for path in written or []:
        print(f"  {path}")
    return 0
