"""Trajectory type, HDF5/CSV/real-NPZ readers and writers, sample-and-hold handling."""

from __future__ import annotations

import re
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ssmpc.datasets import (
    DatasetFormatError,
    Trajectory,
    held_fraction,
    read_hdf5,
    read_real_npz,
    read_trajectories,
    real_data_path,
    resample_held,
    write_csv,
    write_hdf5,
)

REAL = real_data_path()


def make_trajectory(samples: int = 50, inputs: bool = True, seed: int = 0) -> Trajectory:
    rng = np.random.default_rng(seed)
    time = np.arange(samples) * 0.025
    return Trajectory(
        time=time,
        measurements=rng.normal(size=(samples, 6)),
        inputs=rng.uniform(0.5, 5.0, size=(samples, 4)) if inputs else None,
        measurement_names=("tip_x", "tip_y", "tip_z", "tip2_x", "tip2_y", "tip2_z"),
        input_names=("t1", "t2", "t3", "t4") if inputs else (),
        units={"tip_x": "mm"},
        metadata={"kind": "forced", "seed": seed, "design": "diamond_70A"},
    )


def test_trajectory_rejects_bad_time_with_the_field_named() -> None:
    with pytest.raises(ValueError, match=r"`time` must be strictly increasing.*samples 1, 2"):
        Trajectory(time=[0.0, 0.1, 0.1], measurements=np.zeros((3, 1)))
    with pytest.raises(ValueError, match=r"`time` must be finite"):
        Trajectory(time=[0.0, np.nan], measurements=np.zeros((2, 1)))
    with pytest.raises(
        ValueError, match=r"`measurements` must have one row per time stamp \(3\); received 2"
    ):
        Trajectory(time=[0.0, 0.1, 0.2], measurements=np.zeros((2, 1)))
    with pytest.raises(ValueError, match=r"`measurements` must not hold inf"):
        Trajectory(time=[0.0, 0.1], measurements=[[0.0], [np.inf]])
    with pytest.raises(ValueError, match=r"`inputs` must be finite"):
        Trajectory(time=[0.0, 0.1], measurements=[[0.0], [1.0]], inputs=[[0.0], [np.nan]])
    with pytest.raises(ValueError, match=r"`measurement_names` must name 2 channels; received 1"):
        Trajectory(time=[0.0, 0.1], measurements=np.zeros((2, 2)), measurement_names=("a",))


def test_trajectory_allows_nan_for_dropped_frames_and_is_read_only() -> None:
    trajectory = Trajectory(time=[0.0, 0.1], measurements=[[0.0], [np.nan]])
    assert np.isnan(trajectory.measurements[1, 0])
    with pytest.raises(ValueError, match="read-only"):
        trajectory.measurements[0, 0] = 1.0


def test_hdf5_round_trip_keeps_everything(tmp_path: Path) -> None:
    trajectories = [make_trajectory(seed=1), make_trajectory(samples=7, inputs=False, seed=2)]
    path = write_hdf5(tmp_path / "data.h5", trajectories, metadata={"design": "diamond_70A"})
    back = read_hdf5(path)
    assert len(back) == 2
    for a, b in zip(trajectories, back, strict=True):
        np.testing.assert_array_equal(a.time, b.time)
        np.testing.assert_array_equal(a.measurements, b.measurements)
        assert (a.inputs is None) == (b.inputs is None)
        if a.inputs is not None:
            np.testing.assert_array_equal(a.inputs, b.inputs)
        assert a.measurement_names == b.measurement_names
        assert a.input_names == b.input_names
        assert a.metadata == b.metadata
        assert a.units == b.units


def test_hdf5_reader_rejects_other_versions_and_damaged_files(tmp_path: Path) -> None:
    path = write_hdf5(tmp_path / "data.h5", [make_trajectory()])
    with h5py.File(path, "a") as file:
        file.attrs["schema_version"] = 99
    with pytest.raises(DatasetFormatError, match=r"`schema_version` must be 1; received 99"):
        read_hdf5(path)
    truncated = tmp_path / "truncated.h5"
    good = write_hdf5(tmp_path / "good.h5", [make_trajectory()])
    truncated.write_bytes(good.read_bytes()[:300])
    with pytest.raises(DatasetFormatError, match="not a readable HDF5 file"):
        read_hdf5(truncated)
    with h5py.File(tmp_path / "foreign.h5", "w") as file:
        file.create_dataset("x", data=[1, 2])
    with pytest.raises(DatasetFormatError, match="`format` must be 'ssmpc-dataset'"):
        read_hdf5(tmp_path / "foreign.h5")


