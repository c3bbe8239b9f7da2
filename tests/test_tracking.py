"""Closed loop, dead-time compensation, tuning and ``ssmpc track`` on fast stand-in plants."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ssmpc.cli.main import main
from ssmpc.closed_loop import (
    ModelPlant,
    TrackingSettings,
    reference_states,
    settings_grid,
    track,
    tune_controller,
)
from ssmpc.closed_loop.loop import STATUS_CODES
from ssmpc.control.testing import PolynomialTestModel
from ssmpc.datasets import Trajectory
from ssmpc.models import SurrogateModel, discretize, save_model
from ssmpc.models.delay import delay_inputs, fit_model

DT = 0.025
LOWER, UPPER = np.full(4, 0.5), np.full(4, 8.0)


@pytest.fixture(scope="module")
def model() -> PolynomialTestModel:
    return PolynomialTestModel().fit()


def periodic_reference(model, period: float = 2.0, periods: float = 3.0) -> Trajectory:
    """A reachable reference: the model's own response to smooth periodic tensions."""
    n = int(round(periods * period / DT))
    t = np.arange(n) * DT
    phase = 2 * np.pi * t / period
    u = 0.5 + 1.0 * np.column_stack(
        [1 + np.sin(phase), 1 - np.sin(phase), 1 + np.cos(phase), 1 - np.cos(phase)]
    )
    states = model.simulate(np.zeros(model.n_state_), u, DT)
    return Trajectory(
        time=t,
        measurements=model.decode(states),
        inputs=u,
        measurement_names=model.measurement_names_,
        metadata={"name": "test_circle", "period_s": period},
    )


def test_loop_tracks_a_reachable_reference_on_its_own_model(model) -> None:
    plant = ModelPlant(model, DT, LOWER, UPPER)
    result = track(plant, model, periodic_reference(model), TrackingSettings(r_weight=1e-4), duration=6.0)
    m = result.metrics
    assert m["mean_error_mm"] < 0.05, m
    assert m["bound_violations"] == 0
    assert m["deadline_misses"] >= 0 and m["solve_ms_median"] > 0
    log = result.log
    u = log.inputs
    assert np.all(u >= LOWER - 1e-12) and np.all(u <= UPPER + 1e-12)
    for name in ("meas:tip_x", "true:tip_x", "ref:tip_x", "ref_meas:tip_x", "x0", "solve_ms", "status"):
        assert name in log.measurement_names
    assert set(np.unique(log.channels(["status"]))) <= set(STATUS_CODES.values())


def test_dead_time_compensation_is_what_makes_a_delayed_plant_trackable(model) -> None:
    reference = periodic_reference(model)
    settings = TrackingSettings(r_weight=1e-3)
    plant = ModelPlant(model, DT, LOWER, UPPER, input_delay=2)
    model.input_delay_ = 0
    naive = track(plant, model, reference, settings, duration=6.0).metrics["mean_error_mm"]
    model.input_delay_ = 2
    try:
        compensated = track(plant, model, reference, settings, duration=6.0).metrics["mean_error_mm"]
    finally:
        model.input_delay_ = 0
    assert compensated < 0.05
    assert naive > 5 * compensated


def test_reference_is_delayed_by_the_tracker_latency(model) -> None:
    reference = periodic_reference(model)
    z0, _ = reference_states(model, reference, DT, 0.0)
    z1, _ = reference_states(model, reference, DT, 2 * DT)
    np.testing.assert_allclose(z1, np.roll(z0, 2, axis=0), atol=1e-9)
    assert z0.shape[0] == int(round(2.0 / DT))


def test_tracking_settings_validate() -> None:
    with pytest.raises(ValueError, match="`horizon` must be an integer >= 1; received 0"):
        TrackingSettings(horizon=0)
    with pytest.raises(ValueError, match="`r_weight` must be a finite number >= 0; received -1"):
        TrackingSettings(r_weight=-1)
    with pytest.raises(ValueError, match="`r_weight` must be a finite number >= 0; received True"):
        TrackingSettings(r_weight=True)  # a JSON `true` in a tuning grid is not a weight
    with pytest.raises(ValueError, match="`substeps` must be an integer >= 1; received True"):
        TrackingSettings(substeps=True)
    with pytest.raises(ValueError, match=r"unknown tracking setting\(s\) \['horizn'\]"):
        TrackingSettings.from_dict({"horizn": 3})
    assert TrackingSettings.from_dict(TrackingSettings(horizon=7).to_dict()).horizon == 7


