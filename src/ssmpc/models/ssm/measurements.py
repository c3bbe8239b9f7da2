"""Measurements made ready for the SSM: one sample rate with dropped frames filled, and windows
whose dropped frames take the nearest complete row."""

from __future__ import annotations

import numpy as np

from ssmpc.datasets.resample import fill_dropped_frames, resample_uniform
from ssmpc.datasets.trajectory import Trajectory

__all__ = ["fill_window", "on_rate"]

def on_rate(trajectory: Trajectory, rate: float) -> Trajectory:
    """The trajectory on the common sample rate, dropped frames (NaN rows) interpolated linearly."""
    y = trajectory.measurements
    bad = ~np.all(np.isfinite(y), axis=1)
    if np.any(bad):
        if np.sum(~bad) < 2:
            raise ValueError(
                f"the `measurements` of {trajectory!r} must hold at least 2 complete samples; "
                f"received {int(np.sum(~bad))}"
            )
        trajectory = trajectory.replace(measurements=fill_dropped_frames(y, trajectory.time))
    if abs(trajectory.sample_period * rate - 1.0) <= 1e-3:
        return trajectory
    return resample_uniform(trajectory, rate)


def fill_window(window: np.ndarray) -> np.ndarray:
    """Dropped frames (NaN rows) in windows (..., h, c) replaced by the nearest complete row."""
    w = np.array(window, dtype=float)
    flat = w.reshape((-1,) + w.shape[-2:])
    for k in range(flat.shape[0]):
        ok = np.flatnonzero(np.all(np.isfinite(flat[k]), axis=1))
        if ok.size == 0 or ok.size == flat.shape[1]:
            continue
        for row in np.flatnonzero(~np.all(np.isfinite(flat[k]), axis=1)):
            flat[k, row] = flat[k, ok[np.argmin(np.abs(ok - row))]]
    return flat.reshape(w.shape)