def test_hdf5_reader_names_the_broken_trajectory(tmp_path: Path) -> None:
    path = write_hdf5(tmp_path / "data.h5", [make_trajectory(), make_trajectory(seed=3)])
    with h5py.File(path, "a") as file:
        time = file["trajectories/000001/time"]
        values = time[()]
        values[5] = values[4]
        time[...] = values
    with pytest.raises(DatasetFormatError, match=r"trajectory 000001: `time` must be strictly increasing"):
        read_hdf5(path)


def test_failed_write_keeps_the_previous_file(tmp_path: Path) -> None:
    path = write_hdf5(tmp_path / "data.h5", [make_trajectory()])
    before = path.read_bytes()

    class Unserialisable:
        pass

    bad = make_trajectory().replace(metadata={"oops": Unserialisable()})
    with pytest.raises(TypeError, match="not JSON-serialisable"):
        write_hdf5(path, [bad])
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["data.h5"]


def test_csv_round_trip(tmp_path: Path) -> None:
    trajectories = [make_trajectory(seed=1), make_trajectory(samples=9, seed=2)]
    back = read_trajectories(write_csv(tmp_path / "data.csv", trajectories))
    assert len(back) == 2
    for a, b in zip(trajectories, back, strict=True):
        np.testing.assert_allclose(a.measurements, b.measurements, rtol=1e-9)
        np.testing.assert_allclose(a.inputs, b.inputs, rtol=1e-9)
        assert a.input_names == b.input_names


def test_csv_reader_rejects_missing_time_and_ragged_rows(tmp_path: Path) -> None:
    path = tmp_path / "bad.csv"
    path.write_text("t,a\n0,1\n1,2\n")
    with pytest.raises(DatasetFormatError, match="must have a `time` column"):
        read_trajectories(path)
    path.write_text("time,a\n0,1\n1,abc\n")
    with pytest.raises(DatasetFormatError, match="not a numeric CSV table"):
        read_trajectories(path)


def test_unknown_suffix_and_missing_file() -> None:
    with pytest.raises(DatasetFormatError, match="unknown dataset suffix '.py'"):
        read_trajectories(__file__)  # exists but is not a dataset
    with pytest.raises(FileNotFoundError, match="dataset file not found"):
        read_trajectories("/nonexistent/file.h5")


def test_resample_held_recovers_the_frame_rate_and_signal() -> None:
    log_rate, frame_rate = 1000.0, 40.0
    time = np.arange(0, 2.0, 1 / log_rate)
    frame_time = np.floor(time * frame_rate) / frame_rate
    signal = np.column_stack([np.sin(2 * np.pi * 3.3 * frame_time), np.cos(2 * np.pi * 3.3 * frame_time)])
    held = Trajectory(time=time, measurements=signal)
    assert held_fraction(held) > 0.9
    out = resample_held(held)
    assert out.metadata["detected_frame_rate_hz"] == pytest.approx(frame_rate, rel=0.01)
    assert out.sample_period == pytest.approx(1 / frame_rate, rel=0.01)
    assert out.is_uniform()
    truth = np.column_stack([np.sin(2 * np.pi * 3.3 * out.time), np.cos(2 * np.pi * 3.3 * out.time)])
    # The held samples are stamped at the start of each frame, so the recovered signal is the true one.
    assert np.max(np.abs(out.measurements - truth)) < 0.02
    # No repeated values remain, so finite differences are meaningful.
    assert held_fraction(out) < 0.05


def test_resample_held_leaves_a_clean_log_alone() -> None:
    time = np.arange(100) * 0.025
    clean = Trajectory(time=time, measurements=np.sin(time)[:, None])
    assert resample_held(clean) is clean


def test_real_decays_are_deduplicated_to_40_hz() -> None:
    decays = read_real_npz(REAL / "decays.npz")
    assert len(decays) == 10
    for decay in decays:
        assert decay.measurement_names == ("tip_x", "tip_y", "tip_z")
        assert decay.metadata["kind"] == "decay"
        assert decay.metadata["detected_frame_rate_hz"] == pytest.approx(40.0, rel=0.03)
        assert decay.is_uniform()
        assert decay.inputs is None
        # shifted so that the last sample is the origin (README)
        np.testing.assert_allclose(decay.measurements[-1], 0.0, atol=0.05)
    raw = read_real_npz(REAL / "decays.npz", resample=False)
    assert raw[0].n_samples > 20 * decays[0].n_samples


