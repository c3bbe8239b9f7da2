"""Decays and forced runs recorded through a rig (``ssmpc collect --plant``), written as they happen.

The protocol sizes are :class:`~ssmpc.testbed.protocols.ProtocolConfig`'s. A rig cannot push its
tip by hand, so its decays are released by the actuators: each ramps to a hold command (a pull in
a direction spread over 360 deg with a magnitude over ``decay_fraction`` of the range, as the
testbed's cable release: :func:`~ssmpc.closed_loop.rig_references.decay_holds`; antagonistic
inputs never pull against each other), holds it for ``hold_s``, ramps back to the safe command as
fast as the safety layer allows and records ``decay_duration_s`` from there. Forced runs drive
every input with smooth random / multisine signals (the testbed's generators) around
``forced_amplitudes`` of the range from the safe command. Every command is shaped to pass the
safety layer unchanged (steps below its rate limit and spike threshold), and what is recorded is
what the actuators received anyway.

**What is recorded is what happened.** Row ``k`` holds the frame measured before command ``k``
and that command as the safety layer passed it to the actuators (``inputs``, held to the next
row), as the testbed's records do. Time is the tracker's frame-number clock (slots of the sample
period). A decay's metadata ``released_at_s`` is when it is a free decay: after the applied command
reached the safe command, once the actuators have let go (from their feedback where they report
one, else ``actuator.release_s`` later; :func:`release_time`), plus the tracker latency (frames
before it still show the held pose). A fit uses the decay from there on
(:func:`ssmpc.datasets.free_decay`); the hold and the release are kept in the file, nothing
measured is lost. Frames the runtime skipped are recorded too, with the command held over them.

Every run is one file, ``DIR/decays/decayNN.h5`` / ``DIR/forced/forcedNN.h5``, streamed by
:class:`~ssmpc.datasets.IncrementalTrajectoryWriter` (readable after a crash up to its last commit;
a finished file is checksummed; a run cut short by a stop is marked ``aborted``, which ``ssmpc
fit`` refuses unless told otherwise) in the layout ``ssmpc fit --decays DIR/decays/*.h5 --forced
DIR/forced/*.h5`` reads. Beside each, ``DIR/runtime/NAME.h5`` holds the runtime's log of that
run: host time, the tracker's frame number and timestamp, frame age, compute time, overrun /
skipped / missing flags, the laser state, the requested command, and as inputs the applied one.
The root metadata holds the rest pose the tracker subtracts (when it has one). The laser stays off
throughout; the e-stop hook is polled by the watchdog thread and before every command; the safe
command ends every run and the whole collection.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ssmpc.closed_loop.runtime import RigRuntime, RuntimePolicy, rig_safety, stopping
from ssmpc.datasets import IncrementalTrajectoryWriter, Trajectory
from ssmpc.hardware.safety import SafetyLimits, Watchdog, stop_on_signals
from ssmpc.testbed.protocols import ProtocolConfig, multisine, smooth_random

__all__ = ["collect_on_rig", "toward_bounds", "ramp", "release_time"]


def toward_bounds(safe: np.ndarray, lower: np.ndarray, upper: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Commands ``x`` in [-1, 1] of the way from ``safe`` to ``upper`` (x > 0) or ``lower`` (x < 0)."""
    x = np.asarray(x, float)
    return np.where(x >= 0, safe + x * (upper - safe), safe + x * (safe - lower))


def ramp(start: np.ndarray, stop: np.ndarray, max_step: float) -> np.ndarray:
    """Commands from ``start`` (excluded) to ``stop`` (included), no input moving more than
    ``max_step`` a step (one row ``stop`` when it is within reach)."""
    gap = float(np.max(np.abs(np.asarray(stop) - np.asarray(start)), initial=0.0))
    n = max(1, math.ceil(gap / max_step - 1e-9)) if math.isfinite(max_step) else 1
    return start + (stop - start) * (np.arange(1, n + 1) / n)[:, None]


def _smooth(commands: np.ndarray, max_step: float) -> np.ndarray:
    """``commands`` with every step limited to ``max_step`` (the first row from the second on)."""
    if not math.isfinite(max_step):
        return commands
    out = commands.copy()
    for k in range(1, len(out)):
        out[k] = np.clip(out[k], out[k - 1] - max_step, out[k - 1] + max_step)
    return out


