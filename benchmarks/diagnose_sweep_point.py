"""Why a sweep point fails: rerun one point of a sweep spec and take its tracking error apart.

The point is rerun by the sweep's own procedure (:func:`ssmpc.sweep.points.prepare_point`, then
:func:`ssmpc.results.comparison.compare_controllers`: same data protocols, fitting defaults and
tuning grid), optionally with model hyper-parameters changed for every controller of a kind
(``--set ssm.order=2``) or with the forced runs above an amplitude left out for every model
(``--forced-max-amplitude 0.5``), or tuned on a circle of another tension amplitude for every
controller (``--tuning-amplitude 0.4``; ``task``: the point's ``reference.amplitude``). Per
controller it prints the closed-loop mean tip error, the tuned settings, the model's choices,
and where the error comes from: the mean signed error per axis (a steady offset), the error left
once that offset is removed, the best time shift of the reference (a lag), and the model's own
open-loop prediction of the reference from its tensions. The reference's size (radius in the
bending plane, axial excursion) is printed too. Only the point's first reference is taken apart
(the population specs have one).

    python benchmarks/diagnose_sweep_point.py --spec examples/sweep_diamond90_population.toml \
        --point p0018 [--seed 0] [--controllers SSM-MPC,LK-MPC,CC-MPC] [--set ssm.order=2]
        [--forced-max-amplitude 0.5] [--tuning-amplitude X|task] [--keep DIR] [--json]

About 2 core-minutes per controller.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from ssmpc.cli.common import CommandError
from ssmpc.cli.model_commands import parse_settings
from ssmpc.closed_loop.tuning import TUNING_AMPLITUDE
from ssmpc.datasets import Trajectory, read_trajectories, write_trajectories
from ssmpc.models.defaults import fit_defaults
from ssmpc.models.io import load_model
from ssmpc.results.comparison import CONTROLLERS, compare_controllers, controller_kind
from ssmpc.sweep.points import plan_points, prepare_point
from ssmpc.sweep.spec import load_spec
from ssmpc.threads import limit_blas_threads

TIP = ("tip_x", "tip_y", "tip_z")
MAX_SHIFT = 6  # samples either way for the lag search
SETTINGS_SHOWN = ("r_weight", "cost", "estimator", "disturbance")


def _columns(log: Trajectory, prefix: str) -> np.ndarray:
    names = list(log.measurement_names)
    return log.measurements[:, [names.index(f"{prefix}:{axis}") for axis in TIP]]


def reference_size(reference: Trajectory) -> dict[str, float]:
    """Radius about the centre in the bending (y, z) plane and the axial (x) excursion, mm."""
    tip = reference.measurements[:, :3]
    centre = tip.mean(axis=0)
    return {
        "radius_mm": float(np.linalg.norm(tip[:, 1:] - centre[1:], axis=1).mean()),
        "axial_excursion_mm": float(np.ptp(tip[:, 0])),
    }


def error_parts(log: Trajectory, skip: int) -> dict[str, Any]:
    """Offset, offset-free error and best time shift of a tracking log after ``skip`` samples.

    The shift is searched on the offset-free error; a negative shift means the tip runs behind
    the reference (it is nearest to the reference that many samples earlier)."""
    true, ref = _columns(log, "true")[skip:], _columns(log, "ref")[skip:]
    keep = np.all(np.isfinite(true), axis=1) & np.all(np.isfinite(ref), axis=1)
    error = true[keep] - ref[keep]
    offset = error.mean(axis=0)
    shifts = {}
    for shift in range(-MAX_SHIFT, MAX_SHIFT + 1):
        a = true[MAX_SHIFT : len(true) - MAX_SHIFT] - offset
        b = ref[MAX_SHIFT + shift : len(ref) - MAX_SHIFT + shift]
        shifts[shift] = float(np.nanmean(np.linalg.norm(a - b, axis=1)))
    best = min(shifts, key=shifts.__getitem__)
    return {
        "mean_error_mm": float(np.linalg.norm(error, axis=1).mean()),
        "offset_mm": {axis: float(v) for axis, v in zip(TIP, offset, strict=True)},
        "offset_free_error_mm": float(np.linalg.norm(error - offset, axis=1).mean()),
        "best_shift_samples": int(best),
        "best_shift_error_mm": shifts[best],
    }


def open_loop_error(model_file: Path, reference: Trajectory, skip: int) -> float:
    """The model's free-run prediction of the reference from its tensions (mean tip error, mm)."""
    model = load_model(model_file)
    predicted = model.predict(reference).measurements[skip:, :3]  # with its dead time and input path
    return float(np.nanmean(np.linalg.norm(predicted - reference.measurements[skip:, :3], axis=1)))


