"""Crash-safe experiment logs: IncrementalTrajectoryWriter, read back by read_hdf5, killed by SIGKILL."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from ssmpc.datasets import DatasetFormatError, IncrementalTrajectoryWriter, read_hdf5, write_hdf5
from ssmpc.datasets.trajectory import Trajectory

NAMES = ("tip_x", "tip_y", "tip_z")
INPUTS = ("t1", "t2")
DT = 0.01


def signal_at(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The deterministic rows the writers below log: measurements and inputs at times ``t``."""
    t = np.atleast_1d(t)
    return np.sin(t[:, None] + np.arange(3)), np.column_stack([t, 2 * t])


def test_round_trip_matches_write_hdf5_schema(tmp_path: Path) -> None:
    t = np.arange(250) * DT
    y, u = signal_at(t)
    y[7] = np.nan  # a dropped frame is allowed
    path = tmp_path / "log.h5"
    with IncrementalTrajectoryWriter(
        path, NAMES, INPUTS, units={"tip_x": "mm"}, metadata={"kind": "closed_loop"}, flush_interval_s=0.5
    ) as writer:
        for k in range(100):  # one row at a time
            writer.append(t[k], y[k], u[k])
        writer.append(t[100:], y[100:], u[100:])  # then a block
        assert writer.n_samples == 250
    assert writer.closed
    (back,) = read_hdf5(path)
    np.testing.assert_array_equal(back.time, t)
    np.testing.assert_array_equal(back.measurements, y)
    np.testing.assert_array_equal(back.inputs, u)
    assert back.measurement_names == NAMES and back.input_names == INPUTS
    assert back.units == {"tip_x": "mm"} and back.metadata == {"kind": "closed_loop"}
    with h5py.File(path, "r") as file:
        assert file.attrs["writer_state"] == "closed"
        assert file["trajectories/000000"].attrs["rows"] == 250
        assert "checksums" in file["trajectories/000000"].attrs
    # the same trajectory through write_hdf5 reads back identically
    reference = write_hdf5(tmp_path / "ref.h5", [back])
    (again,) = read_hdf5(reference)
    np.testing.assert_array_equal(again.measurements, back.measurements)


def test_commits_every_flush_interval_of_data_time(tmp_path: Path) -> None:
    writer = IncrementalTrajectoryWriter(tmp_path / "log.h5", NAMES, (), flush_interval_s=1.0)
    committed = []
    for k in range(350):  # 3.49 s of data at 100 Hz
        writer.append(k * DT, signal_at(np.array(k * DT))[0][0])
        committed.append(writer.n_committed)
        # never more than one flush interval (plus one row) is only in memory
        assert k + 1 - writer.n_committed <= 1.0 / DT + 1
    assert sorted(set(committed)) == [0, 101, 202, 303]
    writer.close()
    assert read_hdf5(tmp_path / "log.h5")[0].n_samples == 350


