"""Constant-curvature model (ssmpc.models.constant_curvature)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import scipy.integrate
import scipy.signal
from hypothesis import given, settings
from hypothesis import strategies as st

from ssmpc.datasets import TIP2_CHANNELS, TIP_CHANNELS, Trajectory
from ssmpc.models import NotFittedError, discretize, load_model, prediction_errors, save_model
from ssmpc.models.constant_curvature import (
    ConstantCurvatureModel,
    arc_points,
    bend_from_cable_lengths,
    cable_lengths,
    infer_input_map,
)

TENSIONS = ("tension_y_pos", "tension_y_neg", "tension_z_pos", "tension_z_neg")
L, CAP = 94.0, 5.0
OMEGA = 2 * np.pi * np.array([3.0, 3.6])
ZETA = np.array([0.08, 0.12])
STATIC = np.array([0.02, 0.015])  # rad per N of tension difference
SAG = np.array([0.0, -0.03])  # rad


def _simulate(bend0: np.ndarray, drive: np.ndarray, dt: float) -> np.ndarray:
    """Exact ZOH simulation of both planes with scipy's cont2discrete (independent of the model)."""
    out = np.empty((drive.shape[0], 2))
    for j in range(2):
        A = np.array([[0.0, 1.0], [-(OMEGA[j] ** 2), -2 * ZETA[j] * OMEGA[j]]])
        B = np.array([[0.0, 0.0], [STATIC[j] * OMEGA[j] ** 2, SAG[j] * OMEGA[j] ** 2]])
        Ad, Bd, *_ = scipy.signal.cont2discrete((A, B, np.eye(2), np.zeros((2, 2))), dt, method="zoh")
        x = np.array([bend0[j], 0.0])
        for k in range(drive.shape[0]):
            out[k, j] = x[0]
            x = Ad @ x + Bd @ np.array([drive[k, j], 1.0])
    return out


def synthetic_runs(seed: int = 0, dt: float = 0.01) -> tuple[list[Trajectory], list[Trajectory]]:
    """Decays and forced runs of a known CC system: 6 tip channels, absolute, 4 tensions."""
    rng = np.random.default_rng(seed)
    names = TIP_CHANNELS + TIP2_CHANNELS

    def make(bend0: np.ndarray, drive: np.ndarray, kind: str) -> Trajectory:
        bend = _simulate(bend0, drive, dt)
        tensions = 2.0 + np.column_stack(
            [
                np.maximum(drive[:, 0], 0),
                np.maximum(-drive[:, 0], 0),
                np.maximum(drive[:, 1], 0),
                np.maximum(-drive[:, 1], 0),
            ]
        )
        return Trajectory(
            time=dt * np.arange(drive.shape[0]),
            measurements=arc_points(bend, L, CAP),
            inputs=tensions,
            measurement_names=names,
            input_names=TENSIONS,
            metadata={"kind": kind},
        )

    decays = [make(rng.uniform(-0.3, 0.3, 2), np.zeros((150, 2)), "decay") for _ in range(4)]
    t = dt * np.arange(1500)
    drive = np.column_stack(
        [
            sum(a * np.sin(2 * np.pi * f * t + p) for a, f, p in rng.uniform(0, 1, (4, 3)) * [4, 3, 6])
            for _ in range(2)
        ]
    )
    forced = [make(SAG.copy(), drive, "forced"), make(SAG.copy(), -0.7 * drive[::-1], "forced")]
    return decays, forced


@pytest.fixture(scope="module")
def synthetic() -> tuple[list[Trajectory], list[Trajectory]]:
    return synthetic_runs()


@pytest.fixture(scope="module")
def fitted(synthetic: tuple[list[Trajectory], list[Trajectory]]) -> ConstantCurvatureModel:
    decays, forced = synthetic
    return ConstantCurvatureModel(bending_length=L, cap_length=CAP).fit(decays, forced[:1])


