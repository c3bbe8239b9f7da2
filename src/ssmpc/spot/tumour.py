"""Where the tumour will be over the MPC horizon: known, or predicted from a tissue sensor.

* :class:`KnownTumour` — the tissue poses of the horizon are given (the motion is known, as the
  paper's tracking references are).
* :class:`TissueSensor` — a second simulated Aurora coil on the tissue: the tissue pose ``latency_s``
  late, with the tracker's position and orientation noise and dropped frames.
* :class:`PeriodicPredictor` — an online, causal predictor of a quasi-periodic signal: respiration
  (``harmonics`` harmonics of the breathing frequency; 3, as Lujan's ``cos^{2n}`` with the typical
  n = 2-3 has) + a heartbeat sinusoid, fitted by weighted
  least squares on the last ``window_s`` seconds of measurements (weights halve every
  ``half_life_s`` into the past: breaths vary in depth and length); the two frequencies are chosen
  on a grid (breathing period 2-8 s, heart rate 0.5-3 Hz, the physiological ranges of
  :class:`~ssmpc.testbed.tissue.TumourMotionConfig`) by the smallest residual once, then refined
  locally every ``refit_s``. The prediction is anchored to the latest measurement: its residual
  is added with a weight decaying as ``exp(-lead / anchor_s)``. **Fallback**: with less than
  ``min_history_s`` of history (or a failed fit) it holds the last measurement (zero-order
  hold); with no measurement at all it raises
  :class:`InsufficientHistory`. It never looks at the true future.
* :class:`PredictedTumour` — the sensor feeding the predictor, giving the horizon's tissue poses.

Tissue poses are (position mm (3,), rotation matrix (3, 3)) in the world; the predictor works on
the 6 channels (position, rotation vector of the displacement from rest).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np

from ssmpc.testbed.tissue import quat_multiply, quat_to_matrix, quat_to_rotvec, rotvec_to_quat

__all__ = ["InsufficientHistory", "KnownTumour", "PeriodicPredictor", "PredictedTumour", "TissueSensor"]


class InsufficientHistory(ValueError):
    """The predictor has no measurement to predict from."""


class KnownTumour:
    """Tissue poses over the horizon from the known motion (``driver.tissue_pose``).

    Stage ``i`` of step ``k`` is at motion time ``time_offset_s + (k + delay_steps + i) dt - latency_s``
    (the state the MPC starts from is the measured one, ``latency_s`` old, predicted over the input
    dead time), clipped at the motion's start.
    """

    def __init__(
        self,
        driver: Any,
        dt: float,
        horizon: int,
        delay_steps: int,
        latency_s: float,
        time_offset_s: float = 0.0,
    ) -> None:
        self.driver, self.dt, self.horizon_steps = driver, float(dt), int(horizon)
        self.delay_steps, self.latency_s, self.time_offset_s = (
            int(delay_steps),
            float(latency_s),
            float(time_offset_s),
        )

    def reset(self) -> None:
        """Nothing to forget."""

    def stage_times(self, k: int) -> np.ndarray:
        stages = k + self.delay_steps + np.arange(self.horizon_steps + 1)
        return np.clip(self.time_offset_s + stages * self.dt - self.latency_s, 0.0, None)

    def horizon(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        position, quaternion = self.driver.tissue_pose(self.stage_times(k))
        return position, quat_to_matrix(quaternion)


class TissueSensor:
    """A simulated Aurora coil on the tissue: pose ``latency_s`` late, white noise, dropped frames.

    ``measure(t)`` returns the 6 channels (position mm, rotation vector rad of the displacement from
    the rest pose) seen at motion time ``t``, or NaNs for a dropped frame.
    """

    def __init__(self, driver: Any, sensor: Any, rng: np.random.Generator) -> None:
        self.driver, self.sensor, self.rng = driver, sensor, rng
        self.noise_mm = float(sensor.noise_mm)
        self.orientation_noise_rad = 1e-3 * float(getattr(sensor, "orientation_noise_mrad", 0.0))

    def measure(self, t: float) -> np.ndarray:
        position, quaternion = self.driver.tissue_pose(max(float(t) - self.sensor.latency_s, 0.0))
        if self.rng.random() < self.sensor.dropout_probability:
            return np.full(6, np.nan)
        draws = self.rng.standard_normal(6)
        rest = np.asarray(self.driver.rest_quaternion, float)
        inverse_rest = rest * np.array([1.0, -1.0, -1.0, -1.0])
        displacement = quat_multiply(quaternion, inverse_rest)
        noisy = quat_multiply(displacement, rotvec_to_quat(self.orientation_noise_rad * draws[3:]))
        return np.concatenate([position + self.noise_mm * draws[:3], quat_to_rotvec(noisy)])

    def to_pose(self, channels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World positions (..., 3) and rotations (..., 3, 3) of channel rows (..., 6)."""
        channels = np.asarray(channels, float)
        quaternion = quat_multiply(rotvec_to_quat(channels[..., 3:]), np.asarray(self.driver.rest_quaternion))
        return channels[..., :3], quat_to_matrix(quaternion)


