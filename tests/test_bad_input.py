"""Bad input everywhere: readers, design files, model files and every model's fit.

Each public entry point either accepts the input or raises ValueError/TypeError (or a subclass:
DatasetFormatError, ModelFormatError, DesignError) naming the field, the expected and the
received value -- never another exception, never a silently altered result.
"""

from __future__ import annotations

import json
import re
import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ssmpc.datasets import (
    DatasetFormatError,
    Trajectory,
    read_csv,
    read_dataset_metadata,
    read_hdf5,
    read_real_npz,
    read_trajectories,
    resample_held,
    resample_uniform,
    write_hdf5,
)
from ssmpc.models import load_model, save_model
from ssmpc.models.constant_curvature import ConstantCurvatureModel
from ssmpc.models.io import ModelFormatError
from ssmpc.models.koopman import KoopmanModel
from ssmpc.models.ssm import SSMModel
from ssmpc.testbed.design import Design, DesignError, gent_youngs_modulus_mpa, load_design, resolve_design

TIP = ("tip_x", "tip_y", "tip_z")
TENSIONS = ("tension_y", "tension_z")
FAST = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
#: every user error names the field (in backticks, or the numbered run/record it is about) ...
FIELD = re.compile(r"`[^`]+`|\b(?:trajectory|forced run|decay|record) \d+\b")
#: ... says what was expected ...
EXPECTED = re.compile(r"\b(?:must|expected|needs?)\b")
#: ... and what was received
RECEIVED = re.compile(r"\b(?:received|has|have)\b")


def _named(error: BaseException, *contains: str) -> None:
    """``error`` names the field, the expectation and what was received, and quotes ``contains``."""
    text = str(error)
    parts = (("the field", FIELD), ("what was expected", EXPECTED), ("what was received", RECEIVED))
    for part, pattern in parts:
        assert pattern.search(text), f"error does not say {part}: {error!r}"
    for piece in contains:
        assert piece in text, f"error does not quote {piece!r}: {error!r}"


