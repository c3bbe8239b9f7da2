"""The safety chain fails safe (issue 24): the laser, stops that are retried, the e-stop in every
phase, and a schedule kept by the tracker's frame numbers. Timing runs on an injected clock, so
nothing here depends on the machine's load."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from ssmpc.closed_loop import ModelPlant, TrackingSettings
from ssmpc.closed_loop.runtime import RigRuntime, RuntimePolicy, run_on_rig
from ssmpc.control.testing import PolynomialTestModel
from ssmpc.datasets import Trajectory
from ssmpc.hardware import EmergencyStop, SafetyLayer, SafetyLimits, TestbedRig, TrackerFrame, Watchdog

DT = 0.025
LOWER, UPPER = np.full(4, 0.5), np.full(4, 8.0)
NAMES = ("tip_x", "tip_y", "tip_z")


def limits(**overrides) -> SafetyLimits:
    values = dict(lower=(0.5,) * 4, upper=(8.0,) * 4, safe_command=(0.5,) * 4, stop_retry_s=1e-4)
    return SafetyLimits(**(values | overrides))


class Clock:
    """An injected monotonic clock."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


class ScheduledRig:
    """Tracker frames on a schedule of the injected clock: frame n arrives at ``n * DT + delay[n]``
    (``drop`` numbers never arrive); the actuator records what it receives and how it is stopped."""

    input_names = ("T1", "T2", "T3", "T4")
    measurement_names = NAMES

    def __init__(self, clock: Clock, delays: dict[int, float] | None = None, drop=(), frames=True) -> None:
        self.clock, self.delays, self.drop, self.frames = clock, delays or {}, set(drop), frames
        self.tracker = self.actuator = self
        self.input_lower, self.input_upper = LOWER, UPPER
        self.sample_period, self.latency_s = DT, 0.0
        self.t0 = clock.now
        self.received: list[np.ndarray] = []
        self.safe: list[np.ndarray] = []
        self.fail_stops = 0

    def configure(self) -> None: ...

    def activate(self) -> None: ...

    def deactivate(self) -> None: ...

    def arrival(self, n: int) -> float:
        return self.t0 + n * DT + self.delays.get(n, 0.0)

    def wait_frames(self, after: int, timeout: float) -> list[TrackerFrame]:
        if not self.frames:
            self.clock.now += timeout
            return []
        numbers = [n for n in range(after + 1, after + 200) if n not in self.drop]
        first = min(numbers, key=self.arrival)
        if self.arrival(first) > self.clock.now + timeout:
            self.clock.now += timeout
            return []
        self.clock.now = max(self.clock.now, self.arrival(first))
        ready = [n for n in numbers if self.arrival(n) <= self.clock.now]
        return [TrackerFrame(self.arrival(n), n * DT, n, np.full(3, float(n)), 1.0) for n in ready]

    def send(self, command: np.ndarray) -> np.ndarray:
        self.received.append(np.array(command))
        return np.array(command)

    def feedback(self) -> None:
        return None

    def safe_stop(self, command: np.ndarray) -> None:
        if self.fail_stops:
            self.fail_stops -= 1
            raise OSError("No buffer space available (ENOBUFS, injected)")
        self.safe.append(np.array(command))


def wallclock(rig: ScheduledRig, clock: Clock, **kwargs) -> RigRuntime:
    safety = SafetyLayer(rig, limits(), DT, clock=clock, **kwargs.pop("hooks", {}))
    return RigRuntime(rig, safety, "wallclock", RuntimePolicy(), clock=clock, **kwargs)


# ---------------------------------------------------------------------------- timing
def test_three_late_frames_leave_steps_equal_to_periods() -> None:
    clock = Clock()
    rig = ScheduledRig(clock, delays={10: 0.015, 20: 0.015, 30: 0.015})  # past the 12.5 ms timeout
    runtime = wallclock(rig, clock)
    runtime.reset()
    first = runtime.frames_used[-1]
    slots = 0
    for _ in range(60):
        runtime.step(np.full(4, 1.0))
        slots += 1 + len(runtime.skipped_measurements)
    last = runtime.frames_used[-1]
    assert slots == runtime.slot == last - first  # one slot per tracker period, no drift
    counts = runtime.counts
    assert counts["missing_frames"] == 3 and counts["stale_frames"] == 3  # given up, then not used
    assert counts["late_frames"] == 0 and counts["skipped_frames"] == 0
    assert sorted(set(runtime.frames_used)) == runtime.frames_used  # never used twice, never out of order


