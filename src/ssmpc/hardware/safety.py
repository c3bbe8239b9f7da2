"""The safety layer between the controller and the actuators.

Every command passes :meth:`SafetyLayer.filter` before it is sent (what it returns is what the
actuator receives, kept as ``applied``: the data a rig records and the loop's input history):

1. a non-finite command -> the previous command is held (``spikes``);
2. spike guard: a jump larger than ``spike_n`` on any input from the previous command -> the
   previous command is held (as on the authors' rig; ``spikes``);
3. rate limit: at most ``max_rate_n_s * sample_period`` change per step (``rate_limited``);
4. bounds: clipped into ``[lower, upper]`` (``clipped``).

:class:`SafetyLayer` also owns the stop path. :meth:`SafetyLayer.safe_stop` marks the layer
stopped (nothing is sent after it), sends the safe command through ``actuator.safe_stop`` and
retries it (``stop_attempts`` times, ``stop_retry_s`` apart) until the actuator confirms it
(returns without raising and not ``False``); an unconfirmed stop is retried by every later call
(the watchdog's polls, ``finally``) and :attr:`SafetyLayer.stop_confirmed` says whether it took.
It switches the laser off whatever happened to the actuator. With ``stop_ramp`` it first ramps
from the last command to the safe one within the rate limit (drives that must not jump). It is
called from ``finally``, from the signal handlers of :func:`stop_on_signals` (SIGINT, SIGTERM,
SIGHUP), and from the
:class:`Watchdog` thread when the loop stalls (no command sent for ``watchdog_s``), a ``send`` hangs
(longer than ``send_timeout_s``) or the e-stop hook fires.

Hooks: ``emergency_stop()`` (True stops; polled before every send and by the watchdog thread, so
also while nothing is sent: waiting for the first frame, building the controller; it must be
cheap and thread-safe) and ``laser(on)``. The laser state changes under one lock with the stop:
``set_laser(True)`` after a stop does nothing, and a stop that races a slow ``laser(True)`` waits for
it and then switches the laser off. The runtime switches it on only once the loop tracks (see
:class:`~ssmpc.closed_loop.runtime.RigRuntime`).

A Python watchdog shares the interpreter with the loop (a thread that holds the GIL delays it), and
nothing in a killed process runs at all: the last line of defence is the drive's own command
timeout (the SIL server's ``sil.command_timeout_s``; on a CAN drive its own setting), which puts it
in its safe state when commands stop coming.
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

__all__ = [
    "SafetyLimits",
    "SafetyLayer",
    "Watchdog",
    "EmergencyStop",
    "OperatorStop",
    "StopNotConfirmed",
    "stop_on_signals",
]


class EmergencyStop(RuntimeError):
    """The loop was stopped by the emergency-stop hook, the watchdog or a lost tracker."""


class OperatorStop(EmergencyStop):
    """The stop came from the operator's side: the e-stop hook fired (or failed)."""