def make_trajectory(n: int = 120, dt: float = 0.025, inputs: bool = True, seed: int = 0) -> Trajectory:
    """A damped oscillation of the tip around (100, 0, 0) mm, with tensions on forced runs."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    y = np.column_stack([100 + 0.1 * np.exp(-t), np.exp(-t) * np.cos(6 * t), np.exp(-t) * np.sin(6 * t)])
    return Trajectory(
        t,
        y,
        rng.uniform(0.3, 1.0, (n, 2)) if inputs else None,
        TIP,
        TENSIONS if inputs else (),
        metadata={"kind": "forced" if inputs else "decay"},
    )


# ------------------------------------------------------------------------------ Trajectory
@FAST
@given(
    kind=st.sampled_from(["nan_time", "inf_meas", "nan_input", "complex", "string", "decreasing", "names"]),
    index=st.integers(0, 9),
)
def test_trajectory_rejects_each_kind_of_bad_value_by_field(kind: str, index: int) -> None:
    t, y, u = np.arange(10) * 0.1, np.zeros((10, 3)), np.ones((10, 2))
    names: tuple = TIP
    field = {"nan_time": "time", "inf_meas": "measurements", "nan_input": "inputs", "decreasing": "time"}
    if kind == "nan_time":
        t[index] = np.nan
    elif kind == "inf_meas":
        y[index, index % 3] = -np.inf
    elif kind == "nan_input":
        u[index, 0] = np.nan
    elif kind == "complex":
        y = y + 1j
        field[kind] = "measurements"
    elif kind == "string":
        t = t.astype(str)
        field[kind] = "time"
    elif kind == "decreasing":
        t[index] = t[index - 1] if index else t[1]  # a repeated time stamp
    else:
        names = ("tip_x", 3, "tip_z")
        field[kind] = "measurement_names"
    with pytest.raises((ValueError, TypeError), match=f"`{field[kind]}`"):
        Trajectory(t, y, u, names, TENSIONS)


# ------------------------------------------------------------------------------- HDF5
def _mutate_hdf5(path: Path, mutation: str, value: object) -> None:
    with h5py.File(path, "a") as file:
        item = file["trajectories/000000"]
        if mutation == "root_attr":
            file.attrs["metadata"] = json.dumps(value)
        elif mutation == "names_attr":
            item.attrs["measurement_names"] = json.dumps(value)
        elif mutation == "units_attr":
            item.attrs["units"] = json.dumps(value)
        elif mutation == "raw_attr":
            item.attrs["metadata"] = str(value)
        elif mutation == "version":
            file.attrs["schema_version"] = value if isinstance(value, int | float | str) else str(value)
        elif mutation == "time_dataset":
            del item["time"]
            try:
                times = np.asarray(value, dtype=float).reshape(-1)
            except (TypeError, ValueError):
                times = np.array([1.0, 0.0])
            item["time"] = times if times.size else np.array([1.0, 0.0])
        elif mutation == "measurements_shape":
            del item["measurements"]
            item["measurements"] = np.zeros((len(item["time"]), 2, 2))
        elif mutation == "drop_time":
            del item["time"]
        elif mutation == "string_data":
            del item["measurements"]
            item["measurements"] = np.array([[b"x"] * 3] * len(item["time"]))
        elif mutation == "group_is_dataset":
            del file["trajectories"]
            file["trajectories"] = np.zeros(3)


JSONISH = st.recursive(
    st.none() | st.booleans() | st.integers(-5, 5) | st.floats(allow_nan=False) | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=3), inner, max_size=3),
    max_leaves=6,
)


@FAST
@given(
    mutation=st.sampled_from(
        [
            "root_attr",
            "names_attr",
            "units_attr",
            "raw_attr",
            "version",
            "time_dataset",
            "measurements_shape",
            "drop_time",
            "string_data",
            "group_is_dataset",
        ]
    ),
    value=JSONISH,
)
def test_hdf5_reader_raises_only_dataset_format_errors(tmp_path: Path, mutation: str, value: object) -> None:
    path = write_hdf5(tmp_path / f"{mutation}.h5", [make_trajectory(n=12)])
    _mutate_hdf5(path, mutation, value)
    try:
        trajectories = read_hdf5(path)
        read_dataset_metadata(path)
    except DatasetFormatError as error:
        assert str(path) in str(error)
        return
    # accepted: then the arrays were not touched and the names are strings
    (back,) = trajectories
    assert back.n_samples == 12 and all(isinstance(n, str) for n in back.measurement_names)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(position=st.floats(0.0, 1.0, exclude_max=True), bit=st.integers(0, 7))
def test_flipped_bits_never_change_the_data_silently(tmp_path: Path, position: float, bit: int) -> None:
    original = make_trajectory(n=40)
    path = write_hdf5(tmp_path / "flip.h5", [original])
    data = bytearray(path.read_bytes())
    data[int(position * len(data))] ^= 1 << bit
    path.write_bytes(bytes(data))
    try:
        (back,) = read_hdf5(path)
    except DatasetFormatError:
        return
    np.testing.assert_array_equal(back.time, original.time)
    np.testing.assert_array_equal(back.measurements, original.measurements)
    np.testing.assert_array_equal(back.inputs, original.inputs)


def test_tampered_measurement_is_caught_by_the_checksum(tmp_path: Path) -> None:
    path = write_hdf5(tmp_path / "data.h5", [make_trajectory(n=40)])
    with h5py.File(path, "a") as file:
        dataset = file["trajectories/000000/measurements"]
        values = dataset[()]
        values[3, 1] += 1e-9  # still a valid, plausible number
        dataset[...] = values
    with pytest.raises(DatasetFormatError, match="dataset `measurements` does not match its checksum"):
        read_hdf5(path)


def test_files_without_checksums_still_read(tmp_path: Path) -> None:
    """Backwards compatible: files written before checksums existed have none to verify."""
    path = write_hdf5(tmp_path / "old.h5", [make_trajectory(n=10)])
    with h5py.File(path, "a") as file:
        del file["trajectories/000000"].attrs["checksums"]
    assert read_hdf5(path)[0].n_samples == 10


# ------------------------------------------------------------------------------- CSV
CSV_TOKENS = st.sampled_from(["0", "1", "0.5", "-2", "nan", "inf", "", "x", "1e400", "trajectory", "tip_x"])


@FAST
@given(
    header=st.lists(
        st.sampled_from(["time", "tip_x", "tip_y", "", "input:u", "trajectory", "tip_x"]), max_size=4
    ),
    rows=st.lists(st.lists(CSV_TOKENS, min_size=0, max_size=5), max_size=5),
)
def test_csv_reader_raises_only_dataset_format_errors(tmp_path: Path, header: list, rows: list) -> None:
    path = tmp_path / "data.csv"
    path.write_text("\n".join([",".join(header)] + [",".join(r) for r in rows]) + "\n")
    try:
        trajectories = read_csv(path)
    except DatasetFormatError as error:
        assert str(path) in str(error)
        return
    for trajectory in trajectories:
        assert trajectory.n_channels >= 1 and all(trajectory.measurement_names)
        assert not np.any(np.isinf(trajectory.measurements))


def test_csv_header_problems_name_the_column(tmp_path: Path) -> None:
    (tmp_path / "a.csv").write_text("time,,tip_x\n0,1,2\n")
    with pytest.raises(DatasetFormatError, match=r"header column 1 has no name"):
        read_csv(tmp_path / "a.csv")
    (tmp_path / "b.csv").write_text("time,input:u\n0,1\n")
    with pytest.raises(DatasetFormatError, match="at least one measurement column"):
        read_csv(tmp_path / "b.csv")
    (tmp_path / "c.csv").write_text("time,tip_x,tip_x\n0,1,2\n")
    with pytest.raises(DatasetFormatError, match=r"header names must be unique; received \['tip_x'\]"):
        read_csv(tmp_path / "c.csv")
    with pytest.raises(DatasetFormatError, match="is a directory"):
        read_csv(tmp_path)
    with pytest.raises(FileNotFoundError, match="dataset file not found"):
        read_trajectories(tmp_path / "missing.csv")
    (tmp_path / "d.csv").write_text("time,tip_x\n0,1\n0.1,2\n")
    with pytest.raises(TypeError, match=r"options \['rate_hz'\] apply only to real .npz files"):
        read_trajectories(tmp_path / "d.csv", rate_hz=40.0)  # never silently ignored


# --------------------------------------------------------------------------- real NPZ
@FAST
@given(
    samples=st.integers(0, 60),
    pose_columns=st.sampled_from([7, 3]),
    u_shape=st.sampled_from(["none", "ok", "1d", "short"]),
    poison=st.sampled_from(["none", "nan_pose", "inf_t", "nan_u", "constant", "backwards"]),
    rate=st.sampled_from([None, 40.0, -1.0, float("nan")]),
)
def test_real_reader_raises_only_named_errors(
    tmp_path: Path, samples: int, pose_columns: int, u_shape: str, poison: str, rate: float | None
) -> None:
    rng = np.random.default_rng(samples)
    t = np.arange(samples) * 0.01
    pose = np.repeat(rng.normal(size=(max(samples // 4, 1), pose_columns)), 4, axis=0)[:samples]
    arrays = {"run0_t": t, "run0_pose": pose}
    if u_shape != "none":
        shape = {"ok": (samples, 2), "1d": (samples,), "short": (max(samples - 1, 0), 2)}[u_shape]
        arrays["run0_u"] = rng.normal(size=shape)
    if samples and poison == "nan_pose":
        arrays["run0_pose"][samples // 2, 0] = np.nan
    elif samples and poison == "inf_t":
        arrays["run0_t"][-1] = np.inf
    elif poison == "nan_u" and "run0_u" in arrays and arrays["run0_u"].size:
        arrays["run0_u"].flat[0] = np.nan
    elif poison == "constant":
        arrays["run0_pose"] = np.zeros((samples, pose_columns))
    elif samples > 1 and poison == "backwards":
        arrays["run0_t"] = arrays["run0_t"][::-1].copy()
    np.savez(tmp_path / "r.npz", **arrays)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # no "mean of empty slice" on the way
        try:
            trajectories = read_real_npz(tmp_path / "r.npz", rate_hz=rate)
        except (ValueError, TypeError) as error:
            valid_rate = rate is None or rate > 0
            # a bad rate is named as `rate_hz`; anything else names the record and its array
            _named(error, *(("run0",) if valid_rate else ("`rate_hz`", "received")))
            return
    for trajectory in trajectories:
        assert trajectory.is_uniform() and np.all(np.isfinite(trajectory.measurements))


def test_real_reader_fixed_cases(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="dataset file not found"):
        read_real_npz(tmp_path / "missing.npz")
    np.savez(tmp_path / "flat.npz", decay00_t=np.arange(5.0), decay00_pose=np.zeros((5, 7)))
    with pytest.raises(DatasetFormatError, match=r"record `decay00`: cannot detect the tracker frame rate"):
        read_real_npz(tmp_path / "flat.npz")
    np.savez(tmp_path / "u.npz", run0_t=np.arange(9.0), run0_pose=np.zeros((9, 7)), run0_u=np.zeros(9))
    with pytest.raises(
        DatasetFormatError, match=r"`run0_u` must be \(samples, inputs\).*received shape \(9,\)"
    ):
        read_real_npz(tmp_path / "u.npz")
    pose = np.zeros((9, 7))
    pose[4, 2] = np.nan
    np.savez(tmp_path / "nan.npz", run0_t=np.arange(9.0), run0_pose=pose)
    with pytest.raises(
        DatasetFormatError, match=r"`run0_pose` must be finite; received nan at sample 4, column z_mm"
    ):
        read_real_npz(tmp_path / "nan.npz")
    with pytest.raises(ValueError, match=r"`rate_hz` must be None or a positive number of Hz; received 'x'"):
        read_real_npz(tmp_path / "nan.npz", rate_hz="x")


def test_resampling_rejects_bad_rates() -> None:
    trajectory = make_trajectory(n=20)
    with pytest.raises(TypeError, match=r"`rate_hz` must be a positive number; received 'a'"):
        resample_uniform(trajectory, "a")
    with pytest.raises(ValueError, match=r"`rate_hz` = 1e\+12 .* at most 1e\+08"):
        resample_uniform(trajectory, 1e12)
    with pytest.raises(ValueError, match="at least 3 samples"):
        resample_held(trajectory.slice(0, 2))


# --------------------------------------------------------------------------- designs
DESIGN = resolve_design("diamond_70A").to_dict()
FIELDS = [(table, key) for table, values in DESIGN.items() if isinstance(values, dict) for key in values]
ANY_VALUE = (
    st.floats(allow_nan=True, allow_infinity=True)
    | st.integers(-(10**400), 10**400)
    | st.booleans()
    | st.text(max_size=4)
    | st.lists(st.floats(allow_nan=True) | st.integers(-5, 5), max_size=4)
    | st.none()
)


@settings(max_examples=80, deadline=None)
@given(field=st.sampled_from(FIELDS), value=ANY_VALUE)
def test_design_fields_accept_or_name_the_field(field: tuple[str, str], value: object) -> None:
    table, key = field
    data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in DESIGN.items()}
    data[table][key] = value
    try:
        design = Design.from_dict(data)
    except DesignError as error:
        assert f"{table}.{key}" in str(error) or "`geometry." in str(error) or "`actuation." in str(error)
        return
    stored = getattr(getattr(design, table), key)
    # accepted values are stored as given (no silent clipping); sequences become tuples
    expected = tuple(value) if isinstance(value, list) else value
    assert stored == expected or (isinstance(value, float) and stored == pytest.approx(value))


@settings(max_examples=30, deadline=None)
@given(table=st.sampled_from([None, *DESIGN.keys()]), key=st.text(min_size=1, max_size=8))
def test_unknown_design_keys_are_always_rejected(table: str | None, key: str) -> None:
    data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in DESIGN.items()}
    target = data if table is None or not isinstance(data[table], dict) else data[table]
    if key in target:
        return
    target[key] = 1.0
    with pytest.raises(DesignError, match="unknown key"):
        Design.from_dict(data)


def test_design_files_and_tuple_ranges(tmp_path: Path) -> None:
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe")
    with pytest.raises(DesignError, match=r"bin.toml: not valid TOML"):
        load_design(tmp_path / "bin.toml")
    with pytest.raises(DesignError, match="is a directory"):
        load_design(tmp_path)
    with pytest.raises(FileNotFoundError, match="design file not found"):
        resolve_design(tmp_path / "none.toml")
    design = resolve_design("diamond_70A")
    with pytest.raises(
        DesignError, match=r"`mounting.gravity_m_s2\[2\]` must be >= -100.0; received -1e\+300"
    ):
        design.replace(mounting={"gravity_m_s2": [0.0, 0.0, -1e300]})
    with pytest.raises(DesignError, match=r"`tissue.size_mm\[0\]` must be > 0.0; received -1"):
        design.replace(tissue={"size_mm": [-1, 60, 60]})
    with pytest.raises(DesignError, match=r"`geometry.notch_count` must be finite"):
        design.replace(geometry={"notch_count": 10**400})
    with pytest.raises(DesignError, match=r"`shore_a` must be a number in \(0, 100\); received 'x'"):
        gent_youngs_modulus_mpa("x")


# ------------------------------------------------------------------------------ model files
@pytest.fixture(scope="module")
def model_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    model = KoopmanModel(basis="none").fit([make_trajectory(inputs=False)], [make_trajectory()])
    return save_model(tmp_path_factory.mktemp("model") / "k.npz", model)


def _rewrite(source: Path, target: Path, edit) -> Path:
    with np.load(source, allow_pickle=False) as archive:
        members = {name: archive[name] for name in archive.files}
    manifest = json.loads(str(members.pop("manifest")))
    manifest, members = edit(manifest, members)
    np.savez(target, manifest=np.array(json.dumps(manifest)), **members)
    return target


@FAST
@given(
    key=st.sampled_from(["config", "values", "arrays", "kind", "schema_version", "input_delay", "format"]),
    value=JSONISH,
)
def test_model_manifest_edits_raise_only_model_format_errors(
    model_file: Path, tmp_path: Path, key: str, value: object
) -> None:
    path = _rewrite(model_file, tmp_path / "edited.npz", lambda m, a: ({**m, key: value}, a))
    try:
        model = load_model(path)
    except ModelFormatError as error:
        assert str(path) in str(error)
        return
    assert model.n_state_ >= 1  # an edit that still makes a valid model (e.g. a no-op)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(position=st.floats(0.0, 1.0, exclude_max=True), bit=st.integers(0, 7))
def test_model_files_with_flipped_bits_are_refused_or_identical(
    model_file: Path, tmp_path: Path, position: float, bit: int
) -> None:
    data = bytearray(model_file.read_bytes())
    data[int(position * len(data))] ^= 1 << bit
    path = tmp_path / "flip.npz"
    path.write_bytes(bytes(data))
    try:
        model = load_model(path)
    except ModelFormatError:
        return
    np.testing.assert_array_equal(model.A_, load_model(model_file).A_)


def test_model_file_fixed_cases(model_file: Path, tmp_path: Path) -> None:
    path = _rewrite(
        model_file, tmp_path / "a.npz", lambda m, a: ({**m, "config": {**m["config"], "bogus": 1}}, a)
    )
    with pytest.raises(ModelFormatError, match=r"unknown hyper-parameter\(s\) \['bogus'\] in `config`"):
        load_model(path)
    path = _rewrite(model_file, tmp_path / "b.npz", lambda m, a: ({**m, "arrays": [1]}, a))
    with pytest.raises(ModelFormatError, match="manifest `arrays` must be a JSON object; received list"):
        load_model(path)
    path = _rewrite(model_file, tmp_path / "c.npz", lambda m, a: ([m], a))
    with pytest.raises(ModelFormatError, match="`manifest` must be a JSON object; received list"):
        load_model(path)
    write_hdf5(tmp_path / "data.h5", [make_trajectory(n=5)])
    (tmp_path / "data.npz").write_bytes((tmp_path / "data.h5").read_bytes())
    with pytest.raises(ModelFormatError, match="not a readable model file .*truncated or of another format"):
        load_model(tmp_path / "data.npz")

    def infinite(m: dict, a: dict) -> tuple[dict, dict]:
        from ssmpc.models.io import _digest

        a = dict(a, **{"a:A": np.full_like(a["a:A"], np.inf)})
        return {**m, "arrays": {**m["arrays"], "A": _digest(a["a:A"])}}, a

    with pytest.raises(ModelFormatError, match="array `A` must not hold inf"):
        load_model(_rewrite(model_file, tmp_path / "inf.npz", infinite))


# ------------------------------------------------------------------------------------ fit
MODELS = {
    "ssm": lambda: SSMModel(n_state=2, order=1, alpha=1e-6, control_fit="derivative"),
    "koopman": lambda: KoopmanModel(basis="none"),
    "cc": lambda: ConstantCurvatureModel(refine=False),
}
#: what the error of a corruption must quote (the offending value or the field)
QUOTED = {
    "channels": ("tip2_z",),
    "fewer_channels": ("['tip_x', 'tip_y']",),
    "forced_without_inputs": ("input",),
    "not_a_list": ("`decays`", "Trajectory"),
    "huge": ("e+",),
    "jitter": ("resample",),
}
CORRUPTIONS = [
    "none",
    "short",
    "nan_frames",
    "all_nan",
    "jitter",
    "channels",
    "fewer_channels",
    "forced_without_inputs",
    "input_count",
    "other_rate",
    "huge",
    "not_a_list",
    "empty",
]


def _corrupt(corruption: str, n: int, seed: int) -> tuple[object, object]:
    rng = np.random.default_rng(seed)
    decay, forced = make_trajectory(n, inputs=False, seed=seed), make_trajectory(n, seed=seed + 1)
    if corruption == "short":
        decay, forced = decay.slice(0, 1 + n % 6), forced.slice(0, 1 + (n // 2) % 6)
    elif corruption == "nan_frames":
        y = decay.measurements.copy()
        y[rng.random(n) < 0.3] = np.nan
        decay = decay.replace(measurements=y)
    elif corruption == "all_nan":
        decay = decay.replace(measurements=np.full_like(decay.measurements, np.nan))
    elif corruption == "jitter":
        forced = forced.replace(time=np.cumsum(rng.uniform(0.01, 0.04, n)))
    elif corruption == "channels":
        forced = forced.replace(measurement_names=("tip_x", "tip_y", "tip2_z"))
    elif corruption == "fewer_channels":
        forced = forced.select(("tip_x", "tip_y"))
    elif corruption == "forced_without_inputs":
        forced = forced.replace(inputs=None, input_names=())
    elif corruption == "input_count":
        other = forced.replace(inputs=np.ones((n, 3)), input_names=("tension_y", "tension_z", "tension_w"))
        return [decay], [forced, other]
    elif corruption == "other_rate":
        decay = decay.replace(time=decay.time * 0.4)
    elif corruption == "huge":
        decay = decay.replace(measurements=decay.measurements * 1e200)
    elif corruption == "not_a_list":
        return decay, [forced]
    elif corruption == "empty":
        return [], []
    return [decay], [forced]


@settings(max_examples=45, deadline=None)
@given(
    kind=st.sampled_from(sorted(MODELS)),
    corruption=st.sampled_from(CORRUPTIONS),
    n=st.integers(6, 120),
    seed=st.integers(0, 3),
)
def test_fit_accepts_or_names_the_problem(kind: str, corruption: str, n: int, seed: int) -> None:
    decays, forced = _corrupt(corruption, n, seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            model = MODELS[kind]().fit(decays, forced)
        except (ValueError, TypeError) as error:
            _named(error, *QUOTED.get(corruption, ()))
            return
    # what may be accepted: clean data, dropped frames, another (uniform) rate, a long enough short run;
    # Koopman and CC fit on the finite segments of all runs, so an all-NaN decay beside a forced run is
    # skipped (the SSM needs its decays and refuses it)
    accepted = {"none", "nan_frames", "other_rate", "short"} | ({"all_nan"} if kind != "ssm" else set())
    assert corruption in accepted, corruption
    # an accepted fit is a usable model: a finite state and a finite one-step prediction
    window = np.tile(make_trajectory(5).measurements[-1], (model.n_history_, 1))
    x = model.encode(window)
    assert np.all(np.isfinite(x)) and np.all(np.isfinite(model.decode(x)))


@pytest.mark.parametrize(
    ("kind", "decays", "forced", "match"),
    [
        (
            "ssm",
            make_trajectory(inputs=False),
            [],
            "`decays` must be a sequence of Trajectory; received Trajectory",
        ),
        (
            "ssm",
            [make_trajectory(inputs=False)],
            None,
            "`forced` must be a sequence of Trajectory; received NoneType",
        ),
        (
            "koopman",
            [make_trajectory(3, inputs=False)],
            [make_trajectory(3)],
            "too few samples: .* regression rows",
        ),
        (
            "cc",
            [make_trajectory(3, inputs=False)],
            [make_trajectory(3)],
            "too few samples: the per-plane fit",
        ),
        (
            "cc",
            [make_trajectory(inputs=False).replace(measurements=make_trajectory().measurements * 1e3)],
            [],
            r"`measurements` must lie within the reach .* received 1\.0\d*e\+05 mm",
        ),
        (
            "koopman",
            [make_trajectory(inputs=False).replace(measurements=make_trajectory().measurements * 1e200)],
            [],
            "`measurements` must be below 1e12",
        ),
        (
            "ssm",
            [make_trajectory(inputs=False)],
            [make_trajectory().replace(inputs=None, input_names=())],
            r"`forced\[0\]` must have inputs",
        ),
        ("ssm", [make_trajectory(30, inputs=False)], [], r"needs more than `delays` = 50 samples"),
    ],
)
def test_fit_fixed_cases(kind: str, decays, forced, match: str) -> None:
    model = MODELS[kind]()
    if match.startswith("needs more than `delays`"):
        model = SSMModel(n_state=2, order=1, delays=50)
    with pytest.raises((ValueError, TypeError), match=match):
        model.fit(decays, forced)


def test_prediction_refuses_a_discrete_model_at_another_sample_period(model_file: Path) -> None:
    model = load_model(model_file)
    other = make_trajectory(dt=0.01)
    with pytest.raises(
        ValueError, match=r"sample period must be the koopman model's 0.025 s.*received 0.01 s"
    ):
        model.predict(other)
    with pytest.raises(ValueError, match="trajectory needs more than 1 samples to predict; received 1"):
        model.predict(other.slice(0, 1))
