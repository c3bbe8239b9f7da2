"""Faults in the closed loop: dropped frames, latency jitter, saturation, failed solves (issue 7)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ssmpc.closed_loop import ModelPlant, TrackingSettings, build_controller, reference_states, track
from ssmpc.closed_loop.faults import FailingController, FaultyPlant
from ssmpc.closed_loop.loop import run_closed_loop
from ssmpc.control.sqp import SolveStatus
from ssmpc.control.testing import PolynomialTestModel
from ssmpc.datasets import Trajectory

DT = 0.025
LOWER, UPPER = np.full(4, 0.5), np.full(4, 8.0)
TIP = ["tip_x", "tip_y", "tip_z"]


@pytest.fixture(scope="module")
def model() -> PolynomialTestModel:
    return PolynomialTestModel().fit()


@pytest.fixture(scope="module")
def reference(model: PolynomialTestModel) -> Trajectory:
    """A reachable periodic reference: the model's response to smooth periodic tensions."""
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


def true_error(log: Trajectory) -> np.ndarray:
    """Euclidean true tip error per step (mm)."""
    return np.linalg.norm(
        log.channels([f"true:{c}" for c in TIP]) - log.channels([f"ref:{c}" for c in TIP]), axis=1
    )


def assert_within_bounds(log: Trajectory) -> None:
    assert np.all(np.isfinite(log.inputs))
    assert np.all(log.inputs >= LOWER - 1e-12) and np.all(log.inputs <= UPPER + 1e-12)


def window_mean(error: np.ndarray, start_s: float, end_s: float) -> float:
    return float(np.mean(error[int(round(start_s / DT)) : int(round(end_s / DT))]))


def test_wrappers_without_faults_change_nothing(model, reference) -> None:
    s = TrackingSettings(r_weight=1e-4)
    plain = track(ModelPlant(model, DT, LOWER, UPPER, noise_mm=0.05), model, reference, s, duration=4.0)
    wrapped = track(FaultyPlant(ModelPlant(model, DT, LOWER, UPPER, noise_mm=0.05)), model, reference, s, 4.0)
    timing = ("solve_ms", "prepare_ms")
    columns = [i for i, name in enumerate(plain.log.measurement_names) if name not in timing]
    np.testing.assert_array_equal(plain.log.measurements[:, columns], wrapped.log.measurements[:, columns])
    np.testing.assert_array_equal(plain.log.inputs, wrapped.log.inputs)
    for key in ("fallbacks", "predicted_frames", "dropped_frames", "bound_violations"):
        assert plain.metrics[key] == 0, key


@pytest.mark.parametrize("estimator", ["encoder", "ekf"])
def test_half_second_dropout_is_bridged_by_prediction(model, reference, estimator) -> None:
    s = TrackingSettings(r_weight=1e-4, estimator=estimator, measurement_noise_mm=0.05)
    base = track(ModelPlant(model, DT, LOWER, UPPER, noise_mm=0.05), model, reference, s, duration=6.0)
    plant = FaultyPlant(ModelPlant(model, DT, LOWER, UPPER, noise_mm=0.05), dropouts=[(3.0, 0.5)])
    result = track(plant, model, reference, s, duration=6.0)
    m = result.metrics
    assert plant.dropped_ == 20 and m["dropped_frames"] == 20 and m["predicted_frames"] == 20
    assert m["fallbacks"] == 0 and m["bound_violations"] == 0
    assert_within_bounds(result.log)
    dropped = result.log.channels(["dropped"])[:, 0]
    assert np.flatnonzero(dropped).tolist() == list(range(120, 140))  # frames of t = 3.0 .. 3.475 s
    error, before = true_error(result.log), true_error(base.log)
    # the model is the plant: predicting over the gap keeps tracking, and it is back within 1 s
    assert window_mean(error, 3.0, 3.5) < 0.2
    assert window_mean(error, 4.5, 6.0) < window_mean(before, 4.5, 6.0) + 0.02


def test_dropout_longer_than_the_prediction_limit_holds_then_recovers(model, reference) -> None:
    s = TrackingSettings(r_weight=1e-4)
    plant = FaultyPlant(ModelPlant(model, DT, LOWER, UPPER), dropouts=[(2.0, 1.0), (4.0, 0.1)])
    result = track(plant, model, reference, s, duration=6.0)
    m = result.metrics
    assert m["dropped_frames"] == 44 and plant.dropped_ == 44
    assert m["predicted_frames"] == 20 + 4  # at most 0.5 s of the 1 s gap, all of the short one
    assert_within_bounds(result.log)
    assert window_mean(true_error(result.log), 5.0, 6.0) < 0.05


