"""A wall-clock rig without MuJoCo or hardware: a plant stepped by a thread, for tests and examples.

:class:`ThreadedRig` runs any closed-loop plant (e.g. :class:`~ssmpc.closed_loop.ModelPlant`)
behind the tracker / actuator interfaces at wall-clock rate, with the SIL's timing (the newest
command is latched at ``command_phase`` of each period). Faults for the safety tests:
``fail_after`` (``send`` raises after that many commands) and ``stall_after`` (``send`` hangs until
the safe stop).
Every ``safe_stop`` is recorded with its monotonic time in ``safe_stops`` (and appended to
``safe_stop_file`` when given, for tests that kill the process).

:class:`CounterSupervisedDrive` listens on a python-can bus like a drive whose command supervision
watches a rolling counter, and says when it would have gone to its safe state.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from ssmpc.hardware.interface import TrackerFrame

__all__ = ["ThreadedRig", "CounterSupervisedDrive"]


class ThreadedRig:
    """A plant stepped by a thread at wall-clock rate (see the module notes)."""

    def __init__(
        self,
        plant: Any,
        command_phase: float = 0.5,
        fail_after: int | None = None,
        stall_after: int | None = None,
        safe_stop_file: str | Path | None = None,
        seed: int = 0,
    ) -> None:
        self.plant = plant
        self.tracker = self.actuator = self
        self.measurement_names = tuple(plant.measurement_names)
        self.input_names = tuple(plant.input_names)
        self.input_lower = np.asarray(plant.input_lower, float)
        self.input_upper = np.asarray(plant.input_upper, float)
        self.sample_period = float(plant.sample_period)
        self.latency_s = float(getattr(plant, "latency_s", 0.0))
        self.command_phase = float(command_phase)
        self.fail_after, self.stall_after = fail_after, stall_after
        self.safe_stop_file = Path(safe_stop_file) if safe_stop_file else None
        self.seed = seed
        self.safe_stops: list[float] = []
        self.sent = 0
        self.send_times: list[float] = []
        self._command = self.input_lower.copy()
        self._frames: deque[TrackerFrame] = deque(maxlen=64)
        self._ready = threading.Condition()
        self._stop = threading.Event()
        self._release = threading.Event()  # lets a stalled send return (tests)
        self._thread: threading.Thread | None = None
        self._number = 0

    def configure(self) -> None:
        if self._thread is None:
            self._publish(self.plant.reset(seed=self.seed))
            self._thread = threading.Thread(target=self._run, name="ssmpc-threaded-rig", daemon=True)
            self._thread.start()

    def activate(self) -> None:
        pass

    def deactivate(self) -> None:
        self._stop.set()
        self._release.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def _publish(self, z: np.ndarray) -> None:
        truth = getattr(self.plant, "true_measurement", None)
        with self._ready:
            self._number += 1
            self._frames.append(
                TrackerFrame(
                    time.monotonic(),
                    float(getattr(self.plant, "time", 0.0)),
                    self._number,
                    np.asarray(z, float),
                    1.0,
                    None if truth is None else np.asarray(truth(), float),
                )
            )
            self._ready.notify_all()

    def _run(self) -> None:
        dt, start, k = self.sample_period, time.monotonic(), 0
        while not self._stop.is_set():
            if self._stop.wait(max(0.0, start + (k + self.command_phase) * dt - time.monotonic())):
                return
            z = self.plant.step(np.clip(self._command, self.input_lower, self.input_upper))
            k += 1
            if self._stop.wait(max(0.0, start + k * dt - time.monotonic())):
                return
            self._publish(z)

    def wait_frames(self, after: int, timeout: float) -> list[TrackerFrame]:
        deadline = time.monotonic() + timeout
        with self._ready:
            while not self._frames or self._frames[-1].frame_number <= after:
                left = deadline - time.monotonic()
                if left <= 0:
                    return []
                self._ready.wait(left)
            return [f for f in self._frames if f.frame_number > after]

    def send(self, command: np.ndarray) -> np.ndarray:
        self.sent += 1
        if self.fail_after is not None and self.sent > self.fail_after:
            raise OSError("actuator bus error (injected)")
        if self.stall_after is not None and self.sent > self.stall_after:
            self._release.wait(10.0)  # hangs until the test (or deactivate) lets go
        self.send_times.append(time.monotonic())
        self._command = np.asarray(command, float).copy()
        return self._command.copy()

    def feedback(self) -> np.ndarray | None:
        return None

    def safe_stop(self, command: np.ndarray) -> None:
        self._release.set()  # a stalled send returns once the drive is reset to its safe state
        now = time.monotonic()
        self._command = np.asarray(command, float).copy()
        self.safe_stops.append(now)
        if self.safe_stop_file is not None:
            with open(self.safe_stop_file, "a", encoding="utf-8") as handle:
                handle.write(f"{now!r}\n")


class CounterSupervisedDrive:
    """A motor drive on a python-can bus, for tests: it records every frame of one arbitration id
    and says when its command supervision would have put it in its safe state: the first moment the
    rolling counter byte (``counter_offset``) had not advanced for ``timeout_s`` (frames repeated by
    a cyclic task carry the same counter; no frame at all counts the same)."""

    def __init__(self, bus: Any, arbitration_id: int, counter_offset: int, timeout_s: float) -> None:
        self.bus, self.arbitration_id = bus, arbitration_id
        self.counter_offset, self.timeout_s = counter_offset, timeout_s
        self.frames: list[tuple[float, bytes]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._listen, name="ssmpc-test-drive", daemon=True)
        self._thread.start()

    def _listen(self) -> None:
        while not self._stop.is_set():
            message = self.bus.recv(0.01)
            if message is not None and message.arbitration_id == self.arbitration_id:
                self.frames.append((time.monotonic(), bytes(message.data)))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)

    def safe_at(self, until: float) -> float | None:
        """When the supervision fired (monotonic s), or None if the counter kept advancing to ``until``."""
        last_change: float | None = None
        counter: int | None = None
        for stamp, data in self.frames:
            value = data[self.counter_offset]
            if last_change is not None and stamp - last_change > self.timeout_s:
                return last_change + self.timeout_s
            if value != counter:
                counter, last_change = value, stamp
        if last_change is not None and until - last_change > self.timeout_s:
            return last_change + self.timeout_s
        return None
