"""The safety layer between the controller and the actuators.

Every command passes :meth:`SafetyLayer.filter` before it is sent:

1. a non-finite command -> the previous command is held (``spikes``);
2. spike guard: a jump larger than ``spike_n`` on any input from the previous command -> the
   previous command is held (as on the authors' rig; ``spikes``);
3. rate limit: at most ``max_rate_n_s * sample_period`` change per step (``rate_limited``);
4. bounds: clipped into ``[lower, upper]`` (``clipped``).

:class:`SafetyLayer` also owns the stop path: :meth:`SafetyLayer.safe_stop` sends the safe command
through ``actuator.safe_stop`` (once per stop; idempotent), switches the laser interlock off and
is called from ``finally``, from the signal handlers of :func:`stop_on_signals`, and from the
:class:`Watchdog` thread when the loop stalls (no command sent for ``watchdog_s``) or a ``send``
hangs (longer than ``send_timeout_s``). Hooks: ``emergency_stop()`` (polled every step; True
stops) and ``laser(on)`` (on only while tracking with valid frames).
"""

from __future__ import annotations

import dataclasses
import math
import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

__all__ = ["SafetyLimits", "SafetyLayer", "Watchdog", "EmergencyStop", "stop_on_signals"]


class EmergencyStop(RuntimeError):
    """The loop was stopped by the emergency-stop hook, the watchdog or a lost tracker."""


