"""Benchmark: SSM-MPC through the software-in-the-loop path at wall-clock rate (issue 15).

Runs the same controller (same model, settings, reference, seed) twice on the default design:
in simulated time (``track`` on the testbed) and through the SIL path (the testbed in another
process at 40 Hz behind the tracker / actuator interfaces, the wall-clock runtime, the safety
layer and the watchdog). Prints the step jitter (p50 / p99 of |period - dt| over the steps without
overrun), frames used twice, the tracking error of both runs and their ratio, and every overrun
and how the policy handled it; ``--slow-solver-ms 30`` adds a run whose solver sleeps that long
per step on purpose (slower than the 25 ms period). ``--json`` prints everything.

    python benchmarks/bench_sil.py [--model SSM.npz] [--duration 60] [--slow-solver-ms 30] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any
from unittest import mock

from ssmpc.cli.track_commands import parse_tracking_settings
from ssmpc.closed_loop import DEFAULT_GRID, TrackingSettings, track, tune_controller, tuning_reference
from ssmpc.closed_loop import loop as loop_module
from ssmpc.closed_loop.loop import tracking_metrics
from ssmpc.closed_loop.runtime import RuntimePolicy, run_on_rig
from ssmpc.closed_loop.tuning import TUNING_BASE
from ssmpc.datasets import IncrementalTrajectoryWriter, read_hdf5
from ssmpc.datasets.trajectory import TIP_CHANNELS
from ssmpc.hardware.safety import EmergencyStop
from ssmpc.hardware.sil import SILRig
from ssmpc.models import load_model
from ssmpc.testbed import TestbedPlant, load_reference

RUNTIME_KEYS = (
    "jitter_ms_p50",
    "jitter_ms_p99",
    "frames_used_twice",
    "overruns",
    "skipped_frames",
    "missing_frames",
    "repeated_frames",
    "late_frames",
    "predicted_frames",
    "fallbacks",
    "deadline_misses",
    "frame_age_ms_p99",
    "compute_ms_p99",
    "safety_commands_sent",
    "safety_stop_reason",
)


class SlowController:
    """A controller whose ``step`` sleeps ``delay_s`` first, every ``every`` steps (slowed on purpose)."""

    def __init__(self, inner: Any, delay_s: float, every: int = 1) -> None:
        self.inner, self.delay_s, self.every, self.calls = inner, delay_s, every, 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def step(self, *args: Any, **kwargs: Any) -> Any:
        self.calls += 1
        if self.calls % self.every == 0:
            time.sleep(self.delay_s)
        return self.inner.step(*args, **kwargs)


def _fit(design: str, seed: int, quiet: bool, data: str | None) -> Path:
    """Collect the design's data and fit the SSM as ``ssmpc reproduce`` does (MODEL_CONFIGS)."""
    from ssmpc.datasets import read_trajectories
    from ssmpc.models import save_model
    from ssmpc.models.delay import fit_model
    from ssmpc.results.comparison import MODEL_CONFIGS
    from ssmpc.testbed.protocols import collect_all

    folder = Path(tempfile.mkdtemp(prefix="bench_sil_"))
    source = Path(data) if data else folder / "data"
    if data is None:
        collect_all(design, source, seed=seed, progress=not quiet)
    decays, forced = (read_trajectories(source / f"{name}.h5") for name in ("decays", "forced"))
    model, _ = fit_model("ssm", decays, forced, dict(MODEL_CONFIGS["ssm"]))
    save_model(folder / "ssm.npz", model)
    return folder / "ssm.npz"


