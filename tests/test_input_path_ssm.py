"""The SSM behind the shared input path (its default since the SSM has no lag or creep states of its
own) on a known continuous system: a linear oscillator driven through a first-order lag and a 10 s
creep state. The joint search finds the lag, the creep selection finds the time constant and the
gains, the parsimony rule keeps no creep where there is none, and ``fit_model`` takes this path for
the SSM by default."""

from __future__ import annotations

import numpy as np
import pytest

from ssmpc.datasets import Trajectory
from ssmpc.models.delay import fit_model, select_input_path
from ssmpc.models.input_path import InputPathModel
from ssmpc.models.ssm import SSMModel

DT = 0.025
OMEGA, ZETA = 2 * np.pi * 1.0, 0.05
GAIN, CREEP_GAIN, TAU = 1.0, 0.5, 10.0
#: a linear SSM with fixed hyper-parameters (the data are relative to rest)
LINEAR_SSM = {"n_state": 2, "order": 1, "alpha": 1e-8, "decoder_order": 1, "encoder_order": 1}
LINEAR_SSM |= {"equilibrium": "zero"}


def _oscillator(
    p0: float, inputs: np.ndarray, creep_gain: float = CREEP_GAIN, lag: float = 0.0, substeps: int = 4
) -> np.ndarray:
    """p'' = -w^2 p - 2 z w p' + w^2 (GAIN a + creep_gain c), a' = (u - a) / lag (a = u without a
    lag), c' = (u - c) / TAU; inputs held per sample, the lag and creep at rest on the first."""

    def f(s: np.ndarray, u: float) -> np.ndarray:
        p, v, a, c = s
        drive = a if lag > 0 else u
        return np.array(
            [
                v,
                -(OMEGA**2) * p - 2 * ZETA * OMEGA * v + OMEGA**2 * (GAIN * drive + creep_gain * c),
                (u - a) / lag if lag > 0 else 0.0,
                (u - c) / TAU,
            ]
        )

    s = np.array([p0, 0.0, inputs[0], inputs[0]])
    h = DT / substeps
    out = np.empty(len(inputs))
    for k, u in enumerate(inputs):
        out[k] = s[0]
        for _ in range(substeps):
            k1 = f(s, u)
            k2 = f(s + 0.5 * h * k1, u)
            k3 = f(s + 0.5 * h * k2, u)
            s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + f(s + h * k3, u))
    return out


def _trajectory(p: np.ndarray, inputs: np.ndarray | None, rng: np.random.Generator) -> Trajectory:
    """The oscillator seen by the three tip channels (tip_x = p), with 1e-4 noise."""
    z = p[:, None] * np.array([1.0, 0.6, -0.3])
    return Trajectory(
        time=np.arange(len(p)) * DT,
        measurements=z + rng.normal(0, 1e-4, z.shape),
        inputs=None if inputs is None else inputs[:, None],
        measurement_names=("tip_x", "tip_y", "tip_z"),
        input_names=("u",) if inputs is not None else (),
    )


def _levels(rng: np.random.Generator, seconds: float, hold: tuple[float, float]) -> np.ndarray:
    """Random input levels in [-1, 1] held for ``hold`` seconds each, ``seconds`` long, from 0."""
    levels, durations = rng.uniform(-1, 1, 400), rng.uniform(*hold, 400)
    u = np.concatenate([np.full(max(1, int(d / DT)), v) for v, d in zip(levels, durations, strict=True)])
    u = u[: int(seconds / DT)]
    u[:40] = 0.0
    return u


@pytest.fixture(scope="module")
def decays() -> list[Trajectory]:
    rng = np.random.default_rng(0)
    n = int(8 / DT)
    return [_trajectory(_oscillator(p0, np.zeros(n)), None, rng) for p0 in (1, -0.8, 0.5, -0.3)]


@pytest.fixture(scope="module")
def slow_levels() -> np.ndarray:
    """Levels held 2-25 s: they excite both the fast path and the 10 s creep."""
    return _levels(np.random.default_rng(0), 300.0, (2.0, 25.0))


def test_the_joint_search_finds_a_known_lag_in_front_of_the_ssm(decays: list[Trajectory]) -> None:
    rng = np.random.default_rng(3)
    forced = []
    for _ in range(2):
        u = _levels(rng, 40.0, (0.1, 0.6))  # fast steps: the lag shows
        forced.append(_trajectory(_oscillator(0.0, u, creep_gain=0.0, lag=0.1), u, rng))
    model, report = select_input_path("ssm", LINEAR_SSM, decays, forced, candidates=(0, 1))
    assert (report["input_delay"], report["input_lag"]) == (0, 0.1), report["scores_mm"]
    assert model.inner_.kind == "ssm" and model.n_state_ == 2 + 1 and model.n_memory_ == 0
    assert report["scores_mm"]["d=0,tau=0.1"] < 0.5 * report["scores_mm"]["d=0,tau=0"]


