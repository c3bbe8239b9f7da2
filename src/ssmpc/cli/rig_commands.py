"""``ssmpc rig check``, and ``ssmpc collect`` / ``tune`` / ``track`` on any rig: ``--plant module:Class
--config hw.toml``.

The rig class is built from the validated configuration (``Class(config)``); the model, the
configuration's motor mapping and channels and the rig's inputs are checked against each other
before the rig is configured, so nothing moves on a bad input. ``--runtime wallclock`` (the
default with ``--plant``) paces the loop by the tracker; without ``--plant`` it runs the testbed of
``--design`` as software in the loop (:class:`~ssmpc.hardware.sil.SILRig`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ssmpc.cli.common import CommandError, model_label, print_json

__all__ = [
    "register",
    "run_rig_check",
    "add_rig_arguments",
    "build_rig",
    "rig_reference",
    "run_track_on_rig",
    "run_tune_on_rig",
    "run_collect_on_rig",
]


def add_rig_arguments(parser: argparse.ArgumentParser, runtime_default: str | None) -> None:
    """``--plant``, ``--config`` and ``--runtime`` (shared by ``track`` and ``collect``)."""
    parser.add_argument(
        "--plant",
        metavar="MODULE:CLASS",
        default=None,
        help="a rig class built from --config, e.g. ssmpc.hardware.rigs:HardwareRig (NDI Aurora + CAN) or "
        "ssmpc.hardware.sil:SILRig (the testbed in another process at wall-clock rate)",
    )
    parser.add_argument("--config", metavar="HW.toml", default=None, help="the rig's configuration file")
    parser.add_argument(
        "--runtime",
        choices=("simulated", "wallclock"),
        default=runtime_default,
        help="simulated time (the testbed's default) or wall-clock time (the default with --plant)",
    )


def add_data_argument(parser: argparse.ArgumentParser) -> None:
    """``--data DIR``: the collection a rig's references and workspace come from."""
    parser.add_argument(
        "--data",
        metavar="DIR",
        default=None,
        help="with --plant: the directory `ssmpc collect --plant` wrote (its references, recorded "
        "through the rig, and the workspace measured there, which every reference must stay inside)",
    )


def build_rig(args: argparse.Namespace, model: Any | None = None) -> tuple[Any, Any]:
    """The configuration and the rig of ``--plant``/``--config`` (checked against ``model``)."""
    from ssmpc.hardware.config import load_hardware_config, parse_hardware_config
    from ssmpc.hardware.rigs import load_rig_class

    try:
        from ssmpc.hardware.sil import SILRig

        if args.config:
            config = load_hardware_config(args.config)  # a SIL rig serves the file's [sil] design
        else:  # no file: the testbed of `--design`, served in the loop
            config = parse_hardware_config(
                {
                    "tracker": {"kind": "sil"},
                    "actuator": {"kind": "sil"},
                    "sil": {"design": args.design or "diamond_70A"},
                },
                "<defaults>",
            )
        rig_class = load_rig_class(args.plant) if args.plant else SILRig
        if model is not None:
            config.check_model(model)
        rig = rig_class(config)
    except (ValueError, TypeError, FileNotFoundError, ImportError) as error:
        raise CommandError(str(error)) from error
    if getattr(rig, "wallclock_only", False) and args.runtime == "simulated":
        raise CommandError(
            f"`--runtime` simulated: {type(rig).__name__} runs in wall-clock time only; "
            "use --runtime wallclock (or the testbed without --plant for simulated time)"
        )
    if model is not None:
        tracker, actuator = rig.tracker, rig.actuator
        if tuple(tracker.measurement_names) != tuple(model.measurement_names_):
            raise CommandError(
                f"`--plant` {args.plant}: the tracker's channels {list(tracker.measurement_names)} must "
                f"match the {model_label(model)} model's {list(model.measurement_names_)}"
            )
        if tuple(actuator.input_names) != tuple(model.input_names_):
            raise CommandError(
                f"`--plant` {args.plant}: the actuator's inputs {list(actuator.input_names)} must match the "
                f"{model_label(model)} model's {list(model.input_names_)}"
            )
    return config, rig


