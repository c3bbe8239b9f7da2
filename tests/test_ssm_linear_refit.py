"""``linear_refit``: R1 refitted on forced runs whose dynamics differ from the free decays.

A linear oscillator decays freely with damping ratio 0.05 but is damped at 0.15 while it is forced
(e.g. friction that acts only under cable tension). The decays alone give the free damping; the
refit gives the forced one, and ``"cv"`` picks it from held-out forced runs.
"""

from __future__ import annotations

import numpy as np
import pytest

from ssmpc.datasets import Trajectory
from ssmpc.models.ssm import SSMModel

DT = 0.025
OMEGA = 2 * np.pi * 1.0
FREE_DAMPING, FORCED_DAMPING = 0.05, 0.15


def _oscillator(p0: float, inputs: np.ndarray, zeta: float) -> np.ndarray:
    """p'' = -w^2 p - 2 zeta w p' + w^2 u (RK4, inputs held per sample)."""

    def f(s: np.ndarray, u: float) -> np.ndarray:
        return np.array([s[1], -(OMEGA**2) * s[0] - 2 * zeta * OMEGA * s[1] + OMEGA**2 * u])

    s, out = np.array([p0, 0.0]), np.empty(len(inputs))
    for k, u in enumerate(inputs):
        out[k] = s[0]
        for _ in range(2):
            h = DT / 2
            k1 = f(s, u)
            k2 = f(s + 0.5 * h * k1, u)
            k3 = f(s + 0.5 * h * k2, u)
            s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + f(s + h * k3, u))
    return out


def _trajectory(p: np.ndarray, u: np.ndarray | None, rng: np.random.Generator) -> Trajectory:
    return Trajectory(
        time=np.arange(len(p)) * DT,
        measurements=(p + rng.normal(0, 1e-4, len(p)))[:, None],
        inputs=None if u is None else u[:, None],
        measurement_names=("tip_x",),
        input_names=("u",) if u is not None else (),
    )


@pytest.fixture(scope="module")
def data() -> tuple[list[Trajectory], list[Trajectory]]:
    rng = np.random.default_rng(0)
    n = int(6 / DT)
    decays = [_trajectory(_oscillator(p0, np.zeros(n), FREE_DAMPING), None, rng) for p0 in (1, -0.7, 0.4)]
    forced = []
    for _ in range(4):
        t = np.arange(int(20 / DT)) * DT
        u = sum(
            a * np.sin(2 * np.pi * f * t + ph)
            for a, f, ph in rng.uniform([0.1, 0.3, 0], [0.3, 1.5, 6], (4, 3))
        )
        forced.append(_trajectory(_oscillator(0.0, u, FORCED_DAMPING), u, rng))
    return decays, forced


def _model(linear_refit: str) -> SSMModel:
    return SSMModel(
        n_state=2,
        order=1,
        alpha=1e-8,
        decoder_order=1,
        encoder_order=1,
        equilibrium="zero",
        linear_refit=linear_refit,
    )


def _error(model: SSMModel, trajectories: list[Trajectory]) -> float:
    """Mean absolute open-loop error over the trajectories (after the embedding's first samples)."""
    return float(
        np.mean([np.abs(model.predict(t).measurements - t.measurements)[2:].mean() for t in trajectories])
    )


def _damping(model: SSMModel) -> float:
    eigenvalue = model.linear_eigenvalues()[-1]
    return float(-eigenvalue.real / abs(eigenvalue))


def test_the_refit_recovers_the_forced_damping_and_cv_chooses_it(data) -> None:
    decays, forced = data
    plain = _model("none").fit(decays, forced[:2])
    assert _damping(plain) == pytest.approx(FREE_DAMPING, abs=0.005)
    refit = _model("cv").fit(decays, forced[:2])
    info = refit.fit_info_["linear_refit"]
    assert info["chosen"] and info["held_out_costs"]["forced"] < 0.5 * info["held_out_costs"]["none"]
    assert _damping(refit) == pytest.approx(FORCED_DAMPING, abs=0.02)
    held = forced[2:]
    errors = [_error(m, held) for m in (plain, refit)]
    assert errors[1] < 0.5 * errors[0]
    # the decays are then predicted worse: the price of the forced damping
    free = [_error(m, decays) for m in (plain, refit)]
    assert free[1] > 2 * free[0]


def test_cv_keeps_the_decay_fit_without_held_out_runs_and_the_option_is_checked(data) -> None:
    decays, forced = data
    single = _model("cv").fit(decays, forced[:1])
    assert not single.fit_info_["linear_refit"]["chosen"]
    assert _damping(single) == pytest.approx(FREE_DAMPING, abs=0.005)
    assert "linear_refit" not in _model("none").fit(decays, forced[:1]).fit_info_
    assert _model("forced").fit(decays, forced[:1]).fit_info_["linear_refit"]["chosen"]
    with pytest.raises(ValueError, match="`linear_refit` must be one of"):
        _model("always").fit(decays, forced)
    derivative = SSMModel(**{**_model("cv").get_config(), "control_fit": "derivative"})
    with pytest.raises(ValueError, match="`linear_refit`='cv' needs `control_fit`='simulation'"):
        derivative.fit(decays, forced)


def test_the_fitted_config_fixes_the_choice(data) -> None:
    decays, forced = data
    assert _model("cv").fit(decays, forced[:2]).fitted_config()["linear_refit"] == "forced"
    assert _model("cv").fit(decays, forced[:1]).fitted_config()["linear_refit"] == "none"
