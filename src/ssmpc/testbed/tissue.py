"""Tissue motion of the testbed: respiratory + cardiac tumour motion on a 6-6 Stewart platform.

* :class:`TumourMotion` — the 6-DoF displacement of the tissue from its rest pose, after Lujan et
  al. (1999): along each axis ``d(t) = e * a_k * cos^{2n}(pi * theta(t) - phi)`` where ``e`` is the
  signed exhale-to-inhale excursion, ``theta`` the breathing phase in cycles and ``a_k`` a per-cycle
  depth, plus a sinusoidal cardiac component. With ``phi = pi/2`` (default) the motion starts at
  end-exhale, where ``cos^{2n}`` dwells near zero. (Lujan writes ``z0 - b cos^{2n}``: ``z0`` is
  the exhale position, ``e = -b``.)
* :class:`StewartPlatform` — inverse kinematics (leg lengths), forward kinematics (Newton) and the
  stroke check that refuses a trajectory the platform cannot play.
* :class:`TissueDriver` — moves the mocap body ``tissue`` of a MuJoCo model along the motion.

Poses are *displacements of the tissue (= platform top) from its rest pose*: a position in mm and a
unit quaternion ``(w, x, y, z)``, both in world axes, the rotation acting about the tissue origin.
Arrays are ``(samples, channels)``; MuJoCo positions are metres and are converted at the boundary.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = [
    "StewartPlatform",
    "StewartPlatformConfig",
    "TissueDriver",
    "TumourMotion",
    "TumourMotionConfig",
    "plot_tumour_motion",
    "quat_multiply",
    "quat_to_matrix",
    "quat_to_rotvec",
    "rotvec_to_quat",
    "tumour_point_world",
]

MM_PER_M = 1000.0


# --------------------------------------------------------------------------- quaternions (w, x, y, z)
def quat_multiply(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Hamilton product ``q1 * q2`` (rotation q2 first, then q1), broadcast over leading axes."""
    q1, q2 = np.asarray(q1, dtype=float), np.asarray(q2, dtype=float)
    w1, x1, y1, z1 = np.moveaxis(q1, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(q2, -1, 0)
    return np.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        axis=-1,
    )


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of unit quaternions ``(..., 4)``."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def rotvec_to_quat(rotvec: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` of rotation vectors ``(..., 3)`` (axis * angle, rad)."""
    r = np.asarray(rotvec, dtype=float)
    angle = np.linalg.norm(r, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(half)/angle, with its series near zero
    scale = np.where(angle > 1e-8, np.sin(half) / np.where(angle > 1e-8, angle, 1.0), 0.5 - angle**2 / 48.0)
    return np.concatenate([np.cos(half), scale * r], axis=-1)


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """Rotation vectors ``(..., 3)`` of unit quaternions ``(..., 4)`` (angle in [0, pi])."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    q = np.where(q[..., :1] < 0, -q, q)
    vec_norm = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(vec_norm, q[..., :1])
    scale = np.where(vec_norm > 1e-12, angle / np.where(vec_norm > 1e-12, vec_norm, 1.0), 2.0)
    return scale * q[..., 1:]


# --------------------------------------------------------------------------- validation helpers
def _number(name: str, value: Any, low: float | None = None, high: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise TypeError(f"`{name}` must be a number; received {value!r} ({type(value).__name__})")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"`{name}` must be finite; received {value}")
    if (low is not None and value < low) or (high is not None and value > high):
        raise ValueError(f"`{name}` must be in [{low}, {high}]; received {value}")
    return value


def _vector(name: str, value: Any, size: int, bound: float | None = None) -> tuple[float, ...]:
    if isinstance(value, str | bytes) or not hasattr(value, "__len__"):
        raise TypeError(f"`{name}` must be a sequence of {size} numbers; received {value!r}")
    if len(value) != size:
        raise ValueError(f"`{name}` must hold {size} numbers; received {len(value)}: {list(value)!r}")
    low = None if bound is None else -bound
    return tuple(_number(f"{name}[{i}]", v, low, bound) for i, v in enumerate(value))


def _from_dict(cls: type, data: Mapping[str, Any]) -> Any:
    if not isinstance(data, Mapping):
        raise TypeError(f"{cls.__name__}.from_dict expects a mapping; received {type(data).__name__}")
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown field(s) {unknown}; expected some of {sorted(known)}")
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})


def _as_time(t: Any) -> tuple[np.ndarray, bool]:
    t_arr = np.asarray(t, dtype=float)
    if t_arr.ndim > 1:
        raise ValueError(f"`t` must be a scalar or (samples,); received shape {t_arr.shape}")
    if not np.all(np.isfinite(t_arr)) or np.any(t_arr < 0):
        bad = t_arr.ravel()[~(np.isfinite(t_arr.ravel()) & (t_arr.ravel() >= 0))][0]
        raise ValueError(f"`t` must be finite and >= 0 s; received {bad}")
    return np.atleast_1d(t_arr), t_arr.ndim == 0


# --------------------------------------------------------------------------- tumour motion
@dataclasses.dataclass(frozen=True)
class TumourMotionConfig:
    """Respiratory (Lujan cos^{2n}) + cardiac tumour motion; all vectors are world (x, y, z).

    period_s : nominal breathing period tau, in [2, 8] s.
    shape_n : Lujan's shape parameter n >= 1 (2-3 typical; larger = longer end-exhale dwell).
    phase_rad : Lujan's phase phi; pi/2 starts the motion at end-exhale (rest).
    respiration_excursion_mm : signed exhale-to-inhale displacement per axis (Lujan's -b), mm.
    rotation_excursion_deg : exhale-to-inhale rotation vector of the tissue, deg (small, <= 10).
    amplitude_jitter : relative std of the per-cycle breathing depth, in [0, 0.5].
    period_jitter : relative std of the per-cycle period, in [0, 0.3].
    cardiac_frequency_hz : heart rate, in [0.5, 3] Hz.
    cardiac_amplitude_mm : zero-to-peak amplitude of the cardiac sinusoid per axis, mm.
    cardiac_phase_rad : phase of the cardiac sinusoid (0: starts at zero displacement).
    """

    period_s: float = 4.0
    shape_n: float = 2.0
    phase_rad: float = math.pi / 2
    respiration_excursion_mm: tuple[float, float, float] = (0.5, 2.0, 4.0)
    rotation_excursion_deg: tuple[float, float, float] = (0.0, 0.5, 0.5)
    amplitude_jitter: float = 0.1
    period_jitter: float = 0.05
    cardiac_frequency_hz: float = 1.1
    cardiac_amplitude_mm: tuple[float, float, float] = (0.2, 0.3, 1.0)
    cardiac_phase_rad: float = 0.0

    def __post_init__(self) -> None:
        checked = {
            "period_s": _number("period_s", self.period_s, 2.0, 8.0),
            "shape_n": _number("shape_n", self.shape_n, 1.0, 10.0),
            "phase_rad": _number("phase_rad", self.phase_rad),
            "respiration_excursion_mm": _vector(
                "respiration_excursion_mm", self.respiration_excursion_mm, 3, 100.0
            ),
            "rotation_excursion_deg": _vector("rotation_excursion_deg", self.rotation_excursion_deg, 3, 10.0),
            "amplitude_jitter": _number("amplitude_jitter", self.amplitude_jitter, 0.0, 0.5),
            "period_jitter": _number("period_jitter", self.period_jitter, 0.0, 0.3),
            "cardiac_frequency_hz": _number("cardiac_frequency_hz", self.cardiac_frequency_hz, 0.5, 3.0),
            "cardiac_amplitude_mm": _vector("cardiac_amplitude_mm", self.cardiac_amplitude_mm, 3, 20.0),
            "cardiac_phase_rad": _number("cardiac_phase_rad", self.cardiac_phase_rad),
        }
        for key, value in checked.items():
            object.__setattr__(self, key, value)

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TumourMotionConfig:
        return _from_dict(cls, data)


class TumourMotion:
    """Seeded tumour (tissue) motion; :meth:`pose` gives the displacement from rest at times ``t``.

    Cycle-to-cycle variation: breathing cycle ``k`` has depth ``a_k = 1 + amplitude_jitter * N(0,1)``
    and period ``tau_k = period_s * (1 + period_jitter * N(0,1))`` (both clipped to +-3 std), drawn
    from ``numpy.random.default_rng(seed)`` in cycle order, so a pose depends only on (config, seed, t).
    Cycles begin and end at end-exhale, where ``cos^{2n}`` and its first 2n-1 derivatives vanish,
    so the motion is smooth (C^{2n-1}) across cycle boundaries.
    """

    _CHUNK = 32

    def __init__(self, config: TumourMotionConfig | None = None, seed: int | None = 0) -> None:
        self.config = TumourMotionConfig() if config is None else config
        if not isinstance(self.config, TumourMotionConfig):
            raise TypeError(f"`config` must be a TumourMotionConfig; received {type(config).__name__}")
        self.seed = seed
        self._rng = np.random.default_rng(seed)
        cfg = self.config
        # breathing phase theta (cycles) at the first cycle start: the end-exhale point <= 0,
        # where pi * theta - phi = -pi/2 (mod pi)
        self._theta0 = -((-(cfg.phase_rad / math.pi + 0.5)) % 1.0)
        self._starts = np.zeros(0)
        self._periods = np.zeros(0)
        self._depths = np.zeros(0)
        self._extend(0.0)

    def _extend(self, t_max: float) -> None:
        cfg = self.config
        while self._starts.size == 0 or self._starts[-1] + self._periods[-1] <= t_max:
            z = np.clip(self._rng.standard_normal((self._CHUNK, 2)), -3.0, 3.0)
            periods = cfg.period_s * (1.0 + cfg.period_jitter * z[:, 1])
            depths = 1.0 + cfg.amplitude_jitter * z[:, 0]
            first = (
                self._theta0 * periods[0] if self._starts.size == 0 else self._starts[-1] + self._periods[-1]
            )
            starts = first + np.concatenate([[0.0], np.cumsum(periods[:-1])])
            self._starts = np.concatenate([self._starts, starts])
            self._periods = np.concatenate([self._periods, periods])
            self._depths = np.concatenate([self._depths, depths])

    def breathing(self, t: Any) -> tuple[np.ndarray, np.ndarray]:
        """(waveform in [0, 1] = cos^{2n}(pi theta - phi), per-cycle depth) at times ``t`` (s)."""
        times, _ = _as_time(t)
        return self._breathing(times)

    def _breathing(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self._extend(float(times.max()))
        k = np.searchsorted(self._starts, times, side="right") - 1
        theta = self._theta0 + k + (times - self._starts[k]) / self._periods[k]
        wave = (np.cos(math.pi * theta - self.config.phase_rad) ** 2) ** self.config.shape_n
        return wave, self._depths[k]

    def pose(self, t: Any) -> tuple[np.ndarray, np.ndarray]:
        """Displacement from rest at ``t`` (s): position mm and quaternion (w, x, y, z), world axes.

        ``t`` scalar -> ``(3,), (4,)``; ``t`` of shape (samples,) -> ``(samples, 3), (samples, 4)``.
        """
        times, scalar = _as_time(t)
        cfg = self.config
        wave, depth = self._breathing(times)
        breath = (wave * depth)[:, None]
        cardiac = np.sin(2 * math.pi * cfg.cardiac_frequency_hz * times + cfg.cardiac_phase_rad)[:, None]
        position = breath * np.array(cfg.respiration_excursion_mm) + cardiac * np.array(
            cfg.cardiac_amplitude_mm
        )
        quaternion = rotvec_to_quat(breath * np.deg2rad(cfg.rotation_excursion_deg))
        if scalar:
            return position[0], quaternion[0]
        return position, quaternion

    def __repr__(self) -> str:
        return (
            f"TumourMotion(period_s={self.config.period_s}, shape_n={self.config.shape_n}, seed={self.seed})"
        )


# --------------------------------------------------------------------------- Stewart platform
@dataclasses.dataclass(frozen=True)
class StewartPlatformConfig:
    """Geometry of a 6-6 Stewart platform (mm, deg).

    Base joints sit at ``120 k +- base_joint_spacing_deg / 2`` on a circle of ``base_radius_mm``;
    top joints at ``120 k + 60 -+ platform_joint_spacing_deg / 2`` on ``platform_radius_mm``; the top
    centre is ``nominal_height_mm`` above the base at rest. Legs (prismatic) work within
    ``[leg_min_mm, leg_max_mm]``. ``mount_quaternion_wxyz`` rotates the platform frame (normal +z)
    into the world; the default points the normal along -x, towards the manipulator.
    """

    base_radius_mm: float = 75.0
    platform_radius_mm: float = 50.0
    base_joint_spacing_deg: float = 20.0
    platform_joint_spacing_deg: float = 20.0
    nominal_height_mm: float = 100.0
    leg_min_mm: float = 98.0
    leg_max_mm: float = 125.0
    mount_quaternion_wxyz: tuple[float, float, float, float] = (math.sqrt(0.5), 0.0, -math.sqrt(0.5), 0.0)

    def __post_init__(self) -> None:
        checked = {
            "base_radius_mm": _number("base_radius_mm", self.base_radius_mm, 1.0, 1e4),
            "platform_radius_mm": _number("platform_radius_mm", self.platform_radius_mm, 1.0, 1e4),
            "base_joint_spacing_deg": _number(
                "base_joint_spacing_deg", self.base_joint_spacing_deg, 0.0, 119.0
            ),
            "platform_joint_spacing_deg": _number(
                "platform_joint_spacing_deg", self.platform_joint_spacing_deg, 0.0, 119.0
            ),
            "nominal_height_mm": _number("nominal_height_mm", self.nominal_height_mm, 1.0, 1e4),
            "leg_min_mm": _number("leg_min_mm", self.leg_min_mm, 0.0, 1e4),
            "leg_max_mm": _number("leg_max_mm", self.leg_max_mm, 0.0, 1e4),
        }
        quat = np.array(_vector("mount_quaternion_wxyz", self.mount_quaternion_wxyz, 4))
        if not abs(np.linalg.norm(quat) - 1.0) < 1e-6:
            raise ValueError(
                f"`mount_quaternion_wxyz` must be a unit quaternion; received norm {np.linalg.norm(quat):.6g}"
            )
        checked["mount_quaternion_wxyz"] = tuple(float(v) for v in quat)
        if checked["leg_min_mm"] >= checked["leg_max_mm"]:
            raise ValueError(
                "`leg_min_mm` must be < `leg_max_mm`; "
                f"received {checked['leg_min_mm']} >= {checked['leg_max_mm']}"
            )
        for key, value in checked.items():
            object.__setattr__(self, key, value)

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> StewartPlatformConfig:
        return _from_dict(cls, data)


class StewartPlatform:
    """Kinematics of a 6-6 Stewart platform carrying the tissue (poses as in the module docstring)."""

    def __init__(self, config: StewartPlatformConfig | None = None) -> None:
        self.config = StewartPlatformConfig() if config is None else config
        if not isinstance(self.config, StewartPlatformConfig):
            raise TypeError(f"`config` must be a StewartPlatformConfig; received {type(config).__name__}")
        cfg = self.config
        k = np.repeat(np.arange(3), 2)
        sign = np.tile([-1.0, 1.0], 3)
        base_angle = np.deg2rad(120.0 * k + sign * cfg.base_joint_spacing_deg / 2)
        # leg 0 of the base pair at 0 deg goes to the top pair at -60 deg, leg 1 to the pair at +60 deg
        top_angle = np.deg2rad(120.0 * k + sign * (60.0 - cfg.platform_joint_spacing_deg / 2))
        #: (6, 3) base joints and top joints in the platform frame (mm)
        self.base_joints = np.stack(
            [cfg.base_radius_mm * np.cos(base_angle), cfg.base_radius_mm * np.sin(base_angle), np.zeros(6)], 1
        )
        self.top_joints = np.stack(
            [
                cfg.platform_radius_mm * np.cos(top_angle),
                cfg.platform_radius_mm * np.sin(top_angle),
                np.zeros(6),
            ],
            1,
        )
        self._mount = quat_to_matrix(np.array(cfg.mount_quaternion_wxyz))
        self.nominal_leg_lengths = self.inverse_kinematics(np.zeros(3), np.array([1.0, 0, 0, 0]))
        low, high = cfg.leg_min_mm, cfg.leg_max_mm
        if np.any(self.nominal_leg_lengths < low) or np.any(self.nominal_leg_lengths > high):
            raise ValueError(
                f"the rest leg length {self.nominal_leg_lengths[0]:.3f} mm must lie within the stroke "
                f"[leg_min_mm, leg_max_mm] = [{low}, {high}] mm; change the geometry or the stroke"
            )

    def inverse_kinematics(self, position: Any, quaternion: Any) -> np.ndarray:
        """Leg lengths (mm) of displacement poses; ``(3,), (4,) -> (6,)``, ``(N, 3), (N, 4) -> (N, 6)``."""
        pos = np.asarray(position, dtype=float)
        quat = np.asarray(quaternion, dtype=float)
        if (
            pos.shape[-1:] != (3,)
            or quat.shape[-1:] != (4,)
            or pos.shape[:-1] != quat.shape[:-1]
            or pos.ndim > 2
        ):
            raise ValueError(
                "`position` and `quaternion` must be (3,) and (4,) or (N, 3) and (N, 4); "
                f"received {pos.shape} and {quat.shape}"
            )
        mount = self._mount
        # displacement in the platform frame: d_B = M^T d_W, R_B = M^T R_W M
        d_b = pos @ mount
        r_b = mount.T @ quat_to_matrix(quat) @ mount
        top = np.einsum("...ij,kj->...ki", r_b, self.top_joints)
        legs = (
            top + d_b[..., None, :] + np.array([0.0, 0.0, self.config.nominal_height_mm]) - self.base_joints
        )
        return np.linalg.norm(legs, axis=-1)

    def forward_kinematics(
        self,
        leg_lengths: Any,
        initial_guess: tuple[Any, Any] | None = None,
        tol_mm: float = 1e-10,
        max_iter: int = 50,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Displacement pose (position mm (3,), quaternion (4,)) with the given leg lengths (6,).

        Newton's method on (position, rotation vector) from ``initial_guess`` (default: rest);
        raises RuntimeError if the leg residual does not fall below ``tol_mm``.
        """
        lengths = np.asarray(leg_lengths, dtype=float)
        if lengths.shape != (6,) or not np.all(np.isfinite(lengths)):
            raise ValueError(f"`leg_lengths` must be 6 finite numbers; received shape {lengths.shape}")
        if initial_guess is None:
            x = np.zeros(6)
        else:
            guess_pos, guess_quat = (np.asarray(v, dtype=float) for v in initial_guess)
            x = np.concatenate([guess_pos, quat_to_rotvec(guess_quat)])

        def residual(v: np.ndarray) -> np.ndarray:
            return self.inverse_kinematics(v[..., :3], rotvec_to_quat(v[..., 3:])) - lengths

        step = 1e-6
        eye = np.eye(6) * step
        res = residual(x)
        for _ in range(max_iter):
            if np.max(np.abs(res)) < tol_mm:
                return x[:3].copy(), rotvec_to_quat(x[3:])
            jac = (residual(x + eye) - residual(x - eye)).T / (2 * step)
            x = x - np.linalg.solve(jac, res)
            res = residual(x)
        if np.max(np.abs(res)) < tol_mm:
            return x[:3].copy(), rotvec_to_quat(x[3:])
        raise RuntimeError(
            f"forward kinematics did not converge in {max_iter} iterations: leg residual "
            f"{np.max(np.abs(res)):.3g} mm > tol_mm={tol_mm}"
        )

    def check_trajectory(self, positions: Any, quaternions: Any, time: Any = None) -> np.ndarray:
        """Leg lengths ``(samples, 6)`` of a pose trajectory; ValueError if a leg leaves its stroke.

        The error names the first offending leg, its time index (and time in s if ``time`` is given),
        its length and the stroke.
        """
        pos = np.atleast_2d(np.asarray(positions, dtype=float))
        quat = np.atleast_2d(np.asarray(quaternions, dtype=float))
        lengths = self.inverse_kinematics(pos, quat)
        low, high = self.config.leg_min_mm, self.config.leg_max_mm
        bad = (lengths < low) | (lengths > high) | ~np.isfinite(lengths)
        if np.any(bad):
            index, leg = (int(i) for i in np.argwhere(bad)[0])
            when = "" if time is None else f" (t = {float(np.atleast_1d(time)[index]):.4g} s)"
            raise ValueError(
                f"trajectory beyond the platform stroke: leg {leg} would be {lengths[index, leg]:.3f} mm "
                f"at time index {index}{when}; the stroke is [{low}, {high}] mm "
                f"({int(np.count_nonzero(bad.any(axis=1)))} of {len(lengths)} samples out of stroke)"
            )
        return lengths

    def __repr__(self) -> str:
        c = self.config
        return f"StewartPlatform(stroke=[{c.leg_min_mm}, {c.leg_max_mm}] mm, height={c.nominal_height_mm} mm)"


# --------------------------------------------------------------------------- tissue in MuJoCo
def tumour_point_world(
    motion: TumourMotion,
    t: Any,
    tissue_position_mm: Any,
    tissue_quaternion: Any,
    tumour_point_tissue_mm: Any,
) -> np.ndarray:
    """World position (mm) of a point fixed in the tissue frame while the tissue moves.

    ``tissue_position_mm`` / ``tissue_quaternion`` are the rest pose of the tissue body (world);
    the displacement of :meth:`TumourMotion.pose` acts about the tissue origin in world axes.
    Returns ``(3,)`` for scalar ``t`` and ``(samples, 3)`` otherwise.
    """
    disp, quat = motion.pose(t)
    rest_rot = quat_to_matrix(np.asarray(tissue_quaternion, dtype=float))
    point = rest_rot @ np.asarray(tumour_point_tissue_mm, dtype=float)
    return np.asarray(tissue_position_mm, dtype=float) + disp + quat_to_matrix(quat) @ point


class TissueDriver:
    """Moves the mocap body ``body`` of a MuJoCo model along a tumour motion played by a platform.

    The platform top carries the tissue with its centre at the tissue origin. :meth:`update` sets
    ``data.mocap_pos`` (m) / ``data.mocap_quat`` from the rest pose composed with the displacement,
    checks the platform stroke and calls ``mujoco.mj_kinematics`` so ``mj_ray`` sees the new pose.
    ``tumour_point_mm`` is a point fixed in the tissue frame (mm); ``None`` takes the point of the
    tissue surface hit by the fibre axis (site ``site``) in the configuration ``data`` holds now.
    """

    def __init__(
        self,
        model: Any,
        data: Any,
        motion: TumourMotion,
        platform: StewartPlatform,
        body: str = "tissue",
        tumour_point_mm: Any = None,
        site: str = "fibre_tip",
    ) -> None:
        import mujoco

        self.model, self.data, self.motion, self.platform, self.body = model, data, motion, platform, body
        self.body_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
        if self.body_id < 0:
            raise ValueError(f"`body` must name a body of the model; received {body!r} (not found)")
        self.mocap_id = int(model.body_mocapid[self.body_id])
        if self.mocap_id < 0:
            raise ValueError(f"`body` must be a mocap body (mocap='true'); received {body!r}, which is not")
        #: rest pose of the tissue: where the mocap body is now (the plant places it at reset),
        #: world position (mm) and quaternion (w, x, y, z)
        self.rest_position_mm = np.array(data.mocap_pos[self.mocap_id], dtype=float) * MM_PER_M
        self.rest_quaternion = np.array(data.mocap_quat[self.mocap_id], dtype=float)
        self._set_pose(np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))
        if tumour_point_mm is None:
            from ssmpc.testbed.laser import laser_spot

            spot = laser_spot(model, data, site=site, tissue_body=body)
            if not spot.hit:
                raise ValueError(
                    f"the fibre axis of site {site!r} misses the tissue at rest, so there is no default "
                    "tumour point; pass `tumour_point_mm` (tissue frame, mm)"
                )
            tumour_point_mm = spot.tissue_mm
        #: tumour point in the tissue frame (mm)
        self.tumour_point_mm = np.array(_vector("tumour_point_mm", list(tumour_point_mm), 3))
        self.time = 0.0

    def _set_pose(self, displacement_mm: np.ndarray, quaternion: np.ndarray) -> None:
        import mujoco

        self.data.mocap_pos[self.mocap_id] = (self.rest_position_mm + displacement_mm) / MM_PER_M
        quat = quat_multiply(quaternion, self.rest_quaternion)
        self.data.mocap_quat[self.mocap_id] = quat / np.linalg.norm(quat)
        mujoco.mj_kinematics(self.model, self.data)

    def update(self, t: float, check: bool = True) -> None:
        """Put the tissue at its pose at time ``t`` (s); ValueError if the platform cannot reach it.

        ``check=False`` skips the stroke check, e.g. once :meth:`check` passed for the whole run.
        """
        disp, quat = self.motion.pose(float(t))
        if check:
            self.platform.check_trajectory(disp, quat, time=[float(t)])
        self._set_pose(disp, quat)
        self.time = float(t)

    def tissue_pose(self, t: Any) -> tuple[np.ndarray, np.ndarray]:
        """World pose of the tissue at ``t``: position mm and quaternion (w, x, y, z)."""
        disp, quat = self.motion.pose(t)
        return self.rest_position_mm + disp, quat_multiply(quat, self.rest_quaternion)

    def tumour_point_world(self, t: Any) -> np.ndarray:
        """World position (mm) of the tumour point at ``t`` ((3,) or (samples, 3)); data is untouched."""
        return tumour_point_world(
            self.motion, t, self.rest_position_mm, self.rest_quaternion, self.tumour_point_mm
        )

    def check(self, duration_s: float, dt_s: float = 0.01) -> np.ndarray:
        """Leg lengths over ``[0, duration_s]``; ValueError if the motion leaves the platform stroke."""
        times = np.arange(
            0.0, _number("duration_s", duration_s, 0.0) + 0.5 * dt_s, _number("dt_s", dt_s, 1e-6)
        )
        disp, quat = self.motion.pose(times)
        return self.platform.check_trajectory(disp, quat, time=times)


# --------------------------------------------------------------------------- plotting
def plot_tumour_motion(
    motion: TumourMotion, duration: float, ax: Any = None, dt: float = 0.01
) -> tuple[Any, Any]:
    """Plot the tissue displacement (x, y, z in mm) over ``[0, duration]`` s; returns ``(fig, ax)``."""
    from matplotlib.figure import Figure

    duration = _number("duration", duration, 1e-6)
    if ax is None:
        fig = Figure(figsize=(7, 3.5), layout="constrained")
        ax = fig.add_subplot()
    else:
        fig = ax.figure
    times = np.arange(0.0, duration + 0.5 * dt, dt)
    position, _ = motion.pose(times)
    for axis, name in enumerate("xyz"):
        ax.plot(times, position[:, axis], label=name)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("tissue displacement [mm]")
    ax.set_title(
        f"tumour motion: tau = {motion.config.period_s:g} s, n = {motion.config.shape_n:g}, "
        f"cardiac {motion.config.cardiac_frequency_hz:g} Hz"
    )
    ax.legend(loc="upper right")
    return fig, ax
