"""Tracker noise from recorded frames, shared by simulated and real records.

White frame noise of standard deviation ``sigma`` gives third differences
``y[k+3] - 3 y[k+2] + 3 y[k+1] - y[k]`` of variance ``20 sigma^2``; smooth motion adds
``A (omega dt)^3`` to them (about 14 % of the amplitude for the 3.3 Hz mode at 40 Hz frames).
The estimate ``median(|third difference|) / 0.6745 / sqrt(20)`` is therefore an upper bound of
``sigma``: exact for a channel at rest, larger when the channel moves. Over several records, the
smallest value per channel (the record in which that channel moved least) is the tightest bound.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ssmpc.datasets.trajectory import Trajectory

__all__ = ["frame_noise_mm", "frame_noise_bound_mm"]

#: median(|N(0, 1)|): turns a median absolute value into a standard deviation
_MAD_TO_STD = 0.6745
#: variance of a third difference of unit white noise (1 + 9 + 9 + 1)
_THIRD_DIFFERENCE_VARIANCE = 20.0


def frame_noise_mm(measurements: np.ndarray) -> np.ndarray:
    """Per-channel upper bound (mm) of the white noise in uniformly sampled frames (samples,
    channels); NaN rows (dropped frames) are skipped with their neighbours."""
    y = np.asarray(measurements, dtype=float)
    if y.ndim != 2 or y.shape[0] < 4:
        raise ValueError(
            f"`measurements` must be (samples >= 4, channels) frames; received shape {y.shape}"
        )
    d = np.diff(y, 3, axis=0)
    estimate = np.full(y.shape[1], np.nan)
    for c in range(y.shape[1]):
        values = d[np.isfinite(d[:, c]), c]
        if values.size:
            estimate[c] = np.median(np.abs(values)) / _MAD_TO_STD / np.sqrt(_THIRD_DIFFERENCE_VARIANCE)
    return estimate


def frame_noise_bound_mm(records: Sequence[Trajectory], channels: int = 3) -> np.ndarray:
    """Tightest per-channel noise bound (mm) over ``records``: the smallest :func:`frame_noise_mm`
    of each of the first ``channels`` channels (the tip position)."""
    if not records:
        raise ValueError("`records` must hold at least one trajectory; received none")
    estimates = np.array([frame_noise_mm(r.measurements[:, :channels]) for r in records])
    return np.nanmin(estimates, axis=0)
