"""``ssmpc reproduce``: the paper end to end on the testbed -> DIR/results.json, report.md/html, figures."""

from __future__ import annotations

import argparse
import math
from typing import Any

from ssmpc.cli.common import print_json

__all__ = ["register", "run_reproduce_command", "summary_table"]

#: Keys ``ssmpc reproduce --json`` prints.
JSON_KEYS = (
    "out",
    "results",
    "report_md",
    "report_html",
    "wall_time_s",
    "tasks_ran",
    "tasks_skipped",
    "overall",
    "laser_spot",
    "prediction",
    "timing",
    "goals",
)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "reproduce",
        help="reproduce the paper on the testbed: data, models, tuning, tracking, laser spot, report",
        description=(
            "For each design: collect the Step 1/Step 3 data, fit the SSM, Koopman and constant-curvature "
            "models, tune the three MPC controllers by one procedure, track the evaluation references and "
            "the laser-spot task; write DIR/results.json, DIR/report.md, DIR/report.html and PNG figures. "
            "Finished tasks are cached in DIR/cache: a rerun skips them."
        ),
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory (also the cache)")
    parser.add_argument(
        "--quick", action="store_true", help="CI size: one design, one reference, short runs (about a minute)"
    )
    parser.add_argument(
        "--designs",
        nargs="+",
        default=None,
        metavar="DESIGN",
        help="design names or TOML files (default: all three shipped designs; --quick: diamond_70A)",
    )
    parser.add_argument(
        "--references",
        nargs="+",
        default=None,
        metavar="NAME",
        help="evaluation references (default: circle/figure8 at 2, 4, 8 s; --quick: circle_2s)",
    )
    parser.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    parser.add_argument(
        "--ablation",
        action="store_true",
        help="also run the paper-plain SSM-MPC (ridge C_r, no input path) and it, LK-MPC and CC-MPC with "
        "the shared input path (lag only, and the full path SSM-MPC uses), and report them beside the others",
    )
    parser.add_argument(
        "--seeds",
        type=int,
        default=1,
        metavar="N",
        help="run seeds SEED .. SEED+N-1 and report means with 95 %% intervals over them (default 1)",
    )
    parser.add_argument(
        "--model-set",
        action="append",
        default=[],
        metavar="KIND.KEY=VALUE",
        dest="model_set",
        help="change one model hyper-parameter for this run, e.g. ssm.linear_refit=cv (repeatable)",
    )
    parser.add_argument(
        "--decay-release",
        choices=("hand", "cables"),
        default=None,
        help="how the testbed's decays are released (default hand, like the real rig)",
    )
    parser.add_argument(
        "--jobs",
        type=int,
        default=None,
        metavar="J",
        help="worker processes (default: the number of CPUs); results do not depend on it",
    )
    parser.add_argument("--no-report", action="store_true", help="results.json only, no report or figures")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    parser.set_defaults(handler=run_reproduce_command)


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:.{digits}f}"


def summary_table(results: dict[str, Any]) -> str:
    """The comparison table as plain text (what the command prints)."""
    lines = [
        f"{'design':<17} {'controller':<8} {'mean mm':>8} {'paper mm':>8} {'p95 mm':>8} {'solve ms':>8} "
        f"{'spot mm':>8}"
    ]
    for design, controllers in results["overall"].items():
        for controller, v in controllers.items():
            spot = results["laser_spot"].get(design, {}).get(controller, {})
            lines.append(
                f"{design:<17} {controller:<8} {_fmt(v['mean_error_mm']):>8} "
                f"{_fmt(v['paper_mean_error_mm'], 2):>8} {_fmt(v['p95_error_mm']):>8} "
                f"{_fmt(v['solve_ms_median'], 2):>8} {_fmt(spot.get('mean_error_mm')):>8}"
            )
    return "\n".join(lines)