def test_a_frame_late_within_the_timeout_is_used_in_its_own_slot() -> None:
    clock = Clock()
    rig = ScheduledRig(clock, delays={12: 0.008, 13: 0.008})  # late (> 0.2 period), not missing
    runtime = wallclock(rig, clock)
    runtime.reset()
    first = runtime.frames_used[-1]
    for _ in range(20):
        runtime.step(np.full(4, 1.0))
    assert runtime.counts["late_frames"] == 2 and runtime.counts["missing_frames"] == 0
    assert runtime.slot == runtime.frames_used[-1] - first == 20


def test_frames_the_tracker_never_sent_are_missing_slots_in_the_schedule() -> None:
    clock = Clock()
    rig = ScheduledRig(clock, drop={8})
    runtime = wallclock(rig, clock)
    runtime.reset()
    first = runtime.frames_used[-1]
    for _ in range(20):
        runtime.step(np.full(4, 1.0))
    assert runtime.slot == runtime.frames_used[-1] - first
    assert runtime.counts["missing_frames"] == 1


# ---------------------------------------------------------------------------- the laser
def test_the_laser_waits_for_tracked_steps_and_goes_off_on_a_lost_frame_and_any_stop() -> None:
    clock, laser = Clock(), []
    rig = ScheduledRig(clock, drop={6})
    runtime = wallclock(rig, clock, hooks={"laser": laser.append}, laser_after_steps=3)
    runtime.start()
    assert laser == [False]  # switched off at the start, whatever state it was left in
    runtime.reset()
    assert not runtime.safety.laser_on  # not before the first tracked step
    states = []
    for _ in range(10):
        runtime.step(np.full(4, 1.0))
        states.append(runtime.safety.laser_on)
    # on after 3 steps with valid frames; frame 6 missing (step 5): off; 3 good steps later on again
    assert states == [False, False, True, True, False, False, False, True, True, True]
    runtime.stop("end of run")
    assert not runtime.safety.laser_on and laser[-1] is False
    runtime.safety.set_laser(True)
    assert laser[-1] is False  # never after a stop


def test_collection_never_switches_the_laser_on() -> None:
    clock, laser = Clock(), []
    runtime = wallclock(ScheduledRig(clock), clock, hooks={"laser": laser.append}, laser_after_steps=None)
    runtime.reset()
    for _ in range(30):
        runtime.step(np.full(4, 1.0))
    assert laser and not any(laser)  # switched off at the start, never on


def test_a_stop_racing_a_slow_laser_switch_on_leaves_the_laser_off() -> None:
    entered, release, calls = threading.Event(), threading.Event(), []

    def slow_laser(on: bool) -> None:
        calls.append(on)
        if on:
            entered.set()
            release.wait(5.0)  # the laser driver takes its time to switch on

    actuator = ScheduledRig(Clock())
    safety = SafetyLayer(actuator, limits(), DT, laser=slow_laser)
    switching = threading.Thread(target=safety.set_laser, args=(True,))
    switching.start()
    assert entered.wait(5.0)
    stopping = threading.Thread(target=safety.safe_stop, args=("watchdog: test",))
    stopping.start()
    deadline = time.monotonic() + 5.0
    while not actuator.safe and time.monotonic() < deadline:
        time.sleep(0.001)
    assert len(actuator.safe) == 1  # the actuator's stop does not wait for the laser
    release.set()
    switching.join(5.0)
    stopping.join(5.0)
    assert calls[0] is True and set(calls[1:]) == {False} and not safety.laser_on  # never on after
    count = len(calls)
    safety.safe_stop("finally")  # the final stop finds nothing left to do
    assert len(calls) == count and len(actuator.safe) == 1


