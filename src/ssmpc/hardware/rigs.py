"""Rigs built from a configuration file, and ``--plant module:Class`` resolution.

A rig class takes the validated :class:`~ssmpc.hardware.config.HardwareConfig` (``Class(config)``)
and has ``tracker``, ``actuator``, ``sample_period`` and ``latency_s`` (optionally the hooks
``emergency_stop() -> bool`` and ``laser(on)``). Built in: :class:`HardwareRig` (NDI Aurora +
CAN motors) and :class:`~ssmpc.hardware.sil.SILRig` (the testbed in another process).
"""

from __future__ import annotations

import importlib
import math
from typing import Any

from ssmpc.hardware.config import HardwareConfig
from ssmpc.hardware.safety import SafetyLimits

__all__ = ["HardwareRig", "load_rig_class", "safety_limits", "runtime_policy"]


class HardwareRig:
    """An NDI Aurora (:class:`~ssmpc.hardware.ndi.NDIAuroraTracker`) and CAN motors
    (:class:`~ssmpc.hardware.can_bus.CANActuator`) from the configuration's tables."""

    def __init__(self, config: HardwareConfig) -> None:
        from ssmpc.hardware.can_bus import CANActuator
        from ssmpc.hardware.ndi import NDIAuroraTracker

        self.config = config
        self.tracker = NDIAuroraTracker(config)
        self.actuator = CANActuator(config)
        self.sample_period = config.sample_period
        self.latency_s = float(config.rig["latency_s"])


def load_rig_class(spec: str) -> Any:
    """``"package.module:Class"`` -> the class (a clear error for a bad spec or a missing name)."""
    module_name, sep, name = spec.partition(":")
    if not sep or not module_name or not name:
        raise ValueError(f"`--plant` must be MODULE:CLASS, e.g. ssmpc.hardware.sil:SILRig; received {spec!r}")
    try:
        module = importlib.import_module(module_name)
    except ImportError as error:
        raise ValueError(f"`--plant` {spec!r}: cannot import module {module_name!r} ({error})") from error
    if not hasattr(module, name):
        raise ValueError(f"`--plant` {spec!r}: module {module_name!r} has no attribute {name!r}")
    return getattr(module, name)


def safety_limits(config: HardwareConfig, actuator: Any, sample_period: float) -> SafetyLimits:
    """The ``[safety]`` table on the actuator's inputs (defaults: its bounds, the lower one as the
    safe command, watchdog 4 periods, a send may take 0.8 of a period)."""
    table = config.safety
    n = len(actuator.input_names)
    lower = table["lower"] or [float(v) for v in actuator.input_lower]
    upper = table["upper"] or [float(v) for v in actuator.input_upper]
    safe = table["safe_command"] or lower
    if not (len(lower) == len(upper) == len(safe) == n):
        raise ValueError(
            f"{config.source}: `safety.lower/upper/safe_command` must have one value per actuator input "
            f"{list(actuator.input_names)}"
        )
    return SafetyLimits(
        tuple(lower),
        tuple(upper),
        tuple(safe),
        max_rate_n_s=float(table["max_rate_n_s"]),
        spike_n=float(table["spike_n"]),
        watchdog_s=float(table["watchdog_s"] or 4 * sample_period),
        send_timeout_s=float(table["send_timeout_s"] or 0.8 * sample_period),
        stop_ramp=bool(table["stop_ramp"]),
    )


def runtime_policy(config: HardwareConfig) -> Any:
    """The ``[runtime]`` table as a :class:`~ssmpc.hardware.policy.RuntimePolicy`."""
    from ssmpc.hardware.policy import RuntimePolicy

    table = config.runtime
    policy = RuntimePolicy(
        table["frame_timeout"],
        table["max_gap_s"],
        table["first_frame_s"],
        table["max_overruns"],
        table["realtime_priority"],
    )
    if table["max_predict_s"] >= policy.max_gap_s or not math.isfinite(table["max_predict_s"]):
        raise ValueError(
            f"{config.source}: `runtime.max_predict_s` ({table['max_predict_s']:g}) must be below "
            f"`runtime.max_gap_s` ({policy.max_gap_s:g})"
        )
    return policy
