"""Model-independent machinery: discretisation, prediction metrics, model files."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ssmpc.datasets import Trajectory
from ssmpc.models import ModelFormatError, NotFittedError, discretize, load_model, nmte_percent, save_model
from ssmpc.models.base import SurrogateModel
from ssmpc.models.io import MODEL_KINDS
from ssmpc.models.prediction import prediction_errors


class Duffing(SurrogateModel):
    """x'' + 2 zeta w x' + w^2 x + k3 x^3 = b u; state (x, v); measures tip_x/y/z = (x, 0, 0)."""

    kind = "duffing"
    time_domain = "continuous"

    def __init__(self, omega: float = 2 * np.pi * 3.3, zeta: float = 0.09, k3: float = 50.0, b: float = 1.0):
        self.omega, self.zeta, self.k3, self.b = omega, zeta, k3, b

    def _fit(self, decays, forced=()):
        self.n_state_, self.n_input_, self.n_history_, self.dt_ = 2, 1, 1, 0.025
        self.input_rest_ = np.zeros(1)
        self.measurement_names_, self.input_names_ = ("tip_x", "tip_y", "tip_z"), ("u",)
        return self

    def rhs(self, x, u):
        x, u = np.asarray(x, float), np.asarray(u, float)
        p, v = x[..., 0], x[..., 1]
        a = -2 * self.zeta * self.omega * v - self.omega**2 * p - self.k3 * p**3 + self.b * u[..., 0]
        return np.stack([v, a], axis=-1)

    def rhs_jacobians(self, x, u):
        x = np.asarray(x, float)
        p = x[..., 0]
        A = np.zeros(x.shape[:-1] + (2, 2))
        A[..., 0, 1] = 1.0
        A[..., 1, 0] = -(self.omega**2) - 3 * self.k3 * p**2
        A[..., 1, 1] = -2 * self.zeta * self.omega
        B = np.zeros(x.shape[:-1] + (2, 1))
        B[..., 1, 0] = self.b
        return A, B

    def encode(self, window):
        return np.array([window[-1][0], 0.0])

    def decode(self, x):
        x = np.asarray(x, float)
        return np.stack([x[..., 0], 0 * x[..., 0], 0 * x[..., 0]], axis=-1)

    def get_config(self) -> dict[str, Any]:
        return {"omega": self.omega, "zeta": self.zeta, "k3": self.k3, "b": self.b}

    def fitted_arrays(self):
        return {"dt": self.dt_}, {"scale": np.arange(3.0)}

    def load_fitted(self, values, arrays):
        self.fit([])
        self.dt_ = values["dt"]
        self.scale_ = arrays["scale"]


@pytest.fixture()
def duffing(monkeypatch: pytest.MonkeyPatch) -> Duffing:
    monkeypatch.setitem(MODEL_KINDS, "duffing", f"{__name__}:Duffing")
    return Duffing().fit([])


@pytest.mark.parametrize("method,substeps", [("euler", 1), ("euler", 3), ("rk4", 1), ("rk4", 2)])
def test_discrete_jacobians_match_finite_differences(duffing: Duffing, method: str, substeps: int) -> None:
    step = discretize(duffing, 0.025, method, substeps)
    rng = np.random.default_rng(0)
    x, u = rng.normal(size=(5, 2)), rng.normal(size=(5, 1))
    F, A, B = step.jacobians(x, u)
    np.testing.assert_allclose(F, step.step(x, u), rtol=1e-12)
    eps = 1e-6
    for j in range(2):
        dx = np.zeros(2)
        dx[j] = eps
        fd = (step.step(x + dx, u) - step.step(x - dx, u)) / (2 * eps)
        np.testing.assert_allclose(A[:, :, j], fd, rtol=1e-6, atol=1e-8)
    fd_u = (step.step(x, u + eps) - step.step(x, u - eps)) / (2 * eps)
    np.testing.assert_allclose(B[:, :, 0], fd_u, rtol=1e-6, atol=1e-8)


