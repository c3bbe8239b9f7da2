"""Tracker noise from recorded frames, shared by simulated and real records.

White frame noise of standard deviation ``sigma`` gives k-th differences of variance
``C(2k, k) sigma^2`` (924 sigma^2 for k = 6). A smooth motion at angular frequency ``omega`` adds
``(2 sin(omega dt / 2))^k`` of its amplitude to them: for the 3.3 Hz mode at 40 Hz frames, 1.8 %
with k = 6 (13 % with k = 3), against a noise gain of sqrt(924) = 30. So the estimate
``median(|k-th difference|) / 0.6745 / sqrt(C(2k, k))`` is unbiased for a channel at rest and
only slightly raised by the bending motion. Per record it scatters by about 25 % for 50-frame
records, so several records are summarised by their median (a minimum would be biased low).
Held samples (a log faster than the tracker, as in the real 1 kHz records) are dropped first, so
the differences are taken between tracker frames.
"""

from __future__ import annotations

from collections.abc import Sequence
from math import comb

import numpy as np

from ssmpc.datasets.resample import frame_starts
from ssmpc.datasets.trajectory import Trajectory

__all__ = [
    "frame_noise_mm",
    "frame_noise_estimate_mm",
    "orientation_noise_rad",
    "orientation_noise_estimate_rad",
    "NOISE_DIFFERENCE_ORDER",
    "REAL_QUATERNION_QUANTUM",
]

#: order of the differences: high enough that the bending motion hardly leaks in
NOISE_DIFFERENCE_ORDER = 6
#: rounding step of the quaternion columns in the real Aurora logs
REAL_QUATERNION_QUANTUM = 1e-4
#: median(|N(0, 1)|): turns a median absolute value into a standard deviation
_MAD_TO_STD = 0.6745


def frame_noise_mm(measurements: np.ndarray, order: int = NOISE_DIFFERENCE_ORDER) -> np.ndarray:
    """Per-channel white-noise estimate (mm) from frames (samples, channels); repeated (held)
    samples are dropped first, and differences that touch a dropped frame (NaN row) are skipped."""
    y = np.asarray(measurements, dtype=float)
    if isinstance(order, bool) or not isinstance(order, int | np.integer) or order < 1:
        raise ValueError(f"`order` must be an integer >= 1; received {order!r}")
    if y.ndim != 2:
        raise ValueError(f"`measurements` must be (samples, channels); received shape {y.shape}")
    finite = np.all(np.isfinite(y), axis=1)
    if np.any(finite):  # drop held repeats of complete frames (dropped frames stay as gaps)
        keep = np.ones(y.shape[0], dtype=bool)
        complete = np.flatnonzero(finite)
        keep[complete] = False
        keep[complete[frame_starts(y[complete])]] = True
        y = y[keep]
    if y.shape[0] < order + 1:
        raise ValueError(
            f"`measurements` must hold at least {order + 1} distinct frames; received {y.shape[0]}"
        )
    d = np.diff(y, order, axis=0)
    gain = np.sqrt(comb(2 * order, order))
    estimate = np.full(y.shape[1], np.nan)
    for c in range(y.shape[1]):
        values = d[np.isfinite(d[:, c]), c]
        if values.size:
            estimate[c] = np.median(np.abs(values)) / _MAD_TO_STD / gain
    return estimate


def frame_noise_estimate_mm(records: Sequence[Trajectory], channels: int = 3) -> np.ndarray:
    """Median over ``records`` of :func:`frame_noise_mm` of the first ``channels`` channels (the
    tip position), per channel (mm)."""
    if not records:
        raise ValueError("`records` must hold at least one trajectory; received none")
    estimates = []
    for i, record in enumerate(records):
        try:
            estimates.append(frame_noise_mm(record.measurements[:, :channels]))
        except ValueError as error:
            raise ValueError(f"record {i} ({record!r}): {error}") from error
    return np.nanmedian(np.array(estimates), axis=0)


def orientation_noise_rad(quaternions: np.ndarray, quantum: float = 0.0) -> float:
    """Orientation noise (rad, standard deviation per rotation axis) from quaternion frames (samples, 4).

    Each component's white noise is estimated as :func:`frame_noise_mm` does (held repeats dropped,
    sixth differences); a log rounded to ``quantum`` adds uniform rounding noise of variance
    ``quantum**2 / 12``, which is subtracted. A small rotation ``dtheta`` moves a unit quaternion by
    ``0.5 E dtheta`` with ``E`` (4, 3) orthonormal columns, so isotropic noise ``sigma`` per axis gives
    component variances summing to ``0.75 sigma**2``: ``sigma = sqrt(4/3 * sum of variances)``.
    """
    q = np.asarray(quaternions, dtype=float)
    if q.ndim != 2 or q.shape[1] != 4:
        raise ValueError(f"`quaternions` must be (samples, 4); received shape {q.shape}")
    if not (isinstance(quantum, int | float) and np.isfinite(quantum) and quantum >= 0):
        raise ValueError(f"`quantum` must be a number >= 0; received {quantum!r}")
    per_component = frame_noise_mm(q)
    variance = np.clip(per_component**2 - quantum**2 / 12.0, 0.0, None)
    return float(np.sqrt(4.0 / 3.0 * np.nansum(variance)))


def orientation_noise_estimate_rad(
    records: Sequence[Trajectory], columns: Sequence[str] = ("q1", "q2", "q3", "q4"), quantum: float = 0.0
) -> float:
    """Median over ``records`` of :func:`orientation_noise_rad` of their quaternion ``columns``."""
    if not records:
        raise ValueError("`records` must hold at least one trajectory; received none")
    estimates = []
    for i, record in enumerate(records):
        missing = [c for c in columns if c not in record.measurement_names]
        if missing:
            raise ValueError(
                f"record {i}: quaternion channels {missing} missing; expected {list(columns)}, "
                f"received {list(record.measurement_names)} (read the real decays with channels='pose')"
            )
        try:
            estimates.append(orientation_noise_rad(record.channels(list(columns)), quantum))
        except ValueError as error:
            raise ValueError(f"record {i} ({record!r}): {error}") from error
    return float(np.median(estimates))