class PeriodicPredictor:
    """Causal least-squares predictor: respiration harmonics + a heartbeat sinusoid (module notes)."""

    def __init__(
        self,
        window_s: float = 8.0,
        min_history_s: float = 6.0,
        harmonics: int = 3,
        refit_s: float = 1.0,
        period_range_s: tuple[float, float] = (2.0, 8.0),
        heart_range_hz: tuple[float, float] = (0.5, 3.0),
        half_life_s: float = 6.0,
        anchor_s: float = 2.0,
    ) -> None:
        for name, value in (
            ("window_s", window_s),
            ("min_history_s", min_history_s),
            ("refit_s", refit_s),
            ("half_life_s", half_life_s),
            ("anchor_s", anchor_s),
        ):
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"`{name}` must be a positive number of seconds; received {value!r}")
        if not (isinstance(harmonics, int) and harmonics >= 1):
            raise ValueError(f"`harmonics` must be an integer >= 1; received {harmonics!r}")
        if min_history_s > window_s:
            raise ValueError(
                f"`min_history_s` must be <= `window_s` ({window_s}); received {min_history_s!r}"
            )
        self.window_s, self.min_history_s, self.harmonics, self.refit_s = (
            float(window_s),
            float(min_history_s),
            int(harmonics),
            float(refit_s),
        )
        self.period_range_s, self.heart_range_hz = period_range_s, heart_range_hz
        self.half_life_s, self.anchor_s = float(half_life_s), float(anchor_s)
        self.reset()

    def reset(self) -> None:
        self._times: deque[float] = deque()
        self._values: deque[np.ndarray] = deque()
        self._frequencies: tuple[float, float] | None = None
        self._fitted_at = -math.inf
        self._coefficients: np.ndarray | None = None
        self.fallback_ = True

    def update(self, time: float, value: np.ndarray) -> None:
        """Add a measurement taken at ``time`` (s, increasing); non-finite rows (dropped frames) are
        skipped."""
        value = np.asarray(value, float)
        if not np.all(np.isfinite(value)) or not math.isfinite(time):
            return
        if self._times and time <= self._times[-1]:
            raise ValueError(f"`time` must increase; received {time} after {self._times[-1]}")
        self._times.append(float(time))
        self._values.append(value)
        while self._times and self._times[0] < time - self.window_s:
            self._times.popleft()
            self._values.popleft()
        self._coefficients = None

    @property
    def history_s(self) -> float:
        return self._times[-1] - self._times[0] if len(self._times) > 1 else 0.0

    def _basis(self, t: np.ndarray, breath_hz: float, heart_hz: float) -> np.ndarray:
        columns = [np.ones_like(t)]
        for h in range(1, self.harmonics + 1):
            columns += [np.cos(2 * math.pi * h * breath_hz * t), np.sin(2 * math.pi * h * breath_hz * t)]
        if heart_hz > 0:
            columns += [np.cos(2 * math.pi * heart_hz * t), np.sin(2 * math.pi * heart_hz * t)]
        return np.column_stack(columns)

    def _weights(self, t: np.ndarray) -> np.ndarray:
        return np.sqrt(0.5 ** ((t[-1] - t) / self.half_life_s))[:, None]

    def _fit(
        self, t: np.ndarray, y: np.ndarray, breath_hz: float, heart_hz: float, weighted: bool = True
    ) -> tuple[np.ndarray, float]:
        w = self._weights(t) if weighted else np.ones((t.size, 1))
        A = self._basis(t, breath_hz, heart_hz) * w
        coefficients, *_ = np.linalg.lstsq(A, y * w, rcond=None)
        return coefficients, float(np.sum((A @ coefficients - y * w) ** 2))

    def _choose_frequencies(self, t: np.ndarray, y: np.ndarray) -> tuple[float, float]:
        # every 4th sample is plenty to tell frequencies apart (the fit itself uses all)
        t, y = t[::-4][::-1], y[::-4][::-1]
        if self._frequencies is None:
            span = t[-1] - t[0]
            longest = min(self.period_range_s[1], span / 1.2)
            periods = np.linspace(self.period_range_s[0], max(longest, self.period_range_s[0]), 41)
            hearts = np.linspace(self.heart_range_hz[0], self.heart_range_hz[1], 51)
            heart = 0.0
            for _ in range(2):  # alternate: each search sees the other component fitted
                breath = min((self._fit(t, y, 1.0 / p, heart, False)[1], 1.0 / p) for p in periods)[1]
                heart = min((self._fit(t, y, breath, f, False)[1], f) for f in hearts)[1]
            steps_b, steps_h = np.linspace(0.96, 1.04, 9), np.linspace(-0.03, 0.03, 7)
        else:
            breath, heart = self._frequencies
            steps_b, steps_h = np.linspace(0.98, 1.02, 5), np.linspace(-0.01, 0.01, 5)
        breath = min((self._fit(t, y, breath * s, heart, False)[1], breath * s) for s in steps_b)[1]
        hearts = [heart + s for s in steps_h if heart + s > 0]
        heart = min((self._fit(t, y, breath, f, False)[1], f) for f in hearts)[1]
        return float(breath), float(heart)

    def predict(self, times: np.ndarray) -> np.ndarray:
        """Predicted channels (len(times), channels) at ``times``; see the fallback in the module notes."""
        times = np.asarray(times, float)
        if not self._times:
            raise InsufficientHistory(
                "the tumour predictor has no measurement yet; expected at least one tissue frame"
            )
        last = self._values[-1]
        if self.history_s < self.min_history_s:
            self.fallback_ = True
            return np.repeat(last[None], times.size, axis=0)
        t = np.fromiter(self._times, float)
        y = np.array(self._values)
        origin = t[-1]
        if self._frequencies is None or t[-1] - self._fitted_at >= self.refit_s:
            self._frequencies = self._choose_frequencies(t - origin, y)
            self._fitted_at = t[-1]
        if self._coefficients is None:
            self._coefficients, _ = self._fit(t - origin, y, *self._frequencies)
            self._origin = origin
            now = self._basis(np.zeros(1), *self._frequencies) @ self._coefficients
            self._anchor = last - now[0]
        lead = np.clip(times - self._origin, 0.0, None)[:, None]
        prediction = self._basis(times - self._origin, *self._frequencies) @ self._coefficients
        prediction = prediction + self._anchor * np.exp(-lead / self.anchor_s)
        if not np.all(np.isfinite(prediction)):
            self.fallback_ = True
            return np.repeat(last[None], times.size, axis=0)
        self.fallback_ = False
        return prediction