def test_forward_euler_at_40_hz_destabilises_a_lightly_damped_33_hz_mode(duffing: Duffing) -> None:
    rest = (np.zeros(2), np.zeros(1))
    assert discretize(duffing, 0.025, "euler").linear_stability(*rest) > 1.0
    assert discretize(duffing, 0.025, "rk4").linear_stability(*rest) < 1.0
    assert discretize(duffing, 0.025, "euler", substeps=20).linear_stability(*rest) < 1.0


def test_discretize_validates_its_arguments(duffing: Duffing) -> None:
    with pytest.raises(ValueError, match="`dt` must be a positive number of seconds; received -1"):
        discretize(duffing, -1)
    with pytest.raises(ValueError, match=r"`method` must be one of \('euler', 'rk4'\); received 'rk2'"):
        discretize(duffing, 0.01, "rk2")
    with pytest.raises(ValueError, match="`substeps` must be an integer >= 1; received 0"):
        discretize(duffing, 0.01, "rk4", 0)


def test_prediction_of_its_own_decay_is_exact(duffing: Duffing) -> None:
    dt = 0.025
    states = duffing.simulate(np.array([2.0, 0.0]), np.zeros((80, 1)), dt)
    time = np.arange(80) * dt
    decay = Trajectory(
        time=time,
        measurements=duffing.decode(states),
        measurement_names=duffing.measurement_names_,
        inputs=np.zeros((80, 1)),
        input_names=("u",),
        metadata={"kind": "decay"},
    )
    predicted = duffing.predict(decay)
    np.testing.assert_allclose(predicted.measurements, decay.measurements, atol=1e-12)
    errors = prediction_errors([decay], [predicted])
    assert errors["mean_error_mm"] < 1e-10 and errors["n_samples"] == 80
    with pytest.raises(ValueError, match=r"trajectory channels must match the model's"):
        duffing.predict(decay.select(["tip_x", "tip_y"]))


def test_nmte_is_relative_to_the_largest_excursion() -> None:
    y = np.array([[0.0, 0.0], [3.0, 4.0]])
    assert nmte_percent(y, y + np.array([1.0, 0.0])) == pytest.approx(20.0)
    with pytest.raises(ValueError, match="zero everywhere"):
        nmte_percent(np.zeros((3, 2)), np.ones((3, 2)))


def test_model_file_round_trip_and_tampering(duffing: Duffing, tmp_path: Path) -> None:
    path = save_model(tmp_path / "m.npz", duffing)
    back = load_model(path)
    assert isinstance(back, Duffing) and back.get_config() == duffing.get_config()
    np.testing.assert_array_equal(back.scale_, np.arange(3.0))
    with pytest.raises(ModelFormatError, match="expected a 'ssm' model; received a 'duffing' model"):
        load_model(path, kind="ssm")

    # Edit one array: the checksum catches it.
    with np.load(path, allow_pickle=False) as archive:
        members = {k: archive[k] for k in archive.files}
    members["a:scale"] = members["a:scale"] + 1
    np.savez(tmp_path / "edited.npz", **members)
    with pytest.raises(ModelFormatError, match="array `scale` does not match its checksum"):
        load_model(tmp_path / "edited.npz")

    manifest = json.loads(str(members["manifest"]))
    manifest["schema_version"] = 7
    members["manifest"] = np.array(json.dumps(manifest))
    np.savez(tmp_path / "future.npz", **members)
    with pytest.raises(ModelFormatError, match="`schema_version` must be 1; received 7"):
        load_model(tmp_path / "future.npz")

    (tmp_path / "truncated.npz").write_bytes(path.read_bytes()[:100])
    with pytest.raises(ModelFormatError, match="not a readable model file"):
        load_model(tmp_path / "truncated.npz")
    with zipfile.ZipFile(tmp_path / "empty.npz", "w"):
        pass
    with pytest.raises(ModelFormatError, match="member `manifest` is missing"):
        load_model(tmp_path / "empty.npz")


