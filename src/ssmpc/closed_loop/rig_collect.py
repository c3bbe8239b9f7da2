"""Decays and forced runs recorded through a rig (``ssmpc collect --plant``), written as they happen.

The protocol sizes are :class:`~ssmpc.testbed.protocols.ProtocolConfig`'s. A rig cannot push its
tip by hand, so its decays are released by the actuators: each holds a command (a random pull of
``decay_fraction`` of the range on each input, different per decay) for ``hold_s`` and then drops
to the safe command, recording ``decay_duration_s``; forced runs drive every input with smooth
random / multisine signals (the testbed's generators) around ``forced_amplitudes`` of the range.
Every run is one file, ``DIR/decays/decayNN.h5`` / ``DIR/forced/forcedNN.h5``, streamed by
:class:`~ssmpc.datasets.IncrementalTrajectoryWriter` (readable after a crash up to its last
commit; a finished file is checksummed) in the layout ``ssmpc fit --decays DIR/decays/*.h5
--forced DIR/forced/*.h5`` reads. Frames the runtime skipped are recorded too (nothing measured
is lost); the safe command ends every run and the whole collection.
"""

from __future__ import annotations

import time
from contextlib import nullcontext
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ssmpc.closed_loop.runtime import RigRuntime, RuntimePolicy
from ssmpc.datasets import IncrementalTrajectoryWriter
from ssmpc.hardware.safety import SafetyLayer, SafetyLimits, Watchdog, stop_on_signals
from ssmpc.testbed.protocols import ProtocolConfig, multisine, smooth_random

__all__ = ["collect_on_rig"]


def _record(
    runtime: RigRuntime, commands: np.ndarray, path: Path, metadata: dict[str, Any], root: dict[str, Any]
) -> int:
    """Send ``commands`` one per period and stream every frame (the skipped ones too) to ``path``."""
    names, inputs = runtime.measurement_names, runtime.input_names
    dt = runtime.sample_period
    rows = 0
    with IncrementalTrajectoryWriter(path, names, inputs, metadata=metadata, dataset_metadata=root) as writer:
        held = commands[0]
        for command in commands:
            z = runtime.step(command)
            for skipped in runtime.skipped_measurements:  # came while busy: recorded with the held command
                writer.append(rows * dt, skipped, held)
                rows += 1
            writer.append(rows * dt, z, command)
            rows += 1
            held = command
    return rows


def collect_on_rig(
    rig: Any,
    out_dir: str | Path,
    limits: SafetyLimits,
    config: ProtocolConfig | None = None,
    runtime: Literal["simulated", "wallclock"] = "wallclock",
    policy: RuntimePolicy | None = None,
    seed: int = 0,
    progress: bool = False,
) -> dict[str, Any]:
    """Record decays and forced runs through ``rig`` into ``out_dir`` (see the module notes)."""
    config = config or ProtocolConfig()
    out = Path(out_dir)
    safety = SafetyLayer(rig.actuator, limits, rig.sample_period)
    plant = RigRuntime(rig, safety, runtime, policy)
    dt = plant.sample_period
    lower, upper = np.asarray(limits.lower, float), np.asarray(limits.upper, float)
    span = upper - lower
    safe = np.asarray(limits.safe_command, float)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 15]))
    root = {"rig": type(rig).__name__, "seed": int(seed), "protocol": config.to_dict()}
    files: dict[str, list[str]] = {"decays": [], "forced": []}
    started = time.perf_counter()
    reason = "collection finished"
    try:
        with stop_on_signals(safety):
            plant.start()
            with Watchdog(safety) if runtime == "wallclock" else nullcontext():
                plant.reset(seed)
                hold_steps = max(1, int(round(config.hold_s / dt)))
                decay_steps = int(round(config.decay_duration_s / dt)) + 1
                low, high = config.decay_fraction
                for index in range(config.n_decays):
                    hold = np.clip(lower + span * rng.uniform(low, high, len(span)), lower, upper)
                    commands = np.vstack([np.tile(hold, (hold_steps, 1)), np.tile(safe, (decay_steps, 1))])
                    path = out / "decays" / f"decay{index:02d}.h5"
                    meta = {
                        "kind": "decay",
                        "name": f"decay{index:02d}",
                        "index": index,
                        "release": "actuators",
                        "hold_command": hold.tolist(),
                        "released_at_s": hold_steps * dt,
                        "sample_rate_hz": 1.0 / dt,
                    }
                    _record(plant, commands, path, meta, root)
                    files["decays"].append(str(path))
                    if progress:
                        print(f"decay {index + 1}/{config.n_decays}: {path}", flush=True)
                steps = int(round(config.forced_duration_s / dt))
                t = np.arange(steps) * dt
                for index in range(config.n_forced):
                    amplitude = config.forced_amplitudes[index // 2 % len(config.forced_amplitudes)]
                    make = multisine if index % 2 == 0 else smooth_random
                    ramp = np.clip(t / 0.5, 0, 1)[:, None]
                    signal = np.column_stack([make(rng, t, config.forced_bandwidth_hz) for _ in span])
                    commands = np.clip(safe + ramp * amplitude * span * 0.5 * (1 + signal), lower, upper)
                    path = out / "forced" / f"forced{index:02d}.h5"
                    meta = {
                        "kind": "forced",
                        "name": f"forced{index:02d}",
                        "index": index,
                        "excitation": "periodic" if index % 2 == 0 else "random",
                        "amplitude": amplitude,
                        "sample_rate_hz": 1.0 / dt,
                    }
                    _record(plant, commands, path, meta, root)
                    files["forced"].append(str(path))
                    if progress:
                        print(f"forced run {index + 1}/{config.n_forced}: {path}", flush=True)
    except BaseException as error:
        reason = f"{type(error).__name__}: {error}"
        raise
    finally:
        plant.stop(reason)
    return {
        "out": str(out),
        "files": files,
        "counts": {k: len(v) for k, v in files.items()},
        "runtime": plant.metrics(),
        "wall_time_s": time.perf_counter() - started,
    }