def model_configs(items: list[str], controllers: tuple[str, ...]) -> dict[str, dict[str, Any]]:
    """``["kind.key=value", ...]`` -> kind -> the shared fitting defaults with those changes."""
    kinds = {controller_kind(c) for c in controllers}
    by_kind: dict[str, list[str]] = {}
    for item in items:
        kind, sep, rest = item.partition(".")
        if not sep:
            raise SystemExit(f"`--set` expects KIND.KEY=VALUE (e.g. ssm.order=2); received {item!r}")
        if kind not in kinds:
            raise SystemExit(f"`--set {item}`: no controller of kind {kind!r}; their kinds: {sorted(kinds)}")
        by_kind.setdefault(kind, []).append(rest)
    try:
        return {kind: fit_defaults(kind) | parse_settings(values, kind) for kind, values in by_kind.items()}
    except CommandError as error:
        raise SystemExit(str(error)) from None


def drop_forced_above(data_dir: Path, amplitude: float) -> tuple[int, int]:
    """Keep the forced runs recorded at amplitudes <= ``amplitude``; returns (kept, recorded)."""
    path = data_dir / "forced.h5"
    runs = read_trajectories(path)
    kept = [run for run in runs if float(run.metadata.get("amplitude", np.inf)) <= amplitude]
    if len(kept) < 2:
        raise SystemExit(f"`--forced-max-amplitude {amplitude}` keeps {len(kept)} forced runs; need 2")
    path.unlink()
    write_trajectories(path, kept)
    return len(kept), len(runs)


