"""``ssmpc track``: closed-loop tracking of a reference on the testbed with a fitted model."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from ssmpc.cli.common import CommandError, model_label, print_json
from ssmpc.cli.rig_commands import add_data_argument, add_rig_arguments, run_track_on_rig
from ssmpc.cli.tune_commands import check_model_fits_testbed
from ssmpc.closed_loop.loop import track
from ssmpc.closed_loop.settings import TrackingSettings
from ssmpc.closed_loop.settings_file import SettingsFileError, file_sha256, read_settings
from ssmpc.closed_loop.tuning import PLANT_SEED_OFFSET
from ssmpc.datasets import IncrementalTrajectoryWriter, write_hdf5
from ssmpc.models import load_model

#: The figures ``ssmpc track --json`` prints (at least).
TRACK_KEYS = (
    "mean_error_mm",
    "measured_mean_error_mm",
    "p95_error_mm",
    "max_error_mm",
    "solve_ms_median",
    "solve_ms_p99",
    "prepare_ms_median",
    "deadline_misses",
    "bound_violations",
    "dropped_frames",
)


def _partial_path(out: Path) -> Path:
    """Where the log streams while the loop runs (kept if the run fails or is interrupted)."""
    return out.with_name(out.stem + ".partial" + (out.suffix or ".h5"))


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "track",
        help="track a reference on the testbed with the MPC of a fitted model",
        description=(
            "Closed loop at the tracker rate: simulated Aurora -> encoder -> MPC (tailored SQP) -> cable "
            "tensions. The tracking error is the mean distance between the true tip point and the "
            "reference after the first period."
        ),
    )
    parser.add_argument("--model", required=True, metavar="MODEL", help="model file (.npz) of any kind")
    parser.add_argument("--design", default="diamond_70A", help="design name or design file (TOML)")
    parser.add_argument(
        "--reference",
        required=True,
        metavar="NAME_OR_PATH",
        help="reference name (circle_2s ... figure8_8s) or a dataset path, optionally PATH::NAME",
    )
    parser.add_argument("--duration", type=float, default=None, help="seconds (default: three periods)")
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of the run (plant noise, references), as in the reproduce"
    )
    parser.add_argument(
        "--settings",
        dest="settings_file",
        default=None,
        metavar="FILE",
        help="controller settings written by `ssmpc tune` (JSON); `--set` changes them further",
    )
    parser.add_argument(
        "--set",
        dest="settings",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help=f"controller setting, one of {[f for f in TrackingSettings().to_dict()]}",
    )
    parser.add_argument("--out", metavar="LOG", default=None, help="write the step-by-step log (HDF5)")
    add_rig_arguments(parser, runtime_default=None)
    add_data_argument(parser)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON on stdout")
    parser.set_defaults(handler=run_track)


def tracking_settings(settings_file: str | None, items: list[str], model_path: str) -> TrackingSettings:
    """The settings of a run: the file's (or the defaults), then the ``--set`` changes."""
    if settings_file is None:
        return parse_tracking_settings(items)
    try:
        base, tuned_for = read_settings(settings_file)
    except SettingsFileError as error:
        raise CommandError(f"`--settings` {error}") from error
    digest = tuned_for.get("model_sha256")
    if digest is not None and Path(model_path).is_file() and digest != file_sha256(model_path):
        print(
            f"ssmpc: warning: `--settings` {settings_file} were tuned for another model file "
            f"({tuned_for.get('model')!r}); using them with {model_path}",
            file=sys.stderr,
        )
    return parse_tracking_settings(items, base)


def parse_tracking_settings(items: list[str], base: TrackingSettings | None = None) -> TrackingSettings:
    """``["horizon=10", "r_weight=1"]`` -> validated :class:`TrackingSettings` (changes to ``base``)."""
    values: dict[str, Any] = dict(base.to_dict()) if base is not None else {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise CommandError(f"`--set` expects KEY=VALUE; received {item!r}")
        try:
            values[key.strip()] = json.loads(text)
        except json.JSONDecodeError:
            values[key.strip()] = text
    return TrackingSettings.from_dict(values)


def run_track(args: argparse.Namespace) -> int:
    from ssmpc.testbed import TestbedPlant, load_reference

    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise CommandError(f"`--duration` must be positive seconds; received {args.duration}")
    if args.out and Path(args.out).suffix.lower() not in (".h5", ".hdf5"):
        raise CommandError(f"`--out` must be an HDF5 log path ending in .h5 or .hdf5; received {args.out!r}")
    settings = tracking_settings(args.settings_file, args.settings, args.model)
    if args.plant or args.config or args.runtime == "wallclock":
        return run_track_on_rig(args, settings)  # a rig, or the testbed as software in the loop
    model = load_model(args.model)
    plant = TestbedPlant(args.design, seed=args.seed + PLANT_SEED_OFFSET)
    check_model_fits_testbed(model, plant, args.model)
    reference = load_reference(args.reference, plant.design, seed=args.seed)
    root = {"design": plant.design.name, "model": args.model}
    partial = _partial_path(Path(args.out)) if args.out else None
    writers: list[IncrementalTrajectoryWriter] = []

    def log_to(names: tuple[str, ...], inputs: tuple[str, ...]) -> IncrementalTrajectoryWriter:
        writers.append(
            IncrementalTrajectoryWriter(
                partial,
                names,
                inputs,
                metadata={"kind": "closed_loop", "partial": True},
                dataset_metadata=root,
            )
        )
        return writers[-1]

    try:
        result = track(
            plant,
            model,
            reference,
            settings,
            duration=args.duration,
            seed=args.seed,
            latency_s=plant.design.sensor.latency_s,
            progress=not args.no_progress and not args.json,
            log_to=log_to if partial is not None else None,
        )
    except BaseException as error:
        for writer in writers:
            writer.close()
        if writers and not isinstance(error, KeyboardInterrupt | SystemExit):
            raise CommandError(
                f"tracking failed ({error}); the steps logged so far are in {partial}"
            ) from error
        raise
    for writer in writers:
        writer.close()
    if args.out:
        write_hdf5(Path(args.out), [result.log], metadata=root)
        if partial is not None:
            partial.unlink(missing_ok=True)
    figures = {key: result.metrics[key] for key in TRACK_KEYS}
    summary = {
        "model": args.model,
        "model_kind": model.kind,
        "design": plant.design.name,
        "reference": result.log.metadata.get("reference", args.reference),
        "duration_s": (result.metrics["steps"] + result.metrics["skipped_slots"]) * plant.sample_period,
        **figures,
        "settings": settings.to_dict(),
        "log": args.out,
    }
    if args.json:
        print_json(summary)
    else:
        print(
            f"{model_label(model)}-MPC on {plant.design.name}, {summary['reference']}: mean error "
            f"{figures['mean_error_mm']:.3f} mm (measured {figures['measured_mean_error_mm']:.3f} mm), "
            f"p95 {figures['p95_error_mm']:.3f} mm, solve {figures['solve_ms_median']:.2f} ms median / "
            f"{figures['solve_ms_p99']:.2f} ms p99, {figures['deadline_misses']} deadline misses, "
            f"{figures['bound_violations']} bound violations"
        )
    return 0
