"""``ssmpc tune``: tune a fitted model's MPC on the testbed (or a rig) by the reproduce's procedure.

The same grid (:data:`ssmpc.closed_loop.tuning.DEFAULT_GRID`), tuning reference (a 3 s circle that
no evaluation uses), run length, seeds and objective (the error the tracker measures) as
``ssmpc reproduce``, so that ``collect -> fit -> tune -> track`` gives the reproduce's figures.
The chosen settings go to a JSON file that ``ssmpc track --settings FILE`` reads.

With ``--plant MODULE:CLASS --config HW.toml --data DIR`` the same grid, run length, seed and
objective run on the rig, through its safety layer, on the tuning circle that ``ssmpc collect
--plant`` recorded through it into ``DIR`` (checked against the workspace measured there);
``--settle`` seconds at the safe command separate two settings.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

from ssmpc.cli.common import CommandError, model_label, print_json
from ssmpc.cli.rig_commands import add_data_argument, add_rig_arguments, run_tune_on_rig
from ssmpc.closed_loop.settings_file import file_sha256, write_settings
from ssmpc.closed_loop.tuning import (
    DEFAULT_GRID,
    PLANT_SEED_OFFSET,
    TUNING_BASE,
    TUNING_DURATION_S,
    settings_grid,
    tune_controller,
    tuning_reference,
)
from ssmpc.models import load_model

__all__ = ["register", "check_model_fits_testbed"]


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "tune",
        help="tune a model's MPC on the testbed (the reproduce's grid) and write the settings (JSON)",
        description=__doc__.splitlines()[0],
    )
    parser.add_argument("--model", required=True, metavar="MODEL", help="model file (.npz) of any kind")
    parser.add_argument("--design", default="diamond_70A", help="design name or design file (TOML)")
    parser.add_argument("--out", required=True, metavar="SETTINGS", help="settings file to write (.json)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the run (the reproduce's is 0)")
    parser.add_argument(
        "--duration",
        type=float,
        default=TUNING_DURATION_S,
        help=f"closed-loop seconds per grid point (default {TUNING_DURATION_S:g}, the reproduce's)",
    )
    parser.add_argument(
        "--grid",
        default=None,
        metavar="JSON",
        help="tuning grid as JSON, e.g. '{\"r_weight\": [0.1, 1.0]}' (default: the reproduce's grid)",
    )
    add_rig_arguments(parser, runtime_default=None)
    add_data_argument(parser)
    parser.add_argument(
        "--settle",
        type=float,
        default=2.0,
        metavar="SECONDS",
        help="with --plant: seconds at the safe command between two settings (the manipulator settles)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no per-setting progress (stderr)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON on stdout")
    parser.set_defaults(handler=run_tune)


def check_model_fits_testbed(model: Any, plant: Any, model_path: str) -> None:
    """Raise :class:`CommandError` when the model's channels or inputs are not the testbed's."""
    if tuple(plant.measurement_names) != tuple(model.measurement_names_):
        raise CommandError(
            f"`--model` {model_path}: the {model.kind} model's channels {list(model.measurement_names_)} "
            f"must match the testbed tracker's {list(plant.measurement_names)} "
            "(fit it on `ssmpc collect` data)"
        )
    if len(plant.input_names) != model.n_input_:
        raise CommandError(
            f"`--model` {model_path}: the {model.kind} model has {model.n_input_} inputs; the testbed has "
            f"{len(plant.input_names)} {list(plant.input_names)}"
        )


def _grid(text: str | None) -> dict[str, Any]:
    if text is None:
        return {k: tuple(v) for k, v in DEFAULT_GRID.items()}
    try:
        values = json.loads(text)
    except json.JSONDecodeError as error:
        raise CommandError(f"`--grid` must be a JSON object; received {text!r} ({error})") from error
    if not isinstance(values, dict) or not values:
        raise CommandError(f"`--grid` must be a non-empty JSON object of lists; received {text!r}")
    grid = {}
    for key, items in values.items():
        items = items if isinstance(items, list) else [items]
        grid[str(key)] = tuple(tuple(v) if isinstance(v, list) else v for v in items)
    try:
        settings_grid(grid, TUNING_BASE)
    except (TypeError, ValueError) as error:
        raise CommandError(f"`--grid`: {error}") from error
    return grid


def run_tune(args: argparse.Namespace) -> int:
    from ssmpc.testbed import TestbedPlant

    out = Path(args.out)
    if out.suffix.lower() != ".json":
        raise CommandError(f"`--out` must be a settings file ending in .json; received {args.out!r}")
    if not (math.isfinite(args.duration) and args.duration > 0):
        raise CommandError(f"`--duration` must be positive seconds; received {args.duration}")
    if args.seed < 0:
        raise CommandError(f"`--seed` must be an integer >= 0; received {args.seed}")
    grid = _grid(args.grid)
    if args.plant or args.config or args.runtime == "wallclock":
        if not (math.isfinite(args.settle) and args.settle >= 0):
            raise CommandError(f"`--settle` must be seconds >= 0; received {args.settle}")
        return run_tune_on_rig(args, grid)  # the same procedure, on the rig
    model = load_model(args.model)
    plant = TestbedPlant(args.design, seed=args.seed + PLANT_SEED_OFFSET)
    check_model_fits_testbed(model, plant, args.model)
    reference = tuning_reference(plant.design, seed=args.seed)
    latency = plant.design.sensor.latency_s
    started = time.perf_counter()
    tuned = tune_controller(plant, model, reference, grid, TUNING_BASE, args.duration, args.seed, latency)
    seconds = time.perf_counter() - started
    best_row = min(tuned.table, key=lambda row: row["score"])
    if not math.isfinite(best_row["score"]):
        raise CommandError(
            f"no setting of the grid tracked the tuning reference with the {model.kind} model (every run "
            "failed or diverged); nothing written"
        )
    tuned_for = {
        "model": str(args.model),
        "model_sha256": file_sha256(args.model),
        "model_kind": model.kind,
        "design": plant.design.name,
        "seed": args.seed,
        "reference": tuned.reference,
        "objective": tuned.objective,
        "score": best_row["score"],
        "duration_s": args.duration,
    }
    write_settings(out, tuned.best, tuned_for, {"grid": grid, "table": tuned.table, "seconds": seconds})
    summary = {"settings_file": str(out), "settings": tuned.best.to_dict(), **tuned_for, "tune_s": seconds}
    if args.json:
        print_json(summary)
    else:
        varied = {f for key in grid for f in key.split("+")}
        chosen = {k: v for k, v in tuned.best.to_dict().items() if k in varied}
        print(
            f"tuned {model_label(model)}-MPC on {plant.design.name} over {len(tuned.table)} settings in "
            f"{seconds:.0f} s: {chosen}, measured error {best_row['score']:.3f} mm on {tuned.reference}; "
            f"wrote {out}"
        )
    return 0