def seed_table(seeds: dict[str, Any]) -> str:
    """Mean error over the seeds with its 95 % interval, and the paired differences in words."""
    lines = [f"over seeds {seeds['seeds']} (mean [95 % interval], mm):"]
    for design, summary in seeds["designs"].items():
        for controller, v in summary["controllers"].items():
            m = v["mean_error_mm"]
            lines.append(
                f"  {design:<17} {controller:<13} {_fmt(m['mean'])} [{_fmt(m['low'])}, {_fmt(m['high'])}]"
            )
        for name, d in summary["differences"].items():
            m = d["mean_error_mm"]
            lines.append(
                f"  {design:<17} {name}: {_fmt(m['mean'])} [{_fmt(m['low'])}, {_fmt(m['high'])}]: "
                f"{d['verdict']}"
            )
    return "\n".join(lines)


def _model_settings(items: list[str]) -> dict[str, dict[str, Any]]:
    """``["ssm.linear_refit=cv", ...]`` -> ``{"ssm": {"linear_refit": "cv"}}`` (JSON values or text)."""
    from ssmpc.cli.common import CommandError
    from ssmpc.cli.model_commands import parse_settings
    from ssmpc.results.comparison import CONTROLLERS

    kinds = sorted(set(CONTROLLERS.values()))
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        kind, dot, setting = item.partition(".")
        if not dot or kind not in kinds:
            raise ValueError(
                f"`--model-set` expects KIND.KEY=VALUE with KIND one of {kinds}; received {item!r}"
            )
        try:
            out.setdefault(kind, {}).update(parse_settings([setting], kind))
        except CommandError as error:  # parse_settings speaks of --set
            raise CommandError(f"`--model-set {item}`: {str(error).partition(': ')[2] or error}") from error
    return out


def run_reproduce_command(args: argparse.Namespace) -> int:
    import os
    from pathlib import Path

    from ssmpc.results.reproduce import ReproduceConfig, run_reproduce

    jobs = max(1, os.cpu_count() or 1) if args.jobs is None else args.jobs
    if jobs < 1:
        raise ValueError(f"--jobs must be an integer >= 1; received {args.jobs}")
    if args.seed < 0:
        raise ValueError(f"--seed must be an integer >= 0; received {args.seed}")
    if args.seeds < 1:
        raise ValueError(f"--seeds must be an integer >= 1; received {args.seeds}")
    changes: dict[str, Any] = {"seed": args.seed, "seeds": args.seeds, "ablation": args.ablation}
    if args.designs is not None:
        changes["designs"] = tuple(args.designs)
    if args.decay_release is not None:
        changes["decay_release"] = args.decay_release
    if args.references is not None:
        changes["references"] = tuple(args.references)
    if args.model_set:
        changes["model_settings"] = _model_settings(args.model_set)
    config = ReproduceConfig.quick(**changes) if args.quick else ReproduceConfig(**changes)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out must be a directory; received {args.out!r}, an existing file")
    results = run_reproduce(
        config, out, jobs=jobs, progress=not (args.no_progress or args.json), report=not args.no_report
    )
    report = results.get("report", {})
    summary = {
        "out": str(out),
        "results": str(out / "results.json"),
        "report_md": report.get("markdown"),
        "report_html": report.get("html"),
        "wall_time_s": results["wall_time_s"],
        "tasks_ran": results["run"]["tasks_ran"],
        "tasks_skipped": results["run"]["tasks_skipped"],
        "overall": results["overall"],
        "laser_spot": results["laser_spot"],
        "prediction": results["prediction"],
        "timing": results["timing"],
        "goals": results["goals"],
    }
    for section in ("seeds", "ablation"):
        if section in results:
            summary[section] = results[section]
    if args.json:
        print_json(summary)
        return 0
    print(summary_table(results))
    if "seeds" in results:
        print(seed_table(results["seeds"]))
    for goal in results["goals"]:
        print(
            f"goal: {goal['goal']}: {_fmt(goal['measured_mm'])} mm -> {'met' if goal['met'] else 'NOT met'}"
        )
    print(
        f"{len(summary['tasks_ran'])} task(s) run, {len(summary['tasks_skipped'])} from the cache, "
        f"{results['wall_time_s']:.1f} s"
    )
    print(f"results: {summary['results']}")
    if report:
        print(f"report: {report['html']} and {report['markdown']}")
    return 0
