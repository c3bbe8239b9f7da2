"""Saving and loading SSM models: exact round trip; damaged or foreign files give clear errors."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from ssmpc.datasets import Trajectory
from ssmpc.models import ModelFormatError, load_model, save_model
from ssmpc.models.ssm import SSMModel


@pytest.fixture(scope="module")
def model(real_data: tuple[list[Trajectory], list[Trajectory]]) -> SSMModel:
    decays, forced = real_data
    # 4 chart coordinates + 2 lag states + 8 creep states (2 time constants x [v, |v|] of 2 inputs)
    return SSMModel(
        n_state=4, order="cv", alpha=1e-6, order_grid=(1, 2), creep_time_constants=(0.5, 3.0)
    ).fit(decays, forced[:1])


def test_round_trip_is_exact(
    model: SSMModel, real_data: tuple[list[Trajectory], list[Trajectory]], tmp_path: Path
) -> None:
    path = save_model(tmp_path / "ssm.npz", model)
    loaded = load_model(path)
    assert isinstance(loaded, SSMModel) and loaded.get_config() == model.get_config()
    assert loaded.summary() == json.loads(json.dumps(model.summary()))
    assert model.n_state_ == 14 and model.input_lag_ > 0 and model.n_creep_ == 8
    np.testing.assert_array_equal(loaded.creep_time_constants_, model.creep_time_constants_)
    assert loaded.input_features_ == model.input_features_ == "abs"
    rng = np.random.default_rng(0)
    x = rng.normal(size=(6, 14)) * np.concatenate([model.state_scale_, np.full(10, 0.5)])
    u = rng.uniform(-500, 500, size=(6, 2))
    np.testing.assert_array_equal(loaded.rhs(x, u), model.rhs(x, u))
    for a, b in zip(loaded.rhs_jacobians(x, u), model.rhs_jacobians(x, u), strict=True):
        np.testing.assert_array_equal(a, b)
    z = real_data[1][1].measurements[:50]
    np.testing.assert_array_equal(loaded.encode(z[:2]), model.encode(z[:2]))
    history = real_data[1][1].inputs[:60]
    np.testing.assert_array_equal(loaded.encode(z[:2], inputs=history), model.encode(z[:2], inputs=history))
    np.testing.assert_array_equal(loaded.encode_sequence(z), model.encode_sequence(z))
    np.testing.assert_array_equal(loaded.decode(x), model.decode(x))
    short = real_data[1][1].slice(0, 200)
    np.testing.assert_array_equal(loaded.predict(short).measurements, model.predict(short).measurements)
    assert loaded.cv_ == json.loads(json.dumps(model.cv_))
    assert load_model(path, kind="ssm").order_ == model.order_


def test_file_has_no_pickle_and_a_documented_manifest(model: SSMModel, tmp_path: Path) -> None:
    path = save_model(tmp_path / "ssm.npz", model)
    with np.load(path, allow_pickle=False) as archive:
        manifest = json.loads(str(archive["manifest"]))
        assert all(archive[name].dtype != object for name in archive.files)
    assert manifest["kind"] == "ssm" and manifest["schema_version"] == 1
    assert set(manifest["arrays"]) == set(SSMModel._ARRAYS)
    assert manifest["values"]["n_chart_"] == 4 and manifest["values"]["n_state_"] == 14
    assert manifest["values"]["creep_time_constants_"] == [0.5, 3.0]


def _rewrite(path: Path, out: Path, edit) -> Path:
    with np.load(path, allow_pickle=False) as archive:
        members = {name: archive[name] for name in archive.files}
    edit(members)
    np.savez(out, **members)
    return out


def test_other_version_is_refused(model: SSMModel, tmp_path: Path) -> None:
    path = save_model(tmp_path / "ssm.npz", model)

    def bump(members: dict) -> None:
        manifest = json.loads(str(members["manifest"]))
        manifest["schema_version"] = 99
        members["manifest"] = np.array(json.dumps(manifest))

    with pytest.raises(ModelFormatError, match="`schema_version` must be 1; received 99"):
        load_model(_rewrite(path, tmp_path / "v99.npz", bump))


def test_damaged_files_are_refused(model: SSMModel, tmp_path: Path) -> None:
    path = save_model(tmp_path / "ssm.npz", model)

    def tamper(members: dict) -> None:
        members["a:dynamics_coefficients_"] = members["a:dynamics_coefficients_"] * 1.001

    with pytest.raises(ModelFormatError, match="`dynamics_coefficients_` does not match its checksum"):
        load_model(_rewrite(path, tmp_path / "tampered.npz", tamper))

    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(ModelFormatError, match="not a readable model file"):
        load_model(truncated)

    def drop(members: dict) -> None:
        del members["a:basis_"]

    with pytest.raises(ModelFormatError, match="array `basis_` listed in the manifest is missing"):
        load_model(_rewrite(path, tmp_path / "dropped.npz", drop))
    with zipfile.ZipFile(tmp_path / "junk.npz", "w") as archive:
        archive.writestr("hello.txt", "not a model")
    with pytest.raises(ModelFormatError):
        load_model(tmp_path / "junk.npz")


def test_inconsistent_arrays_are_refused(model: SSMModel) -> None:
    values, arrays = model.fitted_arrays()
    arrays = dict(arrays, basis_=arrays["basis_"][:, :3])
    with pytest.raises(ValueError, match=r"`basis_` must have shape \(6, 4\); received \(6, 3\)"):
        SSMModel(**model.get_config()).load_fitted(values, arrays)
    values2, arrays2 = model.fitted_arrays()
    del arrays2["encoder_coefficients_"]
    with pytest.raises(KeyError, match="encoder_coefficients_"):
        SSMModel(**model.get_config()).load_fitted(values2, arrays2)


def test_files_without_creep_entries_still_load(real_data: tuple[list[Trajectory], list[Trajectory]]) -> None:
    """Files written before creep states and fitted input features hold neither entry."""
    decays, forced = real_data
    old = SSMModel(
        n_state=4, order=1, alpha=1e-6, input_lag=0.1, creep_time_constants=(), input_features="linear"
    ).fit(decays[:4], forced[:1])
    values, arrays = old.fitted_arrays()
    del values["creep_time_constants_"], values["input_features_"]
    loaded = SSMModel(**old.get_config())
    loaded.load_fitted(values, arrays)
    assert loaded.n_state_ == 6 and loaded.n_creep_ == 0
    x = np.concatenate([old.state_scale_ * 0.3, [0.1, -0.2]])
    np.testing.assert_array_equal(
        loaded.rhs(x, np.array([100.0, -50.0])), old.rhs(x, np.array([100.0, -50.0]))
    )
    values["creep_time_constants_"] = [-1.0]
    with pytest.raises(ValueError, match="creep_time_constants_"):
        SSMModel(**old.get_config()).load_fitted(values, arrays)
    values["creep_time_constants_"] = [5.0]  # creep states the arrays do not hold
    with pytest.raises(ValueError, match="control_coefficients_"):
        SSMModel(**old.get_config()).load_fitted(values, arrays)