def _sil_run(
    args: argparse.Namespace,
    model: Any,
    reference: Any,
    settings: TrackingSettings,
    slow_ms: float,
    every: int,
) -> dict[str, Any]:
    """One SIL run; a run the policy stops is reported up to its stop (from its streamed log)."""
    rig = SILRig(design=args.design, seed=args.seed, realtime_priority=args.realtime)
    build = loop_module.build_controller

    def slowed(*a: Any, **k: Any) -> Any:
        return SlowController(build(*a, **k), slow_ms / 1e3, every)

    log_path = Path(tempfile.mkdtemp(prefix="bench_sil_log_")) / "loop.h5"
    writers: list[IncrementalTrajectoryWriter] = []

    def log_to(names: tuple[str, ...], inputs: tuple[str, ...]) -> IncrementalTrajectoryWriter:
        writers.append(IncrementalTrajectoryWriter(log_path, names, inputs))
        return writers[-1]

    started = time.perf_counter()
    stop = "end of run"
    with mock.patch.object(loop_module, "build_controller", slowed if slow_ms > 0 else build):
        try:
            result, runtime = run_on_rig(
                rig,
                model,
                reference,
                settings,
                runtime="wallclock",
                duration=args.duration,
                seed=args.seed,
                log_to=log_to,
                policy=RuntimePolicy(realtime_priority=args.realtime),
            )
            m = result.metrics
        except EmergencyStop as error:  # a policy stop: the figures up to it
            stop, runtime = str(error), error.runtime  # type: ignore[attr-defined]
            for writer in writers:
                writer.close()
            log = read_hdf5(log_path)[0]
            names = list(model.measurement_names_)
            tip = [names.index(c) for c in TIP_CHANNELS]
            true = log.channels([f"true:{c}" for c in names])[:, tip]
            ref = log.channels([f"ref:{c}" for c in names])[:, tip]
            skip = min(len(true) // 2, int(round(float(reference.metadata["period_s"]) * 40)))
            m = tracking_metrics(true, ref, skip) | runtime.metrics()
            m |= {
                k: float("nan")
                for k in ("predicted_frames", "fallbacks", "deadline_misses", "solve_ms_median")
            }
            m["steps"] = len(true)
    out = {"mean_error_mm": m["mean_error_mm"], "p95_error_mm": m["p95_error_mm"], "stop": stop}
    out |= {k: m[k] for k in RUNTIME_KEYS} | {"slow_solver_ms": slow_ms, "slow_every": every}
    out |= {
        "wall_s": time.perf_counter() - started,
        "solve_ms_median": m["solve_ms_median"],
        "steps": m["steps"],
    }
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=None, help="an SSM model file (default: collect and fit now)")
    parser.add_argument("--data", default=None, help="a collect folder to fit on (default: collect now)")
    parser.add_argument("--design", default="diamond_70A")
    parser.add_argument("--reference", default="circle_4s")
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--slow-solver-ms", type=float, default=0.0, help="also run with a solver this slow")
    parser.add_argument(
        "--slow-every",
        type=int,
        nargs="+",
        default=[1],
        help="slow every N-th step (one run per N; default 1)",
    )
    parser.add_argument(
        "--set",
        dest="settings",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="controller settings instead of tuning (e.g. the tuned ones of a previous run)",
    )
    parser.add_argument("--no-tune", action="store_true", help="default settings instead of the tuned ones")
    parser.add_argument(
        "--realtime",
        type=int,
        default=0,
        metavar="PRIORITY",
        help="run the loop and the SIL server under SCHED_FIFO at this priority (1..99; 0: off)",
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    model_path = Path(args.model) if args.model else _fit(args.design, args.seed, args.json, args.data)
    model = load_model(model_path)
    plant = TestbedPlant(args.design, seed=args.seed)
    reference = load_reference(args.reference, plant.design, seed=args.seed)
    if args.no_tune or args.settings:
        settings = parse_tracking_settings(args.settings)
    else:  # the shared tuning procedure, in simulated time; the same settings serve every run
        tuned = tune_controller(
            TestbedPlant(args.design, seed=args.seed + 1),
            model,
            tuning_reference(plant.design, seed=args.seed),
            DEFAULT_GRID,
            TUNING_BASE,
            6.0,
            args.seed,
            plant.design.sensor.latency_s,
        )
        settings = tuned.best
    simulated = track(
        plant,
        model,
        reference,
        settings,
        duration=args.duration,
        seed=args.seed,
        latency_s=plant.design.sensor.latency_s,
    ).metrics
    result: dict[str, Any] = {
        "design": args.design,
        "reference": args.reference,
        "duration_s": args.duration,
        "rate_hz": 1.0 / plant.sample_period,
        "model": str(model_path),
        "simulated": {k: simulated[k] for k in ("mean_error_mm", "p95_error_mm", "solve_ms_median")},
        "settings": settings.to_dict(),
        "realtime_priority": args.realtime,
        "sil": _sil_run(args, model, reference, settings, 0.0, 1),
    }
    result["error_ratio_sil_over_simulated"] = result["sil"]["mean_error_mm"] / simulated["mean_error_mm"]
    if args.slow_solver_ms > 0:
        for every in args.slow_every:
            key = "sil_slow_solver" if every == 1 else f"sil_slow_solver_every_{every}"
            result[key] = _sil_run(args, model, reference, settings, args.slow_solver_ms, every)
    if args.json:
        json.dump(result, sys.stdout, indent=2, default=float)
        print()
        return 0
    print(f"{args.design}, {args.reference}, {args.duration:g} s at {result['rate_hz']:g} Hz")
    print(f"simulated time: mean error {simulated['mean_error_mm']:.3f} mm")
    for key in [k for k in result if k.startswith("sil")]:
        if isinstance(result[key], dict):
            r = result[key]
            print(
                f"{key} (solver +{r['slow_solver_ms']:g} ms): mean error {r['mean_error_mm']:.3f} mm, "
                "jitter p50 "
                f"{r['jitter_ms_p50']:.3f} / p99 {r['jitter_ms_p99']:.3f} ms, frames used twice "
                f"{r['frames_used_twice']}, overruns {r['overruns']}, skipped {r['skipped_frames']}, missing "
                f"{r['missing_frames']}, predicted {r['predicted_frames']}, stop: {r['stop']}"
            )
    print(f"SIL / simulated error: {result['error_ratio_sil_over_simulated']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
