"""``ssmpc compare prediction``: open-loop prediction of several model files on the same data."""

from __future__ import annotations

import argparse
from pathlib import Path

from ssmpc.cli.common import print_json, save_figure

__all__ = ["register"]

KINDS = ("forced", "decay", "all")


def register(subparsers: argparse._SubParsersAction) -> None:
    compare = subparsers.add_parser("compare", help="compare surrogate models")
    commands = compare.add_subparsers(dest="compare_command", metavar="WHAT", required=True)
    parser = commands.add_parser(
        "prediction",
        help="open-loop prediction errors of several models (same initial samples and inputs)",
        description=(
            "Predict every trajectory of a dataset open loop with each model, from the same initial "
            "sample and with the same recorded inputs, and report the tip errors per model."
        ),
    )
    parser.add_argument("--models", nargs="+", required=True, metavar="MODEL", help="model files (.npz)")
    parser.add_argument("--data", required=True, metavar="PATH", help="dataset (.h5, .csv or real .npz)")
    parser.add_argument(
        "--kind", choices=KINDS, default="forced", help="which trajectories to predict (default: forced runs)"
    )
    parser.add_argument(
        "--horizon",
        type=float,
        default=None,
        metavar="S",
        help="restart from the measurements every S seconds (default: one open-loop run)",
    )
    parser.add_argument(
        "--plot", metavar="PNG", default=None, help="write the overlay plot of the first trajectory"
    )
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.set_defaults(handler=run_prediction)


def _labels(paths: list[str], kinds: list[str]) -> list[str]:
    """Model kind as label; file stems where kinds repeat."""
    labels = [k if kinds.count(k) == 1 else Path(p).stem for p, k in zip(paths, kinds, strict=True)]
    if len(set(labels)) != len(labels):
        labels = [f"{label}[{i}]" for i, label in enumerate(labels)]
    return labels


def run_prediction(args: argparse.Namespace) -> int:
    from ssmpc.datasets import read_trajectories
    from ssmpc.models import load_model
    from ssmpc.models.comparison import compare_predictions, plot_prediction_comparison

    if args.horizon is not None and not args.horizon > 0:
        raise ValueError(f"--horizon must be a positive number of seconds; received {args.horizon}")
    models = [load_model(path) for path in args.models]
    labels = _labels(list(args.models), [m.kind for m in models])
    trajectories = read_trajectories(args.data)
    if args.kind != "all":

        def kind_of(t: object) -> str:
            return t.metadata.get("kind", "forced" if t.inputs is not None else "decay")  # type: ignore[attr-defined]

        found = sorted({kind_of(t) for t in trajectories})
        trajectories = [t for t in trajectories if kind_of(t) == args.kind]
        if not trajectories:
            raise ValueError(
                f"{args.data}: no trajectories of kind {args.kind!r}; it holds {found} (use --kind)"
            )
    comparison = compare_predictions(
        dict(zip(labels, models, strict=True)), trajectories, horizon=args.horizon
    )
    result = comparison.to_dict()
    result = {"data": str(args.data), "kind": args.kind, **result}
    for label, path in zip(labels, args.models, strict=True):
        result["models"][label]["file"] = str(path)
    if args.plot:
        fig, _ = plot_prediction_comparison(comparison)
        save_figure(fig, args.plot, dpi=120)
        result["plot"] = str(args.plot)
    if args.json:
        print_json(result)
        return 0
    print(
        f"open-loop prediction on {len(trajectories)} {args.kind} trajectories of {args.data}"
        + (f", restarted every {args.horizon:g} s" if args.horizon else "")
    )
    print(f"{'model':<20} {'mean_error_mm':>14} {'rmse_mm':>10} {'nmte_percent':>13} {'samples':>8}")
    for label in labels:
        m = result["models"][label]
        print(
            f"{label:<20} {m['mean_error_mm']:>14.3f} {m['rmse_mm']:>10.3f} {m['nmte_percent']:>13.2f} "
            f"{m['n_samples']:>8d}"
        )
    if args.plot:
        print(f"plot written to {args.plot}")
    return 0