class StopNotConfirmed(RuntimeError):
    """The actuator never confirmed the safe stop (every attempt failed): check the drives now."""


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
    #: how often a safe stop is tried before it is left to the next call (the watchdog's, finally's)
    stop_attempts: int = 5
    stop_retry_s: float = 0.002
    #: ramp to the safe command within ``max_rate_n_s`` (one step a sample period) before the safe
    #: stop, for drives that must not jump (position drives); off: the safe command at once
    stop_ramp: bool = False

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
        _positive("stop_retry_s", self.stop_retry_s)
        if (
            isinstance(self.stop_attempts, bool)
            or not isinstance(self.stop_attempts, int)
            or self.stop_attempts < 1
        ):
            raise ValueError(f"`stop_attempts` must be an integer >= 1; received {self.stop_attempts!r}")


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
        #: what the actuator received in the latest send (after the filter); None before the first
        self.applied: np.ndarray | None = None
        self.spikes = self.rate_limited = self.clipped = self.sent = 0
        self.stopped = False
        self.operator_stop = False  # the stop came from the e-stop hook
        self.stop_confirmed = False
        self.stop_failures = 0
        self.stop_reason = ""
        self.stop_time: float | None = None
        self.laser_on = False
        self.send_started: float | None = None  # set while a send is in progress
        self.last_send = clock()
        self._lock = threading.RLock()  # the laser changes under it (and checks `stopped` there)
        self._stop_lock = threading.RLock()
        self.last_stop_error: BaseException | None = None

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

    def _stopped_error(self) -> EmergencyStop:
        kind = OperatorStop if self.operator_stop else EmergencyStop
        return kind(f"the safety layer has stopped ({self.stop_reason}); nothing is sent")

    def send(self, command: np.ndarray) -> np.ndarray:
        """Check the emergency stop, filter and send; returns what the actuator applied."""
        if self.stopped:
            raise self._stopped_error()
        if self.poll_emergency_stop():
            raise OperatorStop("emergency stop pressed")
        safe = self.filter(command)
        self.send_started = self.clock()
        try:
            applied = self.actuator.send(safe)
        finally:
            self.send_started = None
        if self.stopped:
            # a stop (the watchdog's, a signal's) came while this command was on its way: it may have
            # reached the actuator after the safe command, so the safe command goes out again
            with self._stop_lock:
                self.stop_confirmed = False
                self._confirm_stop()
            raise self._stopped_error()
        self.previous = safe
        self.last_send = self.clock()
        self.sent += 1
        self.applied = np.asarray(applied, float).copy()
        return self.applied.copy()

    def poll_emergency_stop(self) -> bool:
        """Call the e-stop hook; True (and the safe stop done) when it fires. A hook that raises is a
        stop too (a broken e-stop must never be ignored)."""
        if self.emergency_stop is None or self.stopped:
            return False
        try:
            pressed = bool(self.emergency_stop())
            reason = "emergency stop"
        except Exception as error:  # noqa: BLE001 - any failure of the hook stops the rig
            pressed, reason = True, f"emergency stop: its hook failed ({error!r})"
        if pressed:
            self.operator_stop = True
            self.safe_stop(reason)
        return pressed

    def set_laser(self, on: bool) -> None:
        """The laser interlock: on only while tracking (never after a stop; see the module notes).

        The interlock counts the laser as on *before* it is switched on, so a stop that comes while
        it switches (a signal handler on this thread, an exception of the hook) switches it off."""
        with self._lock:
            on = bool(on) and not self.stopped
            if on == self.laser_on:
                return
            self.laser_on = on or self.laser_on  # on: counted before the call; off: after it
            if self.laser is not None:
                self.laser(on)
            self.laser_on = on
            if on and self.stopped:  # stopped while it switched on
                self._laser_off_locked()

    def _laser_off_locked(self) -> None:
        try:
            if self.laser is not None:
                self.laser(False)
        finally:
            self.laser_on = False

    def laser_off(self) -> None:
        """Switch the laser off now, whatever the interlock believes its state is (start of a run)."""
        with self._lock:
            if self.laser is not None:
                self.laser(False)
            self.laser_on = False

    def safe_stop(self, reason: str) -> bool:
        """Stop (see the module notes): laser off, the safe command until the actuator confirms it.

        The first call's ``reason`` is kept; later calls retry what has not taken. Returns whether
        the stop is confirmed.
        """
        first = False
        try:
            with self._stop_lock:  # not the laser's lock: a slow laser call never delays the actuator
                first = not self.stopped
                if first:
                    self.stopped, self.stop_reason, self.stop_time = True, reason, self.clock()
                    self._ramp_down()
                self._confirm_stop()
        finally:
            with self._lock:  # after a racing laser(True) has returned, never before
                if first or self.laser_on:  # the first stop switches it off whatever the state was
                    self._laser_off_locked()
        return self.stop_confirmed

    def require_confirmed_stop(self) -> None:
        """Raise :class:`StopNotConfirmed` (from the last error) when the stop never took."""
        if self.stopped and not self.stop_confirmed:
            raise StopNotConfirmed(
                f"the actuator did not confirm the safe stop ({self.stop_failures} failed attempts"
                f"{f'; last: {self.last_stop_error!r}' if self.last_stop_error else ''}): check the drives "
                "now; they may not be in their safe state"
            ) from self.last_stop_error

    def _ramp_down(self) -> None:
        """With ``stop_ramp``: steps of at most the rate limit from the last command to the safe one
        (never while a send hangs; a failing step ends the ramp, the safe stop follows anyway)."""
        limits = self.limits
        if not limits.stop_ramp or not math.isfinite(limits.max_rate_n_s) or self.send_started is not None:
            return
        start = self.previous
        step = limits.max_rate_n_s * self.sample_period
        count = int(math.ceil(float(np.max(np.abs(self.safe_command - start), initial=0.0)) / step - 1e-9))
        for k in range(1, count):  # the last step is the safe stop itself
            try:
                self.actuator.send(start + (self.safe_command - start) * (k / count))
            except Exception:  # noqa: BLE001 - the safe stop below is what matters
                return
            time.sleep(self.sample_period)

    def _confirm_stop(self) -> None:
        if self.stop_confirmed:
            return
        last: BaseException | None = None
        for attempt in range(self.limits.stop_attempts):
            try:
                confirmed = self.actuator.safe_stop(self.safe_command.copy())
            except Exception as error:  # a transient bus error: try again
                last = error
                confirmed = False
            if confirmed is not False:
                self.stop_confirmed = True
                return
            self.stop_failures += 1
            if attempt + 1 < self.limits.stop_attempts:
                time.sleep(self.limits.stop_retry_s)
        if last is not None:
            self.last_stop_error = last

    def counts(self) -> dict[str, Any]:
        return {
            "commands_sent": self.sent,
            "spikes_held": self.spikes,
            "rate_limited": self.rate_limited,
            "clipped": self.clipped,
            "stopped": self.stopped,
            "stop_confirmed": self.stop_confirmed,
            "stop_failures": self.stop_failures,
            "stop_reason": self.stop_reason,
        }


