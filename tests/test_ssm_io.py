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

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="module")
def model(real_data: tuple[list[Trajectory], list[Trajectory]]) -> SSMModel:
    decays, forced = real_data
    return SSMModel(n_state=4, order="cv", alpha=1e-6, order_grid=(1, 2)).fit(decays, forced[:1])


def test_round_trip_is_exact(
    model: SSMModel, real_data: tuple[list[Trajectory], list[Trajectory]], tmp_path: Path
) -> None:
    path = save_model(tmp_path / "ssm.npz", model)
    loaded = load_model(path)
    assert isinstance(loaded, SSMModel) and loaded.get_config() == model.get_config()
    assert loaded.summary() == json.loads(json.dumps(model.summary()))
    assert model.n_state_ == loaded.n_state_ == 4
    rng = np.random.default_rng(0)
    x = rng.normal(size=(6, 4)) * model.state_scale_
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
    assert manifest["values"]["n_chart_"] == 4 and manifest["values"]["n_state_"] == 4
    assert not {"input_lag_", "creep_time_constants_", "input_features_"} & set(manifest["values"])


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


# ------------------------------------------------------------- files of the previous version
# Written by the version before the SSM's own input lag, creep states and |u| features moved to the
# shared input path (branch path-creep, e1cd300), on the first 3 real decays and the first 400
# samples of both forced runs:
# * ssm_v1_plain.npz: SSMModel(n_state=4, order=1, alpha=1e-6, input_lag=0.0,
#   control_fit="derivative"), dead time 1 (its configuration still says input_features="auto",
#   creep_time_constants="cv": with the derivative fit they chose nothing);
# * ssm_v1_lag_creep.npz: SSMModel(n_state=4, order=1, alpha=1e-6, input_lag=0.1,
#   input_features="abs", creep_time_constants=(0.5, 3.0)): 14 states;
# * input_path_v1_ssm.npz: InputPathModel("ssm", {n_state 4, order 1, alpha 1e-6, input_lag 0,
#   creep_time_constants (), input_features "linear"}, 0.05, "abs", (0.5, 3.0)), dead time 1.


def _small_data(real_data: tuple[list[Trajectory], list[Trajectory]]) -> tuple[list, list]:
    decays, forced = real_data
    return decays[:3], [run.slice(0, 400) for run in forced[:2]]


def test_a_plain_ssm_file_of_the_previous_version_loads_and_predicts_as_today(
    real_data: tuple[list[Trajectory], list[Trajectory]],
) -> None:
    from ssmpc.models.io import read_manifest

    path = DATA / "ssm_v1_plain.npz"
    manifest = read_manifest(path)
    assert manifest["config"]["input_lag"] == 0.0 and manifest["config"]["creep_time_constants"] == "cv"
    assert manifest["values"]["input_lag_"] == 0.0 and manifest["values"]["input_features_"] == "linear"
    old = load_model(path, kind="ssm")
    assert "input_lag" not in old.get_config() and old.n_state_ == 4 and old.input_delay_ == 1
    decays, forced = _small_data(real_data)
    today = SSMModel(n_state=4, order=1, alpha=1e-6, control_fit="derivative").fit(
        decays, forced, input_delay=1
    )
    run = forced[1].slice(0, 150)
    # to 1e-9 mm, not bit for bit: a fit on another CPU or BLAS differs in the last bits (1e-14 mm
    # between the machine that wrote the file and this one); a misread file is off by far more
    np.testing.assert_allclose(
        old.predict(run, horizon=1.0).measurements,
        today.predict(run, horizon=1.0).measurements,
        rtol=0,
        atol=1e-9,
    )


def test_an_ssm_file_with_its_own_lag_creep_or_abs_features_is_refused_by_name(tmp_path: Path) -> None:
    path = DATA / "ssm_v1_lag_creep.npz"
    with pytest.raises(ModelFormatError) as raised:
        load_model(path)
    message = str(raised.value)
    assert "whose SSM had its own `input_lag`; this version expects none" in message
    assert "the file has input_lag=0.1" in message and "Refit with `ssmpc fit ssm`" in message

    def edit(values: dict) -> Path:
        with np.load(DATA / "ssm_v1_plain.npz", allow_pickle=False) as archive:
            members = {name: archive[name] for name in archive.files}
        manifest = json.loads(str(members["manifest"]))
        manifest["values"] |= values
        members["manifest"] = np.array(json.dumps(manifest))
        out = tmp_path / f"edited{len(list(tmp_path.iterdir()))}.npz"
        np.savez(out, **members)
        return out

    refused = {
        "value `creep_time_constants_` must be \\[\\] .*; the file has \\[0.5, 3.0\\]": {
            "creep_time_constants_": [0.5, 3.0]
        },
        "value `input_features_` must be 'linear' .*; the file has 'abs': refit": {"input_features_": "abs"},
        "value `input_lag_` must be 0 .*; the file has 'cv'": {"input_lag_": "cv"},
    }
    for pattern, values in refused.items():
        with pytest.raises(ModelFormatError, match=pattern):
            load_model(edit(values))
    loaded = load_model(edit({"input_lag_": 0, "creep_time_constants_": [], "input_features_": "linear"}))
    assert loaded.n_state_ == 4


def test_a_shared_path_file_around_the_previous_versions_ssm_loads_and_predicts_as_today(
    real_data: tuple[list[Trajectory], list[Trajectory]],
) -> None:
    """Its inner configuration holds the SSM's former own options (off behind the path)."""
    from ssmpc.models.input_path import InputPathModel
    from ssmpc.models.io import read_manifest

    path = DATA / "input_path_v1_ssm.npz"
    assert read_manifest(path)["config"]["inner_config"]["input_lag"] == 0.0
    old = load_model(path)
    assert old.inner_.kind == "ssm" and "input_lag" not in old.inner_.get_config()
    assert (old.n_state_, old.n_creep_, old.input_features_) == (4 + 2 + 8, 8, "abs")
    decays, forced = _small_data(real_data)
    inner = {"n_state": 4, "order": 1, "alpha": 1e-6}
    today = InputPathModel("ssm", inner, 0.05, "abs", (0.5, 3.0)).fit(decays, forced, input_delay=1)
    run = forced[1].slice(0, 150)
    # to 1e-9 mm, not bit for bit: a fit on another CPU or BLAS differs in the last bits (1e-14 mm
    # between the machine that wrote the file and this one); a misread file is off by far more
    np.testing.assert_allclose(
        old.predict(run, horizon=1.0).measurements,
        today.predict(run, horizon=1.0).measurements,
        rtol=0,
        atol=1e-9,
    )


def test_a_shared_path_file_whose_inner_ssm_has_its_own_creep_is_refused_by_name(tmp_path: Path) -> None:
    """The previous version's lag-only shared path kept the SSM's own creep states and features
    (``ssmpc fit ssm --input-path shared``): such a file names the inner field."""
    with np.load(DATA / "input_path_v1_ssm.npz", allow_pickle=False) as archive:
        members = {name: archive[name] for name in archive.files}
    manifest = json.loads(str(members["manifest"]))
    manifest["values"]["inner"]["creep_time_constants_"] = [0.5, 3.0]
    members["manifest"] = np.array(json.dumps(manifest))
    np.savez(tmp_path / "inner_creep.npz", **members)
    with pytest.raises(
        ModelFormatError,
        match=r"cannot rebuild the input_path model \(value `creep_time_constants_` must be \[\] .*refit",
    ):
        load_model(tmp_path / "inner_creep.npz")
