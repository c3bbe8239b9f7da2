"""What a lab implements to run ssmpc on its own manipulator: a tracker, an actuator, a rig.

* :class:`Tracker` gives :class:`TrackerFrame` s (host time, the tracker's own timestamp and frame
  number, the measurement in the model's channels, a quality figure); a frame with a non-finite
  measurement is a dropped frame (tool missing, low quality).
* :class:`Actuator` takes a command (one value per model input, e.g. cable tensions in N) and
  returns the command it applied; ``feedback()`` gives what the hardware reports (load cells), or
  None; ``safe_stop()`` puts it in its safe state (the safe command) by a path that does not rely
  on the last ``send`` having returned.
* Both share a lifecycle: ``configure()`` (open ports, check the configuration; nothing moves),
  ``activate()`` (start streaming / enable motors), run, ``deactivate()`` (stop and close).
* :class:`Rig` bundles them with the sample period and the tracker latency.
  :class:`SimulatedPlant` is what only a simulation has (the true tip); the closed loop uses it
  for the true error when the rig provides it (``rig.simulated``), never for control.

:class:`TestbedRig` is the MuJoCo testbed behind these interfaces in lock step: ``send`` steps the
physics one period and the next ``wait_frames`` returns the frame it made. The wall-clock SIL
(:mod:`ssmpc.hardware.sil`) serves the same adapter from another process at wall-clock rate.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["TrackerFrame", "Tracker", "Actuator", "SimulatedPlant", "Rig", "TestbedRig", "RigParts"]


@dataclasses.dataclass(frozen=True)
class TrackerFrame:
    """One tracker frame: ``measurement`` (channels,) is NaN when the frame is dropped."""

    host_time: float  # time.monotonic() when the host received the frame (s)
    timestamp: float  # the tracker's / simulation's own time of the frame (s)
    frame_number: int  # increases by one or more per new frame; repeated -> not a new frame
    measurement: np.ndarray
    quality: float = float("nan")  # tracker-specific (NDI: RMS error, lower is better)
    #: a simulation's noise-free tip at the frame's time (NaN on hardware)
    true_measurement: np.ndarray | None = None
    #: the tracker's tip position before the rest pose is subtracted (mm), where the adapter has it
    raw_position: np.ndarray | None = None
    #: the tissue coil's position (mm, registered frame) where the rig tracks one
    tissue_position: np.ndarray | None = None

    @property
    def valid(self) -> bool:
        return bool(np.all(np.isfinite(self.measurement)))


@runtime_checkable
class Tracker(Protocol):
    """A pose tracker giving frames in the model's measurement channels."""

    measurement_names: tuple[str, ...]

    def configure(self) -> None: ...

    def activate(self) -> None: ...

    def wait_frames(self, after: int, timeout: float) -> list[TrackerFrame]:
        """The frames numbered above ``after``, oldest first, waiting up to ``timeout`` s for the
        first; empty if none came. Frame numbers count the tracker's distinct frames (1, 2, ...):
        a repeated frame is never returned twice."""
        ...

    def deactivate(self) -> None: ...


@runtime_checkable
class Actuator(Protocol):
    """Actuators taking one command per model input."""

    input_names: tuple[str, ...]
    input_lower: np.ndarray
    input_upper: np.ndarray

    def configure(self) -> None: ...

    def activate(self) -> None: ...

    def send(self, command: np.ndarray) -> np.ndarray:
        """Apply ``command``; returns the command actually applied (after the adapter's rounding)."""
        ...

    def feedback(self) -> np.ndarray | None: ...

    def safe_stop(self, command: np.ndarray) -> None:
        """Apply the safe ``command`` now (also called from the watchdog thread and signal handlers)."""
        ...

    def deactivate(self) -> None: ...


class SimulatedPlant(Protocol):
    """What only a simulated plant has: the noise-free tip now (for the true tracking error).

    The testbed's (``TestbedRig.simulated``, a :class:`~ssmpc.testbed.TestbedPlant`) also has the
    tissue (``tissue_home_mm``, the MuJoCo ``model``/``data`` the laser and the Stewart platform use).
    """

    def true_measurement(self) -> np.ndarray: ...