def test_append_validates_rows_and_names_the_field(tmp_path: Path) -> None:
    writer = IncrementalTrajectoryWriter(tmp_path / "log.h5", NAMES, INPUTS)
    writer.append(0.0, [0.0, 0.0, 0.0], [1.0, 1.0])
    with pytest.raises(ValueError, match=r"`measurements` must have shape \(1, 3\).*received \(1, 2\)"):
        writer.append(0.1, [0.0, 0.0], [1.0, 1.0])
    with pytest.raises(ValueError, match=r"`inputs` must have shape \(1, 2\)"):
        writer.append(0.1, [0.0, 0.0, 0.0], [1.0])
    with pytest.raises(ValueError, match=r"`inputs` must be given"):
        writer.append(0.1, [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"`time` must be strictly increasing; received 0.0 after 0.0"):
        writer.append(0.0, [0.0, 0.0, 0.0], [1.0, 1.0])
    with pytest.raises(ValueError, match=r"`time` must be finite"):
        writer.append(np.nan, [0.0, 0.0, 0.0], [1.0, 1.0])
    with pytest.raises(ValueError, match=r"`measurements` must not hold inf"):
        writer.append(0.1, [np.inf, 0.0, 0.0], [1.0, 1.0])
    with pytest.raises(ValueError, match=r"`inputs` must be finite"):
        writer.append(0.1, [0.0, 0.0, 0.0], [np.nan, 1.0])
    writer.append(0.1, [np.nan, np.nan, np.nan], [1.0, 1.0])  # a dropped frame
    assert writer.n_samples == 2  # the refused rows were not appended
    writer.close()
    with pytest.raises(ValueError, match="the writer is closed"):
        writer.append(0.2, [0.0, 0.0, 0.0], [1.0, 1.0])
    assert writer.close() == tmp_path / "log.h5"  # closing twice is harmless
    no_inputs = IncrementalTrajectoryWriter(tmp_path / "plain.h5", NAMES)
    with pytest.raises(ValueError, match="`inputs` must be None"):
        no_inputs.append(0.0, [0.0, 0.0, 0.0], [1.0])
    no_inputs.close()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"path": "log.txt"}, r"`path` must end in .h5 or .hdf5; received 'log.txt'"),
        ({"measurement_names": ()}, "`measurement_names` must name at least one channel"),
        ({"measurement_names": ("a", "a")}, "`measurement_names` must be unique"),
        ({"measurement_names": "tip_x"}, "`measurement_names` must be a sequence of strings"),
        ({"input_names": ("u", "")}, "`input_names` must hold non-empty strings"),
        ({"flush_interval_s": 0.0}, r"`flush_interval_s` must be a positive number of s; received 0.0"),
        ({"flush_interval_s": float("inf")}, "`flush_interval_s` must be a positive number"),
        ({"chunk_rows": 0}, r"`chunk_rows` must be an integer >= 1; received 0"),
    ],
)
def test_constructor_validates(tmp_path: Path, kwargs: dict, match: str) -> None:
    arguments = {"path": "log.h5", "measurement_names": NAMES, **kwargs}
    arguments["path"] = tmp_path / arguments["path"]
    with pytest.raises((ValueError, TypeError), match=match):
        IncrementalTrajectoryWriter(**arguments)


def test_an_exception_inside_the_context_leaves_a_readable_file_marked_aborted(tmp_path: Path) -> None:
    path = tmp_path / "log.h5"
    with pytest.raises(RuntimeError, match="controller failed"):
        with IncrementalTrajectoryWriter(path, NAMES, flush_interval_s=10.0) as writer:
            for k in range(30):
                writer.append(k * DT, [k, 0.0, 0.0])
            raise RuntimeError("controller failed")
    (back,) = read_hdf5(path)
    np.testing.assert_array_equal(back.measurements[:, 0], np.arange(30.0))  # every row kept
    assert back.metadata["incomplete"] is True
    assert back.metadata["aborted"] == "RuntimeError: controller failed"
    with IncrementalTrajectoryWriter(tmp_path / "ok.h5", NAMES) as writer:
        writer.append(0.0, [0.0, 0.0, 0.0])
        writer.update_metadata(released_at_s=0.0)  # known only at the end of a run
    (ok,) = read_hdf5(tmp_path / "ok.h5")
    assert "incomplete" not in ok.metadata and ok.metadata["released_at_s"] == 0.0


CHILD = textwrap.dedent(
    """
    import os, signal, sys, time
    import numpy as np
    from ssmpc.datasets import IncrementalTrajectoryWriter

    path, mode = sys.argv[1], sys.argv[2]
    writer = IncrementalTrajectoryWriter(path, ("tip_x", "tip_y", "tip_z"), ("t1", "t2"),
                                         flush_interval_s=0.5, chunk_rows=32)
    print("ready", flush=True)
    k = 0
    while True:
        t = k * 0.01
        writer.append(t, np.sin(t + np.arange(3)), [t, 2 * t])
        k += 1
        if mode == "report":
            print(f"{t:.6f} {writer.n_committed}", flush=True)
            time.sleep(0.0005)
        elif mode == "unflushed" and k == 20:
            os.kill(os.getpid(), signal.SIGKILL)
    """
)


