"""The one trajectory type used everywhere in ssmpc.

Axis convention (stated once, used everywhere): arrays are ``(samples, channels)``.
Units: time in s, positions in mm, tensions in N, unless a trajectory's ``units`` say otherwise.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = ["Trajectory", "TIP_CHANNELS", "TIP2_CHANNELS"]

#: Measurement channel names of the tip feature point (the one the tracking error is about).
TIP_CHANNELS = ("tip_x", "tip_y", "tip_z")
#: Channel names of the second feature point, 1 mm behind the tip along the fibre axis.
TIP2_CHANNELS = ("tip2_x", "tip2_y", "tip2_z")


def _as_float(name: str, values: Any) -> np.ndarray:
    """``values`` as a float array; complex, string and object values are rejected naming ``name``."""
    raw = np.asarray(values)
    if raw.dtype.kind not in "biuf":
        if raw.dtype.kind == "O":
            try:
                return np.asarray(values, dtype=float)
            except (TypeError, ValueError) as error:
                raise ValueError(f"`{name}` must hold real numbers; received {error}") from error
        raise ValueError(f"`{name}` must hold real numbers; received dtype {raw.dtype}")
    return np.asarray(raw, dtype=float)


def _as_2d(name: str, values: Any, samples: int | None) -> np.ndarray:
    array = _as_float(name, values)
    if array.ndim == 1:
        array = array[:, None]
    if array.ndim != 2:
        raise ValueError(f"`{name}` must be (samples, channels); received shape {array.shape}")
    if samples is not None and array.shape[0] != samples:
        raise ValueError(
            f"`{name}` must have one row per time stamp ({samples}); received {array.shape[0]} rows"
        )
    return array


@dataclasses.dataclass(frozen=True, eq=False)
class Trajectory:
    """A time series of measurements, optionally with the inputs applied at each sample.

    Parameters
    ----------
    time : (samples,) strictly increasing time stamps in s.
    measurements : (samples, channels). NaN marks a dropped sensor frame; inf is never allowed.
    inputs : (samples, inputs) or None. The input held from ``time[k]`` to ``time[k+1]``.
    measurement_names, input_names : one name per column.
    units : channel name -> unit string.
    metadata : free-form JSON-serialisable facts (design, seed, kind, sample_rate_hz, ...).
    """

    time: np.ndarray
    measurements: np.ndarray
    inputs: np.ndarray | None = None
    measurement_names: tuple[str, ...] = ()
    input_names: tuple[str, ...] = ()
    units: Mapping[str, str] = dataclasses.field(default_factory=dict)
    metadata: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        time = _as_float("time", self.time)
        if time.ndim != 1:
            raise ValueError(f"`time` must be one-dimensional; received shape {time.shape}")
        if time.size < 1:
            raise ValueError("`time` must hold at least one sample; received 0")
        if not np.all(np.isfinite(time)):
            bad = int(np.flatnonzero(~np.isfinite(time))[0])
            raise ValueError(f"`time` must be finite; received {time[bad]} at sample {bad}")
        steps = np.diff(time)
        if np.any(steps <= 0):
            bad = int(np.flatnonzero(steps <= 0)[0])
            raise ValueError(
                "`time` must be strictly increasing; received "
                f"{time[bad]} then {time[bad + 1]} at samples {bad}, {bad + 1}"
            )
        measurements = _as_2d("measurements", self.measurements, time.size)
        if np.any(np.isinf(measurements)):
            bad = tuple(int(i) for i in np.argwhere(np.isinf(measurements))[0])
            raise ValueError(f"`measurements` must not hold inf; received inf at (sample, channel) {bad}")
        inputs = None
        if self.inputs is not None:
            inputs = _as_2d("inputs", self.inputs, time.size)
            if not np.all(np.isfinite(inputs)):
                bad = tuple(int(i) for i in np.argwhere(~np.isfinite(inputs))[0])
                raise ValueError(f"`inputs` must be finite; received {inputs[bad]} at (sample, input) {bad}")
        measurement_names = tuple(self.measurement_names) or tuple(
            f"y{i}" for i in range(measurements.shape[1])
        )
        if len(measurement_names) != measurements.shape[1]:
            raise ValueError(
                f"`measurement_names` must name {measurements.shape[1]} channels; "
                f"received {len(measurement_names)}: {measurement_names}"
            )
        n_inputs = 0 if inputs is None else inputs.shape[1]
        input_names = tuple(self.input_names) or tuple(f"u{i}" for i in range(n_inputs))
        if len(input_names) != n_inputs:
            raise ValueError(
                f"`input_names` must name {n_inputs} inputs; received {len(input_names)}: {input_names}"
            )
        for names, field in ((measurement_names, "measurement_names"), (input_names, "input_names")):
            if not all(isinstance(n, str) and n for n in names):
                raise TypeError(f"`{field}` must hold non-empty strings; received {names}")
            if len(set(names)) != len(names):
                raise ValueError(f"`{field}` must be unique; received {names}")
        for field, value in (("time", time), ("measurements", measurements), ("inputs", inputs)):
            if value is not None:
                value.setflags(write=False)
            object.__setattr__(self, field, value)
        object.__setattr__(self, "measurement_names", measurement_names)
        object.__setattr__(self, "input_names", input_names)
        object.__setattr__(self, "units", dict(self.units))
        object.__setattr__(self, "metadata", dict(self.metadata))

    # ------------------------------------------------------------------ views
    @property
    def n_samples(self) -> int:
        return int(self.time.size)

    @property
    def n_channels(self) -> int:
        return int(self.measurements.shape[1])

    @property
    def n_inputs(self) -> int:
        return 0 if self.inputs is None else int(self.inputs.shape[1])

    @property
    def duration(self) -> float:
        return float(self.time[-1] - self.time[0])

    @property
    def sample_period(self) -> float:
        """Median time step in s."""
        if self.n_samples < 2:
            raise ValueError("a trajectory with one sample has no sample period")
        return float(np.median(np.diff(self.time)))

    def is_uniform(self, rtol: float = 1e-3) -> bool:
        """True when every time step is within ``rtol`` of the median step."""
        if self.n_samples < 3:
            return True
        steps = np.diff(self.time)
        return bool(np.all(np.abs(steps - np.median(steps)) <= rtol * np.median(steps)))

    def channels(self, names: Sequence[str]) -> np.ndarray:
        """The measurement columns with the given names, in that order."""
        missing = [n for n in names if n not in self.measurement_names]
        if missing:
            raise KeyError(
                f"channels {missing} not in this trajectory; it has {list(self.measurement_names)}"
            )
        return self.measurements[:, [self.measurement_names.index(n) for n in names]]

    @property
    def tip(self) -> np.ndarray:
        """(samples, 3) tip feature point in mm."""
        return self.channels(TIP_CHANNELS)

    def replace(self, **changes: Any) -> Trajectory:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def slice(self, start: int | None = None, stop: int | None = None) -> Trajectory:
        """Samples ``start:stop`` as a new trajectory."""
        window = slice(start, stop)
        return self.replace(
            time=self.time[window],
            measurements=self.measurements[window],
            inputs=None if self.inputs is None else self.inputs[window],
        )

    def select(self, names: Sequence[str]) -> Trajectory:
        """Only the named measurement channels."""
        return self.replace(measurements=self.channels(names), measurement_names=tuple(names))

    def __repr__(self) -> str:
        kind = self.metadata.get("kind", "trajectory")
        return (
            f"Trajectory({kind!s}, {self.n_samples} samples over {self.duration:.3g} s, "
            f"{self.n_channels} channels, {self.n_inputs} inputs)"
        )