class RigParts(Protocol):
    """A rig: what ``ssmpc track --plant module:Class`` builds (``Class(config)``)."""

    tracker: Tracker
    actuator: Actuator
    sample_period: float
    latency_s: float


@dataclasses.dataclass
class Rig:
    """A tracker and an actuator run at ``sample_period``; ``latency_s`` is the tracker's latency."""

    tracker: Any
    actuator: Any
    sample_period: float
    latency_s: float = 0.0
    metadata: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (isinstance(self.sample_period, int | float) and 0 < self.sample_period < 10):
            raise ValueError(f"`sample_period` must be seconds in (0, 10); received {self.sample_period!r}")
        if not (isinstance(self.latency_s, int | float) and 0 <= self.latency_s < 10):
            raise ValueError(f"`latency_s` must be seconds in [0, 10); received {self.latency_s!r}")
        names = tuple(self.actuator.input_names)
        for field in ("input_lower", "input_upper"):
            value = np.asarray(getattr(self.actuator, field), float)
            if value.shape != (len(names),):
                raise ValueError(
                    f"actuator `{field}` must have one value per input {list(names)}; "
                    f"received {value.tolist()}"
                )


class TestbedRig:
    """The MuJoCo :class:`~ssmpc.testbed.TestbedPlant` as a tracker + actuator pair, in lock step.

    ``send(u)`` holds ``u`` one tracker period (one ``plant.step``); the frame it returns is the
    next frame of :meth:`wait_frames`. Its frames carry the true tip (``SimulatedPlant``).
    """

    __test__ = False

    def __init__(self, plant: Any) -> None:
        self.plant = plant
        self.measurement_names = tuple(plant.measurement_names)
        self.input_names = tuple(plant.input_names)
        self.input_lower = np.asarray(plant.input_lower, float)
        self.input_upper = np.asarray(plant.input_upper, float)
        self.sample_period = float(plant.sample_period)
        self.latency_s = float(getattr(plant, "latency_s", 0.0))
        self.tracker, self.actuator = self, self
        self.frame_number = 0
        self.safe_commands = 0
        self._frame: TrackerFrame | None = None

    # the lifecycle: configure resets the simulation; nothing else to open
    def configure(self, seed: int | None = None) -> None:
        self.restart(seed)

    def restart(self, seed: int | None = None) -> None:
        """Reset the simulation (a new frame; frame numbers keep counting up)."""
        self._publish(self.plant.reset(seed=seed))

    def activate(self) -> None:
        if self._frame is None:
            self.configure()

    def deactivate(self) -> None:
        pass

    def _publish(self, z: np.ndarray) -> None:
        self.frame_number += 1
        truth = getattr(self.plant, "true_measurement", None)
        self._frame = TrackerFrame(
            host_time=time.monotonic(),
            timestamp=float(self.plant.time),
            frame_number=self.frame_number,
            measurement=np.asarray(z, float),
            quality=1.0,
            true_measurement=None if truth is None else np.asarray(truth(), float),
        )

    def wait_frames(self, after: int, timeout: float) -> list[TrackerFrame]:
        frame = self._frame
        return [frame] if frame is not None and frame.frame_number > after else []

    def send(self, command: np.ndarray) -> np.ndarray:
        command = np.clip(np.asarray(command, float), self.input_lower, self.input_upper)
        self._publish(self.plant.step(command))
        return command

    def feedback(self) -> np.ndarray | None:
        applied = getattr(self.plant, "applied_tensions", None)
        return None if applied is None else np.asarray(applied, float)

    def safe_stop(self, command: np.ndarray) -> None:
        self.safe_commands += 1  # the simulation holds whatever comes next; nothing moves unsafely

    def true_measurement(self) -> np.ndarray:
        return np.asarray(self.plant.true_measurement(), float)

    @property
    def simulated(self) -> Any:
        """The simulation itself (the :class:`SimulatedPlant` side: true tip, tissue, MuJoCo data)."""
        return self.plant