def test_tuning_keeps_the_best_setting_by_the_measured_error(model) -> None:
    plant = ModelPlant(model, DT, LOWER, UPPER, input_delay=1, noise_mm=0.05)
    model.input_delay_ = 1
    try:
        result = tune_controller(
            plant, model, periodic_reference(model), {"r_weight": (1e-3, 10.0)}, duration=4.0
        )
    finally:
        model.input_delay_ = 0
    grid_rows = [row for row in result.table if not row.get("extension")]
    assert [row["settings"]["r_weight"] for row in grid_rows] == [1e-3, 10.0]
    assert grid_rows[0]["score"] < grid_rows[1]["score"]  # a heavy input weight lags a 2 s circle
    # the best sits at the grid's low edge, so the tuning looked one step (x 1e-4) further down
    assert [row["settings"]["r_weight"] for row in result.table[2:]] == pytest.approx([1e-7])
    best = min(result.table, key=lambda row: row["score"])
    assert result.best.r_weight == best["settings"]["r_weight"]
    with pytest.raises(ValueError, match=r"unknown tuning parameter\(s\) \['q'\]"):
        settings_grid({"q": (1,)})
    with pytest.raises(ValueError, match="tuning grid `horizon` must list at least one value"):
        settings_grid({"horizon": ()})


def test_delay_inputs_shifts_and_holds_the_first_input() -> None:
    t = Trajectory(time=np.arange(4.0), measurements=np.zeros((4, 1)), inputs=np.arange(4.0)[:, None])
    np.testing.assert_array_equal(delay_inputs(t, 2).inputs[:, 0], [0, 0, 0, 1])
    assert delay_inputs(t, 0) is t
    with pytest.raises(ValueError, match="`steps` must be an integer >= 0"):
        delay_inputs(t, -1)


def test_model_plant_refuses_commands_out_of_bounds(model) -> None:
    plant = ModelPlant(model, DT, LOWER, UPPER)
    with pytest.raises(ValueError, match="outside"):
        plant.step(np.full(4, 9.0))
    discrete = discretize(model, DT)
    x = discrete.step(np.zeros(3), np.full(4, 1.0))
    plant.reset()
    np.testing.assert_allclose(plant.step(np.full(4, 1.0)), model.decode(x))