class Watchdog:
    """A daemon thread: safe stop when no command was sent for ``watchdog_s``, a send hangs or the
    e-stop hook fires (polled from the start, before the first command too); an unconfirmed stop is
    retried every poll. ``stall_checks=False`` (a lock-step simulation, where wall time means
    nothing) keeps only the e-stop and the retries."""

    def __init__(self, safety: SafetyLayer, poll_s: float | None = None, stall_checks: bool = True) -> None:
        self.safety = safety
        limits = safety.limits
        self.poll_s = poll_s or min(limits.watchdog_s, limits.send_timeout_s) / 10.0
        self.stall_checks = stall_checks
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
                if safety.stop_confirmed:
                    return
                safety.safe_stop(safety.stop_reason)  # retry until the actuator confirms it
                continue
            if safety.poll_emergency_stop():  # a hook that raises is a stop too
                self.fired = safety.stop_reason
                continue
            if not self.stall_checks:
                continue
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


@contextmanager
def stop_on_signals(safety: SafetyLayer) -> Iterator[None]:
    """SIGTERM, SIGINT and SIGHUP (a closed terminal or SSH session) send the safe command at once,
    then stop the run (KeyboardInterrupt)."""
    if threading.current_thread() is not threading.main_thread():
        yield  # signal handlers can only be installed from the main thread
        return

    def handler(number: int, frame: Any) -> None:
        safety.safe_stop(f"signal {signal.Signals(number).name}")
        raise KeyboardInterrupt(f"stopped by {signal.Signals(number).name}")

    signals = [signal.SIGINT, signal.SIGTERM] + ([signal.SIGHUP] if hasattr(signal, "SIGHUP") else [])
    previous = {sig: signal.signal(sig, handler) for sig in signals}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