# ---------------------------------------------------------------------------- stops
def test_a_stop_that_fails_once_is_retried_until_the_actuator_confirms_it() -> None:
    actuator = ScheduledRig(Clock())
    actuator.fail_stops = 1  # a transient ENOBUFS
    safety = SafetyLayer(actuator, limits(), DT)
    assert safety.safe_stop("test") is True
    assert len(actuator.safe) == 1 and safety.stop_failures == 1 and safety.stop_confirmed


def test_a_stop_that_keeps_failing_is_retried_by_the_next_call() -> None:
    actuator = ScheduledRig(Clock())
    actuator.fail_stops = 100
    safety = SafetyLayer(actuator, limits(stop_attempts=3), DT)
    assert safety.safe_stop("watchdog: test") is False
    assert safety.stopped and not safety.stop_confirmed and safety.stop_failures == 3
    with pytest.raises(EmergencyStop):
        safety.send(np.full(4, 1.0))  # nothing is sent after a stop, confirmed or not
    actuator.fail_stops = 0  # the bus recovers
    assert safety.safe_stop("finally") is True
    assert len(actuator.safe) == 1 and safety.stop_reason == "watchdog: test"  # the first reason kept


def test_the_watchdog_retries_an_unconfirmed_stop() -> None:
    actuator = ScheduledRig(Clock())
    actuator.fail_stops = 7
    safety = SafetyLayer(actuator, limits(stop_attempts=2), DT)
    safety.safe_stop("test")
    assert not safety.stop_confirmed
    with Watchdog(safety, poll_s=0.001):
        deadline = time.monotonic() + 5.0
        while not safety.stop_confirmed and time.monotonic() < deadline:
            time.sleep(0.001)
    assert safety.stop_confirmed and len(actuator.safe) == 1


def test_the_watchdog_polls_the_emergency_stop_before_any_command() -> None:
    actuator, pressed = ScheduledRig(Clock()), threading.Event()
    safety = SafetyLayer(actuator, limits(), DT, emergency_stop=pressed.is_set)
    with Watchdog(safety, poll_s=0.001):
        pressed.set()  # while the controller is still being built: nothing sent yet
        deadline = time.monotonic() + 5.0
        while not safety.stopped and time.monotonic() < deadline:
            time.sleep(0.001)
    assert safety.stopped and safety.stop_reason == "emergency stop" and len(actuator.safe) == 1
    assert actuator.received == []


def test_the_emergency_stop_ends_the_wait_for_the_first_frame() -> None:
    clock = Clock()
    rig = ScheduledRig(clock, frames=False)  # the tool is out of the field of view
    presses = iter([False, False, True])
    runtime = wallclock(rig, clock, hooks={"emergency_stop": lambda: next(presses)})
    started = clock.now
    with pytest.raises(EmergencyStop, match="emergency stop"):
        runtime.reset()
    assert clock.now - started < 0.2 < runtime.policy.first_frame_s  # not after first_frame_s
    assert len(rig.safe) == 1


# ---------------------------------------------------------------------------- what is recorded
@pytest.fixture(scope="module")
def model() -> PolynomialTestModel:
    return PolynomialTestModel().fit()


@pytest.fixture(scope="module")
def reference(model: PolynomialTestModel) -> Trajectory:
    t = np.arange(120) * DT
    phase = 2 * np.pi * t / 1.0
    u = 0.5 + 3 * np.column_stack(
        [1 + np.sin(phase), 1 - np.sin(phase), 1 + np.cos(phase), 1 - np.cos(phase)]
    )
    return Trajectory(
        time=t,
        measurements=model.decode(model.simulate(np.zeros(model.n_state_), u, DT)),
        inputs=u,
        measurement_names=model.measurement_names_,
        metadata={"name": "fast_circle", "period_s": 1.0},
    )