def test_real_forced_runs_keep_their_inputs() -> None:
    runs = read_real_npz(REAL / "forced.npz", channels="pose")
    assert len(runs) == 2
    for run in runs:
        assert run.input_names == ("y_motor_cmd", "z_motor_cmd")
        assert run.n_channels == 7
        assert run.duration == pytest.approx(120.0, abs=0.5)
        assert np.max(np.abs(run.inputs)) <= 1100.0
        assert run.units["y_motor_cmd"] == "motor units"


def test_real_reader_rejects_foreign_archives(tmp_path: Path) -> None:
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(DatasetFormatError, match="no `<name>_pose` arrays"):
        read_real_npz(tmp_path / "other.npz")
    np.savez(tmp_path / "short.npz", run0_t=np.arange(5.0), run0_pose=np.zeros((5, 3)))
    with pytest.raises(
        DatasetFormatError, match=r"`run0_pose` must be \(samples, 7\); received shape \(5, 3\)"
    ):
        read_real_npz(tmp_path / "short.npz")
    np.savez(tmp_path / "pickled.npz", run0_t=np.array([object()], dtype=object), run0_pose=np.zeros((1, 7)))
    with pytest.raises(DatasetFormatError, match="damaged array"):
        read_real_npz(tmp_path / "pickled.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(DatasetFormatError, match="not a readable NPZ archive"):
        read_real_npz(tmp_path / "junk.npz")


@settings(max_examples=40, deadline=None)
@given(
    samples=st.integers(1, 30),
    channels=st.integers(1, 4),
    data=st.data(),
)
def test_hdf5_round_trip_property(
    tmp_path_factory: pytest.TempPathFactory, samples: int, channels: int, data
) -> None:
    steps = data.draw(st.lists(st.floats(1e-4, 10.0), min_size=samples, max_size=samples))
    values = data.draw(
        st.lists(
            st.floats(-1e6, 1e6) | st.just(float("nan")),
            min_size=samples * channels,
            max_size=samples * channels,
        )
    )
    trajectory = Trajectory(time=np.cumsum(steps), measurements=np.reshape(values, (samples, channels)))
    path = write_hdf5(tmp_path_factory.mktemp("h5") / "p.h5", [trajectory])
    back = read_hdf5(path)[0]
    np.testing.assert_array_equal(back.time, trajectory.time)
    np.testing.assert_array_equal(back.measurements, trajectory.measurements)


#: the format a reader expects, by suffix
FORMATS = {".h5": "HDF5", ".npz": "NPZ", ".csv": "CSV"}


def _names_file_and_problem(error: BaseException, path: Path) -> None:
    """The error starts with the file, then says it is not the expected format or which field is off
    (expected and received); an empty CSV says it has no data rows."""
    text = str(error)
    assert text.startswith(f"{path}: "), f"error does not start with the file: {error!r}"
    detail = text[len(str(path)) + 2 :]
    kind = FORMATS[path.suffix]
    assert (
        detail.startswith((f"not a readable {kind} ", f"not a UTF-8 text {kind} "))
        or ("`" in detail and re.search(r"\bmust\b.*; received ", detail))
        or detail == "no data rows below the header"
    ), f"error does not name the format or the field, expected and received: {error!r}"


@settings(max_examples=60, deadline=None)
@given(raw=st.binary(min_size=0, max_size=400))
def test_readers_never_crash_on_garbage(tmp_path_factory: pytest.TempPathFactory, raw: bytes) -> None:
    folder = tmp_path_factory.mktemp("garbage")
    for suffix in (".h5", ".npz", ".csv"):
        path = folder / f"g{suffix}"
        path.write_bytes(raw)
        try:
            read_trajectories(path)
        except DatasetFormatError as error:
            _names_file_and_problem(error, path)


def test_fill_dropped_frames_interpolates_only_the_dropped_rows() -> None:
    from ssmpc.datasets.resample import fill_dropped_frames

    t = np.array([0.0, 1.0, 2.0, 4.0])
    y = np.array([[0.0, 10.0], [np.nan, 11.0], [2.0, np.nan], [4.0, 14.0]])
    filled = fill_dropped_frames(y, t)
    # a row with any gap is dropped whole: rows 1 and 2 come from rows 0 and 3
    np.testing.assert_array_equal(filled, [[0.0, 10.0], [1.0, 11.0], [2.0, 12.0], [4.0, 14.0]])
    assert np.isnan(y[1, 0])  # a copy
    with pytest.raises(ValueError, match=r"`values` must hold at least one complete row; received 2 dropped"):
        fill_dropped_frames(np.full((2, 2), np.nan), t[:2])
