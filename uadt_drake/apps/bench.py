"""``uadt-drake bench``: controller tick time, real-time factors, RCM error
(uadt_drake.validation.bench); ``--console`` the browser console's figures
(uadt_drake.validation.console_bench), ``--run`` the real-time rate of ``run`` against
``panda-sim-driver``; ``--load N`` with N CPU-bound processes beside either; ``--sweep`` the
sweep's runs per minute serially and on every core (uadt_drake.validation.sweep.bench_sweep);
``--framework`` what the framework alone costs a tick (uadt_drake.validation.framework_cost)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from uadt_drake.validation.bench import run_benchmark, write_json


def main(args) -> int:
    if args.load < 0 or args.load > 16:
        print(f"uadt-drake bench: --load must be in [0, 16], got {args.load}", file=sys.stderr)
        return 2
    browser_cpus = None
    if getattr(args, "browser_cpus", None) is not None:
        try:
            browser_cpus = sorted({int(c) for c in args.browser_cpus.split(",")})
        except ValueError:
            browser_cpus = []
        if not browser_cpus or not set(browser_cpus) <= set(range(os.cpu_count() or 1)):
            print(f"uadt-drake bench: --browser-cpus must name CPUs of this machine (0..{(os.cpu_count() or 1) - 1}), "
                  f"comma-separated, got {args.browser_cpus!r}", file=sys.stderr)
            return 2
    if args.console:
        from uadt_drake.validation.console_bench import run_console_benchmark

        try:
            results = run_console_benchmark(20.0 if args.duration is None else args.duration,
                                            scenario_text=args.scenario_text, load=args.load,
                                            browser_cpus=browser_cpus)
        except (RuntimeError, TimeoutError) as e:
            print(f"uadt-drake bench --console: {e}", file=sys.stderr)
            return 2
    elif args.run:
        from uadt_drake.validation.bench import run_against_sim_driver

        try:
            results = run_against_sim_driver(10.0 if args.duration is None else args.duration, load=args.load,
                                             code=args.code, scenario_text=args.scenario_text)
        except (RuntimeError, TimeoutError, OSError) as e:
            print(f"uadt-drake bench --run: {e}", file=sys.stderr)
            return 2
    elif args.framework:
        from uadt_drake.validation.framework_cost import run_framework_cost

        results = run_framework_cost(2.0 if args.duration is None else args.duration)
    elif args.sweep is not None:
        from uadt_drake.validation.sweep import bench_sweep, load_spec

        bench = bench_sweep(load_spec(args.sweep), "out/sweep_bench", Path(args.sweep).stem, report=print)
        results = bench.figures()
    else:
        results = run_benchmark(args.scenario, args.duration, scenario_text=args.scenario_text)
    for key, value in results.items():
        print(f"{key}: {value:.4g}" if isinstance(value, float) else f"{key}: {value}")
    if args.json:
        print(f"wrote {write_json(results, args.json)}")
    return 1 if results.get("sweep_tables") == "DIFFERENT" else 0