class _Recorder:
    """Rows as the module notes say: each slot's frame with the command applied over that slot.

    A command acts on a slot if it was sent before the slot's *next* frame arrived; frames that came
    while the loop was busy (skipped, an overrun) were measured under the command held before it.
    Commands are taken from the schedule by slot, so a run that loses slots stays on its clock."""

    def __init__(self, runtime: RigRuntime, first: np.ndarray) -> None:
        self.runtime = runtime
        self.z = np.asarray(first, float)  # the newest frame, not yet recorded (its slot is open)
        self.held = np.asarray(runtime.safety.previous, float).copy()  # the command acting now

    def record(
        self,
        commands: np.ndarray,
        path: Path,
        log_path: Path,
        metadata: dict[str, Any],
        root: dict[str, Any],
        safe: np.ndarray | None = None,
        latency_s: float = 0.0,
        release_s: float = 0.0,
    ) -> np.ndarray:
        """Send ``commands[slot]`` for each slot of the run; returns the rows' applied commands.

        ``safe`` (a decay): its ``released_at_s`` is stored (:func:`release_time`)."""
        runtime = self.runtime
        dt = runtime.sample_period
        applied_rows: list[np.ndarray] = []
        with (
            IncrementalTrajectoryWriter(
                path, runtime.measurement_names, runtime.input_names, metadata=metadata, dataset_metadata=root
            ) as writer,
            IncrementalTrajectoryWriter(
                log_path,
                runtime.log_names,
                runtime.input_names,
                metadata={"kind": "runtime", "run": metadata.get("name", "")},
                dataset_metadata=root,
            ) as log,
        ):
            slot0 = runtime.slot
            feedback_rows: list[np.ndarray] = []
            nan = np.full(len(runtime.input_names), np.nan)
            while (row := runtime.slot - slot0) < len(commands):
                z = runtime.step(commands[row])
                applied = np.asarray(runtime.applied_command, float)
                sent_at = runtime.last_sent_at
                # the drives' feedback, read right after the command: at the open slot's frame
                reported = nan if runtime.feedback is None else runtime.feedback
                measured = [self.z, *runtime.skipped_measurements]  # the slots this step closes
                for i, (frame, arrival) in enumerate(zip(measured, runtime.slot_arrivals, strict=True)):
                    # the slot's command: the new one if it was sent before the next frame came
                    acting = applied if arrival is None or sent_at < arrival else self.held
                    writer.append((row + i) * dt, frame, acting)
                    applied_rows.append(acting)
                    feedback_rows.append(reported if i == 0 else nan)
                log.append((runtime.slot - slot0) * dt, runtime.last_row, applied)
                self.z, self.held = z, applied
            done = np.array(applied_rows).reshape(-1, len(runtime.input_names))
            if safe is not None:
                released, how = release_time(done, np.array(feedback_rows), safe, dt, latency_s, release_s)
                writer.update_metadata(released_at_s=released, release_from=how)
        return done