def test_track_cli_on_the_testbed(testbed_model: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    capsys.readouterr()
    log = tmp_path / "log.h5"
    code = main(
        [
            "track",
            "--model",
            str(testbed_model),
            "--reference",
            "circle_4s",
            "--duration",
            "5",
            "--set",
            "horizon=10",
            "--set",
            "r_weight=1.0",
            "--out",
            str(log),
            "--json",
        ]
    )
    assert code == 0
    figures = json.loads(capsys.readouterr().out)
    for key in (
        "mean_error_mm",
        "measured_mean_error_mm",
        "p95_error_mm",
        "solve_ms_median",
        "solve_ms_p99",
        "deadline_misses",
        "bound_violations",
    ):
        assert key in figures
    assert figures["bound_violations"] == 0
    assert 0 < figures["mean_error_mm"] < 10.0  # tracks, roughly: an unstable loop wanders over 20 mm
    assert log.exists()


def test_track_cli_keeps_the_steps_logged_before_a_failure(
    testbed_model: Path, tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    from ssmpc.datasets import read_trajectories
    from ssmpc.testbed.plant import TestbedPlant

    step = TestbedPlant.step
    calls = {"n": 0}

    def failing_step(self, tensions):
        calls["n"] += 1
        if calls["n"] > 60:
            raise RuntimeError("tracker cable unplugged")
        return step(self, tensions)

    monkeypatch.setattr(TestbedPlant, "step", failing_step)
    log = tmp_path / "log.h5"
    args = ["track", "--model", str(testbed_model), "--reference", "circle_4s", "--duration", "5"]
    code = main([*args, "--set", "r_weight=1.0", "--out", str(log)])
    err = capsys.readouterr().err
    assert code == 2 and "tracker cable unplugged" in err and "log.partial.h5" in err
    assert not log.exists()
    (partial,) = read_trajectories(tmp_path / "log.partial.h5")
    assert partial.n_samples == 60 and np.all(np.isfinite(partial.inputs))
    assert main([*args, "--out", str(tmp_path / "log.txt")]) == 2
    assert "`--out` must be an HDF5 log path ending in .h5 or .hdf5" in capsys.readouterr().err


def test_track_cli_rejects_bad_settings(testbed_model: Path, capsys: pytest.CaptureFixture) -> None:
    code = main(["track", "--model", str(testbed_model), "--reference", "circle_4s", "--set", "horizon=-2"])
    assert code == 2
    assert "`horizon` must be an integer >= 1; received -2" in capsys.readouterr().err
    code = main(["track", "--model", str(testbed_model), "--reference", "nope"])
    assert code == 2
    assert "neither a name" in capsys.readouterr().err


def test_model_files_keep_the_input_delay(model, tmp_path: Path) -> None:
    from ssmpc.models import load_model
    from ssmpc.models.io import MODEL_KINDS

    model.input_delay_ = 3
    try:
        MODEL_KINDS["polynomial-test"] = "ssmpc.control.testing:PolynomialTestModel"
        back = load_model(save_model(tmp_path / "m.npz", model))
    finally:
        model.input_delay_ = 0
        MODEL_KINDS.pop("polynomial-test", None)
    assert back.input_delay_ == 3


def test_grid_keys_joined_by_plus_vary_fields_together() -> None:
    grid = {"horizon": (10, 20), "estimator+disturbance": (("encoder", False), ("ekf", True))}
    settings = settings_grid(grid)
    assert len(settings) == 4
    assert {(s.horizon, s.estimator, s.disturbance) for s in settings} == {
        (10, "encoder", False),
        (10, "ekf", True),
        (20, "encoder", False),
        (20, "ekf", True),
    }
    with pytest.raises(ValueError, match="varies 2 fields together"):
        settings_grid({"estimator+disturbance": ("ekf",)})


@pytest.fixture(scope="module")
def real_ssm() -> SurrogateModel:
    """The real robot's default SSM: behind the full shared input path (lag, |v| features and creep
    states chosen on the run's halves; the dead time fixed at 0, the search's choice on these data)."""
    from ssmpc.datasets import load_real_data

    decays, forced = load_real_data()
    return fit_model("ssm", decays[:8], forced[:1], input_delay=0)[0]


def model_circle(model: SurrogateModel, period: float, amplitude: float) -> Trajectory:
    """A reachable reference: the model's own response to a circle of motor commands."""
    dt = model.dt_
    t = np.arange(int(round(period / dt))) * dt
    phase = 2 * np.pi * t / period
    u = amplitude * np.column_stack([np.sin(phase), np.cos(phase)])
    x = model.simulate(np.zeros(model.n_state_), u, dt)
    return Trajectory(
        time=t,
        measurements=model.decode(x),
        inputs=u,
        measurement_names=model.measurement_names_,
        metadata={"name": f"circle_{period:g}s", "period_s": period},
    )


def test_the_loop_carries_slow_creep_states_beyond_its_input_memory(real_ssm: SurrogateModel) -> None:
    """A creep model (real data: filters of 0.5 and 3 s) on its own plant: after 30 s the loop's
    state estimate holds the plant's creep states, which the remembered 1 s of inputs cannot give."""
    creep_model = real_ssm
    k = creep_model.n_creep_
    assert k > 0 and creep_model.inner_.kind == "ssm"
    states: list[np.ndarray] = []

    class RecordingPlant(ModelPlant):
        def step(self, command: np.ndarray) -> np.ndarray:
            out = super().step(command)
            states.append(self.x.copy())
            return out

    lower, upper = np.full(2, -1100.0), np.full(2, 1100.0)
    dt = creep_model.dt_
    reference = model_circle(creep_model, 8.0, 600.0)
    plant = RecordingPlant(creep_model, dt, lower, upper)
    result = track(plant, creep_model, reference, TrackingSettings(r_weight=1e-3, horizon=10), duration=30.0)
    estimate = result.log.channels([f"x{i}" for i in range(creep_model.n_state_)])
    truth = np.array(states[:-1])  # the plant's state at each measurement after the first
    creep_error = np.abs(estimate[1:, -k:] - truth[:, -k:])
    scale = np.max(np.abs(truth[:, -k:]))
    assert scale > 0.05  # the creep states moved
    assert np.max(creep_error[-200:]) < 1e-3 * max(scale, 1.0)
    remembered = creep_model.memory_states(np.asarray(result.log.inputs)[-40:])[-k:]  # what 1 s would give
    assert np.max(np.abs(remembered - truth[-1, -k:])) > 10 * np.max(creep_error[-1])


def test_the_real_data_default_model_is_trackable_on_itself(real_ssm: SurrogateModel) -> None:
    """The real robot's default SSM drives its own plant onto a reachable 4 s circle: a guard
    against fits that predict well but control badly (with 20/100 s creep filters this loop
    wandered off by 86 mm)."""
    model = real_ssm
    assert model.n_creep_ > 0 and model.input_features_ == "abs"
    reference = model_circle(model, 4.0, 500.0)
    plant = ModelPlant(model, model.dt_, np.full(2, -1100.0), np.full(2, 1100.0))
    settings = TrackingSettings(r_weight=1e-3, horizon=20, cost="tip")
    result = track(plant, model, reference, settings, duration=16.0)
    assert result.metrics["mean_error_mm"] < 0.3  # measured 0.167 mm on a circle of ~10 mm
    assert result.metrics["fallbacks"] == 0 and result.metrics["bound_violations"] == 0


def test_tuning_extends_the_input_weight_past_the_grid_edge(monkeypatch: pytest.MonkeyPatch) -> None:
    """A controller whose best input weight (10) lies above the grid (0.1 .. 1): the tuning steps
    outward by the grid's ratio while the measured error falls, and stops one step past the best."""
    import types

    import ssmpc.closed_loop.tuning as tuning

    def fake_track(plant, model, reference, settings, *args, **kwargs):
        score = (np.log10(settings.r_weight) - 1.0) ** 2 + 0.1
        return types.SimpleNamespace(metrics={"measured_mean_error_mm": score, "mean_error_mm": score})

    monkeypatch.setattr(tuning, "track", fake_track)
    reference = Trajectory(np.arange(3) * 0.025, np.zeros((3, 3)), metadata={"name": "r"})
    grid = {"horizon": (10,), "r_weight": (0.1, 0.3, 1.0)}
    result = tuning.tune_controller(None, None, reference, grid)
    weights = [row["settings"]["r_weight"] for row in result.table]
    assert weights[:3] == [0.1, 0.3, 1.0]
    assert weights[3:] == pytest.approx([10 / 3, 100 / 9, 1000 / 27])  # 37 is worse: stop
    assert all(row.get("extension") for row in result.table[3:])
    assert result.best.r_weight == pytest.approx(100 / 9)
    # an optimum inside the grid adds nothing; max_extensions bounds the walk
    inside = tuning.tune_controller(None, None, reference, {"r_weight": (3.0, 10.0, 30.0)})
    assert len(inside.table) == 3 and inside.best.r_weight == 10.0
    short = tuning.tune_controller(None, None, reference, grid, max_extensions=1)
    assert len(short.table) == 4 and short.best.r_weight == pytest.approx(10 / 3)


def test_spot_tuning_extends_the_input_weight_like_the_tip_tuning(monkeypatch: pytest.MonkeyPatch) -> None:
    """The laser-spot task's tuning uses the same edge extension (one procedure for both tasks): a
    controller whose spot error still falls at the grid's largest input weight is tried further out."""
    import ssmpc.results.spot as spot

    def fake_spot(plant, model, settings, *args, **kwargs):
        score = (np.log10(settings.r_weight) - 1.0) ** 2 + 0.1
        return {"measured_mean_error_mm": score, "mean_error_mm": score, "p95_error_mm": score}

    monkeypatch.setattr(spot, "run_laser_spot", fake_spot)
    grid = {"horizon": (10,), "r_weight": (0.1, 0.3, 1.0), "cost": ("spot",)}
    result = spot.tune_spot_controller(lambda: None, None, grid=grid)
    weights = [row["settings"]["r_weight"] for row in result.table]
    assert weights == pytest.approx([0.1, 0.3, 1.0, 10 / 3, 100 / 9, 1000 / 27])
    assert [bool(row.get("extension")) for row in result.table] == [False] * 3 + [True] * 3
    assert result.best.r_weight == pytest.approx(100 / 9)
    none = spot.tune_spot_controller(lambda: None, None, grid=grid, extend=())
    assert len(none.table) == 3 and none.best.r_weight == 1.0


def test_tuning_reference_takes_the_circle_amplitude_and_rejects_a_bad_one():
    from ssmpc.closed_loop.tuning import TUNING_AMPLITUDE, tuning_reference

    def radius(reference: Trajectory) -> float:
        tip = reference.measurements[:, :3]
        return float(np.linalg.norm(tip[:, 1:] - tip[:, 1:].mean(axis=0), axis=1).mean())

    default = tuning_reference("diamond_70A")
    larger = tuning_reference("diamond_70A", amplitude=0.45)
    assert default.metadata["spec"]["amplitude"] == TUNING_AMPLITUDE
    assert larger.metadata["spec"]["amplitude"] == 0.45 and larger.metadata["period_s"] == 3.0
    assert radius(larger) > 1.3 * radius(default)
    for bad in (0.0, 1.5, True, "0.3"):
        with pytest.raises(ValueError, match=r"`amplitude` must be in \(0, 1\]"):
            tuning_reference("diamond_70A", amplitude=bad)