def test_latency_jitter_holds_older_frames_and_the_loop_keeps_tracking(model, reference) -> None:
    s = TrackingSettings(r_weight=1e-4)
    plant = FaultyPlant(ModelPlant(model, DT, LOWER, UPPER), latency_jitter_s=2 * DT, seed=3)
    result = track(plant, model, reference, s, duration=6.0)
    assert 100 < plant.delayed_ < 240  # about two thirds of 240 steps are delayed by 1 or 2 frames
    measured = result.log.channels([f"meas:{c}" for c in TIP])
    true = result.log.channels([f"true:{c}" for c in TIP])
    # every measurement is a frame of now or of at most two periods ago (the log's true tip)
    lags = [min(np.abs(measured[k] - true[k - j]).max() for j in range(3)) for k in range(3, len(true))]
    assert max(lags) < 1e-9
    assert_within_bounds(result.log)
    assert result.metrics["mean_error_mm"] < 1.0


def test_actuator_saturation_clamps_applied_commands_only(model, reference) -> None:
    s = TrackingSettings(r_weight=1e-4)
    inner = ModelPlant(model, DT, LOWER, UPPER)
    applied: list[np.ndarray] = []
    original_step = inner.step
    inner.step = lambda command: (applied.append(np.array(command)), original_step(command))[1]  # type: ignore[method-assign]
    plant = FaultyPlant(inner, saturation=(1.0, 2.0))
    result = track(plant, model, reference, s, duration=4.0)
    applied_array = np.array(applied)
    assert np.all(applied_array >= 1.0 - 1e-12) and np.all(applied_array <= 2.0 + 1e-12)
    assert plant.saturated_ > 10
    assert_within_bounds(result.log)
    assert np.any(result.log.inputs > 2.0 + 1e-6)  # the controller asked for more than it got
    assert result.metrics["bound_violations"] == 0


def test_the_share_of_steps_at_a_tension_bound_is_reported(model, reference) -> None:
    s = TrackingSettings(r_weight=1e-4)
    free = track(ModelPlant(model, DT, LOWER, UPPER), model, reference, s, duration=4.0).metrics
    narrow = ModelPlant(model, DT, LOWER, LOWER + 0.05)  # far less tension than the reference needs
    tight = track(narrow, model, reference, s, duration=4.0).metrics
    assert tight["saturated_fraction"] > 0.9 > free["saturated_fraction"] >= 0.0
    assert tight["mean_error_mm"] > free["mean_error_mm"]
    # a slack cable at the pretension floor it rests at is not saturated; at the top it is, and
    # with a rest between the bounds (signed commands) both bounds count
    from ssmpc.closed_loop.loop import _saturated_fraction

    floor, top = np.full(2, 0.5), np.full(2, 8.0)
    slack = np.array([[0.5, 3.0], [0.5, 0.5], [2.0, 8.0], [0.5, 0.5]])
    assert _saturated_fraction(slack, floor, top, rest=floor) == 0.25
    assert _saturated_fraction(slack, floor, top, rest=np.full(2, 4.0)) == 1.0


class RecordingController:
    """Passes through and remembers every plan (to check the fallback's shifted plan)."""

    def __init__(self, controller) -> None:
        self.controller = controller
        self.plans: list[np.ndarray] = []

    def __getattr__(self, name):
        return getattr(self.controller, name)

    def reset(self) -> None:
        self.controller.reset()  # plans stay indexed by the loop step

    def step(self, x0, x_ref):
        result = self.controller.step(x0, x_ref)
        self.plans.append(np.array(result.u_plan))
        return result


def run_failing(model, reference, fail_steps, horizon=8, duration=4.0, raises=None):
    s = TrackingSettings(r_weight=1e-4, horizon=horizon)
    plant = ModelPlant(model, DT, LOWER, UPPER)
    z_ref, x_ref = reference_states(model, reference, DT)
    x_rest = model.encode(np.repeat(plant.reset()[None], model.n_history_, axis=0))
    recorder = RecordingController(build_controller(model, s, DT, LOWER, UPPER, x_ref, x_rest))
    controller = FailingController(recorder, fail_steps, raises=raises)
    result = run_closed_loop(
        plant, model, controller, z_ref, x_ref, duration, true_measurement=plant.true_measurement
    )
    return result, recorder, controller


