"""The SSM's input path: input features (``u_s`` or ``[u_s, |u_s|]``) and the exact held
first-order filters behind the input lag and the creep states."""

from __future__ import annotations

import numpy as np

from ssmpc.models.ssm.configuration import ABS_SMOOTHING

__all__ = ["held_first_order", "input_feature_jacobian", "input_feature_values"]

def input_feature_values(v: np.ndarray, kind: str) -> np.ndarray:
    if kind == "linear":
        return v
    return np.concatenate([v, np.sqrt(v * v + ABS_SMOOTHING**2) - ABS_SMOOTHING], axis=-1)


def input_feature_jacobian(v: np.ndarray, kind: str) -> np.ndarray:
    """d features / d v: (..., features, m)."""
    m = v.shape[-1]
    eye = np.broadcast_to(np.eye(m), v.shape[:-1] + (m, m))
    if kind == "linear":
        return eye
    return np.concatenate([eye, eye * (v / np.sqrt(v * v + ABS_SMOOTHING**2))[..., None, :]], axis=-2)


def held_first_order(signal: np.ndarray, rates: np.ndarray, dt: float, start: np.ndarray) -> np.ndarray:
    """(T, 3, c): first-order filters ``s' = rate (signal - s)`` of a signal (T, c) held over each
    step of ``dt``, at the start, middle and end of every step (exact), from ``start``."""
    full, half = np.exp(-dt * rates), np.exp(-0.5 * dt * rates)
    out = np.empty((signal.shape[0], 3, signal.shape[1]))
    s = np.array(start, dtype=float)
    for k in range(signal.shape[0]):
        out[k, 0] = s
        out[k, 1] = signal[k] + (s - signal[k]) * half
        s = signal[k] + (s - signal[k]) * full
        out[k, 2] = s
    return out