class ReceivingRig(TestbedRig):
    def __init__(self, model: PolynomialTestModel) -> None:
        super().__init__(ModelPlant(model, DT, LOWER, UPPER))
        self.received: list[np.ndarray] = []

    def send(self, command: np.ndarray) -> np.ndarray:
        applied = super().send(command)
        self.received.append(applied.copy())
        return applied


@pytest.mark.parametrize(
    "guard",
    [
        {"upper": (3.0,) * 4},  # bounds tighter than the controller's
        {"max_rate_n_s": 20.0},  # 0.5 N a step
        {"spike_n": 0.8, "max_rate_n_s": 20.0},
    ],
    ids=["bounds", "rate-limit", "spike-guard"],
)
def test_the_closed_loop_records_and_remembers_the_applied_command(model, reference, guard) -> None:
    rig = ReceivingRig(model)
    result, runtime = run_on_rig(
        rig,
        model,
        reference,
        TrackingSettings(r_weight=1e-6),
        limits=limits(**guard),
        runtime="simulated",
        duration=2.0,
    )
    received = np.array(rig.received)
    np.testing.assert_array_equal(result.log.inputs, received)  # the closed loop's log
    np.testing.assert_array_equal(runtime.log().inputs, received)  # the runtime's log
    requested = runtime.log().channels([f"requested:{n}" for n in rig.input_names])
    assert not np.allclose(requested, received)  # the guard did change the requests
    figures = result.metrics
    changed = figures["safety_clipped"] + figures["safety_rate_limited"] + figures["safety_spikes_held"]
    assert changed > 0


def test_the_safe_stop_ramps_within_the_rate_limit_where_the_drive_needs_it() -> None:
    actuator = ScheduledRig(Clock())
    safety = SafetyLayer(actuator, limits(max_rate_n_s=40.0, stop_ramp=True), DT)  # 1 N a step
    for target in (1.5, 2.5, 3.5, 4.5):
        safety.send(np.full(4, target))
    assert safety.safe_stop("test")
    ramp = [c[0] for c in actuator.received[4:]]
    assert np.allclose(ramp, [3.5, 2.5, 1.5]) and np.allclose(actuator.safe[-1], 0.5)  # then the stop
    plain = ScheduledRig(Clock())
    safety = SafetyLayer(plain, limits(max_rate_n_s=40.0), DT)
    safety.send(np.full(4, 1.5))
    safety.safe_stop("test")
    assert len(plain.received) == 1 and len(plain.safe) == 1  # no ramp: the safe command at once


# ---------------------------------------------------------------------------- rig check
def test_rig_check_measures_rate_rest_and_dead_time_and_shows_what_it_would_send(model) -> None:
    from ssmpc.closed_loop.rig_check import check_rig
    from ssmpc.hardware.testing import ThreadedRig

    rig = ThreadedRig(ModelPlant(model, DT, LOWER, UPPER))
    result = check_rig(rig, limits(), 1 / DT, rest_still_mm=0.5, duration_s=0.5, step_fraction=0.25)
    assert result["ok"], result
    assert result["frames"]["rate_hz"] == pytest.approx(40.0, rel=0.05)
    assert result["rest"]["largest_move_mm"] < 1e-6  # a noise-free model at rest
    assert result["would_send"]["upper"] == ["8"] * 4 and result["would_send"]["safe"] == ["0.5"] * 4
    assert result["step"]["dead_time_samples"] >= 1 and result["step"]["response_mm"] > 0.05
    assert rig.sent > 0 and result["safety"]["stopped"]  # only the step test moved it; then the safe stop
    wrong = check_rig(
        ThreadedRig(ModelPlant(model, DT, LOWER, UPPER)),
        limits(),
        50.0,
        0.5,
        duration_s=0.5,
        step_fraction=None,
    )
    assert not wrong["ok"] and "50 configured" in wrong["frames"]["why"] and "step" not in wrong


def test_a_command_that_reaches_the_actuator_after_a_stop_is_followed_by_the_safe_command() -> None:
    class RacingActuator(ScheduledRig):
        def send(self, command):
            safety.safe_stop("watchdog: a stop while this command was on its way")
            return super().send(command)

    actuator = RacingActuator(Clock())
    safety = SafetyLayer(actuator, limits(), DT)
    with pytest.raises(EmergencyStop, match="has stopped"):
        safety.send(np.full(4, 3.0))
    assert len(actuator.received) == 1 and len(actuator.safe) == 2  # the safe command went out again last
    assert safety.stop_confirmed