def test_a_known_creep_is_recovered_behind_the_path(
    decays: list[Trajectory], slow_levels: np.ndarray
) -> None:
    """One 300 s forced run (the path is chosen on its halves): the true 10 s time constant is the
    best candidate, and the step response (fast part, creep, total) is the true one."""
    rng = np.random.default_rng(1)
    u = slow_levels
    forced = [_trajectory(_oscillator(0.0, u), u, rng)]
    grid = ((2.0,), (10.0,), (50.0,))
    model, report = select_input_path(
        "ssm", LINEAR_SSM, decays, forced, lags=(0.0,), candidates=(0,), max_delay=0, creep_grid=grid
    )
    assert report["creep_time_constants"] == [10.0], report["creep_scores_mm"]
    scores = report["creep_scores_mm"]
    assert scores["(10)"] < 0.5 * min(scores["(2)"], scores["(50)"])
    assert model.n_state_ == 2 + 1 and model.n_creep_ == 1 and model.n_memory_ == 1
    step = np.concatenate([np.zeros(1), np.full(int(150 / DT), 0.5)])  # from rest at u = 0
    truth = _oscillator(0.0, step)
    x0 = model.encode(np.zeros((model.n_history_, 3)), inputs=np.zeros((1, 1)))
    predicted = model.decode(model.simulate(x0, step[:, None], DT))[:, 0]
    for t in (8.0, 20.0, 149.0):
        k = 1 + int(t / DT)
        assert predicted[k] == pytest.approx(truth[k], abs=0.02 * 0.5 * (GAIN + CREEP_GAIN))
    # the static gains: x = -R1^-1 C_r w at rest, w = [u_s, c] the virtual inputs (a linear decoder)
    inner, scale = model.inner_, float(model.path_.scale[0])
    decode = inner.decoder_coefficients_[:, :2] / inner.state_scale_[None, :]
    fast, slow = (-np.linalg.solve(inner.linear_part_, inner.control_matrix_[:, j]) / scale for j in (0, 1))
    assert float((decode @ fast)[0]) == pytest.approx(GAIN, rel=0.03)
    assert float((decode @ slow)[0]) == pytest.approx(CREEP_GAIN, rel=0.03)


@pytest.mark.parametrize(("creep_gain", "chosen"), [(0.0, []), (CREEP_GAIN, [2.0, 10.0])])
def test_the_parsimony_rule_adds_creep_only_where_there_is_some(
    decays: list[Trajectory], slow_levels: np.ndarray, creep_gain: float, chosen: list[float]
) -> None:
    """The same oscillator with and without creep, two forced runs, candidates none or a bank that
    holds the true 10 s: the bank is kept only when it predicts the other run better by more than
    5 %."""
    rng = np.random.default_rng(2)
    u = slow_levels
    runs = [
        _trajectory(_oscillator(0.0, part, creep_gain=creep_gain), part, rng)
        for part in (u[: len(u) // 2], -u[len(u) // 2 :])
    ]
    _, report = select_input_path(
        "ssm", LINEAR_SSM, decays, runs, lags=(0.0,), candidates=(0,), max_delay=0,
        creep_grid=((), (2.0, 10.0)),
    )  # fmt: skip
    assert report["creep_time_constants"] == chosen, report["creep_scores_mm"]
    none, bank = report["creep_scores_mm"]["()"], report["creep_scores_mm"]["(2, 10)"]
    assert (bank > none / 1.05) if not chosen else (bank < 0.5 * none)


def test_fit_model_puts_the_ssm_behind_the_full_shared_path_by_default(
    decays: list[Trajectory], slow_levels: np.ndarray
) -> None:
    """``fit_model("ssm", ...)``: the full shared path (signed inputs: |u| features; the creep set
    chosen); ``input_path="own"``: the SSM alone, the paper's input handling (the dead time only);
    without forced runs there is no path to choose: the SSM alone."""
    rng = np.random.default_rng(4)
    u = slow_levels[: int(40 / DT)]
    forced = [_trajectory(_oscillator(0.0, part), part, rng) for part in (u, -u)]
    model, report = fit_model("ssm", decays, forced, LINEAR_SSM, input_delay=0)
    assert model.kind == "input_path" and model.inner_.kind == "ssm"
    assert report["input_path"] == "shared" and report["input_features"] == "abs"
    assert set(report["creep_scores_mm"]) == {"()", "(0.5, 3)"}  # the default creep grid was compared
    assert type(model.inner_) is SSMModel and model.inner_.n_state_ == model.inner_.n_chart_ == 2
    own, report = fit_model("ssm", decays, forced, LINEAR_SSM, input_delay=0, input_path="own")
    assert type(own) is SSMModel and own.n_state_ == 2 and own.n_memory_ == 0 and "input_path" not in report
    alone, _ = fit_model("ssm", decays, [], LINEAR_SSM)
    assert type(alone) is SSMModel
    # path options update the default path's; an explicit shared path starts from the lag-only one
    lag_only, report = fit_model(
        "ssm", decays, forced, LINEAR_SSM, 0, path_options={"input_features": "linear"}
    )
    assert report["input_features"] == "linear" and isinstance(lag_only, InputPathModel)
    _, report = fit_model("ssm", decays, forced, LINEAR_SSM, 0, input_path="shared")
    assert (report["input_features"], report["creep_scores_mm"]) == ("linear", {})
    with pytest.raises(
        ValueError, match=r"`path_options` with \|u\| features or creep filters need input_path="
    ):
        fit_model("ssm", decays, forced, LINEAR_SSM, 0, "own", {"creep_time_constants": "cv"})
    with pytest.raises(ValueError, match=r"input_path=None without forced runs: nothing to choose the path"):
        fit_model("ssm", decays, [], LINEAR_SSM, 0, None, {"creep_time_constants": "cv"})
    with pytest.raises(ValueError, match=r"\(input_path=None: the default of 'koopman' is 'own'\)"):
        fit_model("koopman", decays, forced, {}, 0, None, {"input_features": "abs"})
