"""Sample-and-hold detection and resampling to a uniform grid.

Real tracker logs are often written faster than the tracker updates (the Aurora updates at
~40 Hz and the real data log it at 1 kHz, repeating each frame ~25 times). Differentiating such a
log gives zeros and spikes, so frames are recovered first and resampled uniformly.
"""

from __future__ import annotations

import numpy as np

from ssmpc.datasets.trajectory import Trajectory

__all__ = [
    "fill_dropped_frames",
    "frame_starts",
    "held_fraction",
    "resample_uniform",
    "resample_held",
    "MAX_SAMPLES",
]

#: Largest trajectory :func:`resample_uniform` creates (1e8 samples: 28 h at 1 kHz).
MAX_SAMPLES = 1e8


def fill_dropped_frames(values: np.ndarray, time: np.ndarray) -> np.ndarray:
    """``values`` (samples, channels) with every row that holds a non-finite value (a dropped tracker
    frame) interpolated linearly over ``time`` from the complete rows (held beyond the first and
    last). A copy; the complete rows are unchanged. Needs at least one complete row."""
    filled = np.array(values, dtype=float)
    bad = ~np.all(np.isfinite(filled), axis=1)
    if not bad.any():
        return filled
    if bad.all():
        raise ValueError(f"`values` must hold at least one complete row; received {filled.shape[0]} dropped")
    time = np.asarray(time, dtype=float)
    for c in range(filled.shape[1]):
        filled[bad, c] = np.interp(time[bad], time[~bad], filled[~bad, c])
    return filled


def frame_starts(measurements: np.ndarray) -> np.ndarray:
    """Indices of samples whose measurement differs from the previous sample (0 included)."""
    changed = np.any(np.diff(measurements, axis=0) != 0, axis=1)
    return np.concatenate([[0], np.flatnonzero(changed) + 1])


def held_fraction(trajectory: Trajectory) -> float:
    """Fraction of samples that merely repeat the previous sample (0 for a clean log)."""
    if trajectory.n_samples < 2:
        return 0.0
    return 1.0 - frame_starts(trajectory.measurements).size / trajectory.n_samples


def resample_uniform(trajectory: Trajectory, rate_hz: float) -> Trajectory:
    """Linear interpolation of measurements and inputs onto a uniform grid at ``rate_hz``."""
    if isinstance(rate_hz, bool) or not isinstance(rate_hz, int | float | np.integer | np.floating):
        raise TypeError(f"`rate_hz` must be a positive number; received {rate_hz!r}")
    if not np.isfinite(rate_hz) or rate_hz <= 0:
        raise ValueError(f"`rate_hz` must be a positive number; received {rate_hz}")
    t0, t1 = trajectory.time[0], trajectory.time[-1]
    samples = (t1 - t0) * rate_hz
    if samples > MAX_SAMPLES:
        raise ValueError(
            f"`rate_hz` = {rate_hz:g} over {t1 - t0:g} s gives {samples:.3g} samples; at most "
            f"{MAX_SAMPLES:g} "
            "are allowed (is the time in s?)"
        )
    n = int(np.floor(samples + 1e-9)) + 1
    grid = t0 + np.arange(n) / rate_hz

    def interpolate(values: np.ndarray) -> np.ndarray:
        return np.column_stack([np.interp(grid, trajectory.time, column) for column in values.T])

    inputs = None if trajectory.inputs is None else interpolate(trajectory.inputs)
    metadata = dict(trajectory.metadata, sample_rate_hz=float(rate_hz))
    return trajectory.replace(
        time=grid, measurements=interpolate(trajectory.measurements), inputs=inputs, metadata=metadata
    )


def resample_held(
    trajectory: Trajectory, rate_hz: float | None = None, min_held_fraction: float = 0.3
) -> Trajectory:
    """Recover tracker frames from a sample-and-hold log and resample them uniformly.

    A sample starts a frame when any measurement channel changes. When fewer than
    ``min_held_fraction`` of the samples are repeats, the log is taken as clean and only
    resampled (if ``rate_hz`` is given). ``rate_hz=None`` uses the detected frame rate.
    The frame rate found is stored in ``metadata['detected_frame_rate_hz']``.
    """
    if trajectory.n_samples < 3:
        raise ValueError(
            f"resampling needs at least 3 samples; received {trajectory.n_samples} ({trajectory!r})"
        )
    measurements = trajectory.measurements
    starts = frame_starts(measurements)
    held = 1.0 - starts.size / trajectory.n_samples
    if held < min_held_fraction:
        return trajectory if rate_hz is None else resample_uniform(trajectory, rate_hz)
    if starts.size < 3 and rate_hz is None:
        raise ValueError(
            f"cannot detect the tracker frame rate: the measurements must change at least twice; received "
            f"{starts.size - 1} changes in {trajectory.n_samples} samples ({trajectory!r}); give `rate_hz` "
            "or do not resample"
        )
    frame_time = trajectory.time[starts]
    # The frame rate is the mean interval between frames, leaving out long gaps (a settled tip
    # repeats its frame); the median alone would snap to a multiple of the log period.
    intervals = np.diff(frame_time)
    detected = (
        1.0 / float(np.mean(intervals[intervals <= 3 * np.median(intervals)])) if intervals.size else None
    )  # None: a single frame (only with `rate_hz` given)
    frames = trajectory.replace(
        time=frame_time,
        measurements=measurements[starts],
        inputs=None if trajectory.inputs is None else trajectory.inputs[starts],
    )
    # Keep the end of the record: after the last change the signal is constant.
    if starts[-1] < trajectory.n_samples - 1:
        frames = frames.replace(
            time=np.append(frames.time, trajectory.time[-1]),
            measurements=np.vstack([frames.measurements, measurements[-1]]),
            inputs=None if trajectory.inputs is None else np.vstack([frames.inputs, trajectory.inputs[-1]]),
        )
    out = resample_uniform(frames, detected if rate_hz is None else rate_hz)
    if trajectory.inputs is not None:
        # Inputs are logged at the full rate and not held: interpolate them from the log itself.
        out = out.replace(
            inputs=np.column_stack([np.interp(out.time, trajectory.time, c) for c in trajectory.inputs.T])
        )
    metadata = dict(out.metadata, detected_frame_rate_hz=detected, held_fraction=held)
    return out.replace(metadata=metadata)