def _child(tmp_path: Path, mode: str) -> tuple[subprocess.Popen, Path]:
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    path = tmp_path / f"{mode}.h5"
    process = subprocess.Popen(
        [sys.executable, str(script), str(path), mode], stdout=subprocess.PIPE, text=True
    )
    assert process.stdout is not None and process.stdout.readline().strip() == "ready"
    return process, path


def _check_rows(trajectory: Trajectory) -> None:
    y, u = signal_at(trajectory.time)
    np.testing.assert_allclose(np.diff(trajectory.time), DT, rtol=1e-9)
    np.testing.assert_allclose(trajectory.measurements, y, rtol=0, atol=1e-12)
    np.testing.assert_allclose(trajectory.inputs, u, rtol=0, atol=1e-12)


def test_sigkill_loses_at_most_the_last_flush_interval(tmp_path: Path) -> None:
    process, path = _child(tmp_path, "report")
    last_time, last_committed = 0.0, 0
    for line in process.stdout:
        last_time, last_committed = float(line.split()[0]), int(line.split()[1])
        if last_committed >= 150:
            break
    time.sleep(0.05)  # let it write on past the flush before it dies
    process.send_signal(signal.SIGKILL)
    for line in process.stdout.read().splitlines():  # rows it reported before it died
        last_time, last_committed = float(line.split()[0]), int(line.split()[1])
    assert process.wait(timeout=10) == -signal.SIGKILL
    (back,) = read_hdf5(path)
    assert back.metadata["incomplete"] is True
    assert back.n_samples >= last_committed >= 150
    # everything up to the last flush survived, and at most 0.5 s of data time (the interval) was lost
    assert last_time - back.time[-1] <= 0.5 + DT + 1e-9
    _check_rows(back)


def test_sigkill_at_random_moments_leaves_a_readable_file(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    for trial in range(4):
        process, path = _child(tmp_path, "busy")
        time.sleep(float(rng.uniform(0.1, 0.4)))  # killed wherever it happens to be
        os.kill(process.pid, signal.SIGKILL)
        process.wait(timeout=10)
        (back,) = read_hdf5(path)
        assert back.n_samples > 0 and back.metadata["incomplete"] is True, trial
        _check_rows(back)


def test_a_writer_killed_before_its_first_flush_gives_a_clear_error(tmp_path: Path) -> None:
    process, path = _child(tmp_path, "unflushed")
    assert process.wait(timeout=10) == -signal.SIGKILL
    with pytest.raises(DatasetFormatError, match="no rows were committed"):
        read_hdf5(path)


def test_truncated_and_tampered_files_give_clear_errors(tmp_path: Path) -> None:
    t = np.arange(400) * DT
    y, u = signal_at(t)
    path = tmp_path / "log.h5"
    with IncrementalTrajectoryWriter(path, NAMES, INPUTS) as writer:
        writer.append(t, y, u)
    truncated = tmp_path / "truncated.h5"
    truncated.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(DatasetFormatError, match="truncated.h5: not a readable HDF5 file"):
        read_hdf5(truncated)
    # flip one byte of one stored measurement: still a valid number, caught by the checksum
    with h5py.File(path, "r") as file:
        offset = file["trajectories/000000/measurements"].id.get_chunk_info(0).byte_offset
    data = bytearray(path.read_bytes())
    data[offset + 8 * 5] ^= 0x01
    tampered = tmp_path / "tampered.h5"
    tampered.write_bytes(bytes(data))
    with pytest.raises(DatasetFormatError, match="dataset `measurements` does not match its checksum"):
        read_hdf5(tampered)


def test_atomic_writes_leave_the_old_file_on_failure_and_use_the_usual_mode(tmp_path: Path) -> None:
    from ssmpc.datasets import atomic_path

    target = tmp_path / "result.json"
    target.write_text("old")
    with pytest.raises(RuntimeError, match="crash mid-write"):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("crash mid-write")
    assert target.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["result.json"]
    mask = os.umask(0o022)
    try:
        with atomic_path(target) as tmp:
            tmp.write_text("new")
    finally:
        os.umask(mask)
    assert target.read_text() == "new"
    assert target.stat().st_mode & 0o777 == 0o644  # not mkstemp's private 0600
