"""Run the closed loop on a rig (tracker + actuator) in simulated or wall-clock time.

:class:`RigRuntime` presents a :class:`~ssmpc.hardware.interface.Rig` as the closed loop's
:class:`~ssmpc.closed_loop.loop.Plant`: ``step(u)`` sends ``u`` through the
:class:`~ssmpc.hardware.safety.SafetyLayer` and returns the measurement of the next new frame.
``runtime="simulated"`` (lock step: the rig makes the frame when the command arrives, e.g.
:class:`~ssmpc.hardware.interface.TestbedRig`) or ``"wallclock"``: the runtime waits for each new
frame on the monotonic clock and the policy (:class:`RuntimePolicy`) handles what goes wrong:

* **late command (overrun)**: the command is sent after the next frame was due (``overruns``);
  the actuator held the previous command meanwhile; the loop goes on with the newest frame;
* **skipped frames**: frames that arrived while the loop was busy are never used for a solve
  (``skipped_frames``); they are handed to the loop as ``skipped_measurements`` (its encoder
  window and estimator take them in order, its reference phase advances by them), so a frame is
  never used twice and the loop stays in step with the wall clock;
* **missing frame** (none within ``frame_timeout`` of its due time) or a dropped one (NaN):
  the loop predicts the state with the model (``max_predict_s``), then holds; after ``max_gap_s``
  without a valid frame the run stops in the safe state (:class:`~ssmpc.hardware.safety.EmergencyStop`);
* **late frame** (received more than ``LATE_FRAME`` = 0.2 period after it was due, but before it
  counted as missing): used in its slot, counted (``late_frames``);
* **stale frame** (arrived after its slot was given up as missing): not used, counted
  (``stale_frames``), so it never shifts the schedule;
* **repeated frame** (a number not above the last one): ignored and counted (``repeated_frames``);
* **a loop that cannot keep up**: more than ``max_overruns`` overruns in a row -> safe stop.

The tracker's frame numbers are the clock: a step covers the slots from the frame expected next to
the newest frame received (frames the tracker never delivered inside that span are missing
samples), so steps plus skipped slots always equal the periods the tracker counted.

**The laser** is off at the start and on only once the loop tracks: after ``laser_after_steps``
steps in a row with a valid frame (None: never, as in data collection); a dropped or missing frame
switches it off again, and so does every stop (:class:`~ssmpc.hardware.safety.SafetyLayer`).

What the actuator received (after the safety layer's bounds, rate limit and spike guard) is
``applied_command``; the closed loop's input history and every log take it, not the request.

A policy stop raises :class:`~ssmpc.hardware.safety.EmergencyStop` (after the safe command)
with the runtime attached as ``error.runtime`` so that its figures and log survive.

Every step is logged (slot time, host time, frame number and timestamp, frame age and compute
latency in ms, overrun / skipped / missing flags, the laser state, the requested command, the
drives' feedback where they give one, and as inputs the command the actuators received). Use
:func:`run_on_rig`: it wraps the run in the watchdog, the signal handlers and ``try/finally``.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from typing import Any, Literal

import numpy as np

from ssmpc.closed_loop.loop import MAX_PREDICT_S, ClosedLoopResult, track
from ssmpc.closed_loop.settings import TrackingSettings
from ssmpc.datasets.trajectory import Trajectory
from ssmpc.hardware.policy import RuntimePolicy
from ssmpc.hardware.realtime import realtime_priority
from ssmpc.hardware.safety import (
    EmergencyStop,
    SafetyLayer,
    SafetyLimits,
    StopNotConfirmed,
    Watchdog,
    stop_on_signals,
)

__all__ = [
    "RuntimePolicy",
    "RigRuntime",
    "run_on_rig",
    "rig_safety",
    "stopping",
    "RUNTIME_LOG_NAMES",
    "RUNTIMES",
]

RUNTIMES = ("simulated", "wallclock")

#: A frame received this many periods after its due time is counted as late (``late_frames``).
LATE_FRAME = 0.2

#: How much of a late frame's lateness moves the wall-clock schedule (follows a tracker whose clock
#: drifts against the host's, without letting single late frames shift it).
DRIFT_GAIN = 0.02

#: The channels of the runtime log (its inputs are the commands sent to the actuators).
RUNTIME_LOG_NAMES = (
    "host_time_s",
    "frame_number",
    "frame_timestamp_s",
    "frame_age_ms",
    "compute_ms",
    "overrun",
    "skipped",
    "missing",
)

#: The laser waits for this many tracked steps in a row with a valid frame (``safety.laser_after_steps``).
LASER_AFTER_STEPS = 10


class RigRuntime:
    """A rig as the closed loop's plant, in ``"simulated"`` or ``"wallclock"`` time (module notes).

    ``idle_work`` (set by the closed loop to the controller's RTI preparation) runs right after a
    command is sent, while the runtime waits for the next frame, so that the frame-to-command
    latency is only the feedback phase; ``last_idle_s`` is how long it took.
    """

    #: the closed loop hands this plant its idle work instead of running it after ``step``
    runs_idle_work = True

    def __init__(
        self,
        rig: Any,
        safety: SafetyLayer,
        runtime: Literal["simulated", "wallclock"] = "wallclock",
        policy: RuntimePolicy | None = None,
        log_to: Callable[[tuple[str, ...], tuple[str, ...]], Any] | None = None,
        clock: Callable[[], float] = time.monotonic,
        laser_after_steps: int | None = LASER_AFTER_STEPS,
    ) -> None:
        if runtime not in RUNTIMES:
            raise ValueError(f"`runtime` must be one of {list(RUNTIMES)}; received {runtime!r}")
        self.rig, self.safety, self.runtime = rig, safety, runtime
        self.policy = policy or RuntimePolicy()
        self.clock = clock
        self.tracker, self.actuator = rig.tracker, rig.actuator
        self.measurement_names = tuple(self.tracker.measurement_names)
        self.input_names = tuple(self.actuator.input_names)
        self.input_lower = np.asarray(self.actuator.input_lower, float)
        self.input_upper = np.asarray(self.actuator.input_upper, float)
        self.sample_period = float(rig.sample_period)
        self.latency_s = float(rig.latency_s)
        if laser_after_steps is not None and (
            isinstance(laser_after_steps, bool)
            or not isinstance(laser_after_steps, int)
            or laser_after_steps < 1
        ):
            raise ValueError(
                f"`laser_after_steps` must be an integer >= 1 or None; received {laser_after_steps!r}"
            )
        self.laser_after_steps = laser_after_steps
        self.skipped_measurements: list[np.ndarray] = []
        self.applied_tensions: np.ndarray | None = None
        #: what the actuator received in the latest step (after the safety layer)
        self.applied_command: np.ndarray | None = None
        #: what the drives reported in the latest step (``actuator.feedback()``; None without it)
        self.feedback: np.ndarray | None = None
        #: host time the latest command was sent, and the arrival of each slot's frame of that step
        #: (``skipped_measurements``' slots, then the newest; None: missing), on the runtime's clock
        self.last_sent_at = -math.inf
        self.slot_arrivals: list[float | None] = []
        #: the log's channels: the base ones, the laser state, the requested command, the feedback
        self.log_names = (
            RUNTIME_LOG_NAMES
            + ("laser_on",)
            + tuple(f"requested:{n}" for n in self.input_names)
            + tuple(f"feedback:{n}" for n in self.input_names)
        )
        self.idle_work: Callable[[], Any] | None = None
        self.last_idle_s = 0.0
        self._log_to = log_to
        self._writer: Any = None
        self._rows: list[np.ndarray] = []
        self._sent: list[np.ndarray] = []
        self._active = False
        self._frame: Any = None  # the latest frame used
        self._last_valid = -math.inf
        self._slot = 0
        self._last_number = 0  # the newest frame number received (used or not)
        self._expected = 1  # the frame number of the next slot
        self._good_steps = 0  # steps in a row with a valid frame (the laser's condition)
        self._overruns_in_row = 0
        self._due = -math.inf  # host time of the latest frame used (or of the slot it went missing)
        self.counts = {
            "overruns": 0,
            "skipped_frames": 0,
            "missing_frames": 0,
            "repeated_frames": 0,
            "late_frames": 0,
            "stale_frames": 0,
        }
        self.frames_used: list[int] = []

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """configure the tracker and the actuator, activate the actuator (the drives hold their safe
        state), then the tracker (a rest pose it takes sees the manipulator as the drives hold it);
        nothing moves before ``step``."""
        for part in (self.tracker, self.actuator):
            part.configure()
        self.safety.laser_off()  # whatever state the hardware was left in
        for part in (self.actuator, self.tracker):
            part.activate()
        self._active = True
        if self._log_to is not None and self._writer is None:
            self._writer = self._log_to(self.log_names, self.input_names)

    def stop(self, reason: str) -> None:
        """Safe command, laser off, then deactivate the parts (errors there are not masked); raises
        :class:`~ssmpc.hardware.safety.StopNotConfirmed` when the actuator never confirmed the stop.
        A second call retries an unconfirmed stop and deactivates again (both idempotent)."""
        try:
            self.safety.safe_stop(reason)
        finally:
            try:
                for part in (self.actuator, self.tracker):
                    part.deactivate()
            finally:
                self._active = False
                if self._writer is not None:
                    self._writer.close()
        self.safety.require_confirmed_stop()

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Start (once) and return the measurement of the next new valid frame."""
        if not self._active:
            self.start()
        elif self.runtime == "simulated" and hasattr(self.rig, "restart"):
            self.rig.restart(seed)  # a lock-step simulation starts again from rest (as the plain loop)
        deadline = self.clock() + (self.policy.first_frame_s if self.runtime == "wallclock" else 0.0)
        self.safety.set_laser(False)
        self._good_steps = 0
        while True:
            if self.safety.poll_emergency_stop():
                raise EmergencyStop("emergency stop pressed while waiting for the first tracker frame")
            after = self._last_number
            wait = max(0.0, deadline - self.clock())
            frames = self.tracker.wait_frames(after, min(wait, 0.05) if self.runtime == "wallclock" else wait)
            frames = [f for f in frames if f.frame_number > after]
            if frames:
                self._last_number = int(frames[-1].frame_number)
            valid = [f for f in frames if f.valid]
            if valid:
                self._use(valid[-1])
                self._expected = int(valid[-1].frame_number) + 1
                return valid[-1].measurement.copy()
            if frames:
                self._frame = frames[-1]
            if self.clock() >= deadline:
                raise EmergencyStop(
                    f"no valid tracker frame within {self.policy.first_frame_s:g} s of the start; "
                    "check the tool is in the field of view"
                )

    def _use(self, frame: Any) -> None:
        self._frame = frame
        self._due = frame.host_time
        self.frames_used.append(int(frame.frame_number))
        if frame.valid:
            self._last_valid = frame.host_time

    def true_measurement(self) -> np.ndarray:
        """The true tip at the latest frame (a simulated rig's; NaN on hardware)."""
        truth = getattr(self._frame, "true_measurement", None)
        return np.full(len(self.measurement_names), np.nan) if truth is None else truth.copy()

    # ------------------------------------------------------------------ one step
    def step(self, command: np.ndarray) -> np.ndarray:
        """Send ``command`` (through the safety layer); the measurement of the next slot's frame."""
        previous = self._frame
        requested = np.asarray(command, float)
        sent_at = self.clock()
        self.last_sent_at = sent_at
        applied = self.safety.send(command)
        self.applied_command = applied.copy()
        feedback = self.actuator.feedback()
        self.feedback = None if feedback is None else np.asarray(feedback, float).copy()
        self.applied_tensions = np.asarray(applied if feedback is None else feedback, float)
        if self.idle_work is not None:  # e.g. the RTI's preparation, while the next frame is on its way
            started = time.perf_counter()
            self.idle_work()
            self.last_idle_s = time.perf_counter() - started
        period = self.sample_period
        wallclock = self.runtime == "wallclock"
        # the next frame is due one period after the last one used (or after the last due time
        # when frames went missing)
        due = self._due + period if wallclock else sent_at
        overrun = wallclock and sent_at > due
        deadline = due + self.policy.frame_timeout * period
        while True:
            timeout = max(0.0, deadline - self.clock()) if wallclock else 0.0
            frames = self.tracker.wait_frames(self._last_number, timeout)
            repeated = [f for f in frames if f.frame_number <= self._last_number]
            self.counts["repeated_frames"] += len(repeated)
            frames = [f for f in frames if f.frame_number > self._last_number]
            if frames:
                self._last_number = int(frames[-1].frame_number)
            # frames whose slot was already given up as missing: never used, never shift the schedule
            stale = [f for f in frames if f.frame_number < self._expected]
            self.counts["stale_frames"] += len(stale)
            frames = [f for f in frames if f.frame_number >= self._expected]
            if frames or not (repeated or stale):
                break  # a frame for this slot, or none in time
        self.counts["overruns"] += int(overrun)
        self._overruns_in_row = self._overruns_in_row + 1 if overrun else 0
        now = self.clock()
        nan = np.full(len(self.measurement_names), np.nan)
        if frames:
            # one slot per frame number from the expected one to the newest: the tracker is the clock
            by_number = {int(f.frame_number): f for f in frames}
            numbers = range(self._expected, int(frames[-1].frame_number) + 1)
            self.skipped_measurements = [
                by_number[n].measurement.copy() if n in by_number else nan.copy() for n in numbers[:-1]
            ]
            self.slot_arrivals = [by_number[n].host_time if n in by_number else None for n in numbers]
            self.counts["skipped_frames"] += len(frames) - 1
            self.counts["missing_frames"] += len(numbers) - len(frames)  # never delivered by the tracker
            self._slot += len(numbers)
            self._expected = numbers[-1] + 1
            first_due = due + (int(frames[0].frame_number) - numbers[0]) * period  # its own slot's due
            if wallclock and frames[0].host_time - first_due > LATE_FRAME * period:
                self.counts["late_frames"] += 1  # arrived late (but before it counted as missing)
            frame = frames[-1]
            self._use(frame)
            # the schedule follows the tracker: an early frame resets it, a late one moves it only
            # by DRIFT_GAIN of its lateness (clock drift), so late frames never shift the slots
            predicted = due + (len(numbers) - 1) * period
            lateness = frame.host_time - predicted
            self._due = (
                frame.host_time if lateness < 0 or not wallclock else predicted + DRIFT_GAIN * lateness
            )
            z = frame.measurement.copy()
            missing = False
        else:
            # no new frame in time: a dropped frame for the loop (it predicts with the model); its
            # slot passes, and the frame is stale if it comes later
            self.skipped_measurements = []
            self.slot_arrivals = [None]
            self.counts["missing_frames"] += 1
            self._slot += 1
            self._expected += 1
            self._due = due
            z = nan
            missing = True
            frame = previous
        if not np.all(np.isfinite(z)):
            self._good_steps = 0
            self.safety.set_laser(False)
            if wallclock and now - self._last_valid > self.policy.max_gap_s:
                self.safety.safe_stop(f"no valid tracker frame for {now - self._last_valid:.2f} s")
                raise EmergencyStop(
                    f"tracking lost: no valid frame for more than `max_gap_s` = {self.policy.max_gap_s:g} s"
                )
        else:
            self._good_steps += 1
            if self.laser_after_steps is not None and self._good_steps >= self.laser_after_steps:
                self.safety.set_laser(True)
        row = np.concatenate(
            [
                [
                    now if not missing else np.nan,
                    float(frame.frame_number) if not missing else np.nan,
                    float(frame.timestamp) if not missing else np.nan,
                    1e3 * (now - frame.host_time) if not missing else np.nan,
                    1e3 * (sent_at - previous.host_time),
                    float(overrun),
                    float(len(self.skipped_measurements)),
                    float(missing),
                    float(self.safety.laser_on),
                ],
                requested if requested.shape == applied.shape else np.full(applied.shape, np.nan),
                self.feedback
                if self.feedback is not None and self.feedback.shape == applied.shape
                else np.full(applied.shape, np.nan),
            ]
        )
        self._rows.append(row)
        self._sent.append(np.asarray(applied, float))
        if self._writer is not None:
            self._writer.append(self._slot * period, row, np.asarray(applied, float))
        if self._overruns_in_row > self.policy.max_overruns:
            reason = (
                f"{self._overruns_in_row} overruns in a row (`max_overruns` = {self.policy.max_overruns})"
            )
            self.safety.safe_stop(reason)
            raise EmergencyStop(f"the loop cannot keep up with the tracker: {reason}")
        return z

    @property
    def last_row(self) -> np.ndarray:
        """The latest step's log row (:attr:`log_names`)."""
        return self._rows[-1].copy()

    @property
    def slot(self) -> int:
        """Tracker periods since the start (the frame-number clock)."""
        return self._slot

    # ------------------------------------------------------------------ figures
    def log(self) -> Trajectory:
        """The runtime log so far (one row per step; inputs: the commands sent to the actuators)."""
        rows = np.array(self._rows).reshape(-1, len(self.log_names))
        slots = np.cumsum(1 + np.nan_to_num(rows[:, 6])) * self.sample_period if len(rows) else np.zeros(0)
        return Trajectory(
            time=slots,
            measurements=rows,
            inputs=np.array(self._sent).reshape(-1, len(self.input_names)),
            measurement_names=self.log_names,
            input_names=self.input_names,
            metadata={"kind": "runtime", "runtime": self.runtime},
        )

    def metrics(self) -> dict[str, Any]:
        """Step jitter (ms: |period - dt| between undisturbed steps), frames used twice, overruns,
        skipped / missing / repeated frames, the safety layer's counts."""
        rows = np.array(self._rows).reshape(-1, len(self.log_names))
        used = np.array(self.frames_used)
        out: dict[str, Any] = {"runtime": self.runtime, **self.counts}
        out["frames_used_twice"] = int(used.size - np.unique(used).size)
        host = rows[:, 0]
        # steps undisturbed by an overrun, a skip or a missing frame (those are counted apart)
        flagged = np.any(rows[:, 5:8] != 0, axis=1)
        clean = ~flagged[1:] & ~flagged[:-1]
        periods = np.diff(host)[clean] if len(rows) > 1 else np.zeros(0)
        jitter = np.abs(periods - self.sample_period) * 1e3
        out["jitter_ms_p50"] = float(np.percentile(jitter, 50)) if jitter.size else float("nan")
        out["jitter_ms_p99"] = float(np.percentile(jitter, 99)) if jitter.size else float("nan")
        age = rows[:, 3][np.isfinite(rows[:, 3])]
        out["frame_age_ms_p99"] = float(np.percentile(age, 99)) if age.size else float("nan")
        out["compute_ms_p99"] = float(np.percentile(rows[:, 4], 99)) if len(rows) else float("nan")
        # the tracker's rate as observed: its frame numbers over the host's receive times
        seen = np.isfinite(rows[:, 0]) & np.isfinite(rows[:, 1])
        span = rows[seen, 0][-1] - rows[seen, 0][0] if seen.sum() > 1 else 0.0
        out["frame_rate_hz"] = (
            float((rows[seen, 1][-1] - rows[seen, 1][0]) / span) if span > 0 else float("nan")
        )
        return out | {f"safety_{k}": v for k, v in self.safety.counts().items()}


def rig_safety(rig: Any, limits: SafetyLimits) -> SafetyLayer:
    """The safety layer of ``rig``'s actuator, with the rig's e-stop and laser hooks where it has them."""
    return SafetyLayer(
        rig.actuator,
        limits,
        rig.sample_period,
        emergency_stop=getattr(rig, "emergency_stop", None),
        laser=getattr(rig, "laser", None),
    )


@contextmanager
def stopping(plant: RigRuntime) -> Iterator[None]:
    """Stop ``plant`` on the way out (the reason: the exception, or the end of the run); enter it
    after the signal handlers and the watchdog, so that they still guard the stop itself."""
    try:
        yield
    except BaseException as error:
        try:
            plant.stop(f"{type(error).__name__}: {error}")
        except Exception as stop_error:  # noqa: BLE001 - the error that ended the run goes first
            if not isinstance(error, StopNotConfirmed):
                warnings.warn(
                    f"the safe stop after {error!r} failed: {stop_error!r}", RuntimeWarning, stacklevel=3
                )
        raise
    plant.stop("end of run")


def run_on_rig(
    rig: Any,
    model: Any,
    reference: Trajectory,
    settings: TrackingSettings | None = None,
    limits: SafetyLimits | None = None,
    runtime: Literal["simulated", "wallclock"] = "wallclock",
    policy: RuntimePolicy | None = None,
    duration: float | None = None,
    seed: int = 0,
    log_to: Callable[[tuple[str, ...], tuple[str, ...]], Any] | None = None,
    runtime_log_to: Callable[[tuple[str, ...], tuple[str, ...]], Any] | None = None,
    progress: bool = False,
    laser_after_steps: int = LASER_AFTER_STEPS,
    max_predict_s: float = MAX_PREDICT_S,
) -> tuple[ClosedLoopResult, RigRuntime]:
    """Track ``reference`` on ``rig`` with the model's MPC (:func:`~ssmpc.closed_loop.track`).

    The safe command is sent on every way out: the end of the run, any exception, SIGINT / SIGTERM
    (handlers send it at once), the watchdog (wall clock; in simulated time it polls the e-stop
    only). ``limits`` default to the actuator's bounds with the lower bound as the safe command and
    no rate or spike limit. The laser goes on after ``laser_after_steps`` tracked steps with valid
    frames; ``max_predict_s`` of missing frames are bridged by the model. Returns the result (the
    runtime's figures merged into its metrics) and the runtime (its :meth:`log`).
    """
    actuator = rig.actuator
    if limits is None:
        lower = tuple(float(v) for v in actuator.input_lower)
        limits = SafetyLimits(
            lower,
            tuple(float(v) for v in actuator.input_upper),
            lower,
            watchdog_s=4 * rig.sample_period,
            send_timeout_s=0.8 * rig.sample_period,
        )
    safety = rig_safety(rig, limits)
    plant = RigRuntime(
        rig, safety, runtime, policy, log_to=runtime_log_to, laser_after_steps=laser_after_steps
    )
    reason, failed = "end of run", False
    try:
        with ExitStack() as stack:
            stack.enter_context(stop_on_signals(safety))
            stack.enter_context(realtime_priority(plant.policy.realtime_priority))  # before any thread starts
            stack.enter_context(Watchdog(safety, stall_checks=runtime == "wallclock"))
            stack.enter_context(stopping(plant))  # the stop runs while the handlers and the watchdog watch
            plant.start()
            result = track(
                plant,
                model,
                reference,
                settings,
                duration=duration,
                seed=seed,
                latency_s=rig.latency_s,
                progress=progress,
                log_to=log_to,
                max_predict_s=max_predict_s,
            )
    except BaseException as error:
        reason, failed = f"{type(error).__name__}: {error}", True
        error.runtime = plant  # type: ignore[attr-defined]  # its figures and log survive the stop
        raise
    finally:
        try:
            plant.stop(reason)
        except Exception as stop_error:
            if not failed:
                raise
            # do not hide the error that stopped the run; say loudly that the safe stop failed too
            # (unless that error already says so)
            if not reason.startswith(StopNotConfirmed.__name__):
                warnings.warn(
                    f"the safe stop after {reason} failed: {stop_error!r}", RuntimeWarning, stacklevel=2
                )
    metrics = result.metrics | plant.metrics()
    log = dataclasses.replace(result.log, metadata=result.log.metadata | {"runtime": plant.metrics()})
    return ClosedLoopResult(log=log, metrics=metrics), plant