@pytest.mark.parametrize("how", ["a signal handler on this thread", "the hook raises"])
def test_the_laser_is_off_after_a_stop_that_comes_while_it_switches_on(how: str) -> None:
    calls: list[bool] = []

    def laser(on: bool) -> None:
        calls.append(on)
        if on and how == "the hook raises":
            raise OSError("the laser driver failed after switching on (injected)")
        if on:
            safety.safe_stop("signal SIGTERM")  # what a handler does between two bytecodes

    safety = SafetyLayer(ScheduledRig(Clock()), limits(), DT, laser=laser)
    try:
        safety.set_laser(True)
    except OSError:
        safety.safe_stop("the run's finally")
    assert calls[0] is True and calls[-1] is False and not safety.laser_on


def test_a_stop_the_actuator_never_confirms_ends_the_run_loudly(model, reference) -> None:
    from ssmpc.hardware.safety import StopNotConfirmed

    class DeafRig(ReceivingRig):
        def safe_stop(self, command):
            raise OSError("No buffer space available (ENOBUFS, injected)")

    with pytest.raises(StopNotConfirmed, match="did not confirm the safe stop"):
        run_on_rig(
            DeafRig(model),
            model,
            reference,
            TrackingSettings(),
            limits=limits(stop_attempts=2),
            runtime="simulated",
            duration=0.5,
        )


def test_an_emergency_stop_hook_that_raises_stops_as_the_operator_would() -> None:
    from ssmpc.hardware.safety import OperatorStop

    def broken() -> bool:
        raise ValueError("the e-stop input is unplugged (injected)")

    actuator = ScheduledRig(Clock())
    safety = SafetyLayer(actuator, limits(), DT, emergency_stop=broken)
    with pytest.raises(OperatorStop):
        safety.send(np.full(4, 1.0))
    assert actuator.received == [] and len(actuator.safe) == 1 and "hook failed" in safety.stop_reason


def test_collected_rows_pair_each_frame_with_the_command_that_acted_over_its_slot(tmp_path) -> None:
    """A frame that came while the loop was busy was measured under the command held before."""
    from ssmpc.closed_loop.rig_collect import _Recorder
    from ssmpc.datasets import read_hdf5

    clock = Clock()
    rig = ScheduledRig(clock)
    runtime = wallclock(rig, clock)
    recorder = _Recorder(runtime, runtime.reset())

    class SlowOnce:
        """The loop stalls 2.5 periods before its 4th command: frames 5 and 6 come meanwhile."""

        def __init__(self) -> None:
            self.calls = 0

        def __call__(self) -> None:
            self.calls += 1
            if self.calls == 4:
                clock.now += 2.5 * DT

    stall = SlowOnce()
    original = runtime.step

    def step(command):
        stall()
        return original(command)

    runtime.step = step  # type: ignore[method-assign]
    commands = np.arange(1.0, 9.0)[:, None] * np.ones(4)  # command k is k + 1 N
    recorder.record(commands, tmp_path / "run.h5", tmp_path / "log.h5", {"name": "run"}, {})
    (run,) = read_hdf5(tmp_path / "run.h5")
    first = run.inputs[:, 0]
    # rows 0-2: commands 1-3; the 4th command went out after frames 5 and 6 had come, so rows 3 and
    # 4 (frames 4 and 5, the skipped one) were measured under command 3; the next step sends the
    # command of its own slot (6, row 5): the schedule follows the slots, not the steps
    assert first[:6].tolist() == [1.0, 2.0, 3.0, 3.0, 3.0, 6.0]
    assert runtime.counts["skipped_frames"] == 1 and runtime.counts["overruns"] == 1
    assert np.all(np.diff(run.time) == pytest.approx(DT)) and run.n_samples == 8
