"""Measurements made ready for the SSM: the training data checked, one sample rate with dropped
frames filled, and windows whose dropped frames take the nearest complete row."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ssmpc.datasets.resample import fill_dropped_frames, resample_uniform
from ssmpc.datasets.trajectory import Trajectory

__all__ = ["check_training_data", "fill_window", "on_rate"]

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


def check_training_data(
    decays: Sequence[Trajectory], forced: Sequence[Trajectory]
) -> tuple[list[Trajectory], list[Trajectory]]:
    """``decays`` and ``forced`` as lists, checked for a fit: Trajectory items with the first
    decay's channels, uniformly sampled (at least 3 samples), inputs on every forced run,
    magnitudes below 1e12 (mm), sample periods within 10 % of each other, one number of inputs."""
    named: list[tuple[str, object]] = [("decays", decays), ("forced", forced)]
    for name, group in named:
        if isinstance(group, Trajectory | str) or not isinstance(group, Sequence):
            raise TypeError(f"`{name}` must be a sequence of Trajectory; received {type(group).__name__}")
    decays, forced = list(decays), list(forced)
    if not decays:
        raise ValueError("`decays` must hold at least one trajectory; received none")
    for group, trajectories in (("decays", decays), ("forced", forced)):
        for i, t in enumerate(trajectories):
            if not isinstance(t, Trajectory):
                raise TypeError(f"`{group}[{i}]` must be a Trajectory; received {type(t).__name__}")
            if t.measurement_names != decays[0].measurement_names:
                raise ValueError(
                    f"`{group}[{i}]` channels must be {list(decays[0].measurement_names)}; "
                    f"received {list(t.measurement_names)}"
                )
            if t.n_samples < 3 or not t.is_uniform():
                raise ValueError(
                    f"`{group}[{i}]` must be uniformly sampled with at least 3 samples "
                    f"(resample it first); received {t!r}"
                )
            if group == "forced" and t.inputs is None:
                raise ValueError(f"`forced[{i}]` must have inputs; received a trajectory without inputs")
    magnitude = max(float(np.nanmax(np.abs(t.measurements), initial=0.0)) for t in decays + forced)
    if magnitude > 1e12:
        raise ValueError(
            f"`measurements` must be below 1e12 in magnitude (mm); received {magnitude:.3g} "
            "(check the units)"
        )
    periods = np.array([t.sample_period for t in decays + forced])
    reference = float(np.median(periods))
    if np.any(np.abs(periods - reference) > 0.1 * reference):
        raise ValueError(
            "the trajectories' `sample_period` must agree within 10 % (resample them first); received "
            f"periods from {periods.min():.6g} s to {periods.max():.6g} s"
        )
    counts = {t.n_inputs for t in decays + forced if t.inputs is not None}
    if len(counts) > 1:
        raise ValueError(
            "every trajectory's `inputs` must have the same number of columns; received "
            f"{sorted(counts)}"
        )
    return list(decays), list(forced)
