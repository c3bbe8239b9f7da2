"""``ssmpc track`` and ``ssmpc collect`` on any rig: ``--plant module:Class --config hw.toml``.

The rig class is built from the validated configuration (``Class(config)``); the model, the
configuration's motor mapping and channels and the rig's inputs are checked against each other
before the rig is configured, so nothing moves on a bad input. ``--runtime wallclock`` (the
default with ``--plant``) paces the loop by the tracker; without ``--plant`` it runs the testbed of
``--design`` as software in the loop (:class:`~ssmpc.hardware.sil.SILRig`).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ssmpc.cli.common import CommandError, model_label, print_json

__all__ = ["add_rig_arguments", "build_rig", "run_track_on_rig", "run_collect_on_rig"]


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
    from ssmpc.testbed import load_reference
    from ssmpc.testbed.design import resolve_design

    model = load_model(args.model)
    config, rig = build_rig(args, model)
    try:
        limits = safety_limits(config, rig.actuator, rig.sample_period)
        policy = runtime_policy(config)
    except ValueError as error:
        raise CommandError(str(error)) from error
    # the reference belongs to the design the rig simulates, if it simulates one (SIL)
    design = getattr(rig, "design", None) or args.design or "diamond_70A"
    reference = load_reference(args.reference, resolve_design(design), seed=args.seed)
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
    summary = {k: m[k] for k in keys} | runtime.metrics() | {"log": args.out, "runtime_log": str(runtime_log)}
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
    result = collect_on_rig(
        rig,
        args.out,
        limits,
        protocol,
        runtime=args.runtime or "wallclock",
        policy=policy,
        seed=args.seed,
        progress=not args.no_progress and not args.json,
    )
    if args.json:
        print_json(result)
    else:
        print(
            f"collected {result['counts']} through {type(rig).__name__} in {result['wall_time_s']:.1f} s: "
            f"fit with ssmpc fit KIND --decays {args.out}/decays/*.h5 --forced {args.out}/forced/*.h5"
        )
    return 0
