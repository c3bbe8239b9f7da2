"""Benchmark: SSM-MPC vs LK-MPC vs CC-MPC on the testbed (issues 4 and 5).

Collects the default design's data (or reuses ``--data DIR``), fits the three models the same
way, tunes each controller by the same procedure on the tuning reference and tracks the six
evaluation references. Prints a table of mean / p95 true-tip error and solve times; ``--json``
prints everything.

    python benchmarks/bench_tracking.py [--design diamond_70A] [--data DIR] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

from ssmpc.results import compare_controllers
from ssmpc.testbed import REFERENCE_NAMES


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--design", default="diamond_70A")
    parser.add_argument("--data", default=None, help="a collect folder to reuse (else collected now)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--references", nargs="+", default=list(REFERENCE_NAMES))
    parser.add_argument("--duration", type=float, default=None, help="seconds per run (default 3 periods)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    started = time.perf_counter()
    data = args.data
    if data is None:
        from ssmpc.testbed.protocols import collect_all

        data = Path(tempfile.mkdtemp()) / args.design
        collect_all(args.design, data, seed=args.seed, progress=not args.json)
    result = compare_controllers(
        args.design, data, args.references, seed=args.seed, duration=args.duration, progress=not args.json
    )
    result["wall_time_s"] = time.perf_counter() - started
    if args.json:
        json.dump(result, sys.stdout, indent=2, default=float)
        print()
        return 0
    print(f"\n{result['design']}: mean / p95 true-tip error (mm), solve ms median")
    names = list(result["controllers"])
    print(f"{'reference':12s}" + "".join(f"{n:>24s}" for n in names))
    for ref in args.references:
        cells = []
        for n in names:
            r = result["controllers"][n]["tracking"][ref]
            cells.append(f"{r['mean_error_mm']:7.3f} /{r['p95_error_mm']:6.3f} /{r['solve_ms_median']:5.2f}")
        print(f"{ref:12s}" + "".join(f"{c:>24s}" for c in cells))
    for n in names:
        c = result["controllers"][n]
        mean = sum(r["mean_error_mm"] for r in c["tracking"].values()) / len(c["tracking"])
        print(f"{n}: average {mean:.3f} mm; settings {c['settings']}; input delay "
              f"{c['input_delay']['input_delay']}; fit {c['fit_s']:.1f} s, tuning {c['tune_s']:.1f} s")
    print(f"wall time {result['wall_time_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