def test_unfitted_models_say_so() -> None:
    with pytest.raises(NotFittedError, match="Duffing is not fitted"):
        save_model("/tmp/never.npz", Duffing())


class _DelayProbe:
    """A stand-in model for select_input_delay: its prediction error is smallest at a dead time of
    2 samples. Records the configurations it is built with."""

    built: list[dict[str, Any]] = []

    def __init__(self, lag: Any = "cv", order: Any = "cv") -> None:
        self.lag, self.order = lag, order
        type(self).built.append({"lag": lag, "order": order})

    def get_config(self) -> dict[str, Any]:
        return {"lag": self.lag, "order": self.order}

    def fit(self, decays: list, forced: list, input_delay: int = 0) -> _DelayProbe:
        self.input_delay_ = input_delay
        self.lag_ = 0.1 if self.lag == "cv" else self.lag
        self.order_ = 3 if self.order == "cv" else self.order
        return self

    def fitted_config(self) -> dict[str, Any]:
        return {"lag": self.lag_, "order": self.order_}

    def predict(self, trajectory: Trajectory, horizon: float | None = None) -> Trajectory:
        error = 0.1 * abs(getattr(self, "input_delay_", 0) - 2) + 0.01
        return trajectory.replace(measurements=trajectory.measurements + error)


def _probe_runs() -> list[Trajectory]:
    t = np.arange(40) * 0.025
    y = np.column_stack([np.sin(t), np.cos(t), t])
    return [
        Trajectory(
            t, y, inputs=np.ones((40, 1)), measurement_names=("tip_x", "tip_y", "tip_z"), input_names=("u",)
        )
        for _ in range(2)
    ]


def test_input_delay_search_holds_the_searched_hyper_parameters_fixed_and_refits_at_the_best() -> None:
    """Every delay is compared with the configuration searched once on all data; the final model is
    searched again (the class's own "cv" values) at the chosen delay."""
    from ssmpc.models.delay import select_input_delay

    _DelayProbe.built.clear()
    model, report = select_input_delay(_DelayProbe, [], _probe_runs(), candidates=(0, 1, 2, 3))
    assert report["input_delay"] == 2 and model.input_delay_ == 2
    assert sorted(report["scores_mm"]) == [0, 1, 2, 3]
    first, *compared, final = _DelayProbe.built
    assert first == final == {"lag": "cv", "order": "cv"}
    assert len(compared) == 8 and all(c == {"lag": 0.1, "order": 3} for c in compared)


def test_input_delay_search_widens_past_the_edge_of_its_candidates() -> None:
    """A dead time of 6 samples, longer than the first candidates (0..3): the search looks one
    sample further while the best sits at the edge, stops one past the optimum, and never goes
    beyond ``max_delay``."""
    from ssmpc.models.delay import select_input_delay

    class LongDelay(_DelayProbe):
        target = 6

        def predict(self, trajectory: Trajectory, horizon: float | None = None) -> Trajectory:
            error = 0.1 * abs(getattr(self, "input_delay_", 0) - self.target) + 0.01
            return trajectory.replace(measurements=trajectory.measurements + error)

    model, report = select_input_delay(LongDelay, [], _probe_runs(), candidates=(0, 1, 2, 3))
    assert report["input_delay"] == 6 == model.input_delay_
    assert sorted(report["scores_mm"]) == list(range(8))  # 7 was worse, so the search stopped
    _, capped = select_input_delay(LongDelay, [], _probe_runs(), candidates=(0, 1, 2, 3), max_delay=4)
    assert capped["input_delay"] == 4 and max(capped["scores_mm"]) == 4
    with pytest.raises(ValueError, match="`candidates` must be integers >= 0"):
        select_input_delay(LongDelay, [], _probe_runs(), candidates=(-1, 2))