def test_failed_solves_fall_back_to_the_shifted_plan_then_to_a_safe_hold(model, reference) -> None:
    horizon, first, failing = 8, 60, 12
    result, recorder, controller = run_failing(model, reference, range(first, first + failing), horizon)
    m = result.metrics
    assert controller.failures_ == failing and m["fallbacks"] == failing
    assert m["bound_violations"] == 0
    u = result.log.inputs
    assert_within_bounds(result.log)
    plan = recorder.plans[first - 1]
    for i in range(1, horizon):  # the last good plan, shifted by one step per failure
        np.testing.assert_array_equal(u[first - 1 + i], plan[i])
    u_rest = np.clip(controller.problem.u_rest, LOWER, UPPER)
    for k in range(first - 1 + horizon, first + failing):  # then the safe hold
        np.testing.assert_array_equal(u[k], u_rest)
    status = result.log.channels(["status"])[:, 0]
    assert np.all(status[first : first + failing] == list(SolveStatus).index(SolveStatus.QP_FAILED))
    assert window_mean(true_error(result.log), 3.0, 4.0) < 0.05  # and it recovers


def test_exceptions_raised_by_the_solver_are_failed_solves(model, reference) -> None:
    error = np.linalg.LinAlgError("singular matrix")
    result, recorder, controller = run_failing(model, reference, range(60, 64), raises=error)
    m = result.metrics
    assert controller.failures_ == 4 and m["fallbacks"] == 4 and m["bound_violations"] == 0
    assert_within_bounds(result.log)
    plan = recorder.plans[59]
    for i in range(1, 5):  # the shifted plan, as for a failed status
        np.testing.assert_array_equal(result.log.inputs[59 + i], plan[i])
    status = result.log.channels(["status"])[:, 0]
    assert np.all(status[60:64] == list(SolveStatus).index(SolveStatus.NONFINITE))
    assert window_mean(true_error(result.log), 3.0, 4.0) < 0.05
    with pytest.raises(ValueError, match="raises"):
        FailingController(object(), [1], raises="boom")


def test_a_controller_that_always_fails_holds_the_rest_tension(model, reference) -> None:
    result, _, controller = run_failing(model, reference, range(1000), duration=1.0)
    assert result.metrics["fallbacks"] == 40
    np.testing.assert_array_equal(
        result.log.inputs, np.tile(np.clip(controller.problem.u_rest, LOWER, UPPER), (40, 1))
    )


def test_deadline_overruns_are_counted(model, reference) -> None:
    result = track(
        ModelPlant(model, DT, LOWER, UPPER), model, reference, TrackingSettings(r_weight=1e-4), duration=2.0
    )
    solve = result.log.channels(["solve_ms"])[:, 0]
    assert result.metrics["deadline_misses"] == int(np.sum(solve > 1e3 * DT))


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"dropouts": [(1.0,)]}, r"`dropouts\[0\]` must be a pair"),
        ({"dropouts": [(-1.0, 0.5)]}, r"start_s >= 0"),
        ({"dropouts": [(1.0, float("nan"))]}, r"duration_s` must be a finite number"),
        ({"latency_jitter_s": -0.1}, r"`latency_jitter_s` must be >= 0"),
        ({"seed": 1.5}, r"`seed` must be an integer"),
        ({"saturation": (3.0, 2.0)}, r"low <= high"),
        ({"saturation": ([1.0, 2.0], 3.0)}, r"4 values per bound"),
    ],
)
def test_faulty_plant_validates(model, options, match) -> None:
    with pytest.raises(ValueError, match=match):
        FaultyPlant(ModelPlant(model, DT, LOWER, UPPER), **options)


def test_failing_controller_validates() -> None:
    with pytest.raises(ValueError, match=r"`fail_steps` must be integers >= 0"):
        FailingController(object(), [-1])
    with pytest.raises(ValueError, match=r"`status` must be a failed SolveStatus"):
        FailingController(object(), [1], status=SolveStatus.SOLVED)


def test_run_closed_loop_validates_max_predict(model, reference) -> None:
    plant = ModelPlant(model, DT, LOWER, UPPER)
    z_ref, x_ref = reference_states(model, reference, DT)
    controller = build_controller(
        model, TrackingSettings(), DT, LOWER, UPPER, x_ref, np.zeros(model.n_state_)
    )
    with pytest.raises(ValueError, match=r"`max_predict_s` must be a finite number >= 0; received -1"):
        run_closed_loop(plant, model, controller, z_ref, x_ref, 1.0, max_predict_s=-1)