def run_options(config: Any) -> dict[str, Any]:
    """What a rig's configuration sets for every run (:func:`~ssmpc.closed_loop.runtime.run_on_rig`)."""
    return {
        "laser_after_steps": int(config.safety["laser_after_steps"]),
        "max_predict_s": float(config.runtime["max_predict_s"]),
    }


def _writer_factory(path: Path | None, kind: str, writers: list[Any], root: dict[str, Any]) -> Any:
    from ssmpc.datasets import IncrementalTrajectoryWriter

    if path is None:
        return None

    def log_to(names: tuple[str, ...], inputs: tuple[str, ...]) -> Any:
        writers.append(
            IncrementalTrajectoryWriter(path, names, inputs, metadata={"kind": kind}, dataset_metadata=root)
        )
        return writers[-1]

    return log_to


def run_track_on_rig(args: argparse.Namespace, settings: Any) -> int:
    """``ssmpc track`` through a rig (see the module notes)."""
    from ssmpc.closed_loop.runtime import run_on_rig
    from ssmpc.datasets import write_hdf5
    from ssmpc.hardware.rigs import runtime_policy, safety_limits
    from ssmpc.models import load_model

    model = load_model(args.model)
    config, rig = build_rig(args, model)
    try:
        limits = safety_limits(config, rig.actuator, rig.sample_period)
        policy = runtime_policy(config)
    except ValueError as error:
        raise CommandError(str(error)) from error
    reference = rig_reference(args, rig, args.reference)
    out = Path(args.out) if args.out else None
    root = {
        "plant": args.plant or "ssmpc.hardware.sil:SILRig",
        "model": args.model,
        "config": config.to_dict(),
    }
    writers: list[Any] = []
    partial = out.with_name(out.stem + ".partial" + out.suffix) if out else None
    runtime_log = out.with_name(out.stem + ".runtime" + out.suffix) if out else None
    try:
        result, runtime = run_on_rig(
            rig,
            model,
            reference,
            settings,
            limits=limits,
            runtime=args.runtime or "wallclock",
            policy=policy,
            duration=args.duration,
            seed=args.seed,
            log_to=_writer_factory(partial, "closed_loop", writers, root),
            runtime_log_to=_writer_factory(runtime_log, "runtime", writers, root),
            **run_options(config),
        )
    except BaseException as error:
        for writer in writers:
            writer.close()
        if isinstance(error, KeyboardInterrupt | SystemExit):
            raise
        where = f"; the steps logged so far are in {partial} and {runtime_log}" if out else ""
        raise CommandError(f"tracking on the rig stopped ({error}){where}") from error
    for writer in writers:
        writer.close()
    if out is not None:
        write_hdf5(out, [result.log], metadata=root)
        partial.unlink(missing_ok=True)
    m = result.metrics
    keys = ("mean_error_mm", "measured_mean_error_mm", "p95_error_mm", "solve_ms_median", "solve_ms_p99")
    summary = (
        {k: m[k] for k in keys}
        | runtime.metrics()
        | {"log": args.out, "runtime_log": None if runtime_log is None else str(runtime_log)}
    )
    if args.json:
        print_json(summary)
    else:
        print(
            f"{model_label(model)}-MPC on {type(rig).__name__} ({args.runtime or 'wallclock'}): "
            "measured mean error "
            f"{m['measured_mean_error_mm']:.3f} mm (true {m['mean_error_mm']:.3f}), jitter p99 "
            f"{summary['jitter_ms_p99']:.2f} ms, {summary['overruns']} overruns, {summary['skipped_frames']} "
            f"skipped / {summary['missing_frames']} missing frames, stop: {summary['safety_stop_reason']}"
        )
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """``ssmpc rig check`` and ``ssmpc rig register``."""
    rig = subparsers.add_parser("rig", help="check a rig (tracker, actuator, safety) before an experiment")
    commands = rig.add_subparsers(dest="rig_command", metavar="RIG_COMMAND", required=True)
    check = commands.add_parser(
        "check",
        help="frame rate and quality, rest stillness, the frames it would send, a step test (latency)",
        description="A dry run of the rig: what the tracker delivers, how still the rest is, the frames "
        "the actuator would get for the lower / upper bounds and the safe command (none is sent), and "
        "a small step through the safety layer that measures the dead time (--no-step skips it).",
    )
    add_rig_arguments(check, runtime_default=None)
    check.add_argument("--design", default=None, help=argparse.SUPPRESS)
    check.add_argument("--duration", type=float, default=2.0, help="seconds of frames to read (default 2)")
    check.add_argument(
        "--step",
        type=float,
        default=0.25,
        metavar="FRACTION",
        help="the step test's size, of the way from the safe command to the upper bounds (default 0.25)",
    )
    check.add_argument("--no-step", action="store_true", help="send nothing (no step test)")
    check.add_argument("--json", action="store_true", help="print the figures as JSON on stdout")
    check.set_defaults(handler=run_rig_check)
    register_ = commands.add_parser(
        "register",
        help="the tracker-to-robot transform from paired points (CSV), for `tracker.registration`",
        description="Fit robot = R @ tracker + t to point pairs recorded in both frames (a CSV file with "
        "tracker_x, tracker_y, tracker_z, robot_x, robot_y, robot_z in mm; at least 3 points not on a line) "
        "and write it as JSON for the rig configuration's `tracker.registration`.",
    )
    register_.add_argument("--points", required=True, metavar="CSV", help="the point pairs (mm)")
    register_.add_argument("--out", required=True, metavar="JSON", help="the registration file to write")
    register_.add_argument("--json", action="store_true", help="print the result as JSON on stdout")
    register_.set_defaults(handler=run_rig_register)


