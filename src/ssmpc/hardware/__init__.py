"""Running on a real manipulator: the tracker / actuator interface, safety, adapters, SIL.

:mod:`~ssmpc.hardware.interface` (protocols and the testbed adapter), :mod:`~ssmpc.hardware.safety`
(bounds, rate limit, spike guard, watchdog, safe stop), :mod:`~ssmpc.hardware.config` (the rig's
TOML file), :mod:`~ssmpc.hardware.ndi` and :mod:`~ssmpc.hardware.can_bus` (adapters; the
``[hardware]`` extra), :mod:`~ssmpc.hardware.sil` (the testbed in another process at wall-clock
rate), :mod:`~ssmpc.hardware.registration` (tracker to robot base). Decays, forced runs and
references recorded through a rig: :mod:`ssmpc.closed_loop.rig_collect` and
:mod:`ssmpc.closed_loop.rig_references`; the dry run: :mod:`ssmpc.closed_loop.rig_check`. The
runtime that drives the closed loop on a rig is :mod:`ssmpc.closed_loop.runtime`.
"""

from ssmpc.hardware.config import HardwareConfig, load_hardware_config, parse_hardware_config
from ssmpc.hardware.interface import Actuator, Rig, SimulatedPlant, TestbedRig, Tracker, TrackerFrame
from ssmpc.hardware.safety import (
    EmergencyStop,
    OperatorStop,
    SafetyLayer,
    SafetyLimits,
    StopNotConfirmed,
    Watchdog,
    stop_on_signals,
)

__all__ = [
    "Actuator",
    "EmergencyStop",
    "HardwareConfig",
    "OperatorStop",
    "Rig",
    "SafetyLayer",
    "SafetyLimits",
    "SimulatedPlant",
    "StopNotConfirmed",
    "TestbedRig",
    "Tracker",
    "TrackerFrame",
    "Watchdog",
    "load_hardware_config",
    "parse_hardware_config",
    "stop_on_signals",
]