@settings(max_examples=40, deadline=None)
@given(
    windows=st.lists(
        st.tuples(st.integers(0, 30), st.integers(0, 10)).map(lambda w: (w[0] * DT, w[1] * DT)), max_size=3
    )
)
def test_dropout_windows_blank_exactly_their_frames(model, windows) -> None:
    plant = FaultyPlant(ModelPlant(model, DT, LOWER, UPPER), dropouts=windows)
    assert np.all(np.isfinite(plant.reset()))
    rows = np.array([plant.step(np.full(4, 1.0)) for _ in range(40)])
    times = (np.arange(40) + 1) * DT
    expected = np.zeros(40, bool)
    for start, duration in windows:
        expected |= (times >= start - 1e-9) & (times < start + duration - 1e-9)
    assert np.array_equal(np.isnan(rows).all(axis=1), expected)
    assert np.all(np.isfinite(rows[~expected]))
    assert plant.dropped_ == int(expected.sum())


# ---------------------------------------------------------------- the default testbed design
@pytest.fixture(scope="module")
def testbed_ssm(tmp_path_factory: pytest.TempPathFactory):
    """An SSM fitted on a quick collect of the default design (input delay 1)."""
    from ssmpc.datasets import read_trajectories
    from ssmpc.models.delay import fit_model
    from ssmpc.testbed.protocols import collect_all

    folder: Path = tmp_path_factory.mktemp("faults")
    collect_all("diamond_70A", folder / "data", seed=0, quick=True, plots=False, progress=False)
    decays = read_trajectories(folder / "data/decays.h5")
    forced = read_trajectories(folder / "data/forced.h5")
    model, _ = fit_model("ssm", decays, forced, {"reference_encoder": "embedding"}, input_delay=1)
    return model


def test_testbed_recovers_within_one_second_after_a_half_second_dropout(testbed_ssm) -> None:
    """0.5 s without frames on diamond_70A (SSM-MPC, encoder estimate predicted over the gap).

    This model tracks the circle at about 0.4 mm mean error (tip cost, r 0.1: the setting the
    tuning picks for SSM), with peaks near 1 mm, so the criterion is on the mean over the second
    after recovery: under 0.5 mm and within 0.1 mm of the same window in the run without the dropout.
    """
    from ssmpc.testbed import TestbedPlant, load_reference

    s = TrackingSettings(horizon=10, r_weight=0.1, cost="tip")
    plant = TestbedPlant("diamond_70A")
    reference = load_reference("circle_4s", plant.design, seed=0)
    base = track(plant, testbed_ssm, reference, s, duration=11.0)
    faulty = FaultyPlant(TestbedPlant("diamond_70A"), dropouts=[(8.0, 0.5)])
    result = track(faulty, testbed_ssm, reference, s, duration=11.0)
    m = result.metrics
    assert faulty.dropped_ == 20 and m["dropped_frames"] >= 20 and m["predicted_frames"] >= 20
    assert m["fallbacks"] == 0 and m["bound_violations"] == 0
    u = result.log.inputs
    assert np.all(np.isfinite(u))
    assert np.all(u >= plant.input_lower - 1e-12) and np.all(u <= plant.input_upper + 1e-12)
    error, before = true_error(result.log), true_error(base.log)
    after = window_mean(error, 9.5, 10.5)
    assert window_mean(before, 4.0, 8.0) < 0.6
    assert after < 0.5, after
    assert after < window_mean(before, 9.5, 10.5) + 0.1


def test_log_rows_stream_to_an_incremental_writer(model, reference, tmp_path: Path) -> None:
    from ssmpc.datasets import IncrementalTrajectoryWriter, read_trajectories

    writers: list[IncrementalTrajectoryWriter] = []

    def log_to(names, inputs):
        writers.append(IncrementalTrajectoryWriter(tmp_path / "log.h5", names, inputs))
        return writers[-1]

    plant = FaultyPlant(ModelPlant(model, DT, LOWER, UPPER), dropouts=[(1.0, 0.25)])
    result = track(plant, model, reference, TrackingSettings(r_weight=1e-4), duration=2.0, log_to=log_to)
    writers[0].close()
    (streamed,) = read_trajectories(tmp_path / "log.h5")
    assert streamed.measurement_names == result.log.measurement_names
    np.testing.assert_array_equal(streamed.time, result.log.time)
    np.testing.assert_array_equal(streamed.measurements, result.log.measurements)
    np.testing.assert_array_equal(streamed.inputs, result.log.inputs)