class PredictedTumour:
    """Tissue poses over the horizon predicted from the tissue sensor (no look-ahead).

    ``pre_observe_s`` of frames (motion time ``time_offset_s - pre_observe_s`` up to
    ``time_offset_s``) are fed before the first step: the tissue coil runs before compensation is
    switched on. At step ``k`` the frame of motion time ``time_offset_s + k dt`` (showing the
    tissue ``latency_s`` earlier) is added and the stage times of :class:`KnownTumour` predicted.
    """

    def __init__(
        self,
        known: KnownTumour,
        sensor: TissueSensor,
        predictor: PeriodicPredictor | None = None,
        pre_observe_s: float = 0.0,
    ) -> None:
        self.known, self.sensor = known, sensor
        self.predictor = predictor or PeriodicPredictor()
        self.pre_observe_s = float(pre_observe_s)
        self.fallback_steps = 0

    def reset(self) -> None:
        self.predictor.reset()
        self.fallback_steps = 0
        dt, start = self.known.dt, self.known.time_offset_s
        for t in np.arange(max(start - self.pre_observe_s, 0.0), start - 0.5 * dt, dt):
            self.predictor.update(float(t) - self.sensor.sensor.latency_s, self.sensor.measure(float(t)))

    def horizon(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        now = self.known.time_offset_s + k * self.known.dt
        self.predictor.update(now - self.sensor.sensor.latency_s, self.sensor.measure(now))
        channels = self.predictor.predict(self.known.stage_times(k))
        self.fallback_steps += int(self.predictor.fallback_)
        return self.sensor.to_pose(channels)
