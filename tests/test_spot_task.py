"""cost="spot": the MPC steers the predicted spot onto a moving tumour point; tumour sources; bad input."""

from __future__ import annotations

import numpy as np
import pytest

from ssmpc.closed_loop import ModelPlant, TrackingSettings
from ssmpc.closed_loop.loop import run_closed_loop
from ssmpc.closed_loop.settings import build_controller
from ssmpc.control.testing import PolynomialTestModel
from ssmpc.spot import (
    InsufficientHistory,
    PeriodicPredictor,
    SpotController,
    SpotCost,
    SpotMissError,
    TissueSurface,
    spot_on_surface,
)
from ssmpc.spot.geometry import spot_jacobian_state

DT = 0.025
LOWER, UPPER = np.full(4, 0.5), np.full(4, 8.0)
#: the test model's fibre points along -x from x = 100 mm: a tissue at x = 80 mm turned to face it
FACING = np.diag([-1.0, -1.0, 1.0])
SURFACE = TissueSurface(point_mm=(-1.0, 0.0, 0.0), half_extent_mm=(30.0, 30.0))


class MovingTissue:
    """A tumour source: the tissue translates in y and z (2 mm, 0.5 Hz); ``nan_from`` spoils frames."""

    def __init__(self, horizon: int, nan_from: int | None = None) -> None:
        self.horizon_steps, self.nan_from = horizon, nan_from

    def reset(self) -> None:
        pass

    def pose(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        position = np.column_stack(
            [np.full_like(times, 80.0), 0.2 * np.sin(np.pi * times), 0.15 * np.cos(np.pi * times)]
        )
        return position, np.repeat(FACING[None], times.size, axis=0)

    def horizon(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        positions, rotations = self.pose((k + np.arange(self.horizon_steps + 1)) * DT)
        if self.nan_from is not None and k >= self.nan_from:
            positions = np.full_like(positions, np.nan)
        return positions, rotations


@pytest.fixture(scope="module")
def model() -> PolynomialTestModel:
    return PolynomialTestModel().fit()


def _spot_controller(model, settings, source, x_ref):
    cost = SpotCost(
        model, SURFACE, [-1.0, 0.0, 0.0], np.zeros(model.n_state_), np.array([80.0, 0, 0]), FACING
    )
    controller = build_controller(model, settings, DT, LOWER, UPPER, x_ref, Q=cost.weights(1.0))
    return SpotController(controller, cost, source, x_ref, delay_steps=0), cost


def _run(model, source, steps=160):
    settings = TrackingSettings(horizon=10, r_weight=1e-3)
    x_ref = np.zeros((40, model.n_state_))
    z_ref = np.asarray(model.decode(x_ref))
    spot, cost = _spot_controller(model, settings, source, x_ref)
    plant = ModelPlant(model, DT, LOWER, UPPER)
    result = run_closed_loop(plant, model, spot, z_ref, x_ref, steps * DT)
    return result, cost


def test_spot_jacobian_of_a_model_matches_finite_differences(model):
    x = np.array([0.3, -0.2, 0.1])
    uv, J = spot_jacobian_state(model, x, np.array([80.0, 0.0, 0.0]), FACING, SURFACE)
    h = 1e-5
    numeric = np.column_stack(
        [
            (
                spot_jacobian_state(model, x + h * e, np.array([80.0, 0, 0]), FACING, SURFACE)[0]
                - spot_jacobian_state(model, x - h * e, np.array([80.0, 0, 0]), FACING, SURFACE)[0]
            )
            / (2 * h)
            for e in np.eye(3)
        ]
    )
    np.testing.assert_allclose(J, numeric, rtol=1e-5, atol=1e-6)


def test_spot_mpc_keeps_the_predicted_spot_on_the_moving_tumour(model):
    source = MovingTissue(horizon=10)
    result, cost = _run(model, source)
    z = result.log.channels([f"meas:{c}" for c in model.measurement_names_])
    positions, rotations = source.pose(result.log.time)
    errors = [
        np.linalg.norm(
            spot_on_surface(z[k, :3], z[k, 3:], positions[k], rotations[k], SURFACE)[0] - cost.target_uv
        )
        for k in range(len(z))
    ]
    still = [
        np.linalg.norm(
            spot_on_surface(z[0, :3], z[0, 3:], positions[k], rotations[k], SURFACE)[0] - cost.target_uv
        )
        for k in range(len(z))
    ]
    assert np.mean(errors[40:]) < 0.05 * np.mean(still[40:])  # the tissue motion removed from the spot
    assert result.metrics["bound_violations"] == 0 and result.metrics["fallbacks"] == 0


def test_nan_tissue_frames_never_give_a_bad_command(model):
    result, _ = _run(model, MovingTissue(horizon=10, nan_from=60), steps=100)
    u = result.log.inputs
    assert np.all(np.isfinite(u)) and np.all(u >= LOWER - 1e-9) and np.all(u <= UPPER + 1e-9)
    assert result.metrics["bound_violations"] == 0


def test_tumour_point_off_the_tissue_is_refused(model):
    with pytest.raises(SpotMissError, match="tumour_point_tissue_mm"):
        SpotCost(model, SURFACE, [-1.0, 50.0, 0.0], np.zeros(3), np.array([80.0, 0, 0]), FACING)
    with pytest.raises(SpotMissError, match="misses"):  # the tissue turned away: the ray never meets it
        SpotCost(model, SURFACE, [-1.0, 0.0, 0.0], np.zeros(3), np.array([80.0, 0, 0]), np.eye(3))
    with pytest.raises(ValueError, match="tissue_position_mm"):
        SpotCost(model, SURFACE, [-1.0, 0.0, 0.0], np.zeros(3), np.full(3, np.nan), FACING)


def test_a_missed_stage_does_not_pull_the_plan(model):
    cost = SpotCost(model, SURFACE, [-1.0, 0.0, 0.0], np.zeros(3), np.array([80.0, 0, 0]), FACING)
    x = np.zeros((3, 3))
    positions = np.array([[80.0, 0.5, 0.0], [80.0, 100.0, 0.0], [np.nan, np.nan, np.nan]])
    targets = cost.targets(x, positions, np.repeat(FACING[None], 3, axis=0))
    assert np.all(np.isfinite(targets))
    assert not np.allclose(targets[0], 0.0)  # a hit pulls
    np.testing.assert_array_equal(targets[2], x[2])  # a NaN frame does not


def test_predictor_fallback_and_prediction():
    predictor = PeriodicPredictor()
    with pytest.raises(InsufficientHistory, match="no measurement"):
        predictor.predict(np.array([0.0]))
    t = np.arange(0.0, 10.0, DT)
    signal = np.column_stack([np.cos(2 * np.pi * t / 4.0) ** 4, 0.3 * np.sin(2 * np.pi * 1.1 * t)])
    for k in range(80):  # 2 s of history: too short, hold the last frame
        predictor.update(t[k], signal[k])
    np.testing.assert_array_equal(predictor.predict(t[80:83]), np.repeat(signal[79][None], 3, axis=0))
    assert predictor.fallback_
    predictor.update(t[80], np.full(2, np.nan))  # a dropped frame is skipped
    for k in range(81, 320):
        predictor.update(t[k], signal[k])
    ahead = predictor.predict(t[320:340])
    assert not predictor.fallback_
    assert np.max(np.abs(ahead - signal[320:340])) < 0.05
    with pytest.raises(ValueError, match="increase"):
        predictor.update(t[10], signal[10])
    with pytest.raises(ValueError, match="window_s"):
        PeriodicPredictor(window_s=-1.0)


class _BlindSensor:
    """A tissue coil that never delivers a frame (every one dropped)."""

    class sensor:
        latency_s = 0.03

    def measure(self, t: float) -> np.ndarray:
        return np.full(6, np.nan)

    def to_pose(self, channels: np.ndarray):
        return channels[..., :3], np.repeat(FACING[None], len(channels), axis=0)


def test_predicted_mode_without_any_tissue_frame_holds_the_last_plan(model):
    """No tissue frame at all: the predictor raises InsufficientHistory, the loop counts a failed
    solve and holds the previous plan / the rest tension, never an out-of-bounds command."""
    from ssmpc.spot import KnownTumour, PredictedTumour

    known = KnownTumour(MovingTissue(10), DT, 10, 0, 0.0)
    result, _ = _run(model, PredictedTumour(known, _BlindSensor()), steps=40)
    u = result.log.inputs
    assert result.metrics["fallbacks"] == 40
    assert np.all(np.isfinite(u)) and np.all(u >= LOWER - 1e-9) and np.all(u <= UPPER + 1e-9)


def test_a_failed_solve_keeps_the_spot_tasks_clock_and_tumour_history() -> None:
    """The loop forgets only the plan after a failed solve (reset_warm_start); the tumour horizon
    keeps counting from the run's step, and the tumour source is not reset."""
    import types

    from ssmpc.spot.cost import SpotController

    calls: list[int] = []
    resets = {"tumour": 0, "inner": 0}
    horizon = 3

    class Inner:
        problem = types.SimpleNamespace(horizon=horizon)

        def reset(self):
            resets["inner"] += 1

        def step(self, x0, targets):
            return types.SimpleNamespace(x_plan=np.asarray(targets, float))

    class Tumour:
        def reset(self):
            resets["tumour"] += 1

        def horizon(self, k):
            calls.append(k)
            return np.zeros((horizon + 1, 3)), np.repeat(np.eye(3)[None], horizon + 1, axis=0)

    cost = types.SimpleNamespace(targets=lambda x_lin, p, r, d: np.asarray(x_lin, float))
    spot = SpotController(Inner(), cost, Tumour(), np.zeros((10, 2)), delay_steps=0)
    x_ref = np.zeros((horizon + 1, 2))
    for _ in range(3):
        spot.step(np.zeros(2), x_ref)
    spot.reset_warm_start()
    for _ in range(2):
        spot.step(np.zeros(2), x_ref)
    assert calls == [0, 1, 2, 3, 4]
    assert resets == {"tumour": 1, "inner": 2}  # the run's reset at construction, then the plan's only
    spot.reset()
    spot.step(np.zeros(2), x_ref)
    assert calls[-1] == 0 and resets["tumour"] == 2