def run_rig_register(args: argparse.Namespace) -> int:
    """``ssmpc rig register`` (:mod:`ssmpc.hardware.registration`)."""
    import json

    from ssmpc.hardware.registration import fit_registration, read_registration_points

    out = Path(args.out)
    if out.suffix.lower() != ".json":
        raise CommandError(f"`--out` must be a .json file; received {args.out!r}")
    tracker, robot = read_registration_points(args.points)
    registration = fit_registration(tracker, robot)
    result = registration.to_dict() | {"points": str(args.points)}
    out.write_text(json.dumps(result, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    if args.json:
        print_json(result | {"out": str(out)})
    else:
        print(
            f"registered {registration.n_points} points: FRE {registration.fre_mm:.3f} mm RMS, largest "
            f"residual {registration.max_residual_mm:.3f} mm; wrote {out} (set `tracker.registration` to it)"
        )
    return 0


def run_rig_check(args: argparse.Namespace) -> int:
    """``ssmpc rig check`` (:mod:`ssmpc.closed_loop.rig_check`); exit 1 when a check fails."""
    import math

    from ssmpc.closed_loop.rig_check import check_rig
    from ssmpc.hardware.rigs import runtime_policy, safety_limits

    if not (math.isfinite(args.duration) and args.duration > 0):
        raise CommandError(f"`--duration` must be positive seconds; received {args.duration}")
    if not (0 < args.step <= 1):
        raise CommandError(f"`--step` must be a fraction in (0, 1]; received {args.step}")
    if args.runtime == "simulated":
        raise CommandError(
            "`--runtime` simulated: a rig check measures wall-clock timing; leave --runtime out"
        )
    config, rig = build_rig(args)
    try:
        limits = safety_limits(config, rig.actuator, rig.sample_period)
        policy = runtime_policy(config)
    except ValueError as error:
        raise CommandError(str(error)) from error
    try:
        result = check_rig(
            rig,
            limits,
            float(config.rig["sample_rate_hz"]),
            float(config.tracker["rest_still_mm"]),
            policy,
            duration_s=args.duration,
            step_fraction=None if args.no_step else args.step,
        )
    except (RuntimeError, OSError) as error:  # its stop was sent: one line, no traceback
        raise CommandError(f"the rig check stopped ({type(error).__name__}: {error})") from error
    if args.json:
        print_json(result)
    else:
        frames, rest, sent = result["frames"], result["rest"], result["would_send"]
        mark = {True: "ok", False: "FAILED"}
        print(
            f"frames     {mark[frames['ok']]}: {frames['rate_hz']:.2f} Hz (configured "
            f"{frames['configured_rate_hz']:g}), {frames['valid_fraction']:.0%} valid, "
            f"{frames['frame_number_gaps']} gaps in the frame numbers"
        )
        if "largest_move_mm" in rest:
            print(
                f"rest       {mark[rest['ok']]}: moved {rest['largest_move_mm']:.3f} mm at most "
                f"(limit {rest['rest_still_mm']:g}), noise {rest['noise_mm']:.3f} mm"
            )
        for label in ("lower", "upper", "safe"):
            print(f"would send {label}: {' '.join(sent[label])}")
        if "step" in result:
            step = result["step"]
            latency = "-" if step["latency_s"] is None else f"{1e3 * step['latency_s']:.0f} ms"
            print(
                f"step test  {mark[step['ok']]}: dead time {step['dead_time_samples']} samples ({latency}), "
                f"response {step['response_mm']:.2f} mm"
            )
        for name, check in result.items():
            if isinstance(check, dict) and check.get("why"):
                print(f"  {name}: {check['why']}")
    return 0 if result["ok"] else 1


def rig_reference(args: argparse.Namespace, rig: Any, name: str) -> Any:
    """The reference ``name`` for ``rig``, checked against the workspace measured during the
    collection in ``--data`` (see :mod:`ssmpc.closed_loop.rig_references`); nothing has moved yet.

    Without ``--data`` only a rig that simulates a testbed design (SIL) takes a testbed reference
    (its tracker reports the testbed's frame); a hardware rig needs the collection's workspace.
    """
    from ssmpc.closed_loop.rig_references import (
        check_in_workspace,
        load_rig_reference,
        read_collection_summary,
    )
    from ssmpc.testbed import load_reference
    from ssmpc.testbed.design import resolve_design

    data = getattr(args, "data", None)
    design = getattr(rig, "design", None)
    try:
        if data is None:
            if design is None:
                load_rig_reference(name, None)  # a testbed name: says why it cannot be used here
                raise ValueError(
                    f"`--data` is missing: on {type(rig).__name__} a reference is checked against the "
                    "workspace measured during `ssmpc collect --plant`; pass that directory"
                )
            # the testbed the rig simulates: its references are in the rig's frame
            return load_reference(name, resolve_design(design), seed=args.seed)
        summary = read_collection_summary(data)
        reference = load_rig_reference(name, data)
        check_in_workspace(reference, summary["workspace"], f"--reference {name}")
    except (ValueError, FileNotFoundError) as error:
        raise CommandError(str(error)) from error
    return reference


def run_tune_on_rig(args: argparse.Namespace, grid: dict[str, Any]) -> int:
    """``ssmpc tune --plant``: the shared tuning procedure run on the rig (module notes)."""
    import math
    import time

    from ssmpc.closed_loop.runtime import run_on_rig
    from ssmpc.closed_loop.settings_file import file_sha256, write_settings
    from ssmpc.closed_loop.tuning import TUNING_BASE, tune_controller
    from ssmpc.hardware.rigs import runtime_policy, safety_limits
    from ssmpc.hardware.safety import EmergencyStop, OperatorStop
    from ssmpc.models import load_model

    if getattr(args, "data", None) is None:
        raise CommandError(
            "`--data` is missing: tuning on a rig runs the tuning circle `ssmpc collect --plant` recorded "
            "through it; pass that directory"
        )
    model = load_model(args.model)
    config, rig = build_rig(args, model)
    try:
        limits = safety_limits(config, rig.actuator, rig.sample_period)
        policy = runtime_policy(config)
    except ValueError as error:
        raise CommandError(str(error)) from error
    reference = rig_reference(args, rig, "tuning_circle_3s")
    runs = 0

    def run(settings: Any) -> dict[str, Any]:
        nonlocal runs
        if runs and args.settle > 0:
            time.sleep(args.settle)  # the safe command of the last run holds; the manipulator settles
        runs += 1
        try:
            result, _ = run_on_rig(
                rig,
                model,
                reference,
                settings,
                limits=limits,
                runtime=args.runtime or "wallclock",
                policy=policy,
                duration=args.duration,
                seed=args.seed,
                **run_options(config),
            )
        except OperatorStop as error:  # the e-stop (or its hook failed): the tuning ends here
            raise CommandError(f"tuning stopped by the operator ({error}); nothing written") from error
        except EmergencyStop as error:  # a policy stop (overruns, tracking lost): this setting failed
            raise ValueError(f"the run stopped safely: {error}") from error
        if not args.json and not args.no_progress:
            print(
                f"  setting {runs}: measured error {result.metrics['measured_mean_error_mm']:.3f} mm",
                file=sys.stderr,
                flush=True,
            )
        return result.metrics

    started = time.perf_counter()
    try:
        tuned = tune_controller(
            None, model, reference, grid, TUNING_BASE, args.duration, args.seed, rig.latency_s, run=run
        )
    except (RuntimeError, OSError) as error:  # the rig failed (its stop was sent): one line, no traceback
        raise CommandError(
            f"tuning on {type(rig).__name__} stopped after {runs} setting(s) ({type(error).__name__}: "
            f"{error}); nothing written"
        ) from error
    seconds = time.perf_counter() - started
    best_row = min(tuned.table, key=lambda row: row["score"])
    if not math.isfinite(best_row["score"]):
        raise CommandError(
            f"no setting of the grid tracked the tuning reference with the {model.kind} model on "
            f"{type(rig).__name__} (every run failed or stopped); nothing written"
        )
    tuned_for = {
        "model": str(args.model),
        "model_sha256": file_sha256(args.model),
        "model_kind": model.kind,
        "plant": args.plant or "ssmpc.hardware.sil:SILRig",
        "config": args.config,
        "data": str(args.data),
        "seed": args.seed,
        "reference": tuned.reference,
        "objective": tuned.objective,
        "score": best_row["score"],
        "duration_s": args.duration,
    }
    out = Path(args.out)
    write_settings(out, tuned.best, tuned_for, {"grid": grid, "table": tuned.table, "seconds": seconds})
    if args.json:
        print_json(
            {"settings_file": str(out), "settings": tuned.best.to_dict(), **tuned_for, "tune_s": seconds}
        )
    else:
        varied = {f for key in grid for f in key.split("+")}
        chosen = {k: v for k, v in tuned.best.to_dict().items() if k in varied}
        print(
            f"tuned {model_label(model)}-MPC on {type(rig).__name__} over {len(tuned.table)} settings in "
            f"{seconds:.0f} s: {chosen}, measured error {best_row['score']:.3f} mm on {tuned.reference}; "
            f"wrote {out}"
        )
    return 0


def run_collect_on_rig(args: argparse.Namespace) -> int:
    """``ssmpc collect --plant``: decays and forced runs on a rig (:mod:`~ssmpc.closed_loop.rig_collect`)."""
    from ssmpc.closed_loop.rig_collect import collect_on_rig
    from ssmpc.hardware.rigs import runtime_policy, safety_limits
    from ssmpc.testbed.protocols import ProtocolConfig

    config, rig = build_rig(args)
    try:
        limits = safety_limits(config, rig.actuator, rig.sample_period)
        policy = runtime_policy(config)
    except ValueError as error:
        raise CommandError(str(error)) from error
    protocol = ProtocolConfig.quick() if args.quick else ProtocolConfig()
    try:
        result = collect_on_rig(
            rig,
            args.out,
            limits,
            protocol,
            runtime=args.runtime or "wallclock",
            policy=policy,
            seed=args.seed,
            progress=not args.no_progress and not args.json,
            input_axes=config.rig["input_axes"],
            release_s=float(config.actuator["release_s"]),
            metadata={"plant": args.plant or "ssmpc.hardware.sil:SILRig", "config": config.to_dict()},
        )
    except (KeyboardInterrupt, SystemExit):
        raise
    except Exception as error:
        out = Path(args.out)
        done = sorted(str(p) for p in out.glob("*/*.h5")) if out.is_dir() else []
        kept = f"; the runs recorded so far ({len(done)} files, the last one marked aborted) are in {out}"
        hint = ""
        if "watchdog" in str(error):
            hint = (
                " (the loop stalled: a busy machine? `[safety] watchdog_s` in the config sets how long "
                "a stall may last, `[runtime] realtime_priority` runs the loop at real-time priority)"
            )
        raise CommandError(
            f"collection on {type(rig).__name__} stopped ({type(error).__name__}: {error}){hint}"
            f"{kept if done else ''}"
        ) from error
    if args.json:
        print_json(result)
    else:
        print(
            f"collected {result['counts']} through {type(rig).__name__} in {result['wall_time_s']:.1f} s: "
            f"fit with ssmpc fit KIND --decays {args.out}/decays/*.h5 --forced {args.out}/forced/*.h5, "
            f"then tune and track with --data {args.out}"
        )
    return 0