def diagnose(args: argparse.Namespace) -> dict[str, Any]:
    spec = load_spec(args.spec)
    seed = spec.seeds[0] if args.seed is None else args.seed
    if args.point.count("-") and args.seed is not None:
        raise SystemExit("`--seed` and a point id with its seed (e.g. p0018-s0) name the seed twice")
    point = args.point if args.point.count("-") else f"{args.point}-s{seed}"
    tasks = {task["id"]: task for task in plan_points(spec)}
    if point not in tasks:
        raise SystemExit(f"`--point` {point!r} is not in {args.spec}; expected e.g. {next(iter(tasks))}")
    task = tasks[point]
    controllers = tuple(args.controllers.split(","))
    unknown = [c for c in controllers if c not in CONTROLLERS]
    if unknown:
        raise SystemExit(f"`--controllers`: unknown {unknown}; expected names from {list(CONTROLLERS)}")
    configs = model_configs(args.set, controllers)
    tuning_amplitude = TUNING_AMPLITUDE
    if args.tuning_amplitude == "task":
        if "reference.amplitude" not in task["values"]:
            raise SystemExit("`--tuning-amplitude task` needs a spec that varies `reference.amplitude`")
        tuning_amplitude = float(task["values"]["reference.amplitude"])
    elif args.tuning_amplitude is not None:
        try:
            tuning_amplitude = float(args.tuning_amplitude)
        except ValueError:
            raise SystemExit(
                f"`--tuning-amplitude` must be a number or 'task'; received {args.tuning_amplitude!r}"
            ) from None
    settings = task["point"]
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="ssmpc-diagnose-") as tmp:
        folder = Path(args.keep) if args.keep else Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        design_file, data_dir, references = prepare_point(task, folder)
        forced = None
        if args.forced_max_amplitude is not None:
            forced = drop_forced_above(data_dir, args.forced_max_amplitude)
        out = compare_controllers(
            str(design_file),
            data_dir,
            references,
            seed=int(task["seed"]),
            duration=settings["duration_s"],
            tuning_duration=settings["tuning_duration_s"],
            grid={k: tuple(v) for k, v in settings["grid"].items()},
            controllers=controllers,
            progress=False,
            artifacts_dir=folder / "artifacts",
            model_configs=configs,
            tuning_amplitude=tuning_amplitude,
        )
        reference = references[0]
        if not isinstance(reference, Trajectory):
            from ssmpc.testbed import load_reference

            reference = load_reference(reference, str(design_file), seed=int(task["seed"]))
        # the closed loop's rule: the first period is left out of runs longer than two periods
        rate = float(reference.metadata["sample_rate_hz"])
        period = int(round(float(reference.metadata["period_s"]) * rate))
        duration = settings["duration_s"]
        steps = 3 * period if duration is None else int(round(float(duration) * rate))  # track's default
        skip = period if steps > 2 * period else 0
        result: dict[str, Any] = {
            "point": point,
            "values": task["values"],
            "reference": reference_size(reference),
            "set": list(args.set),
            "forced_runs_kept": forced,
            "tuning_amplitude": tuning_amplitude,
            "controllers": {},
        }
        for name, entry in out["controllers"].items():
            files = entry["files"]
            log = read_trajectories(files["tracking"])[0]
            model = entry["model"]
            inner = model.get("inner", model)
            result["controllers"][name] = {
                "tracking_mean_error_mm": next(iter(entry["tracking"].values()))["mean_error_mm"],
                **error_parts(log, skip),
                "open_loop_error_mm": open_loop_error(Path(files["model"]), reference, skip),
                "settings": {k: entry["settings"][k] for k in SETTINGS_SHOWN},
                "model": {
                    "kind": controller_kind(name),
                    "n_state": inner.get("n_state"),
                    "order": inner.get("order"),
                    "input_delay": model.get("input_delay"),
                    "input_lag_s": model.get("input_lag"),
                },
            }
    result["wall_time_s"] = time.perf_counter() - started
    result["host"] = platform.node()
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spec", required=True, help="a sweep spec (TOML)")
    parser.add_argument("--point", required=True, help="a point id, e.g. p0018 or p0018-s0")
    parser.add_argument("--seed", type=int, default=None, help="the point's seed (default: the spec's first)")
    parser.add_argument("--controllers", default=",".join(CONTROLLERS))
    parser.add_argument("--set", action="append", default=[], metavar="KIND.KEY=VALUE")
    parser.add_argument("--forced-max-amplitude", type=float, default=None)
    parser.add_argument("--tuning-amplitude", default=None, help="a fraction of the tension range, or 'task'")
    parser.add_argument("--keep", default=None, help="keep the data, models and logs in this folder")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    limit_blas_threads(1)
    result = diagnose(args)
    if args.json:
        json.dump(result, sys.stdout, indent=2, default=float)
        print()
        return 0
    ref = result["reference"]
    print(f"{result['point']}: {json.dumps(result['values'])}")
    print(f"reference: radius {ref['radius_mm']:.2f} mm, axial excursion {ref['axial_excursion_mm']:.2f} mm")
    if result["forced_runs_kept"]:
        print("forced runs kept: {} of {}".format(*result["forced_runs_kept"]))
    print(
        f"{'controller':10s} {'error':>6s} {'offset x/y/z':>20s} {'no offset':>9s} "
        f"{'shift':>5s} {'open loop':>9s}  settings / model  (shift < 0: the tip runs behind)"
    )
    for name, c in result["controllers"].items():
        offset = "/".join(f"{v:+.2f}" for v in c["offset_mm"].values())
        print(
            f"{name:10s} {c['tracking_mean_error_mm']:6.3f} {offset:>20s} {c['offset_free_error_mm']:9.3f} "
            f"{c['best_shift_samples']:5d} {c['open_loop_error_mm']:9.3f}  {c['settings']} {c['model']}"
        )
    print(f"({result['wall_time_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
