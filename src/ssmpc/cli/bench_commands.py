"""``ssmpc bench mpc``: time the MPC step against CasADi on one core (see ssmpc.control.benchmark)."""

from __future__ import annotations

import argparse
import sys

from ssmpc.cli.common import print_json

__all__ = ["register"]


def _bench_mpc(args: argparse.Namespace) -> int:
    from ssmpc.control.benchmark import available_solvers, bench_model, check_options, run_mpc_benchmark

    solvers = args.solvers or [name for name, why in available_solvers().items() if not why]
    check_options(args.horizons, args.steps, args.warmup, solvers)
    if not args.json and args.model == "ssm":
        print(f"fitting the benchmark SSM on a quick collection of {args.design} ...", file=sys.stderr)
    model = bench_model(args.model, design=args.design, seed=args.seed)
    options = {
        key: value
        for key, value in (
            ("u_min", args.u_min),
            ("u_max", args.u_max),
            ("u_rest", args.u_rest),
            ("R", args.input_weight),
            ("R_rate", args.rate_weight),
        )
        if value is not None
    }
    progress = None if args.json else (lambda line: print(line, file=sys.stderr))
    rows = run_mpc_benchmark(
        model,
        horizons=args.horizons,
        steps=args.steps,
        warmup=args.warmup,
        solvers=solvers,
        progress=progress,
        problem_options=options,
        derivatives=args.derivatives,
    )
    if args.json:
        print_json(rows)
        return 0
    first = rows[0] if rows else {}
    print(f"model {first.get('model')}: {first.get('n_state')} states, {first.get('n_input')} inputs")
    print(
        f"{'solver':<18} {'N':>4} {'median ms':>10} {'p99 ms':>9} {'prepare':>9} {'feedback':>9} "
        f"{'p99':>7} {'C solve':>8} {'cost':>12}"
    )
    for row in rows:
        phases = "".join(
            f" {row[key]:>{width}.3f}" if key in row else " " * (width + 1)
            for key, width in (
                ("prepare_median_ms", 9),
                ("feedback_median_ms", 9),
                ("feedback_p99_ms", 7),
                ("solve_median_ms", 8),
            )
        )
        print(
            f"{row['solver']:<18} {row['horizon']:>4} {row['median_ms']:>10.3f} {row['p99_ms']:>9.3f}"
            f"{phases} {row['cost']:>12.9g}"
        )
    for row in rows:
        if "phases_ms" in row:
            pieces = ", ".join(f"{key} {value:.3f}" for key, value in row["phases_ms"].items())
            print(f"N={row['horizon']} {row['solver']} medians (ms): {pieces}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``bench mpc`` to the ``ssmpc`` command line."""
    bench = subparsers.add_parser("bench", help="benchmarks")
    bench_sub = bench.add_subparsers(dest="bench_command", metavar="COMMAND", required=True)
    mpc = bench_sub.add_parser(
        "mpc", help="time the MPC step (median, p99, one core) against CasADi sqpmethod+qrqp RTI and IPOPT"
    )
    mpc.add_argument(
        "--model",
        default="ssm",
        help="'ssm' (default: an SSM fitted in memory on a quick seeded testbed collection of --design, "
        "~10 s), 'real' (the SSM behind the shared input path fitted on the bundled real measurements, 14 "
        "states, ~20 s), 'synthetic' (the "
        "3-state polynomial test model) or a model file (.npz from `ssmpc fit`)",
    )
    mpc.add_argument(
        "--design", default="diamond_70A", help="testbed design of the 'ssm' model (default diamond_70A)"
    )
    mpc.add_argument("--seed", type=int, default=0, help="seed of the default SSM model's data (default 0)")
    mpc.add_argument(
        "--horizons", type=int, nargs="+", default=[10, 20, 50], help="horizons (default 10 20 50)"
    )
    mpc.add_argument(
        "--steps", type=int, default=200, help="timed closed-loop steps per horizon (default 200)"
    )
    mpc.add_argument("--warmup", type=int, default=10, help="untimed first steps (default 10)")
    mpc.add_argument(
        "--solvers",
        nargs="+",
        default=None,
        help="subset of ssmpc-rti ssmpc-rti-joint ssmpc-converged casadi-qrqp-rti ipopt acados-rti "
        "(default: every one that can run here; acados-rti needs acados' Python interface)",
    )
    mpc.add_argument(
        "--u-min", type=float, help="lower input bound (default: the design's pretension for 'ssm'; 0.5 N)"
    )
    mpc.add_argument(
        "--u-max", type=float, help="upper input bound (default: the design's maximum tension for 'ssm'; 8 N)"
    )
    mpc.add_argument("--u-rest", type=float, help="input at rest (default: the lower bound)")
    mpc.add_argument("--input-weight", type=float, help="weight R on (u - u_rest)^2 (default 1e-3)")
    mpc.add_argument("--rate-weight", type=float, help="weight on input steps (default 1e-3)")
    mpc.add_argument(
        "--derivatives",
        choices=["auto", "numpy", "casadi", "casadi-jit"],
        default="auto",
        help="how our solver evaluates the model's derivatives (default auto: CasADi's when the model "
        "has symbolic dynamics, else NumPy)",
    )
    mpc.add_argument("--json", action="store_true", help="print a JSON list of rows")
    mpc.set_defaults(handler=_bench_mpc)