# ------------------------------------------------------------------------------ kinematics
def _frenet_points(bend: np.ndarray, length: float, cap: float, spacing: float = 1.0) -> np.ndarray:
    theta = float(np.hypot(*bend))
    normal = np.array([0.0, *bend / theta]) if theta > 0 else np.array([0.0, 1.0, 0.0])
    kappa = theta / length

    def frenet(_s: float, y: np.ndarray) -> np.ndarray:
        t, n = y[3:6], y[6:9]
        return np.concatenate([t, kappa * n, -kappa * t])

    y0 = np.concatenate([np.zeros(3), [1.0, 0.0, 0.0], normal])
    sol = scipy.integrate.solve_ivp(frenet, (0.0, length), y0, method="DOP853", rtol=1e-13, atol=1e-13)
    p, t = sol.y[:3, -1], sol.y[3:6, -1]
    tip = p + cap * t
    return np.concatenate([tip, tip - spacing * t])


@pytest.mark.parametrize(
    "bend", [(0.0, 0.0), (1e-5, -2e-5), (0.3, 0.0), (0.0, -0.5), (0.4, 0.7), (-1.2, 0.9), (2.5, 1.0)]
)
@pytest.mark.parametrize("cap", [0.0, 5.0])
def test_arc_matches_frenet_integration(bend: tuple[float, float], cap: float) -> None:
    expected = _frenet_points(np.array(bend), L, cap)
    np.testing.assert_allclose(arc_points(np.array(bend), L, cap), expected, atol=1e-6)


