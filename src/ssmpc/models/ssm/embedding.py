"""Causal delay embedding and finite-difference derivatives on uniformly sampled data.

Row ``k`` of the embedding of ``y`` (samples, channels) with ``delays = d`` is
``[y[k-d], ..., y[k-1], y[k]]`` (oldest first, channels fastest), i.e. the flattened window of
the latest ``d + 1`` samples, so it can be computed online from the measurements available at
time ``k``. The first ``d`` samples have no full history and are dropped.
"""

from __future__ import annotations

import numpy as np

__all__ = ["delay_embed", "embed_window", "time_derivative", "DERIVATIVE_METHODS"]

DERIVATIVE_METHODS = ("fd4", "central")


def delay_embed(measurements: np.ndarray, delays: int) -> np.ndarray:
    """(samples - delays, channels * (delays + 1)) causal delay embedding."""
    y = np.asarray(measurements, dtype=float)
    if y.ndim != 2:
        raise ValueError(f"`measurements` must be (samples, channels); received shape {y.shape}")
    if not (isinstance(delays, int | np.integer) and delays >= 0):
        raise ValueError(f"`delays` must be an integer >= 0; received {delays!r}")
    samples = y.shape[0] - delays
    if samples < 1:
        raise ValueError(
            f"delay embedding with {delays} delays needs more than {delays} samples; received {y.shape[0]}"
        )
    return np.hstack([y[j : j + samples] for j in range(delays + 1)])


def embed_window(window: np.ndarray, n_history: int, n_channels: int) -> np.ndarray:
    """Flatten windows (..., n_history, channels) (oldest first) into embedded vectors."""
    w = np.asarray(window, dtype=float)
    if w.shape[-2:] != (n_history, n_channels):
        raise ValueError(
            f"`window` must be (..., {n_history}, {n_channels}) (the latest {n_history} measurements, "
            f"oldest first); received shape {w.shape}"
        )
    return w.reshape(w.shape[:-2] + (n_history * n_channels,))


def time_derivative(values: np.ndarray, dt: float, method: str = "fd4") -> np.ndarray:
    """d/dt of uniformly sampled ``values`` (samples, k).

    ``fd4``: fourth-order central differences inside, second-order one-sided at the two samples at
    each end (``central``: second order throughout). At 40 Hz a 3.3 Hz mode has
    omega*dt = 0.52, for which plain central differences underestimate the frequency by ~4.5 %;
    the fourth-order stencil by ~0.2 %.
    """
    v = np.asarray(values, dtype=float)
    if method not in DERIVATIVE_METHODS:
        raise ValueError(f"`derivative` must be one of {DERIVATIVE_METHODS}; received {method!r}")
    if v.shape[0] < 3:
        raise ValueError(f"derivatives need at least 3 samples; received {v.shape[0]}")
    d = np.gradient(v, dt, axis=0, edge_order=2)
    if method == "fd4" and v.shape[0] >= 5:
        d[2:-2] = (v[:-4] - 8.0 * v[1:-3] + 8.0 * v[3:-1] - v[4:]) / (12.0 * dt)
    return d
