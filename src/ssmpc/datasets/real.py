"""The real manipulator's measurements: the bundled copy and the reader for their NPZ layout.

The measurements of the SoRoLaser manipulator (MIT licence, see ``ssmpc/data/sorolaser_real/``)
ship with the package; :func:`real_data_path` finds them wherever ssmpc is installed.

``decays.npz`` holds ``decayNN_t`` (s) and ``decayNN_pose`` (samples, 7: x_mm, y_mm, z_mm, q1..q4),
logged at 1 kHz with the ~40 Hz tracker frames held. ``forced.npz`` holds ``runN_t``,
``runN_u`` (samples, 2: y_motor_cmd, z_motor_cmd) and ``runN_pose``, logged at 100 Hz.
Poses are minus the equilibrium pose. Files are opened with ``allow_pickle=False``.
"""

from __future__ import annotations

import os
import re
from importlib import resources
from pathlib import Path

import numpy as np

from ssmpc.datasets.io import ARCHIVE_ERRORS, DatasetFormatError
from ssmpc.datasets.resample import resample_held
from ssmpc.datasets.trajectory import TIP_CHANNELS, Trajectory

__all__ = ["read_real_npz", "real_data_path", "load_real_data", "REAL_POSE_COLUMNS", "REAL_DATASETS"]

REAL_POSE_COLUMNS = ("x_mm", "y_mm", "z_mm", "q1", "q2", "q3", "q4")
_QUATERNION_CHANNELS = ("q1", "q2", "q3", "q4")
_CHANNEL_SETS = ("position", "pose")
REAL_DATASETS = ("decays", "forced")


def real_data_path(name: str | None = None) -> Path:
    """Path of the bundled real measurements: the folder, or ``decays.npz`` / ``forced.npz``.

    >>> real_data_path("decays").name
    'decays.npz'
    """
    folder = Path(str(resources.files("ssmpc") / "data" / "sorolaser_real"))
    if name is None:
        return folder
    if name not in REAL_DATASETS:
        raise ValueError(f"`name` must be None or one of {REAL_DATASETS}; received {name!r}")
    path = folder / f"{name}.npz"
    if not path.exists():
        raise FileNotFoundError(
            f"the bundled real data file {path} is missing: reinstall ssmpc (it ships in ssmpc/data)"
        )
    return path


def load_real_data(channels: str = "position") -> tuple[list[Trajectory], list[Trajectory]]:
    """The bundled real decays and forced runs, resampled to the tracker rate."""
    return (
        read_real_npz(real_data_path("decays"), channels=channels),
        read_real_npz(real_data_path("forced"), channels=channels),
    )


def read_real_npz(
    path: str | os.PathLike[str],
    channels: str = "position",
    resample: bool = True,
    rate_hz: float | None = None,
) -> list[Trajectory]:
    """Read decays or forced runs of the real manipulator.

    Parameters
    ----------
    channels : ``"position"`` (tip_x, tip_y, tip_z in mm) or ``"pose"`` (plus q1..q4).
    resample : recover the held tracker frames and resample uniformly (needed before
        differentiating); ``False`` returns the log as recorded.
    rate_hz : resampling rate; ``None`` uses the frame rate detected in each record.
    """
    path = Path(path)
    if channels not in _CHANNEL_SETS:
        raise ValueError(f"`channels` must be one of {_CHANNEL_SETS}; received {channels!r}")
    if not isinstance(resample, bool):
        raise TypeError(f"`resample` must be True or False; received {resample!r}")
    if rate_hz is not None and (
        isinstance(rate_hz, bool)
        or not isinstance(rate_hz, int | float)
        or not (np.isfinite(rate_hz) and rate_hz > 0)
    ):
        raise ValueError(f"`rate_hz` must be None or a positive number of Hz; received {rate_hz!r}")
    if not path.exists():
        raise FileNotFoundError(f"dataset file not found: {path}")
    try:
        archive = np.load(path, allow_pickle=False)
    except ARCHIVE_ERRORS as error:
        raise DatasetFormatError(f"{path}: not a readable NPZ archive ({error})") from error
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise DatasetFormatError(f"{path}: a single .npy array, not an NPZ archive of named arrays")
    with archive:
        keys = set(archive.files)
        names = sorted({m.group(1) for k in keys if (m := re.fullmatch(r"(.+)_pose", k))})
        if not names:
            raise DatasetFormatError(
                f"{path}: no `<name>_pose` arrays; expected the sorolaser_real layout "
                f"(decayNN_t/decayNN_pose or runN_t/runN_u/runN_pose); received keys {sorted(keys)}"
            )
        trajectories = []
        for name in names:
            where = f"{path}: record `{name}`"
            if f"{name}_t" not in keys:
                raise DatasetFormatError(f"{where}: array `{name}_t` is missing")
            try:
                time = np.asarray(archive[f"{name}_t"], dtype=float)
                pose = np.asarray(archive[f"{name}_pose"], dtype=float)
                inputs = np.asarray(archive[f"{name}_u"], dtype=float) if f"{name}_u" in keys else None
            except ARCHIVE_ERRORS as error:
                raise DatasetFormatError(f"{where}: damaged array ({error})") from error
            if pose.ndim != 2 or pose.shape[1] != len(REAL_POSE_COLUMNS):
                raise DatasetFormatError(
                    f"{where}: `{name}_pose` must be (samples, {len(REAL_POSE_COLUMNS)}); "
                    f"received shape {pose.shape}"
                )
            if not np.all(np.isfinite(pose)):
                sample, column = (int(i) for i in np.argwhere(~np.isfinite(pose))[0])
                raise DatasetFormatError(
                    f"{where}: `{name}_pose` must be finite; received {pose[sample, column]} at sample "
                    f"{sample}, column {REAL_POSE_COLUMNS[column]}"
                )
            if inputs is not None and (inputs.ndim != 2 or inputs.shape[0] != pose.shape[0]):
                raise DatasetFormatError(
                    f"{where}: `{name}_u` must be (samples, inputs) with {pose.shape[0]} samples; "
                    f"received shape {inputs.shape}"
                )
            if channels == "position":
                measurements, measurement_names = pose[:, :3], TIP_CHANNELS
            else:
                measurements, measurement_names = pose, TIP_CHANNELS + _QUATERNION_CHANNELS
            input_names = ()
            if inputs is not None:
                input_names = (
                    tuple(str(c) for c in archive["input_columns"]) if "input_columns" in keys else ()
                )
            units = {n: "mm" for n in TIP_CHANNELS} | {n: "1" for n in _QUATERNION_CHANNELS}
            units |= {n: "motor units" for n in input_names}
            kind = "decay" if name.startswith("decay") else "forced"
            try:
                trajectory = Trajectory(
                    time=time,
                    measurements=measurements,
                    inputs=inputs,
                    measurement_names=measurement_names,
                    input_names=input_names,
                    units={n: units[n] for n in (*measurement_names, *input_names) if n in units},
                    metadata={
                        "kind": kind,
                        "name": name,
                        "source": str(path),
                        "design": "sorolaser_real",
                        "relative_to_equilibrium": True,
                        "log_rate_hz": 1.0 / float(np.median(np.diff(time)))
                        if time.ndim == 1 and time.size >= 2
                        else None,
                    },
                )
            except ValueError as error:
                raise DatasetFormatError(f"{where}: {error}") from error
            if resample:
                try:
                    trajectory = resample_held(trajectory, rate_hz=rate_hz)
                except ValueError as error:
                    raise DatasetFormatError(f"{where}: {error}") from error
            trajectories.append(trajectory)
    return trajectories