def test_arc_points_are_batched_and_straight_at_rest() -> None:
    bends = np.random.default_rng(0).uniform(-1, 1, (4, 3, 2))
    points = arc_points(bends, L, CAP)
    assert points.shape == (4, 3, 6)
    np.testing.assert_allclose(points[1, 2], arc_points(bends[1, 2], L, CAP))
    np.testing.assert_allclose(arc_points(np.zeros(2), L, CAP), [L + CAP, 0, 0, L + CAP - 1, 0, 0])
    # the two feature points stay 1 mm apart
    np.testing.assert_allclose(np.linalg.norm(points[..., :3] - points[..., 3:], axis=-1), 1.0, atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(by=st.floats(-1.5, 1.5), bz=st.floats(-1.5, 1.5), length=st.floats(20, 200), radius=st.floats(1, 10))
def test_cable_length_map_inverts(by: float, bz: float, length: float, radius: float) -> None:
    lengths = cable_lengths(np.array([by, bz]), length, radius)
    # the +y cable shortens when bending towards +y; opposed cables change by opposite amounts
    assert lengths[0] - length == pytest.approx(-radius * by, abs=1e-9)
    assert lengths[0] + lengths[1] == pytest.approx(2 * length, abs=1e-9)
    bend, recovered_length = bend_from_cable_lengths(lengths, radius)
    np.testing.assert_allclose(bend, [by, bz], atol=1e-12)
    assert recovered_length == pytest.approx(length, abs=1e-9)


def test_inverse_kinematics_inverts_forward_kinematics(fitted: ConstantCurvatureModel) -> None:
    bends = np.random.default_rng(1).uniform(-0.8, 0.8, (50, 2))
    np.testing.assert_allclose(fitted.inverse_kinematics(fitted.forward_kinematics(bends)), bends, atol=1e-9)
    x = np.concatenate([bends[7], [0.3, -0.2]])
    window = fitted.decode(np.stack([x[:2] - 0.01 * x[2:], x[:2]]) @ np.eye(2, 4))
    np.testing.assert_allclose(fitted.encode(window), x, atol=1e-6)


def test_input_map_inference() -> None:
    assert infer_input_map(TENSIONS) == {
        "tension_y_pos": [1.0, 0.0],
        "tension_y_neg": [-1.0, 0.0],
        "tension_z_pos": [0.0, 1.0],
        "tension_z_neg": [0.0, -1.0],
    }
    assert infer_input_map(("y_motor_cmd", "z_motor_cmd")) == {
        "y_motor_cmd": [1.0, 0.0],
        "z_motor_cmd": [0.0, 1.0],
    }
    with pytest.raises(ValueError, match="cannot infer the bending plane of input 'u0'"):
        infer_input_map(("u0",))


# ------------------------------------------------------------------------------ dynamics
def test_fit_recovers_the_per_plane_dynamics(fitted: ConstantCurvatureModel) -> None:
    s = fitted.summary()
    np.testing.assert_allclose(s["natural_frequency_hz"], OMEGA / (2 * np.pi), rtol=2e-3)
    np.testing.assert_allclose(s["damping_ratio"], ZETA, rtol=2e-2)
    np.testing.assert_allclose(s["static_gain_rad_per_input"], STATIC, rtol=2e-3)
    np.testing.assert_allclose(s["rest_bend_rad"], SAG, atol=2e-4)
    # EI = L r omega^2 / gain = L r / static gain
    np.testing.assert_allclose(s["bending_stiffness_Nmm2"], L * 5.6 / STATIC, rtol=2e-3)
    np.testing.assert_allclose(
        fitted.equilibrium_bend(np.array([3.0, 2.0, 2.0, 2.5])), STATIC * [1.0, -0.5] + SAG, atol=2e-4
    )


def test_predicts_a_held_out_synthetic_run(synthetic, fitted: ConstantCurvatureModel) -> None:
    _, forced = synthetic
    errors = prediction_errors([forced[1]], [fitted.predict(forced[1])], skip=1)
    assert errors["mean_error_mm"] < 0.05  # the model class contains the truth


def test_staged_identification_takes_the_autonomous_part_from_decays(synthetic) -> None:
    decays, forced = synthetic
    model = ConstantCurvatureModel(bending_length=L, cap_length=CAP, identification="staged").fit(
        decays, forced[:1]
    )
    np.testing.assert_allclose(model.summary()["natural_frequency_hz"], OMEGA / (2 * np.pi), rtol=2e-3)
    with pytest.raises(ValueError, match="needs both decays and forced runs"):
        ConstantCurvatureModel(identification="staged").fit(decays)


def test_rhs_jacobians_and_casadi(fitted: ConstantCurvatureModel) -> None:
    casadi = pytest.importorskip("casadi")
    rng = np.random.default_rng(2)
    x, u = rng.normal(size=(6, 4)) * 0.1, rng.uniform(1, 4, (6, 4))
    A, B = fitted.rhs_jacobians(x, u)
    eps = 1e-6
    numeric = np.stack(
        [(fitted.rhs(x + eps * e, u) - fitted.rhs(x - eps * e, u)) / (2 * eps) for e in np.eye(4)], -1
    )
    np.testing.assert_allclose(A, numeric, atol=1e-6)
    numeric_u = np.stack(
        [(fitted.rhs(x, u + eps * e) - fitted.rhs(x, u - eps * e)) / (2 * eps) for e in np.eye(4)], -1
    )
    np.testing.assert_allclose(B, numeric_u, atol=1e-6)
    xs, us = casadi.MX.sym("x", 4), casadi.MX.sym("u", 4)
    f = casadi.Function("f", [xs, us], [fitted.rhs_symbolic(xs, us)])
    np.testing.assert_allclose(np.asarray(f(x[0], u[0])).ravel(), fitted.rhs(x[0], u[0]), atol=1e-12)
    step = discretize(fitted, 0.01, "rk4")
    assert step.linear_stability(x[0], u[0]) < 1.0


def test_save_load_round_trip(tmp_path: Path, synthetic, fitted: ConstantCurvatureModel) -> None:
    _, forced = synthetic
    loaded = load_model(save_model(tmp_path / "cc.npz", fitted), kind="cc")
    assert loaded.get_config() == fitted.get_config() and loaded.summary() == fitted.summary()
    np.testing.assert_array_equal(
        loaded.predict(forced[1]).measurements, fitted.predict(forced[1]).measurements
    )


def test_explicit_input_map_and_frames(synthetic) -> None:
    decays, forced = synthetic
    mapping = {
        "tension_y_pos": [2.0, 0.0],
        "tension_y_neg": [-2.0, 0.0],
        "tension_z_pos": [0, 1],
        "tension_z_neg": [0, -1],
    }
    model = ConstantCurvatureModel(bending_length=L, cap_length=CAP, input_map=mapping).fit(
        decays, forced[:1]
    )
    assert model.summary()["static_gain_rad_per_input"][0] == pytest.approx(STATIC[0] / 2, rel=2e-3)
    rest = arc_points(np.zeros(2), L, CAP)
    relative = [
        t.replace(measurements=t.measurements - rest, metadata=dict(t.metadata, relative_to_equilibrium=True))
        for t in forced
    ]
    model = ConstantCurvatureModel(bending_length=L, cap_length=CAP).fit([], relative[:1])
    assert model.frame_ == "relative"
    assert prediction_errors([relative[1]], [model.predict(relative[1])], skip=1)["mean_error_mm"] < 0.05


def test_clear_errors(synthetic, fitted: ConstantCurvatureModel) -> None:
    decays, forced = synthetic
    with pytest.raises(ValueError, match="`bending_length` must be a positive number"):
        ConstantCurvatureModel(bending_length=-1).fit(decays, forced)
    with pytest.raises(ValueError, match="`frame` must be one of"):
        ConstantCurvatureModel(frame="world").fit(decays, forced)
    with pytest.raises(ValueError, match="`input_map` must name exactly the inputs"):
        ConstantCurvatureModel(input_map={"tension_y_pos": [1, 0]}).fit(decays, forced)
    with pytest.raises(ValueError, match=r"`input_map\['a'\]` must be two finite weights"):
        ConstantCurvatureModel(input_map={"a": [1, 0, 0]}).fit(decays, forced)
    renamed = [t.replace(measurement_names=("a", "b", "c", "d", "e", "f")) for t in forced]
    with pytest.raises(ValueError, match="measurement channels must be the tip points"):
        ConstantCurvatureModel().fit([], renamed)
    with pytest.raises(NotFittedError):
        ConstantCurvatureModel().decode(np.zeros(4))
    with pytest.raises(ValueError, match=r"`window` must have shape \(2, 6\)"):
        fitted.encode(np.zeros((3, 6)))
    with pytest.raises(ValueError, match="finite"):
        fitted.encode(np.full((2, 6), np.nan))
    with pytest.raises(ValueError, match="last axis of length 4"):
        fitted.rhs(np.zeros(4), np.zeros(2))


@settings(max_examples=20, deadline=None)
@given(value=st.one_of(st.floats(max_value=0.0), st.just(float("inf")), st.just(float("nan"))))
def test_invalid_lengths_name_the_field(value: float) -> None:
    for name in ("bending_length", "cable_radius", "feature_spacing"):
        with pytest.raises(ValueError, match=f"`{name}`"):  # validated before the data are looked at
            ConstantCurvatureModel(**{name: value}).fit([], [])


# ------------------------------------------------------------------------------ real_data data
@pytest.mark.parametrize("train, test", [(0, 1), (1, 0)])
def test_real_data_held_out_run(real_data, train: int, test: int) -> None:
    decays, forced = real_data
    model = ConstantCurvatureModel().fit(decays, [forced[train]])
    assert model.frame_ == "relative" and model.input_names_ == ("y_motor_cmd", "z_motor_cmd")
    errors = prediction_errors([forced[test]], [model.predict(forced[test])], skip=1)
    # measured: 1.14 mm / 8.0 % (train 0) and 0.97 mm / 8.7 % (train 1)
    assert errors["mean_error_mm"] < 1.35
    assert errors["nmte_percent"] < 10.0
    assert all(1.0 < f < 6.0 for f in model.summary()["natural_frequency_hz"])
    assert math.isfinite(model.summary()["fit_rmse_rad"][0])


def test_dropped_frames_do_not_bias_the_fit(synthetic) -> None:
    decays, forced = synthetic
    rng = np.random.default_rng(4)
    holed = []
    for t in decays + forced[:1]:
        z = np.array(t.measurements)
        z[rng.choice(np.arange(1, t.n_samples), size=t.n_samples // 50, replace=False)] = np.nan
        holed.append(t.replace(measurements=z))
    model = ConstantCurvatureModel(bending_length=L, cap_length=CAP).fit(holed[:-1], holed[-1:])
    np.testing.assert_allclose(model.summary()["natural_frequency_hz"], OMEGA / (2 * np.pi), rtol=2e-3)
    np.testing.assert_allclose(model.summary()["damping_ratio"], ZETA, rtol=2e-2)
