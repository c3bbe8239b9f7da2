"""State estimation for the closed loop, the same for every surrogate (SSM, Koopman, CC).

Two estimators share one small interface (``reset``, ``update``, ``state_``, ``disturbance_``):

* :class:`EncoderEstimator` -- the model's own encoder on the latest raw measurements (the
  paper's ``x = v_z(z)``); no memory, no disturbance estimate.
* :class:`ModelObserver` -- an extended Kalman filter on the model state, with the model's
  discrete map (and the commanded inputs, after the model's dead time) as process model and its
  ``decode`` as output map. With ``disturbance=True`` the state is augmented by a constant output
  disturbance ``d`` (``z = decode(x) + d``, ``d`` a random walk): the standard offset-free
  construction. The MPC then tracks the reference shifted by ``-d`` (see
  :func:`reference_shift_matrix`), which for a constant ``d`` over the horizon is equivalent to
  adding ``d`` to the predicted outputs.

Noise levels are in physical or normalised units so that one setting means the same for every
model: the measurement noise in mm (the tracker's specification), the process noise relative
to each coordinate's variance along the reference, the disturbance's random walk in mm per step.
Process noise goes only to the coordinates the encoder takes from the measurements; coordinates it
takes from the known inputs (the shared input path's lag and creep states) or that are constant (a
Koopman lifting's constant) are propagated exactly.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from ssmpc.models.base import SurrogateModel
from ssmpc.models.discretization import DiscreteModel

__all__ = [
    "StateEstimator",
    "EncoderEstimator",
    "ModelObserver",
    "decode_jacobian",
    "reference_shift_matrix",
]


class StateEstimator(Protocol):
    """What the closed loop needs of an estimator."""

    state_: np.ndarray
    disturbance_: np.ndarray | None

    def reset(self, window: np.ndarray, inputs: np.ndarray) -> np.ndarray: ...

    def update(self, window: np.ndarray, inputs: np.ndarray, measurement: np.ndarray) -> np.ndarray: ...


def _positive(name: str, value: float, allow_zero: bool = True) -> float:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"`{name}` must be a finite number {bound}; received {value!r}")
    return float(value)


def decode_jacobian(model: SurrogateModel, x: np.ndarray) -> np.ndarray:
    """d decode / dx at ``x`` (channels, n_state) by central differences (one batched call)."""
    x = np.asarray(x, dtype=float)
    n = x.shape[0]
    h = 1e-6 * (1.0 + np.abs(x))
    points = np.concatenate([x + np.diag(h), x - np.diag(h)])
    values = np.asarray(model.decode(points))
    return ((values[:n] - values[n:]) / (2.0 * h[:, None])).T


def reference_shift_matrix(model: SurrogateModel, z_ref: np.ndarray) -> np.ndarray:
    """E (n_state, channels): the encoded state's change per constant shift of every window sample.

    ``x_ref(z_ref - d) ~= x_ref(z_ref) - E d``; evaluated by central differences at the mean of
    the reference (exact for a linear encoder).
    """
    z_ref = np.asarray(z_ref, dtype=float)
    p = z_ref.shape[1]
    window = np.repeat(np.nanmean(z_ref, axis=0)[None], model.n_history_, axis=0)
    h = 1e-3
    E = np.empty((model.n_state_, p))
    for j in range(p):
        shift = np.zeros(p)
        shift[j] = h
        E[:, j] = (model.encode(window + shift) - model.encode(window - shift)) / (2.0 * h)
    return E


def _measured_coordinates(model: SurrogateModel, window: np.ndarray, inputs: np.ndarray) -> np.ndarray:
    """(n_state,) 1 where the encoded state depends on the measurement window, else 0."""
    base = np.asarray(model.encode(window, inputs=inputs), float)
    sensitivity = np.zeros(model.n_state_)
    h = 1e-3
    for index in np.ndindex(window.shape):
        shifted = window.copy()
        shifted[index] += h
        change = np.abs(np.asarray(model.encode(shifted, inputs=inputs), float) - base) / h
        sensitivity = np.maximum(sensitivity, change)
    return (sensitivity > 1e-9 * max(float(sensitivity.max()), 1e-12)).astype(float)


class EncoderEstimator:
    """The model's encoder on the raw measurement window (the default; no filtering)."""

    def __init__(self, model: SurrogateModel) -> None:
        self.model = model
        self.disturbance_: np.ndarray | None = None

    def reset(self, window: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        self.state_ = np.asarray(self.model.encode(window, inputs=inputs), float)
        return self.state_

    def update(self, window: np.ndarray, inputs: np.ndarray, measurement: np.ndarray) -> np.ndarray:
        """``inputs``: the commands sent so far, oldest first (the last one is the latest)."""
        self.state_ = np.asarray(self.model.encode(window, inputs=inputs), float)
        return self.state_


class ModelObserver:
    """Extended Kalman filter on the model state (optionally with an output disturbance).

    Parameters
    ----------
    model : the fitted surrogate (its ``decode`` is the output map).
    discrete : the model's discrete map at the control period (the MPC's).
    measurement_noise_mm : standard deviation of each measured channel (mm).
    process_noise : process noise standard deviation per step, relative to each coordinate's
        standard deviation along the reference (``scale``).
    disturbance : estimate a constant output disturbance ``d`` (offset-free tracking).
    disturbance_noise_mm : random-walk standard deviation of ``d`` per step (mm).
    scale : (n_state,) standard deviation of each coordinate along the reference.
    """

    def __init__(
        self,
        model: SurrogateModel,
        discrete: DiscreteModel,
        scale: np.ndarray,
        measurement_noise_mm: float = 0.1,
        process_noise: float = 0.05,
        disturbance: bool = False,
        disturbance_noise_mm: float = 0.01,
    ) -> None:
        self.model = model
        self.discrete = discrete
        self.scale = np.asarray(scale, float)
        self.measurement_noise_mm = _positive("measurement_noise_mm", measurement_noise_mm, False)
        self.process_noise = _positive("process_noise", process_noise)
        self.disturbance = bool(disturbance)
        self.disturbance_noise_mm = _positive("disturbance_noise_mm", disturbance_noise_mm)

    def reset(self, window: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """Start from the encoded window; ``inputs`` as in :meth:`update`."""
        model = self.model
        n, p = model.n_state_, len(model.measurement_names_)
        self._n, self._p = n, p
        self.state_ = np.asarray(model.encode(window, inputs=inputs), float)
        self.disturbance_ = np.zeros(p) if self.disturbance else None
        size = n + (p if self.disturbance else 0)
        # process noise only on the coordinates the encoder takes from the measurements; those it
        # takes from the known inputs (input-lag states) are propagated exactly
        measured = _measured_coordinates(model, np.asarray(window, float), inputs)
        qx = (self.process_noise * np.maximum(self.scale, 0.0) * measured) ** 2
        self._Q = np.zeros((size, size))
        self._Q[np.arange(n), np.arange(n)] = qx
        if self.disturbance:
            self._Q[np.arange(n, size), np.arange(n, size)] = self.disturbance_noise_mm**2
        self._R = np.eye(p) * self.measurement_noise_mm**2
        self._P = np.diag(np.concatenate([(self.scale * 0.1) ** 2 + 1e-12, np.zeros(size - n)]))
        if self.disturbance:
            self._P[n:, n:] = np.eye(p) * self.measurement_noise_mm**2
        return self.state_

    def update(self, window: np.ndarray, inputs: np.ndarray, measurement: np.ndarray) -> np.ndarray:
        """Predict with the input acting over the last period, correct with ``measurement``.

        ``inputs`` are the commands sent so far, oldest first; with the model's dead time ``d``
        the one acting between the previous and the latest measurement is ``inputs[-1 - d]``.
        A non-finite measurement (dropped frame) skips the correction.
        """
        n = self._n
        delay = int(self.model.input_delay_)
        u = np.asarray(inputs[-1 - delay], float)
        F, A, _ = self.discrete.jacobians(self.state_, u)
        x = np.asarray(F, float)
        P = self._P
        P[:n, :] = A @ P[:n, :]
        P[:, :n] = P[:, :n] @ A.T
        P += self._Q
        z = np.asarray(measurement, float)
        if np.all(np.isfinite(z)):
            Hx = decode_jacobian(self.model, x)
            residual = z - np.asarray(self.model.decode(x), float)
            H = Hx if not self.disturbance else np.hstack([Hx, np.eye(self._p)])
            if self.disturbance:
                residual = residual - self.disturbance_
            PHt = P @ H.T
            S = H @ PHt + self._R
            K = np.linalg.solve(S, PHt.T).T
            correction = K @ residual
            x = x + correction[:n]
            if self.disturbance:
                self.disturbance_ = self.disturbance_ + correction[n:]
            IKH = np.eye(P.shape[0]) - K @ H
            P = IKH @ P @ IKH.T + K @ self._R @ K.T  # Joseph form: stays symmetric PSD
        self._P = 0.5 * (P + P.T)
        self.state_ = x
        return x
