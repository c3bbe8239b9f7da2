"""The safety layer and the wall-clock runtime on a threaded model rig (issue 15; seconds each)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from ssmpc.closed_loop import ModelPlant, TrackingSettings, track
from ssmpc.closed_loop.runtime import RigRuntime, RuntimePolicy, run_on_rig
from ssmpc.control.testing import PolynomialTestModel
from ssmpc.datasets import Trajectory
from ssmpc.hardware import EmergencyStop, SafetyLayer, SafetyLimits, TestbedRig, Watchdog
from ssmpc.hardware.testing import ThreadedRig

DT = 0.025
LOWER, UPPER = np.full(4, 0.5), np.full(4, 8.0)


@pytest.fixture(scope="module")
def model() -> PolynomialTestModel:
    return PolynomialTestModel().fit()


@pytest.fixture(scope="module")
def reference(model: PolynomialTestModel) -> Trajectory:
    period = 2.0
    t = np.arange(int(round(3 * period / DT))) * DT
    phase = 2 * np.pi * t / period
    u = 0.5 + np.column_stack([1 + np.sin(phase), 1 - np.sin(phase), 1 + np.cos(phase), 1 - np.cos(phase)])
    states = model.simulate(np.zeros(model.n_state_), u, DT)
    return Trajectory(
        time=t,
        measurements=model.decode(states),
        inputs=u,
        measurement_names=model.measurement_names_,
        metadata={"name": "test_circle", "period_s": period},
    )


def limits(**overrides) -> SafetyLimits:
    values = dict(lower=(0.5,) * 4, upper=(8.0,) * 4, safe_command=(0.5,) * 4)
    return SafetyLimits(**(values | overrides))


class Recorder:
    input_names = ("T1", "T2", "T3", "T4")
    input_lower, input_upper = LOWER, UPPER

    def __init__(self) -> None:
        self.sent: list[np.ndarray] = []
        self.safe: list[tuple[float, np.ndarray]] = []

    def send(self, command):
        self.sent.append(np.array(command))
        return command

    def safe_stop(self, command):
        self.safe.append((time.monotonic(), np.array(command)))


def test_safety_layer_bounds_rate_limit_and_spike_guard() -> None:
    actuator = Recorder()
    safety = SafetyLayer(actuator, limits(max_rate_n_s=40.0, spike_n=3.0), DT)
    assert np.allclose(safety.send(np.full(4, 1.0)), 1.0)  # within 1 N/step of 0.5: passes
    assert np.allclose(safety.send(np.full(4, 3.0)), 2.0)  # rate limit: +1 N per 25 ms step
    assert np.allclose(safety.send(np.full(4, 6.0)), 2.0)  # a 4 N jump: spike, the previous is held
    assert np.allclose(safety.send(np.array([np.nan, 2, 2, 2])), 2.0)  # non-finite: held
    safety = SafetyLayer(Recorder(), limits(), DT)
    assert np.allclose(safety.send(np.full(4, 9.0)), 8.0)  # bounds
    counts = safety.counts()
    assert counts["clipped"] == 1 and counts["commands_sent"] == 1


def test_safe_stop_once_laser_off_and_nothing_sent_after() -> None:
    actuator, laser = Recorder(), []
    safety = SafetyLayer(actuator, limits(), DT, laser=laser.append)
    safety.set_laser(True)
    safety.safe_stop("test")
    safety.safe_stop("again")
    assert laser == [True, False] and len(actuator.safe) == 1
    assert np.allclose(actuator.safe[0][1], 0.5)
    with pytest.raises(EmergencyStop, match="stopped"):
        safety.send(np.full(4, 1.0))
    safety.set_laser(True)
    assert laser == [True, False]  # the interlock keeps the laser off after a stop


def test_emergency_stop_hook_stops_before_sending() -> None:
    actuator = Recorder()
    safety = SafetyLayer(actuator, limits(), DT, emergency_stop=lambda: True)
    with pytest.raises(EmergencyStop, match="emergency stop"):
        safety.send(np.full(4, 1.0))
    assert actuator.sent == [] and len(actuator.safe) == 1


def test_watchdog_sends_the_safe_command_when_the_loop_stalls() -> None:
    actuator = Recorder()
    safety = SafetyLayer(actuator, limits(watchdog_s=DT, send_timeout_s=0.5 * DT), DT)
    with Watchdog(safety):
        time.sleep(2 * DT)
        assert actuator.safe == []  # not armed before the first command
        safety.send(np.full(4, 1.0))
        sent = time.monotonic()
        time.sleep(4 * DT)  # the loop stalls
    assert len(actuator.safe) == 1
    assert actuator.safe[0][0] - sent < 2 * DT  # watchdog_s = one period, polled at a tenth of it
    assert "stalled" in safety.stop_reason


def test_limits_are_validated() -> None:
    with pytest.raises(ValueError, match="safe_command"):
        limits(safe_command=(0.1,) * 4)
    with pytest.raises(ValueError, match="spike_n"):
        limits(spike_n=-1.0)
    with pytest.raises(ValueError, match="max_overruns"):
        RuntimePolicy(max_overruns=-1)


def test_simulated_runtime_on_the_testbed_adapter_matches_the_plain_loop(model, reference) -> None:
    settings = TrackingSettings(r_weight=1e-4)
    plain = track(ModelPlant(model, DT, LOWER, UPPER), model, reference, settings, duration=3.0).metrics
    rig = TestbedRig(ModelPlant(model, DT, LOWER, UPPER))
    result, runtime = run_on_rig(rig, model, reference, settings, runtime="simulated", duration=3.0)
    assert result.metrics["mean_error_mm"] == pytest.approx(plain["mean_error_mm"], rel=1e-9)
    assert result.metrics["frames_used_twice"] == 0 and rig.safe_commands == 1
    assert runtime.log().measurements.shape[0] == 120


def test_wallclock_runtime_tracks_in_step_with_the_clock(model, reference) -> None:
    settings = TrackingSettings(r_weight=1e-4)
    plain = track(ModelPlant(model, DT, LOWER, UPPER), model, reference, settings, duration=3.0).metrics
    rig = ThreadedRig(ModelPlant(model, DT, LOWER, UPPER))
    started = time.monotonic()
    result, runtime = run_on_rig(rig, model, reference, settings, duration=3.0)
    assert 2.9 < time.monotonic() - started < 6.0
    m = result.metrics
    assert m["frames_used_twice"] == 0 and m["repeated_frames"] == 0
    assert m["late_frames"] <= m["steps"] // 10  # a loaded machine may deliver a few late
    assert m["mean_error_mm"] < 1.5 * plain["mean_error_mm"] + 0.01, (m["mean_error_mm"], plain)
    assert len(rig.safe_stops) == 1 and m["safety_stop_reason"] == "end of run"
    log = runtime.log()
    numbers = log.channels(["frame_number"])[:, 0]
    assert np.all(np.diff(numbers[np.isfinite(numbers)]) >= 1)


def test_slow_solver_overruns_are_counted_skipped_frames_used_once_then_safe_stop(model, reference) -> None:
    rig = ThreadedRig(ModelPlant(model, DT, LOWER, UPPER))
    from ssmpc.closed_loop import loop

    build = loop.build_controller

    class Slow:
        def __init__(self, inner):
            self.inner = inner

        def __getattr__(self, name):
            return getattr(self.inner, name)

        def step(self, *args):
            time.sleep(0.030)
            return self.inner.step(*args)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(loop, "build_controller", lambda *a, **k: Slow(build(*a, **k)))
        with pytest.raises(EmergencyStop, match="cannot keep up") as stopped:
            run_on_rig(
                rig,
                model,
                reference,
                TrackingSettings(r_weight=1e-4),
                duration=3.0,
                policy=RuntimePolicy(max_overruns=20),
            )
    runtime: RigRuntime = stopped.value.runtime
    m = runtime.metrics()
    assert m["overruns"] == 21 and m["frames_used_twice"] == 0
    assert m["skipped_frames"] >= 2  # 30 ms steps at a 25 ms period: a frame skipped every ~5 steps
    assert len(rig.safe_stops) == 1


def test_an_actuator_that_raises_ends_in_the_safe_command_within_one_period(model, reference) -> None:
    rig = ThreadedRig(ModelPlant(model, DT, LOWER, UPPER), fail_after=20)
    with pytest.raises(OSError, match="injected"):
        run_on_rig(rig, model, reference, TrackingSettings(r_weight=1e-4), duration=3.0)
    assert len(rig.safe_stops) == 1
    assert rig.safe_stops[0] - rig.send_times[-1] < 2 * DT  # the failing send came one period after
    # the last good one; the safe command follows the failure at once


def test_an_actuator_that_stalls_ends_in_the_safe_command_within_one_period(model, reference) -> None:
    rig = ThreadedRig(ModelPlant(model, DT, LOWER, UPPER), stall_after=20)
    with pytest.raises(EmergencyStop, match="watchdog"):
        run_on_rig(rig, model, reference, TrackingSettings(r_weight=1e-4), duration=3.0)
    stall_started = rig.send_times[-2] + DT  # the 21st send hangs one period after the 20th
    assert rig.safe_stops[0] - stall_started < DT, rig.safe_stops[0] - stall_started
    # the hung command reached the drive after the stop (the stop released it): the safe command again
    assert len(rig.safe_stops) == 2 and rig.safe_stops[1] >= rig.send_times[-1]
    np.testing.assert_array_equal(rig._command, LOWER)  # the drive ends in the safe command


def test_missing_frames_are_predicted_then_the_run_stops_after_max_gap(model, reference) -> None:
    rig = ThreadedRig(ModelPlant(model, DT, LOWER, UPPER))
    original = rig.wait_frames
    calls = {"n": 0}

    def losing(after, timeout):
        calls["n"] += 1
        if calls["n"] > 40:  # the tracker goes silent after a second
            time.sleep(timeout)
            return []
        return original(after, timeout)

    rig.wait_frames = losing
    with pytest.raises(EmergencyStop, match="tracking lost") as stopped:
        run_on_rig(
            rig,
            model,
            reference,
            TrackingSettings(r_weight=1e-4),
            duration=5.0,
            policy=RuntimePolicy(max_gap_s=0.3),
        )
    m = stopped.value.runtime.metrics()
    assert m["missing_frames"] >= 8 and len(rig.safe_stops) == 1


def test_the_rti_preparation_runs_between_sending_a_command_and_waiting_for_the_next_frame(
    model, reference, monkeypatch: pytest.MonkeyPatch
) -> None:
    """On a rig the preparation must not add to the frame-to-command latency: the runtime runs it
    after each command is sent, before it waits for the next frame (and the loop does not run it
    again after ``step``)."""
    from ssmpc.control.controller import MPCController

    events: list[str] = []
    prepare, send = MPCController.prepare, SafetyLayer.send
    monkeypatch.setattr(MPCController, "prepare", lambda self: events.append("prepare") or prepare(self))
    monkeypatch.setattr(SafetyLayer, "send", lambda self, u: events.append("send") or send(self, u))
    rig = TestbedRig(ModelPlant(model, DT, LOWER, UPPER))
    wait = rig.tracker.wait_frames
    monkeypatch.setattr(rig.tracker, "wait_frames", lambda *a, **k: events.append("wait") or wait(*a, **k))
    settings = TrackingSettings(r_weight=1e-4)
    result, runtime = run_on_rig(rig, model, reference, settings, runtime="simulated", duration=1.0)
    cycles = "".join({"send": "s", "prepare": "p", "wait": "w"}[e] for e in events)
    assert cycles.count("spw") >= result.metrics["steps"] - 2  # every step: send, prepare, then wait
    assert "pp" not in cycles  # prepared once per step
    assert runtime.idle_work is None  # released with the run
    assert np.all(result.log.channels(["prepare_ms"])[2:, 0] > 0)


@pytest.mark.parametrize("plant", [None, "ssmpc.hardware.sil:SILRig"])
def test_the_sil_rig_serves_the_design_asked_for(plant) -> None:
    """Without a config file, software in the loop serves `--design`'s testbed, with or without
    `--plant` naming the SIL rig (the reference is then made for the same design)."""
    import argparse

    from ssmpc.cli.rig_commands import build_rig

    args = argparse.Namespace(plant=plant, config=None, design="diamond_90A", runtime="wallclock")
    _, rig = build_rig(args)
    assert rig.design == "diamond_90A"


@pytest.mark.parametrize(("every", "burst"), [(5, 1), (2, 1), (3, 2)])
def test_a_run_with_skipped_slots_ends_at_its_duration(model, reference, every: int, burst: int) -> None:
    """A wall-clock runtime that fell behind hands the loop the frames it skipped: those slots are
    plant time, so the run stops after ``duration`` of it (fewer controller steps), not later, even
    when the last burst of skipped frames reaches past it."""

    class Skipping(ModelPlant):
        def step(self, u):
            z = super().step(u)
            self.skipped_measurements = []
            self.calls = getattr(self, "calls", 0) + 1
            if self.calls % every == 0:  # frames that came while the loop was busy
                for _ in range(burst):
                    self.skipped_measurements.append(z.copy())
                    z = super().step(u)  # the command was held over the skipped slot
            return z

    duration = 2.0
    slots = int(round(duration / DT))
    plant = Skipping(model, DT, LOWER, UPPER)
    result = track(plant, model, reference, TrackingSettings(r_weight=1e-4), duration)
    m = result.metrics
    assert m["skipped_slots"] > 0
    assert m["steps"] + m["skipped_slots"] == slots  # plant time = duration, skipped slots included
    assert m["steps"] < slots and len(result.log.time) == m["steps"]
    assert result.log.time[-1] < duration and np.all(np.diff(result.log.time) > 0)
    assert np.all(np.isfinite(result.log.inputs))