def release_time(
    applied: np.ndarray,
    feedback: np.ndarray,
    safe: np.ndarray,
    dt: float,
    latency_s: float,
    release_s: float,
) -> tuple[float, str]:
    """When a decay recorded through the actuators is free (s on its clock), and from what.

    The actuators let go after the command reached the safe one (the last row whose applied command
    is not safe, plus one): with feedback, once every input's reported value is back within
    ``max(10 % of its hold's excursion, 4 standard deviations of its reading at rest)`` of where it
    settles (its median over the decay's second half: a load cell's offset is no excursion) for good;
    without, ``release_s`` later (``actuator.release_s``). The tracker latency is added (frames before
    it still show the held pose).
    """
    moving = np.flatnonzero(np.any(np.abs(applied - safe) > 1e-9, axis=1))
    commanded = int(moving[-1]) + 1 if moving.size else 0
    held = np.max(np.abs(applied - safe), axis=0)
    tail = feedback[commanded + (len(feedback) - commanded) // 2 :]
    usable = feedback.size and np.all(np.isfinite(feedback[commanded:]).any(axis=0)) and len(tail) >= 4
    if usable:
        with np.errstate(invalid="ignore"):
            noise = np.nanstd(tail, axis=0)
            settled = np.nanmedian(tail, axis=0)  # where the reading rests (a load cell's offset too)
        tolerance = np.maximum(0.1 * held, 4 * noise)
        after = feedback[commanded:]
        away = np.flatnonzero(np.any(np.abs(after - settled) > tolerance, axis=1))  # NaN rows are not away
        free = commanded + (int(away[-1]) + 1 if away.size else 0)
        return float(free * dt + latency_s), "feedback"
    return float(commanded * dt + release_s + latency_s), "actuator.release_s"


def collect_on_rig(
    rig: Any,
    out_dir: str | Path,
    limits: SafetyLimits,
    config: ProtocolConfig | None = None,
    runtime: Literal["simulated", "wallclock"] = "wallclock",
    policy: RuntimePolicy | None = None,
    seed: int = 0,
    progress: bool = False,
    input_axes: Sequence[str] | None = None,
    metadata: dict[str, Any] | None = None,
    release_s: float = 0.1,
) -> dict[str, Any]:
    """Record decays, forced runs and the references through ``rig`` into ``out_dir`` (see the
    module notes; ``input_axes``: which way each input pulls, :mod:`~ssmpc.closed_loop.rig_references`;
    ``metadata`` goes into every file's root metadata and ``collection.json``; ``release_s``: how long
    the actuators take to let go when they report no feedback, :func:`release_time`)."""
    from ssmpc.closed_loop.rig_references import check_input_axes, decay_holds

    config = config or ProtocolConfig()
    axes = check_input_axes(input_axes, tuple(rig.actuator.input_names))
    out = Path(out_dir)
    safety = rig_safety(rig, limits)
    plant = RigRuntime(rig, safety, runtime, policy, laser_after_steps=None)  # the laser stays off
    dt = plant.sample_period
    lower, upper = np.asarray(limits.lower, float), np.asarray(limits.upper, float)
    safe = np.asarray(limits.safe_command, float)
    # a step the safety layer passes unchanged: below the rate limit and the spike threshold
    max_step = 0.999 * min(limits.max_rate_n_s * dt, limits.spike_n)
    latency = float(getattr(rig, "latency_s", 0.0))
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 15]))
    root: dict[str, Any] = {"rig": type(rig).__name__, "seed": int(seed), "protocol": config.to_dict()}
    root |= dict(metadata or {})
    files: dict[str, list[str]] = {"decays": [], "forced": [], "references": []}
    started = time.perf_counter()
    reason = "collection finished"
    try:
        with stop_on_signals(safety), Watchdog(safety, stall_checks=runtime == "wallclock"), stopping(plant):
            plant.start()
            first = plant.reset(seed)
            rest = getattr(rig.tracker, "rest", None)
            if rest is not None:
                root["tracker_rest"] = np.asarray(rest, float).tolist()
            recorder = _Recorder(plant, first)
            hold_steps = max(1, int(round(config.hold_s / dt)))
            decay_steps = int(round(config.decay_duration_s / dt)) + 1
            holds = decay_holds(config.n_decays, seed, config.decay_fraction, lower, upper, safe, axes)
            for index, hold in enumerate(holds):
                commands = np.vstack(
                    [
                        ramp(safe, hold, max_step),
                        np.tile(hold, (hold_steps, 1)),
                        ramp(hold, safe, max_step),
                        np.tile(safe, (decay_steps, 1)),
                    ]
                )
                name = f"decay{index:02d}"
                meta = {
                    "kind": "decay",
                    "name": name,
                    "index": index,
                    "release": "actuators",
                    "hold_command": hold.tolist(),
                    "sample_rate_hz": 1.0 / dt,
                }
                path = out / "decays" / f"{name}.h5"
                log_path = out / "runtime" / f"{name}.h5"
                recorder.record(commands, path, log_path, meta, root, safe, latency, release_s)
                files["decays"].append(str(path))
                if progress:
                    print(f"decay {index + 1}/{config.n_decays}: {path}", flush=True)
            steps = int(round(config.forced_duration_s / dt))
            t = np.arange(steps) * dt
            for index in range(config.n_forced):
                amplitude = config.forced_amplitudes[index // 2 % len(config.forced_amplitudes)]
                make = multisine if index % 2 == 0 else smooth_random
                ramp_in = np.clip(t / 0.5, 0, 1)[:, None]
                signal = np.column_stack([make(rng, t, config.forced_bandwidth_hz) for _ in safe])
                # one-sided about a safe command at a bound (cable tensions), two-sided about one inside
                x = np.where(safe > lower, signal, 0.5 * (1 + signal))
                commands = _smooth(toward_bounds(safe, lower, upper, ramp_in * amplitude * x), max_step)
                commands = np.vstack([commands, ramp(commands[-1], safe, max_step)])  # back to rest
                name = f"forced{index:02d}"
                meta = {
                    "kind": "forced",
                    "name": name,
                    "index": index,
                    "excitation": "periodic" if index % 2 == 0 else "random",
                    "amplitude": amplitude,
                    "sample_rate_hz": 1.0 / dt,
                }
                path = out / "forced" / f"{name}.h5"
                recorder.record(commands, path, out / "runtime" / f"{name}.h5", meta, root)
                files["forced"].append(str(path))
                if progress:
                    print(f"forced run {index + 1}/{config.n_forced}: {path}", flush=True)
            specs = _reference_specs(config)
            for index, spec in enumerate(specs):
                path = _record_reference(
                    recorder, spec, config, out, root, lower, upper, safe, axes, max_step
                )
                files["references"].append(str(path))
                if progress:
                    print(f"reference {index + 1}/{len(specs)}: {path}", flush=True)
    except BaseException as error:
        reason = f"{type(error).__name__}: {error}"
        raise
    finally:
        plant.stop(reason)
    summary = {
        "out": str(out),
        "files": files,
        "counts": {k: len(v) for k, v in files.items()},
        "runtime": plant.metrics(),
        "wall_time_s": time.perf_counter() - started,
    }
    _write_summary(out, summary, root, axes, limits)
    return summary


def _reference_specs(config: ProtocolConfig) -> list[Any]:
    """The tuning circle, then the protocol's references."""
    from ssmpc.closed_loop.tuning import TUNING_AMPLITUDE
    from ssmpc.testbed.references import ReferenceSpec, reference_spec

    tuning = ReferenceSpec(name="tuning_circle_3s", shape="circle", period_s=3.0, amplitude=TUNING_AMPLITUDE)
    return [tuning] + [reference_spec(name) for name in config.references]


def _record_reference(
    recorder: _Recorder,
    spec: Any,
    config: ProtocolConfig,
    out: Path,
    root: dict[str, Any],
    lower: np.ndarray,
    upper: np.ndarray,
    safe: np.ndarray,
    axes: Sequence[str],
    max_step: float,
) -> Path:
    """Drive one reference's pattern open loop and store its phase average (module notes)."""
    from ssmpc.closed_loop.rig_references import average_periods, finite_period, reference_commands
    from ssmpc.datasets import read_hdf5, write_hdf5

    dt = recorder.runtime.sample_period
    period = finite_period(spec.period_s, dt)
    lead = int(round(config.reference_lead_in * period))
    whole = max(1, int(math.floor(config.reference_periods)))
    t = np.arange(lead + whole * period) * dt
    pattern = reference_commands(spec, t, lower, upper, safe, axes)
    ramp_in = np.clip(t / max(lead * dt, dt), 0, 1)[:, None]  # ease in from the safe command
    commands = _smooth(safe + ramp_in * (pattern - safe), max_step)
    commands = np.vstack([commands, ramp(commands[-1], safe, max_step)])  # back to rest
    raw = out / "references" / "raw" / f"{spec.name}.h5"
    meta = {"kind": "reference_run", "name": spec.name, "spec": spec.to_dict(), "sample_rate_hz": 1.0 / dt}
    recorder.record(commands, raw, out / "runtime" / f"reference_{spec.name}.h5", meta, root)
    (run,) = read_hdf5(raw)
    measured = run.measurements[lead : lead + whole * period]
    path = out / "references" / f"{spec.name}.h5"
    reference = Trajectory(
        time=np.arange(period) * dt,
        measurements=average_periods(measured, period),
        inputs=pattern[lead : lead + period],
        measurement_names=run.measurement_names,
        input_names=run.input_names,
        metadata={
            "kind": "reference",
            "name": spec.name,
            "period_s": spec.period_s,
            "shape": spec.shape,
            "spec": spec.to_dict(),
            "source": f"measured through the rig, the mean of {whole} period(s) after a lead-in",
            "periods_averaged": whole,
        },
    )
    write_hdf5(path, [reference], metadata=root)
    return path


def _write_summary(
    out: Path, summary: dict[str, Any], root: dict[str, Any], axes: Sequence[str], limits: SafetyLimits
) -> None:
    """``collection.json``: the measured workspace and rest pose, the files, the limits, the axes."""
    from ssmpc.closed_loop.rig_references import measured_workspace, write_collection_summary
    from ssmpc.datasets import read_trajectories

    runs = [
        t for group in ("decays", "forced") for p in summary["files"][group] for t in read_trajectories(p)
    ]
    runs += [t for p in sorted((out / "references" / "raw").glob("*.h5")) for t in read_trajectories(p)]
    decays = [t for p in summary["files"]["decays"] for t in read_trajectories(p)]
    ends = [np.nanmean(t.measurements[-10:], axis=0) for t in decays]
    write_collection_summary(
        out,
        {
            "workspace": measured_workspace(runs),
            "rest": {
                "channels": list(runs[0].measurement_names),
                "values": np.nanmean(ends, axis=0).tolist() if ends else None,
                "source": "the mean of the decays' last 10 frames",
            },
            "input_axes": list(axes),
            "limits": {
                "lower": list(limits.lower),
                "upper": list(limits.upper),
                "safe": list(limits.safe_command),
            },
            "files": summary["files"],
            "runtime": summary["runtime"],
            "wall_time_s": summary["wall_time_s"],
            "metadata": root,
        },
    )
