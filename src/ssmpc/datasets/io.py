"""Reading and writing datasets (lists of trajectories).

Formats
-------
* **HDF5** (``.h5``, ``.hdf5``), ssmpc's own. Root attributes ``format = "ssmpc-dataset"``,
  ``schema_version`` (see :data:`SCHEMA_VERSION`) and ``metadata`` (JSON). Group
  ``trajectories/NNNNNN`` per trajectory with datasets ``time`` (samples,),
  ``measurements`` (samples, channels), optional ``inputs`` (samples, inputs), and attributes
  ``measurement_names``, ``input_names``, ``units``, ``metadata`` (all JSON). Optional (schema 1
  stays readable without them): group attribute ``checksums`` (JSON: array name -> SHA-256 of its
  little-endian float64 bytes, verified on read), and for logs written by
  :class:`~ssmpc.datasets.IncrementalTrajectoryWriter` the group attribute ``rows`` (rows committed)
  and the root attribute ``writer_state`` (``"open"`` until the writer closes).
* **CSV** (``.csv``): a header row; column ``time``; an optional ``trajectory`` column
  (integer id) splitting the file into several trajectories; input columns are named
  ``input:NAME``; every other column is a measurement channel.
* **Real NPZ** (``.npz``): the layout of the bundled real data (``ssmpc/data/sorolaser_real``, see
  its README), read by
  :func:`ssmpc.datasets.real.read_real_npz`.

Writers are atomic: they write a temporary file beside the target and rename it.
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
import tokenize
import warnings
import zipfile
import zlib
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ssmpc.datasets.trajectory import Trajectory
from ssmpc.io import atomic_path

__all__ = [
    "SCHEMA_VERSION",
    "DatasetFormatError",
    "atomic_path",
    "dumps_json",
    "read_trajectories",
    "write_trajectories",
    "read_hdf5",
    "write_hdf5",
    "read_csv",
    "write_csv",
    "read_dataset_metadata",
]

SCHEMA_VERSION = 1
FORMAT_NAME = "ssmpc-dataset"


class DatasetFormatError(ValueError):
    """A dataset file is malformed, truncated, or of an unknown version."""


#: What reading a damaged zip/NPZ archive can raise (zipfile and zlib do not wrap their errors).
ARCHIVE_ERRORS: tuple[type[BaseException], ...] = (
    OSError,
    ValueError,
    EOFError,
    KeyError,
    NotImplementedError,
    RuntimeError,
    MemoryError,  # a damaged header can claim a huge shape
    SyntaxError,  # the .npy header is a Python literal
    struct.error,
    tokenize.TokenError,
    zipfile.BadZipFile,
    zlib.error,
)


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"metadata value of type {type(value).__name__} is not JSON-serialisable: {value!r}")


def dumps_json(value: Any) -> str:
    """``value`` as the sorted JSON text stored in the files' attributes."""
    return json.dumps(value, default=_json_default, sort_keys=True)


# ---------------------------------------------------------------------------------- HDF5
def _digest(values: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(values, dtype="<f8").tobytes()).hexdigest()


def _checksums(time: np.ndarray, measurements: np.ndarray, inputs: np.ndarray | None) -> dict[str, str]:
    """SHA-256 of each array's little-endian float64 bytes (the group attribute ``checksums``)."""
    out = {"time": _digest(time), "measurements": _digest(measurements)}
    if inputs is not None:
        out["inputs"] = _digest(inputs)
    return out


