"""``ssmpc sweep``: a population of designs (a spec file) -> DIR/sweep.csv, sweep.json, plots."""

from __future__ import annotations

import argparse
import math
from typing import Any

from ssmpc.cli.common import print_json

__all__ = ["JSON_KEYS", "register", "run_sweep_command"]

#: Keys ``ssmpc sweep --json`` prints.
JSON_KEYS = (
    "out",
    "table_csv",
    "table_json",
    "table_parquet",
    "plots",
    "executor",
    "scheduler",
    "jobs",
    "points",
    "ran",
    "skipped",
    "stale",
    "failed",
    "summary",
    "point_time_s_median",
    "wall_time_s",
)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "sweep",
        help="run collect-fit-tune-track over a population of designs (local processes or Dask)",
        description=(
            "Every point of the spec (a base design with some fields varied: random samples or a grid) "
            "is one task: generate the design, collect the data protocols (the full ones unless the "
            "spec's [point] table asks for the quick ones), fit the SSM, Koopman and "
            "constant-curvature models, tune the MPC controllers by the reproduce's procedure and track the "
            "references. Results: DIR/sweep.csv and DIR/sweep.json (one row per point, the parameters "
            "beside the errors), DIR/plots/error_vs_<parameter>.png. Points finished in DIR by the same "
            "code are skipped (--keep-finished: whatever the code); a failing point is recorded with its "
            "error."
        ),
    )
    parser.add_argument("--spec", required=True, metavar="SPEC", help="sweep spec file (.toml or .json)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory (resumable)")
    parser.add_argument(
        "--executor",
        choices=("local", "dask"),
        default="local",
        help="local: a process pool (default); dask: a dask.distributed cluster",
    )
    parser.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="dask scheduler address (e.g. tcp://host:8786); default: an in-process LocalCluster",
    )
    parser.add_argument(
        "--jobs",
        type=int,
        default=None,
        metavar="J",
        help="worker processes (local pool or LocalCluster; default: the number of CPUs)",
    )
    parser.add_argument(
        "--retries", type=int, default=1, metavar="N", help="dask retries of a point on a lost worker"
    )
    parser.add_argument(
        "--max-points", type=int, default=None, metavar="N", help="run only the first N points of the spec"
    )
    parser.add_argument(
        "--point-function",
        default=None,
        metavar="MODULE:FUNCTION",
        help="advanced: run this function per point instead of ssmpc.sweep.points:run_point",
    )
    parser.add_argument(
        "--keep-finished",
        action="store_true",
        help="keep the finished points in DIR although the code changed since they ran (each point "
        "records the code fingerprint it ran with), unless the shared fitting defaults changed; "
        "default: a code change reruns them",
    )
    parser.add_argument("--no-plots", action="store_true", help="table only, no PNG plots")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    parser.set_defaults(handler=run_sweep_command)


def _fmt(value: Any) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:.3f}"


def run_sweep_command(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ssmpc.sweep import load_spec, run_sweep
    from ssmpc.sweep.run import ABOVE_MM, WITHIN_FACTOR

    if args.jobs is not None and args.jobs < 1:
        raise ValueError(f"--jobs must be an integer >= 1; received {args.jobs}")
    if args.retries < 0:
        raise ValueError(f"--retries must be an integer >= 0; received {args.retries}")
    if args.max_points is not None and args.max_points < 1:
        raise ValueError(f"--max-points must be an integer >= 1; received {args.max_points}")
    if args.scheduler is not None and args.executor != "dask":
        raise ValueError(f"--scheduler needs --executor dask; received --executor {args.executor}")
    spec = load_spec(args.spec)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out must be a directory; received {args.out!r}, an existing file")
    results = run_sweep(
        spec,
        out,
        executor=args.executor,
        jobs=args.jobs,
        scheduler=args.scheduler,
        retries=args.retries,
        max_points=args.max_points,
        point_function=args.point_function,
        progress=not (args.no_progress or args.json),
        plots=not args.no_plots,
        keep_finished=args.keep_finished,
    )
    run, files = results["run"], results["files"]
    summary = {
        "out": str(out),
        "table_csv": files["csv"],
        "table_json": files["json"],
        "table_parquet": files["parquet"],
        "plots": files.get("plots", []),
        "executor": run["executor"],
        "scheduler": run.get("scheduler"),
        "jobs": run["jobs"],
        "points": run["points"],
        "ran": run["ran"],
        "skipped": run["skipped"],
        "stale": run["stale"],
        "failed": results["failed"],
        "summary": results["summary"],
        "point_time_s_median": run["point_time_s_median"],
        "wall_time_s": run["wall_time_s"],
    }
    if args.json:
        print_json(summary)
        return 0
    print(
        f"{'controller':<8} {'points':>6} {'median mm':>9} {'p90 mm':>8} {'worst mm':>8} "
        f"{'best at':>8} {f'within {WITHIN_FACTOR:g}x':>11} {f'> {ABOVE_MM:g} mm':>8}  worst point"
    )
    for controller, v in results["summary"].items():
        within = f"{v['within_best']}/{v['compared']}"
        print(
            f"{controller:<8} {v['points']:>6} {_fmt(v['median_mm']):>9} {_fmt(v['p90_mm']):>8} "
            f"{_fmt(v['worst_mm']):>8} {v['best_at']:>8} {within:>11} {v['above_mm']:>8}  "
            f"{v['worst_point'] or '-'}"
        )
    for point, error in results["failed"].items():
        print(f"failed: {point}: {error}")
    stale = f" ({len(run['stale'])} of them run by other code)" if run["stale"] else ""
    print(
        f"{len(run['ran'])} point(s) run, {len(run['skipped'])} from DIR{stale}, "
        f"{len(run['failed'])} failed, "
        f"{run['wall_time_s']:.1f} s ({run['executor']})"
    )
    print(f"table: {files['csv']} and {files['json']}")
    return 0
