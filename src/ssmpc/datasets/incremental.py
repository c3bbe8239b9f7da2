"""Crash-safe experiment logs: an HDF5 trajectory written row by row.

:class:`IncrementalTrajectoryWriter` writes the schema of :func:`ssmpc.datasets.write_hdf5` (one
trajectory, group ``trajectories/000000``) with resizable, chunked datasets, so
:func:`ssmpc.datasets.read_hdf5` reads the file while it is being written and after a crash.

Rows are buffered in memory and committed to the file whenever the buffer spans
``flush_interval_s`` of *data* time (1 s by default): the datasets are resized, the rows
written and the file flushed, then the committed row count is stored in the group attribute
``rows`` and the file flushed again (so a count never reaches the file before its rows).
Between commits the file on disk is not touched, so a crash (even ``SIGKILL``) loses at most the
rows of the last ``flush_interval_s`` and leaves a file that reads up to the last commit. While
the writer is open the root attribute ``writer_state`` is ``"open"``; :meth:`close` commits the
rest, stores the SHA-256 checksums of the arrays (checked by the reader) and sets it to
``"closed"``. A file read while ``"open"`` gets ``metadata["incomplete"] = True``. A writer left
by an exception (the ``with`` block raised, or :meth:`close` with ``aborted=``) commits what it has
and sets ``"aborted"`` with the reason in the root attribute ``aborted_reason``: its trajectory
reads with ``metadata["incomplete"] = True`` and ``metadata["aborted"]`` = the reason, so a fit can
refuse a run that stopped half-way (``ssmpc fit`` does).
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import h5py
import numpy as np

from ssmpc.datasets.io import FORMAT_NAME, SCHEMA_VERSION, dumps_json

__all__ = ["IncrementalTrajectoryWriter"]

_TRAJECTORY = "trajectories/000000"


def _names(field: str, names: Sequence[str]) -> tuple[str, ...]:
    if isinstance(names, str) or not isinstance(names, Sequence):
        raise TypeError(f"`{field}` must be a sequence of strings; received {names!r}")
    out = tuple(names)
    for name in out:
        if not isinstance(name, str) or not name:
            raise ValueError(f"`{field}` must hold non-empty strings; received {out!r}")
    if len(set(out)) != len(out):
        raise ValueError(f"`{field}` must be unique; received {out!r}")
    return out


class IncrementalTrajectoryWriter:
    """Append rows of one trajectory to an ssmpc HDF5 file, committing every ``flush_interval_s``.

    Parameters
    ----------
    path : the ``.h5``/``.hdf5`` file to create (an existing file is replaced).
    measurement_names : one name per measurement column.
    input_names : one name per input column; empty for a log without inputs.
    units, metadata : as in :class:`~ssmpc.datasets.Trajectory` (JSON-serialisable).
    dataset_metadata : root metadata of the file (as ``write_hdf5``'s ``metadata``).
    flush_interval_s : commit when the buffered rows span this much data time (s), > 0.
    chunk_rows : rows per HDF5 chunk.

    Use as a context manager, or call :meth:`close`; ``append(time, measurements, inputs)``
    takes one row (``time`` a number) or a block (``time`` of shape (rows,)).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        measurement_names: Sequence[str],
        input_names: Sequence[str] = (),
        units: Mapping[str, str] | None = None,
        metadata: Mapping[str, Any] | None = None,
        dataset_metadata: Mapping[str, Any] | None = None,
        flush_interval_s: float = 1.0,
        chunk_rows: int = 256,
    ) -> None:
        self.path = Path(path)
        if self.path.suffix.lower() not in (".h5", ".hdf5"):
            raise ValueError(f"`path` must end in .h5 or .hdf5; received {self.path.name!r}")
        self.measurement_names = _names("measurement_names", measurement_names)
        self.input_names = _names("input_names", input_names)
        if not self.measurement_names:
            raise ValueError("`measurement_names` must name at least one channel; received none")
        if (
            isinstance(flush_interval_s, bool)
            or not isinstance(flush_interval_s, int | float)
            or not (math.isfinite(flush_interval_s) and flush_interval_s > 0)
        ):
            raise ValueError(
                f"`flush_interval_s` must be a positive number of s; received {flush_interval_s!r}"
            )
        if isinstance(chunk_rows, bool) or not isinstance(chunk_rows, int) or chunk_rows < 1:
            raise ValueError(f"`chunk_rows` must be an integer >= 1; received {chunk_rows!r}")
        self.flush_interval_s = float(flush_interval_s)
        self._n_channels, self._n_inputs = len(self.measurement_names), len(self.input_names)
        self._buffer: list[tuple[np.ndarray, np.ndarray, np.ndarray | None]] = []
        self._buffer_start: float | None = None
        self._last_time = -math.inf
        self._rows = 0
        self._hashes = {"time": hashlib.sha256(), "measurements": hashlib.sha256()}
        if self._n_inputs:
            self._hashes["inputs"] = hashlib.sha256()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: h5py.File | None = h5py.File(self.path, "w")
        try:
            file = self._file
            file.attrs["format"] = FORMAT_NAME
            file.attrs["schema_version"] = SCHEMA_VERSION
            file.attrs["metadata"] = dumps_json(dict(dataset_metadata or {}))
            file.attrs["writer_state"] = "open"
            item = file.create_group(_TRAJECTORY)
            item.create_dataset("time", shape=(0,), maxshape=(None,), chunks=(chunk_rows,), dtype="<f8")
            item.create_dataset(
                "measurements",
                shape=(0, self._n_channels),
                maxshape=(None, self._n_channels),
                chunks=(chunk_rows, self._n_channels),
                dtype="<f8",
            )
            if self._n_inputs:
                item.create_dataset(
                    "inputs",
                    shape=(0, self._n_inputs),
                    maxshape=(None, self._n_inputs),
                    chunks=(chunk_rows, self._n_inputs),
                    dtype="<f8",
                )
            item.attrs["measurement_names"] = dumps_json(list(self.measurement_names))
            item.attrs["input_names"] = dumps_json(list(self.input_names))
            item.attrs["units"] = dumps_json(dict(units or {}))
            self._metadata = dict(metadata or {})
            item.attrs["metadata"] = dumps_json(self._metadata)
            item.attrs["rows"] = 0
            file.flush()
        except BaseException:
            self._file.close()
            self._file = None
            raise
        self._item = self._file[_TRAJECTORY]

    # ------------------------------------------------------------------ writing
    @property
    def n_samples(self) -> int:
        """Rows appended so far (committed and buffered)."""
        return self._rows + sum(block[0].size for block in self._buffer)

    @property
    def n_committed(self) -> int:
        """Rows already in the file (what a crash now would keep)."""
        return self._rows

    @property
    def closed(self) -> bool:
        return self._file is None

    def append(self, time: Any, measurements: Any, inputs: Any = None) -> None:
        """Append one row (``time`` a number) or a block of rows (``time`` (rows,)).

        ``measurements`` (channels,) or (rows, channels), NaN allowed (a dropped frame), inf not;
        ``inputs`` (inputs,) or (rows, inputs), finite, required iff the log has inputs.
        Time stamps must be finite and strictly increase over all appended rows.
        """
        if self._file is None:
            raise ValueError(f"{self.path}: the writer is closed; no more rows can be appended")
        t = np.atleast_1d(np.asarray(time, dtype=float))
        if t.ndim != 1:
            raise ValueError(f"`time` must be a number or (rows,); received shape {t.shape}")
        rows = t.size
        y = np.asarray(measurements, dtype=float)
        y = y.reshape(1, -1) if y.ndim == 1 and np.ndim(time) == 0 else y
        if y.shape != (rows, self._n_channels):
            raise ValueError(
                f"`measurements` must have shape {(rows, self._n_channels)} for {rows} time stamps; "
                f"received {y.shape}"
            )
        u = None
        if self._n_inputs:
            if inputs is None:
                raise ValueError(f"`inputs` must be given: this log has inputs {list(self.input_names)}")
            u = np.asarray(inputs, dtype=float)
            u = u.reshape(1, -1) if u.ndim == 1 and np.ndim(time) == 0 else u
            if u.shape != (rows, self._n_inputs):
                raise ValueError(
                    f"`inputs` must have shape {(rows, self._n_inputs)} for {rows} time stamps; "
                    f"received {u.shape}"
                )
            if not np.all(np.isfinite(u)):
                raise ValueError(f"`inputs` must be finite; received {u[~np.isfinite(u)][0]}")
        elif inputs is not None:
            raise ValueError("`inputs` must be None: this log was created without `input_names`")
        if rows == 0:
            return
        if not np.all(np.isfinite(t)):
            raise ValueError(f"`time` must be finite; received {t[~np.isfinite(t)][0]}")
        steps = np.diff(np.concatenate([[self._last_time], t]))
        if np.any(steps <= 0):
            k = int(np.flatnonzero(steps <= 0)[0])
            previous = self._last_time if k == 0 else t[k - 1]
            raise ValueError(f"`time` must be strictly increasing; received {t[k]} after {previous}")
        if np.any(np.isinf(y)):
            raise ValueError("`measurements` must not hold inf (NaN marks a dropped frame)")
        self._buffer.append((t.copy(), y.copy(), None if u is None else u.copy()))
        self._last_time = float(t[-1])
        if self._buffer_start is None:
            self._buffer_start = float(t[0])
        if self._last_time - self._buffer_start >= self.flush_interval_s:
            self.flush()

    def flush(self) -> None:
        """Commit the buffered rows to the file now."""
        if self._file is None or not self._buffer:
            return
        t = np.concatenate([b[0] for b in self._buffer])
        y = np.vstack([b[1] for b in self._buffer])
        u = np.vstack([b[2] for b in self._buffer]) if self._n_inputs else None
        start, stop = self._rows, self._rows + t.size
        item = self._item
        for name, block in (("time", t), ("measurements", y), ("inputs", u)):
            if block is None:
                continue
            block = np.ascontiguousarray(block, dtype="<f8")
            item[name].resize(stop, axis=0)
            item[name][start:stop] = block
            self._hashes[name].update(block.tobytes())
        # two phases: the rows reach the file (the OS keeps what a killed process wrote) before the
        # count that makes them visible; one flush may write the count first (HDF5 does not order them)
        self._file.flush()
        item.attrs["rows"] = stop
        self._file.flush()
        self._rows = stop
        self._buffer, self._buffer_start = [], None

    def update_metadata(self, **values: Any) -> None:
        """Add ``values`` (JSON-serialisable) to the trajectory's metadata (e.g. what is known only
        at the end of a run); written with the next commit."""
        if self._file is None:
            raise ValueError(f"{self.path}: the writer is closed; its metadata can no longer change")
        self._metadata = dict(self._metadata, **values)
        self._item.attrs["metadata"] = dumps_json(self._metadata)

    def close(self, aborted: str | None = None) -> Path:
        """Commit the rest, store checksums, mark the file closed (or ``aborted``, with that reason:
        the run stopped before its end); returns the path."""
        if self._file is None:
            return self.path
        try:
            self.flush()
            self._item.attrs["checksums"] = dumps_json({k: h.hexdigest() for k, h in self._hashes.items()})
            if aborted is not None:
                self._file.attrs["aborted_reason"] = str(aborted) or "aborted"
            self._file.attrs["writer_state"] = "closed" if aborted is None else "aborted"
            self._file.flush()
        finally:
            self._file.close()
            self._file = None
        return self.path

    def __enter__(self) -> IncrementalTrajectoryWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close(None if exc_type is None else f"{exc_type.__name__}: {exc}")

    def __repr__(self) -> str:
        state = "closed" if self.closed else "open"
        return f"IncrementalTrajectoryWriter({str(self.path)!r}, {self.n_samples} rows, {state})"