def _positive(name: str, value: Any, allow_inf: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TypeError(f"`{name}` must be a number; received {value!r}")
    if not (value > 0 and (allow_inf or math.isfinite(value))):
        raise ValueError(f"`{name}` must be a positive number; received {value!r}")
    return float(value)


@dataclasses.dataclass(frozen=True)
class SafetyLimits:
    """Bounds (one per input), rate limit (units/s), spike threshold and watchdog times (s)."""

    lower: tuple[float, ...]
    upper: tuple[float, ...]
    safe_command: tuple[float, ...]
    max_rate_n_s: float = math.inf
    spike_n: float = math.inf
    watchdog_s: float = 0.1
    send_timeout_s: float = 0.02

    def __post_init__(self) -> None:
        n = len(self.lower)
        for name in ("lower", "upper", "safe_command"):
            values = getattr(self, name)
            if len(values) != n or not all(math.isfinite(float(v)) for v in values):
                raise ValueError(f"`{name}` must be {n} finite numbers; received {list(values)}")
        if any(lo >= hi for lo, hi in zip(self.lower, self.upper, strict=True)):
            raise ValueError(f"`lower` {list(self.lower)} must be below `upper` {list(self.upper)}")
        inside = all(
            lo <= s <= hi for lo, s, hi in zip(self.lower, self.safe_command, self.upper, strict=True)
        )
        if not inside:
            raise ValueError(
                f"`safe_command` {list(self.safe_command)} must lie in "
                f"[{list(self.lower)}, {list(self.upper)}]"
            )
        _positive("max_rate_n_s", self.max_rate_n_s, allow_inf=True)
        _positive("spike_n", self.spike_n, allow_inf=True)
        _positive("watchdog_s", self.watchdog_s)
        _positive("send_timeout_s", self.send_timeout_s)


class SafetyLayer:
    """Filter commands, send them, and own the safe stop (see the module notes)."""

    def __init__(
        self,
        actuator: Any,
        limits: SafetyLimits,
        sample_period: float,
        emergency_stop: Callable[[], bool] | None = None,
        laser: Callable[[bool], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.actuator = actuator
        self.limits = limits
        self.sample_period = _positive("sample_period", sample_period)
        self.emergency_stop = emergency_stop
        self.laser = laser
        self.clock = clock
        self.lower, self.upper = np.asarray(limits.lower, float), np.asarray(limits.upper, float)
        self.safe_command = np.asarray(limits.safe_command, float)
        self.previous = self.safe_command.copy()
        self.spikes = self.rate_limited = self.clipped = self.sent = 0
        self.stopped = False
        self.stop_reason = ""
        self.stop_time: float | None = None
        self.laser_on = False
        self.send_started: float | None = None  # set while a send is in progress
        self.last_send = clock()
        self._lock = threading.RLock()

    def filter(self, command: np.ndarray) -> np.ndarray:
        """The command the actuator may receive (see the module notes)."""
        command = np.asarray(command, float)
        if command.shape != self.previous.shape or not np.all(np.isfinite(command)):
            self.spikes += 1
            return self.previous.copy()
        if np.any(np.abs(command - self.previous) > self.limits.spike_n):
            self.spikes += 1
            return self.previous.copy()
        step = self.limits.max_rate_n_s * self.sample_period
        limited = np.clip(command, self.previous - step, self.previous + step)
        self.rate_limited += int(not np.array_equal(limited, command))
        bounded = np.clip(limited, self.lower, self.upper)
        self.clipped += int(not np.array_equal(bounded, limited))
        return bounded

    def send(self, command: np.ndarray) -> np.ndarray:
        """Check the emergency stop, filter and send; returns what the actuator applied."""
        if self.stopped:
            raise EmergencyStop(f"the safety layer has stopped ({self.stop_reason}); nothing is sent")
        if self.emergency_stop is not None and self.emergency_stop():
            self.safe_stop("emergency stop")
            raise EmergencyStop("emergency stop pressed")
        safe = self.filter(command)
        self.send_started = self.clock()
        try:
            applied = self.actuator.send(safe)
        finally:
            self.send_started = None
        self.previous = safe
        self.last_send = self.clock()
        self.sent += 1
        return np.asarray(applied, float)

    def set_laser(self, on: bool) -> None:
        """The laser interlock: on only while tracking (never after a stop)."""
        on = bool(on) and not self.stopped
        if self.laser is not None and on != self.laser_on:
            self.laser(on)
        self.laser_on = on

    def safe_stop(self, reason: str) -> None:
        """Laser off, the safe command through ``actuator.safe_stop``; once (later calls do nothing)."""
        with self._lock:
            if self.stopped:
                return
            self.stopped, self.stop_reason, self.stop_time = True, reason, self.clock()
            try:
                if self.laser is not None and self.laser_on:
                    self.laser(False)
            finally:
                self.laser_on = False
                self.actuator.safe_stop(self.safe_command.copy())

    def counts(self) -> dict[str, Any]:
        return {
            "commands_sent": self.sent,
            "spikes_held": self.spikes,
            "rate_limited": self.rate_limited,
            "clipped": self.clipped,
            "stopped": self.stopped,
            "stop_reason": self.stop_reason,
        }


class Watchdog:
    """A daemon thread: safe stop when no command was sent for ``watchdog_s`` or a send hangs."""

    def __init__(self, safety: SafetyLayer, poll_s: float | None = None) -> None:
        self.safety = safety
        limits = safety.limits
        self.poll_s = poll_s or min(limits.watchdog_s, limits.send_timeout_s) / 10.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="ssmpc-watchdog", daemon=True)
        self.fired = ""

    def __enter__(self) -> Watchdog:
        self.safety.last_send = self.safety.clock()
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)

    def _run(self) -> None:
        safety, limits = self.safety, self.safety.limits
        while not self._stop.wait(self.poll_s):
            if safety.stopped:
                return
            if safety.sent == 0 and safety.send_started is None:
                continue  # armed by the first command (the actuator holds its safe state until then)
            now = safety.clock()
            started = safety.send_started
            if started is not None and now - started > limits.send_timeout_s:
                self.fired = f"actuator send hung for more than {limits.send_timeout_s:g} s"
            elif started is None and now - safety.last_send > limits.watchdog_s:
                self.fired = f"no command sent for more than {limits.watchdog_s:g} s (loop stalled)"
            if self.fired:
                safety.safe_stop("watchdog: " + self.fired)
                return


@contextmanager
def stop_on_signals(safety: SafetyLayer) -> Iterator[None]:
    """SIGTERM and SIGINT send the safe command at once, then stop the run (KeyboardInterrupt)."""
    if threading.current_thread() is not threading.main_thread():
        yield  # signal handlers can only be installed from the main thread
        return

    def handler(number: int, frame: Any) -> None:
        safety.safe_stop(f"signal {signal.Signals(number).name}")
        raise KeyboardInterrupt(f"stopped by {signal.Signals(number).name}")

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