def write_hdf5(
    path: str | os.PathLike[str],
    trajectories: Sequence[Trajectory],
    metadata: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``trajectories`` to an ssmpc HDF5 dataset at ``path`` (atomically)."""
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as file:
            file.attrs["format"] = FORMAT_NAME
            file.attrs["schema_version"] = SCHEMA_VERSION
            file.attrs["metadata"] = dumps_json(dict(metadata or {}))
            group = file.create_group("trajectories")
            for index, trajectory in enumerate(trajectories):
                item = group.create_group(f"{index:06d}")
                item.create_dataset("time", data=trajectory.time)
                item.create_dataset("measurements", data=trajectory.measurements)
                if trajectory.inputs is not None:
                    item.create_dataset("inputs", data=trajectory.inputs)
                item.attrs["measurement_names"] = dumps_json(list(trajectory.measurement_names))
                item.attrs["input_names"] = dumps_json(list(trajectory.input_names))
                item.attrs["units"] = dumps_json(dict(trajectory.units))
                item.attrs["metadata"] = dumps_json(dict(trajectory.metadata))
                item.attrs["checksums"] = dumps_json(
                    _checksums(trajectory.time, trajectory.measurements, trajectory.inputs)
                )
    return Path(path)


def _plain(value: Any) -> Any:
    """HDF5 attributes come back as NumPy scalars or bytes; make them plain Python values."""
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value.item() if isinstance(value, np.generic) else value


def _open_checked(path: Path) -> h5py.File:
    if path.is_dir():
        raise DatasetFormatError(f"{path}: is a directory, not an HDF5 dataset file")
    try:
        file = h5py.File(path, "r")
    except OSError as error:
        raise DatasetFormatError(f"{path}: not a readable HDF5 file ({error})") from error
    try:
        fmt = _plain(file.attrs.get("format"))
        version = _plain(file.attrs.get("schema_version"))
    except (OSError, RuntimeError, KeyError, TypeError) as error:
        file.close()
        raise DatasetFormatError(f"{path}: damaged HDF5 file ({error})") from error
    if fmt != FORMAT_NAME:
        file.close()
        raise DatasetFormatError(f"{path}: attribute `format` must be {FORMAT_NAME!r}; received {fmt!r}")
    if isinstance(version, bool) or version != SCHEMA_VERSION:
        file.close()
        raise DatasetFormatError(
            f"{path}: `schema_version` must be {SCHEMA_VERSION}; received {version!r} "
            "(written by another version of ssmpc)"
        )
    return file


#: expected JSON type of each attribute: (python type, description)
_ATTR_TYPES: dict[str, tuple[type, str]] = {
    "metadata": (dict, "a JSON object"),
    "units": (dict, "a JSON object"),
    "checksums": (dict, "a JSON object"),
    "measurement_names": (list, "a JSON list of strings"),
    "input_names": (list, "a JSON list of strings"),
}


def _json_attr(path: Path, node: h5py.Group, name: str, default: Any) -> Any:
    raw = _plain(node.attrs.get(name))
    if raw is None:
        return default
    try:
        value = json.loads(raw)
    except (TypeError, json.JSONDecodeError) as error:
        raise DatasetFormatError(f"{path}: attribute `{name}` of {node.name} is not valid JSON") from error
    kind, what = _ATTR_TYPES.get(name, (object, "JSON"))
    if not isinstance(value, kind) or (kind is list and not all(isinstance(v, str) and v for v in value)):
        raise DatasetFormatError(
            f"{path}: attribute `{name}` of {node.name} must be {what}; received {str(raw)[:80]!r}"
        )
    return value


def read_dataset_metadata(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The root metadata of an ssmpc HDF5 dataset."""
    path = Path(path)
    with _open_checked(path) as file, _damaged(path):
        return dict(_json_attr(path, file, "metadata", {}))


@contextmanager
def _damaged(path: Path) -> Iterator[None]:
    """Low-level HDF5 failures (a corrupted object header, B-tree, heap) as one clear error."""
    try:
        yield
    except (OSError, RuntimeError, KeyError, TypeError) as error:
        raise DatasetFormatError(f"{path}: damaged HDF5 file ({error})") from error


def _numeric(where: str, node: Any, name: str, rows: int | None) -> np.ndarray:
    if not isinstance(node, h5py.Dataset):
        raise DatasetFormatError(f"{where}: `{name}` must be a dataset; received a {type(node).__name__}")
    if node.dtype.kind not in "fiu":
        raise DatasetFormatError(
            f"{where}: dataset `{name}` must hold real numbers; received dtype {node.dtype}"
        )
    values = node[()] if rows is None else node[:rows]
    return np.asarray(values, dtype=float)


def _read_group(path: Path, key: str, item: Any, incomplete: bool) -> Trajectory:
    where = f"{path}: trajectory {key}"
    if not isinstance(item, h5py.Group):
        raise DatasetFormatError(f"{where}: must be a group; received a {type(item).__name__}")
    for required in ("time", "measurements"):
        if required not in item:
            raise DatasetFormatError(f"{where}: dataset `{required}` is missing")
    rows = None
    if incomplete:
        # a writer that has not closed (crashed, or still running): read what it committed
        committed = _plain(item.attrs.get("rows"))
        lengths = [
            item[n].shape[0] for n in ("time", "measurements", "inputs") if n in item and item[n].shape
        ]
        rows = min(lengths + ([int(committed)] if isinstance(committed, int) else []))
        if rows == 0:
            raise DatasetFormatError(
                f"{where}: no rows were committed (the writer stopped before its first flush)"
            )
    try:
        time = _numeric(where, item["time"], "time", rows)
        measurements = _numeric(where, item["measurements"], "measurements", rows)
        inputs = _numeric(where, item["inputs"], "inputs", rows) if "inputs" in item else None
        metadata = _json_attr(path, item, "metadata", {})
        if incomplete:
            metadata = dict(metadata, incomplete=True)
        trajectory = Trajectory(
            time=time,
            measurements=measurements,
            inputs=inputs,
            measurement_names=tuple(_json_attr(path, item, "measurement_names", [])),
            input_names=tuple(_json_attr(path, item, "input_names", [])),
            units=_json_attr(path, item, "units", {}),
            metadata=metadata,
        )
        # contents first (a specific message), then the checksums (an edit that is still valid data)
        checksums = _json_attr(path, item, "checksums", {})
        for name, values in (("time", time), ("measurements", measurements), ("inputs", inputs)):
            if name in checksums and (values is None or _digest(values) != checksums[name]):
                raise DatasetFormatError(
                    f"{where}: dataset `{name}` does not match its checksum (damaged or edited)"
                )
        return trajectory
    except DatasetFormatError:
        raise
    except (OSError, KeyError, TypeError) as error:
        raise DatasetFormatError(f"{where}: damaged ({error})") from error
    except ValueError as error:
        raise DatasetFormatError(f"{where}: {error}") from error


def read_hdf5(path: str | os.PathLike[str]) -> list[Trajectory]:
    """Read every trajectory of an ssmpc HDF5 dataset.

    A file whose :class:`~ssmpc.datasets.IncrementalTrajectoryWriter` has not closed (root
    attribute ``writer_state = "open"``: a crash, or a run still going) is read up to the last
    committed row and its trajectories get ``metadata["incomplete"] = True``; one the writer left
    ``"aborted"`` (the run stopped before its end) is read whole, with ``incomplete = True`` and
    ``metadata["aborted"]`` = the reason. Stored checksums are verified.
    """
    path = Path(path)
    trajectories = []
    with _open_checked(path) as file, _damaged(path):
        if "trajectories" not in file:
            raise DatasetFormatError(f"{path}: group `trajectories` is missing")
        group = file["trajectories"]
        if not isinstance(group, h5py.Group):
            raise DatasetFormatError(
                f"{path}: `trajectories` must be a group; received a {type(group).__name__}"
            )
        state = _plain(file.attrs.get("writer_state"))
        incomplete = state in ("open", "aborted")
        aborted = str(_plain(file.attrs.get("aborted_reason")) or "aborted") if state == "aborted" else None
        try:
            keys = sorted(group)
        except (OSError, RuntimeError) as error:
            raise DatasetFormatError(f"{path}: group `trajectories` is damaged ({error})") from error
        for key in keys:
            try:
                item = group[key]
            except (OSError, KeyError, RuntimeError) as error:
                raise DatasetFormatError(f"{path}: trajectory {key}: damaged ({error})") from error
            trajectory = _read_group(path, key, item, incomplete and state == "open")
            if aborted is not None:
                trajectory = trajectory.replace(
                    metadata=dict(trajectory.metadata, incomplete=True, aborted=aborted)
                )
            trajectories.append(trajectory)
    return trajectories


# ----------------------------------------------------------------------------------- CSV
INPUT_PREFIX = "input:"


def write_csv(path: str | os.PathLike[str], trajectories: Sequence[Trajectory]) -> Path:
    """Write trajectories to one CSV file with a ``trajectory`` id column (atomically)."""
    if not trajectories:
        raise ValueError("`trajectories` must hold at least one trajectory; received none")
    first = trajectories[0]
    for index, trajectory in enumerate(trajectories):
        if (trajectory.measurement_names, trajectory.input_names) != (
            first.measurement_names,
            first.input_names,
        ):
            raise ValueError(
                f"CSV needs the same channels in every trajectory; trajectory {index} has "
                f"{trajectory.measurement_names}/{trajectory.input_names}, trajectory 0 has "
                f"{first.measurement_names}/{first.input_names}"
            )
    header = ["trajectory", "time", *first.measurement_names]
    header += [INPUT_PREFIX + name for name in first.input_names]
    blocks = []
    for index, trajectory in enumerate(trajectories):
        columns = [np.full(trajectory.n_samples, index), trajectory.time, trajectory.measurements]
        if trajectory.inputs is not None:
            columns.append(trajectory.inputs)
        blocks.append(np.column_stack(columns))
    with atomic_path(path) as tmp:
        np.savetxt(tmp, np.vstack(blocks), delimiter=",", header=",".join(header), comments="", fmt="%.10g")
    return Path(path)


def read_csv(path: str | os.PathLike[str], metadata: Mapping[str, Any] | None = None) -> list[Trajectory]:
    """Read a CSV file of trajectories (see the module docstring for the columns)."""
    path = Path(path)
    if path.is_dir():
        raise DatasetFormatError(f"{path}: is a directory, not a CSV file")
    try:
        with open(path, encoding="utf-8") as handle:
            header = [name.strip() for name in handle.readline().strip().split(",")]
    except UnicodeDecodeError as error:
        raise DatasetFormatError(f"{path}: not a UTF-8 text CSV file ({error})") from error
    if "time" not in header:
        raise DatasetFormatError(f"{path}: header must have a `time` column; received {header}")
    if any(not name for name in header):
        raise DatasetFormatError(f"{path}: header column {header.index('')} has no name; received {header}")
    if len(set(header)) != len(header):
        repeated = sorted({n for n in header if header.count(n) > 1})
        raise DatasetFormatError(f"{path}: header names must be unique; received {repeated} more than once")
    try:
        with warnings.catch_warnings():  # an empty table is reported below, not warned about
            warnings.simplefilter("ignore", UserWarning)
            table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2, encoding="utf-8")
    except (ValueError, UnicodeDecodeError) as error:
        raise DatasetFormatError(f"{path}: not a numeric CSV table ({error})") from error
    if table.shape[0] == 0:
        raise DatasetFormatError(f"{path}: no data rows below the header")
    if table.shape[1] != len(header):
        raise DatasetFormatError(
            f"{path}: rows must have {len(header)} columns like the header; received {table.shape[1]}"
        )
    column = {name: i for i, name in enumerate(header)}
    input_names = [n[len(INPUT_PREFIX) :] for n in header if n.startswith(INPUT_PREFIX)]
    measurement_names = [
        n for n in header if n not in ("time", "trajectory") and not n.startswith(INPUT_PREFIX)
    ]
    if not measurement_names:
        raise DatasetFormatError(
            f"{path}: header must have at least one measurement column besides time, trajectory and "
            f"{INPUT_PREFIX}*; received {header}"
        )
    ids = table[:, column["trajectory"]] if "trajectory" in column else np.zeros(len(table))
    if not np.all(np.isfinite(ids)):
        raise DatasetFormatError(
            f"{path}: column `trajectory` must hold finite ids; received {ids[~np.isfinite(ids)][0]}"
        )
    trajectories = []
    for ident in dict.fromkeys(ids.tolist()):
        rows = table[ids == ident]
        try:
            trajectories.append(
                Trajectory(
                    time=rows[:, column["time"]],
                    measurements=rows[:, [column[n] for n in measurement_names]],
                    inputs=rows[:, [column[INPUT_PREFIX + n] for n in input_names]] if input_names else None,
                    measurement_names=tuple(measurement_names),
                    input_names=tuple(input_names),
                    metadata=dict(metadata or {}, source=str(path), trajectory_id=ident),
                )
            )
        except ValueError as error:
            raise DatasetFormatError(f"{path}: trajectory {ident:g}: {error}") from error
    return trajectories


