"""Simulated NDI Aurora tracker: ~40 Hz frames, latency, white noise, dropped frames.

Like a real 6-DoF coil it measures a position and an orientation, each with its own white noise
(``Sensor.noise_mm`` per axis, ``Sensor.orientation_noise_mrad`` per rotation axis, a small
rotation applied in the coil frame); the second tip point is derived from the *measured* pose,
``tip2 = tip - spacing * measured fibre axis``, so it shares the position noise and the fibre
direction ``tip - tip2`` carries only the orientation noise.

Frames are shaped like scikit-surgerynditracker's ``get_frame()``:
``(port_handles, timestamps, framenumbers, tracking, quality)`` with ``tracking`` a list of 4x4
homogeneous matrices (mm) and NaN matrices for a missing tool, so a real tracker can replace it.
MuJoCo ignores sensor noise, so noise is added here in Python.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from ssmpc.testbed.design import Sensor

__all__ = ["AuroraTracker", "MEASUREMENT_NAMES"]

#: The tracker's measurement channels (mm, world frame): tip point and a point 1 mm behind it.
MEASUREMENT_NAMES = ("tip_x", "tip_y", "tip_z", "tip2_x", "tip2_y", "tip2_z")


def _small_rotation(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (rad), Rodrigues' formula."""
    angle = float(np.linalg.norm(rotvec))
    if angle == 0.0:
        return np.eye(3)
    k = rotvec / angle
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


class AuroraTracker:
    """Turns the true tip pose history into delayed, noisy, occasionally dropped frames.

    ``record(time, position, rotation)`` is called by the plant as it simulates (true pose of
    the sensor coil / fibre tip, mm); ``sample(time)`` makes the frame of that time: the true
    pose ``latency_s`` earlier (interpolated), plus noise, or NaN with ``dropout_probability``.
    """

    port_handles = (10,)

    def __init__(
        self,
        config: Sensor,
        rng: np.random.Generator,
        feature_spacing_mm: float = 1.0,
        noise_mm: float | None = None,
        history_s: float = 1.0,
        orientation_noise_rad: float | None = None,
    ) -> None:
        self.config = config
        self.rng = rng
        self.spacing = float(feature_spacing_mm)
        self.noise_mm = config.noise_mm if noise_mm is None else float(noise_mm)
        if not np.isfinite(self.noise_mm) or self.noise_mm < 0:
            raise ValueError(f"`sensor_noise_mm` must be a non-negative number; received {noise_mm!r}")
        if orientation_noise_rad is None:
            # a noise-free tracker (noise_mm=0 given) is noise-free in orientation too
            default = 1e-3 * float(getattr(config, "orientation_noise_mrad", 0.0))
            orientation_noise_rad = 0.0 if noise_mm is not None and float(noise_mm) == 0 else default
        self.orientation_noise_rad = float(orientation_noise_rad)
        if not np.isfinite(self.orientation_noise_rad) or self.orientation_noise_rad < 0:
            raise ValueError(
                f"`orientation_noise_rad` must be a non-negative number; received {orientation_noise_rad!r}"
            )
        self._history: deque[tuple[float, np.ndarray, np.ndarray]] = deque()
        self._history_s = max(history_s, 4 * config.latency_s + 0.1)
        self.frame_number = 0
        self._frame = self._empty_frame(0.0)
        self.last_measurement = np.full(6, np.nan)

    # ---------------------------------------------------------------- feeding
    def clear(self) -> None:
        self._history.clear()
        self.frame_number = 0

    def record(self, time: float, position: np.ndarray, rotation: np.ndarray) -> None:
        """Store the true tip position (3,) mm and rotation (3, 3) at ``time``."""
        self._history.append((float(time), np.asarray(position, float), np.asarray(rotation, float)))
        while len(self._history) > 2 and self._history[1][0] < time - self._history_s:
            self._history.popleft()

    def record_many(self, times: list[float], positions: np.ndarray, rotations: np.ndarray) -> None:
        """:meth:`record` for several increasing times at once: positions (n, 3) mm, rotations (n, 3, 3)."""
        self._history.extend(zip([float(t) for t in times], positions, rotations, strict=True))
        newest = self._history[-1][0]
        while len(self._history) > 2 and self._history[1][0] < newest - self._history_s:
            self._history.popleft()

    def _true_pose(self, time: float) -> tuple[np.ndarray, np.ndarray]:
        if not self._history:
            raise RuntimeError("the tracker has no pose history; reset the plant first")
        history = self._history
        if time <= history[0][0]:
            return history[0][1], history[0][2]
        if time >= history[-1][0]:
            return history[-1][1], history[-1][2]
        # The first record at or after ``time`` (searchsorted, left), scanning back from the newest:
        # a latency is a few records, the history up to a second.
        k = len(history) - 1
        while history[k - 1][0] >= time:
            k -= 1
        (t0, p0, r0), (t1, p1, r1) = history[k - 1], history[k]
        w = (time - t0) / (t1 - t0)
        return (1 - w) * p0 + w * p1, r0 if w < 0.5 else r1

    @staticmethod
    def _empty_frame(time: float) -> tuple:
        return ([10], [time], [0], [np.full((4, 4), np.nan)], [np.nan])

    # ---------------------------------------------------------------- frames
    def sample(self, time: float) -> np.ndarray:
        """Make the frame at ``time``; returns the measurement (6,) (NaN if dropped)."""
        self.frame_number += 1
        position, rotation = self._true_pose(time - self.config.latency_s)
        if self.rng.random() < self.config.dropout_probability:
            self._frame = ([10], [time], [self.frame_number], [np.full((4, 4), np.nan)], [np.nan])
            self.last_measurement = np.full(6, np.nan)
            return self.last_measurement.copy()
        noisy = self.noise_mm > 0 or self.orientation_noise_rad > 0
        draws = self.rng.standard_normal(6) if noisy else np.zeros(6)
        tip = position + self.noise_mm * draws[:3]
        measured = rotation @ _small_rotation(self.orientation_noise_rad * draws[3:])
        tip2 = tip - self.spacing * measured[:, 0]
        matrix = np.eye(4)
        matrix[:3, :3] = measured
        matrix[:3, 3] = tip
        self._frame = ([10], [time], [self.frame_number], [matrix], [1.0])
        self.last_measurement = np.concatenate([tip, tip2])
        return self.last_measurement.copy()

    def get_frame(self) -> tuple[list[int], list[float], list[int], list[np.ndarray], list[float]]:
        """The latest frame: (port_handles, timestamps, framenumbers, tracking, quality)."""
        ports, stamps, numbers, tracking, quality = self._frame
        return list(ports), list(stamps), list(numbers), [m.copy() for m in tracking], list(quality)