# ------------------------------------------------------------------------------ dispatch
def read_trajectories(path: str | os.PathLike[str], **options: Any) -> list[Trajectory]:
    """Read a dataset from any supported format, chosen by the file suffix."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"dataset file not found: {path}")
    suffix = path.suffix.lower()
    if options and suffix in (".h5", ".hdf5", ".csv"):
        raise TypeError(
            f"{path}: options {sorted(options)} apply only to real .npz files (read_real_npz); "
            f"received them for a {suffix} file"
        )
    if suffix in (".h5", ".hdf5"):
        return read_hdf5(path)
    if suffix == ".csv":
        return read_csv(path)
    if suffix == ".npz":
        from ssmpc.datasets.real import read_real_npz

        return read_real_npz(path, **options)
    raise DatasetFormatError(
        f"{path}: unknown dataset suffix {suffix!r}; expected one of .h5, .hdf5, .csv, .npz"
    )


def write_trajectories(
    path: str | os.PathLike[str],
    trajectories: Sequence[Trajectory],
    metadata: Mapping[str, Any] | None = None,
) -> Path:
    """Write a dataset; the format follows the suffix (.h5/.hdf5 or .csv)."""
    suffix = Path(path).suffix.lower()
    if suffix in (".h5", ".hdf5"):
        return write_hdf5(path, trajectories, metadata)
    if suffix == ".csv":
        return write_csv(path, trajectories)
    raise ValueError(f"cannot write datasets with suffix {suffix!r}; expected .h5, .hdf5 or .csv")
