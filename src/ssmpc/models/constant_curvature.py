"""Constant-curvature (CC) model of one bending segment with a rigid cap, four cables at 90 deg.

Configuration ``q = (bend_y, bend_z)``: the singularity-free pair ``theta cos(phi), theta sin(phi)``
of the total bending angle ``theta`` and the bending plane ``phi`` (measured about the long axis
+x from +y), so ``bend_y`` bends the tip towards +y and ``bend_z`` towards +z. The base is at the
origin with its axis along +x; the arc of length ``bending_length`` carries a rigid cap of length
``cap_length`` whose end is the tip point; the second feature point lies ``feature_spacing`` mm
behind it on the tip axis.

Statics: the curvature of each bending plane is proportional to the tension difference of its
opposed cable pair over the bending stiffness, ``kappa = r (T+ - T-) / EI``. Dynamics: one
second-order system per bending plane (the notches make the planes differ),
``bend'' = -omega^2 bend - 2 zeta omega bend' + gain * drive + offset`` with ``drive = G u``
(the input-to-plane map) and the constant ``offset`` for the gravity sag; identified per axis
from the decays and forced runs (an equation-error ARX start refined by output error).

State ``x = (bend_y, bend_z, rate_y, rate_z)`` (rad, rad/s), continuous time.

About 650 lines: kinematics, the per-plane identification (ARX start, refinement) and the
SurrogateModel interface share the model's geometry; they are kept together on purpose.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar, Literal

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.signal

from ssmpc.datasets.resample import fill_dropped_frames
from ssmpc.datasets.trajectory import TIP2_CHANNELS, TIP_CHANNELS, Trajectory
from ssmpc.models.base import SurrogateModel, batched
from ssmpc.models.koopman import prepare_training_data

__all__ = [
    "ConstantCurvatureModel",
    "CABLE_ANGLES",
    "arc_points",
    "cable_lengths",
    "bend_from_cable_lengths",
    "infer_input_map",
]

#: Angular position (rad, about +x from +y) of the cables tension_y_pos, tension_y_neg,
#: tension_z_pos, tension_z_neg.
CABLE_ANGLES = (0.0, math.pi, 0.5 * math.pi, 1.5 * math.pi)
POINT_CHANNELS = TIP_CHANNELS + TIP2_CHANNELS
FRAMES = ("auto", "absolute", "relative")
IDENTIFICATIONS = ("joint", "staged")
_SMALL = 1e-6  # theta^2 below which the series are used


# ------------------------------------------------------------------------------ kinematics
def _arc_functions(theta2: np.ndarray, np_: Any = np) -> tuple[Any, Any, Any]:
    """cos(theta), sin(theta)/theta, (1 - cos(theta))/theta^2 from theta^2 (smooth at 0)."""
    theta2 = np.asarray(theta2, float)
    small = theta2 < _SMALL
    safe = np.where(small, 1.0, theta2)
    theta = np.sqrt(safe)
    sinc = np.where(small, 1.0 - theta2 / 6.0 + theta2**2 / 120.0, np.sin(theta) / theta)
    cosc = np.where(small, 0.5 - theta2 / 24.0 + theta2**2 / 720.0, (1.0 - np.cos(theta)) / safe)
    cos = np.where(small, 1.0 - theta2 / 2.0 + theta2**2 / 24.0, np.cos(theta))
    return cos, sinc, cosc


def arc_points(
    bend: np.ndarray, bending_length: float, cap_length: float = 0.0, feature_spacing: float = 1.0
) -> np.ndarray:
    """Tip point and the point ``feature_spacing`` behind it, (..., 6): tip_xyz, tip2_xyz (mm).

    ``bend`` is (..., 2) = (bend_y, bend_z) in rad; base at the origin, long axis +x.
    """
    bend = np.asarray(bend, dtype=float)
    if bend.shape[-1:] != (2,):
        raise ValueError(
            f"`bend` must have last axis of length 2 (bend_y, bend_z); received shape {bend.shape}"
        )
    cos, sinc, cosc = _arc_functions(np.sum(bend**2, axis=-1))
    end = np.concatenate(
        [(bending_length * sinc)[..., None], bending_length * cosc[..., None] * bend], axis=-1
    )
    tangent = np.concatenate([cos[..., None], sinc[..., None] * bend], axis=-1)
    tip = end + cap_length * tangent
    return np.concatenate([tip, tip - feature_spacing * tangent], axis=-1)


def cable_lengths(
    bend: np.ndarray, bending_length: float, cable_radius: float, angles: Sequence[float] = CABLE_ANGLES
) -> np.ndarray:
    """Cable lengths along the bent segment, (..., n_cables): ``L - r (bend_y cos a + bend_z sin a)``."""
    bend = np.asarray(bend, dtype=float)
    if bend.shape[-1:] != (2,):
        raise ValueError(
            f"`bend` must have last axis of length 2 (bend_y, bend_z); received shape {bend.shape}"
        )
    directions = np.array([[math.cos(a), math.sin(a)] for a in angles])
    return bending_length - cable_radius * bend @ directions.T


def bend_from_cable_lengths(
    lengths: np.ndarray, cable_radius: float, angles: Sequence[float] = CABLE_ANGLES
) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`cable_lengths` (least squares over >= 3 cables): (bend (..., 2), length (...))."""
    lengths = np.asarray(lengths, dtype=float)
    if lengths.shape[-1] != len(angles) or len(angles) < 3:
        raise ValueError(
            f"`lengths` must have last axis of length {len(angles)} (one per cable, at least 3); "
            f"received shape {lengths.shape}"
        )
    design = np.array([[1.0, -cable_radius * math.cos(a), -cable_radius * math.sin(a)] for a in angles])
    solution = lengths @ np.linalg.pinv(design).T
    return solution[..., 1:], solution[..., 0]


def infer_input_map(input_names: Sequence[str]) -> dict[str, list[float]]:
    """Input -> (weight on the y plane, weight on the z plane), from the names.

    ``tension_y_pos``/``tension_y_neg`` (and z) give +1/-1 on their plane (the drive is the
    tension difference of the opposed pair); a name with a ``y`` or ``z`` token and no sign
    (``y_motor_cmd``) gives +1 on that plane.
    """
    mapping = {}
    for name in input_names:
        tokens = name.lower().replace("-", "_").split("_")
        planes = [p for p, axis in enumerate(("y", "z")) if axis in tokens]
        if len(planes) != 1:
            raise ValueError(
                f"cannot infer the bending plane of input {name!r} from its name (expected one 'y' or 'z' "
                "token, e.g. tension_y_pos or z_motor_cmd); pass `input_map`"
            )
        sign = -1.0 if ("neg" in tokens or "minus" in tokens) else 1.0
        weights = [0.0, 0.0]
        weights[planes[0]] = sign
        mapping[name] = weights
    return mapping


# --------------------------------------------------------------------- per-axis simulation
def _discrete(
    omega2: float, damping: float, gain: float, offset: float, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold map of one plane: x+ = Phi x + Gamma [drive, 1]."""
    A = np.array([[0.0, 1.0], [-omega2, -damping]])
    disc = damping**2 - 4 * omega2
    if omega2 > 0 and abs(disc) > 1e-9 * max(1.0, damping**2):
        # distinct eigenvalues: Phi = V e^(L dt) V^-1, Gamma = A^-1 (Phi - I) B
        root = np.sqrt(complex(disc))
        lam = np.array([(-damping + root) / 2, (-damping - root) / 2])
        V = np.array([[1.0, 1.0], lam])
        Phi = np.real((V * np.exp(lam * dt)) @ np.linalg.inv(V))
        B = np.array([[0.0, 0.0], [gain, offset]])
        return Phi, np.linalg.solve(A, (Phi - np.eye(2)) @ B)
    M = np.zeros((4, 4))
    M[0, 1] = 1.0
    M[1, :] = [-omega2, -damping, gain, offset]
    E = scipy.linalg.expm(M * dt)
    return E[:2, :2], E[:2, 2:]


def _lsim_many(Phi: np.ndarray, W: np.ndarray, X0: np.ndarray) -> np.ndarray:
    """First state of x[k+1] = Phi x[k] + W[k, c] from x[0] = X0[c], for all columns c: (n, c)."""
    n = W.shape[0]
    lam, V = np.linalg.eig(Phi)
    if abs(lam[0] - lam[1]) > 1e-9 * max(1.0, abs(lam[0])) and np.linalg.cond(V) < 1e8:
        Vinv = np.linalg.inv(V)
        steps = np.arange(1, n)[:, None]
        out = np.zeros((n, X0.shape[0]), dtype=complex)
        for i in range(2):  # modal coordinates: xi_i[k+1] = lam_i xi_i[k] + (Vinv w[k])_i
            xi0 = X0[:, 0] * Vinv[i, 0] + X0[:, 1] * Vinv[i, 1]
            wp = W[:-1, :, 0] * Vinv[i, 0] + W[:-1, :, 1] * Vinv[i, 1]
            xi = np.empty((n, X0.shape[0]), dtype=complex)
            xi[0] = xi0
            xi[1:] = lam[i] ** steps * xi0 + scipy.signal.lfilter([1.0], [1.0, -lam[i]], wp, axis=0)
            out += V[0, i] * xi
        return np.real(out)
    x = np.empty((n,) + X0.shape)
    x[0] = X0
    for k in range(n - 1):
        x[k + 1] = x[k] @ Phi.T + W[k]
    return x[..., 0]


def _simulate_axis(params: Sequence[float], drive: np.ndarray, x0: np.ndarray, dt: float) -> np.ndarray:
    """Bend angle of one plane, (samples,), from state ``x0`` under ``drive`` (samples,)."""
    omega2, damping, gain, offset = params
    Phi, Gamma = _discrete(omega2, damping, gain, offset, dt)
    w = np.column_stack([drive, np.ones(drive.shape[0])]) @ Gamma.T
    return _lsim_many(Phi, w[:, None, :], np.asarray(x0, float)[None, :])[:, 0]


def _arx_start(segments: list[tuple[np.ndarray, np.ndarray]], dt: float) -> list[float]:
    """(omega^2, 2 zeta omega, gain, offset) from an equation-error ARX(2) fit."""
    rows, target = [], []
    for bend, drive in segments:
        if bend.shape[0] < 3:
            continue
        block = np.column_stack([bend[1:-1], bend[:-2], drive[1:-1], np.ones(bend.shape[0] - 2), bend[2:]])
        block = block[np.all(np.isfinite(block), axis=1)]
        rows.append(block[:, :4])
        target.append(block[:, 4])
    fallback = [(2 * math.pi * 3.0) ** 2, 2 * 0.1 * 2 * math.pi * 3.0, 0.0, 0.0]
    if not rows:
        return fallback
    a1, a2, g, c = np.linalg.lstsq(np.vstack(rows), np.concatenate(target), rcond=None)[0]
    poles = np.roots([1.0, -a1, -a2]).astype(complex)
    if np.any(np.abs(poles) >= 1) or np.any(np.abs(poles) <= 0) or abs(1 - a1 - a2) < 1e-12:
        return fallback
    s = np.log(poles) / dt
    omega2, damping = float(np.real(s[0] * s[1])), float(-np.real(s[0] + s[1]))
    if omega2 <= 0 or damping <= 0:
        return fallback
    dc = 1.0 - a1 - a2
    return [omega2, damping, float(omega2 * g / dc), float(omega2 * c / dc)]


# ------------------------------------------------------------------------------- the model
#: parameters of each plane's second-order model: omega^2, 2 zeta omega, gain, offset
_ARX_PARAMETERS = 4


class ConstantCurvatureModel(SurrogateModel):
    """Constant-curvature kinematics + one second-order system per bending plane.

    Parameters
    ----------
    bending_length : arc (soft body) length in mm (the design's 94 mm).
    cap_length : rigid cap from the arc end to the tip point along the tip axis, mm.
    feature_spacing : distance of the second feature point behind the tip, mm.
    cable_radius : radial position of the four cables, mm (between the 8.4 mm lumen and the
        14 mm outer diameter).
    input_map : ``{input name: [weight on y plane, weight on z plane]}``; ``None`` infers it
        from the input names (:func:`infer_input_map`).
    frame : "absolute" (base at the origin, the testbed), "relative" (positions minus the straight
        rest pose, the real data: base at (-(L + cap), 0, 0) from the rest tip) or "auto" (relative
        when the training data say ``metadata['relative_to_equilibrium']``).
    refine : refine the ARX start by output-error least squares (recommended).
    identification : "joint" fits all four per-plane parameters to decays and forced runs together;
        "staged" takes stiffness and damping from the decays alone (as the SSM model does) and
        then gain and offset from all runs.
    """

    kind: ClassVar[str] = "cc"
    time_domain: ClassVar[Literal["continuous", "discrete"]] = "continuous"
    #: The input map is the cables' bending-plane directions (from the input names) with one gain
    #: per plane on the tension difference: a |u| feature or a creep state mapped like its input
    #: would share that gain, so it would not add a free weight but change the drive.
    virtual_inputs_unsupported: ClassVar[str | None] = (
        "its input map comes from the input names, one gain per bending plane on the tension "
        "difference, so it has no weight of its own for a |u| feature or a creep state"
    )

    def __init__(
        self,
        bending_length: float = 94.0,
        cap_length: float = 8.0,
        feature_spacing: float = 1.0,
        cable_radius: float = 5.6,
        input_map: Mapping[str, Sequence[float]] | None = None,
        frame: str = "auto",
        refine: bool = True,
        identification: str = "joint",
    ) -> None:
        self.bending_length = bending_length
        self.cap_length = cap_length
        self.feature_spacing = feature_spacing
        self.cable_radius = cable_radius
        self.input_map = input_map
        self.frame = frame
        self.refine = refine
        self.identification = identification

    def get_config(self) -> dict[str, Any]:
        return {
            "bending_length": self.bending_length,
            "cap_length": self.cap_length,
            "feature_spacing": self.feature_spacing,
            "cable_radius": self.cable_radius,
            "input_map": None if self.input_map is None else {k: list(v) for k, v in self.input_map.items()},
            "frame": self.frame,
            "refine": self.refine,
            "identification": self.identification,
        }

    def _validate(self) -> None:
        for name, low in (("bending_length", 0.0), ("cable_radius", 0.0), ("feature_spacing", 0.0)):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > low):
                raise ValueError(f"`{name}` must be a positive number of mm; received {value!r}")
        if not (
            isinstance(self.cap_length, int | float)
            and math.isfinite(self.cap_length)
            and self.cap_length >= 0
        ):
            raise ValueError(f"`cap_length` must be a number of mm >= 0; received {self.cap_length!r}")
        if self.frame not in FRAMES:
            raise ValueError(f"`frame` must be one of {FRAMES}; received {self.frame!r}")
        if self.identification not in IDENTIFICATIONS:
            raise ValueError(
                f"`identification` must be one of {IDENTIFICATIONS}; received {self.identification!r}"
            )
        if not isinstance(self.refine, bool):
            raise TypeError(f"`refine` must be a bool; received {self.refine!r}")
        if self.input_map is not None:
            if not isinstance(self.input_map, Mapping):
                raise TypeError(
                    f"`input_map` must be a mapping name -> [w_y, w_z]; received {self.input_map!r}"
                )
            for name, weights in self.input_map.items():
                w = np.asarray(weights, dtype=float)
                if w.shape != (2,) or not np.all(np.isfinite(w)):
                    raise ValueError(
                        f"`input_map[{name!r}]` must be two finite weights [w_y, w_z]; received {weights!r}"
                    )

    # --------------------------------------------------------------- kinematics
    def forward_kinematics(self, bend: np.ndarray) -> np.ndarray:
        """Measurements (in the model's channels and frame) from bends (..., 2)."""
        points = arc_points(bend, self.bending_length, self.cap_length, self.feature_spacing)
        if self.frame_ == "relative":
            points = points - self._rest_points
        return points[..., self.channel_index_]

    def inverse_kinematics(self, measurements: np.ndarray, iterations: int = 30) -> np.ndarray:
        """Bends (..., 2) whose forward kinematics best match the measurements (Gauss-Newton)."""
        z = np.asarray(measurements, dtype=float)
        n_out = len(self.channel_index_)
        if z.shape[-1:] != (n_out,):
            raise ValueError(
                f"`measurements` must have last axis of length {n_out}; received shape {z.shape}"
            )
        points = z if self.frame_ == "absolute" else z + self._rest_points[self.channel_index_]
        names = self.measurement_names_
        lateral = [names.index(n) for n in (("tip_y", "tip_z") if "tip_y" in names else ("tip2_y", "tip2_z"))]
        bend = points[..., lateral] / (0.5 * self.bending_length + self.cap_length)
        eps = 1e-7
        for _ in range(iterations):
            r = self.forward_kinematics(bend) - z
            J = np.stack(
                [(self.forward_kinematics(bend + eps * e) - z - r) / eps for e in np.eye(2)], axis=-1
            )  # (..., n_out, 2)
            JtJ = np.swapaxes(J, -1, -2) @ J + 1e-12 * np.eye(2)
            step = np.linalg.solve(JtJ, (np.swapaxes(J, -1, -2) @ r[..., None]))[..., 0]
            bend = bend - step
            if np.max(np.abs(step), initial=0.0) < 1e-13:
                break
        return bend

    @property
    def _rest_points(self) -> np.ndarray:
        return arc_points(np.zeros(2), self.bending_length, self.cap_length, self.feature_spacing)

    def cable_lengths(self, bend: np.ndarray) -> np.ndarray:
        """Lengths of the cables tension_y_pos, tension_y_neg, tension_z_pos, tension_z_neg (mm)."""
        return cable_lengths(bend, self.bending_length, self.cable_radius)

    def bend_from_cable_lengths(self, lengths: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`cable_lengths`."""
        return bend_from_cable_lengths(lengths, self.cable_radius)[0]

    # -------------------------------------------------------------------- fit
    def _fit(self, decays: Sequence[Trajectory], forced: Sequence[Trajectory]) -> ConstantCurvatureModel:
        """Identify the per-plane dynamics from decays and forced runs (inverse kinematics first)."""
        self._validate()
        dt, input_names, u_rest, segments = prepare_training_data(decays, forced, split_at_nan=False)
        every = list(decays) + list(forced)
        names = tuple(every[0].measurement_names)
        unknown = [n for n in names if n not in POINT_CHANNELS]
        if unknown or not set(TIP_CHANNELS) <= set(names) and not set(TIP2_CHANNELS) <= set(names):
            raise ValueError(
                f"measurement channels must be the tip points {list(POINT_CHANNELS)} "
                "(all of tip_* or tip2_*); "
                f"received {list(names)}"
            )
        if self.frame == "auto":
            frame = "relative" if every[0].metadata.get("relative_to_equilibrium") else "absolute"
        else:
            frame = self.frame
        mapping = infer_input_map(input_names) if self.input_map is None else dict(self.input_map)
        missing = [n for n in input_names if n not in mapping]
        extra = [n for n in mapping if n not in input_names]
        if missing or extra:
            raise ValueError(
                f"`input_map` must name exactly the inputs {list(input_names)}; "
                f"missing {missing}, unknown {extra}"
            )
        G = np.array([mapping[n] for n in input_names], dtype=float).reshape(len(input_names), 2).T
        self.measurement_names_, self.input_names_ = names, tuple(input_names)
        self.channel_index_ = [POINT_CHANNELS.index(n) for n in names]
        self.frame_, self.dt_, self.input_matrix_, self.input_rest_ = frame, dt, G, u_rest
        self.n_state_, self.n_input_, self.n_history_ = 4, len(input_names), 2
        axis_segments = []
        for y, u, is_forced in segments:
            received = np.all(np.isfinite(y), axis=1)
            if received.sum() < 3:
                continue
            # dropped frames: interpolated for the ARX start, never scored by the output error
            filled = fill_dropped_frames(y, np.arange(len(y)))
            self._check_reach(filled)
            bend = self.inverse_kinematics(filled)
            bend[~received] = np.nan
            axis_segments.append((bend, u @ G.T, is_forced))
        if not axis_segments:
            raise ValueError("no trajectory segment has the 3 finite samples the fit needs")
        n_rows = sum(int(np.sum(np.all(np.isfinite(b), axis=1)[2:])) for b, _, _ in axis_segments)
        if n_rows < _ARX_PARAMETERS:
            raise ValueError(
                f"too few samples: the per-plane fit has {_ARX_PARAMETERS} parameters and needs at least as "
                f"many finite samples after the first two of each run; received {n_rows}"
            )
        staged = self.identification == "staged"
        if staged and not (any(f for *_, f in axis_segments) and not all(f for *_, f in axis_segments)):
            raise ValueError(
                "`identification`='staged' needs both decays and forced runs; pass both or use 'joint'"
            )
        params, errors = [], []
        for j in range(2):
            per_axis = [(b[:, j], d[:, j]) for b, d, _ in axis_segments]
            start = _arx_start(per_axis, dt)
            if not self.refine:
                p, rms = start, float("nan")
            elif staged:
                free = [(b[:, j], d[:, j]) for b, d, f in axis_segments if not f]
                auto, _ = self._refine_axis(_arx_start(free, dt), free, dt)
                p, rms = self._refine_axis(start, per_axis, dt, fixed=auto[:2])
            else:
                p, rms = self._refine_axis(start, per_axis, dt)
            params.append(p)
            errors.append(rms)
        fitted = np.array(params)
        self.stiffness_, self.damping_ = fitted[:, 0], fitted[:, 1]
        self.gain_, self.offset_ = fitted[:, 2], fitted[:, 3]
        self.fit_rmse_rad_ = np.array(errors)
        return self

    def _check_reach(self, measurements: np.ndarray) -> None:
        """Reject measurements no arc of this length can reach (wrong units or frame)."""
        points = (
            measurements
            if self.frame_ == "absolute"
            else measurements + self._rest_points[self.channel_index_]
        )
        reach = self.bending_length + self.cap_length + self.feature_spacing
        distance = float(np.max(np.abs(points)))
        if not distance <= 2.0 * reach:
            raise ValueError(
                f"`measurements` must lie within the reach of the {reach:g} mm arm "
                f"(|coordinate| <= {2 * reach:g} mm in the {self.frame_!r} frame); received "
                f"{distance:.4g} mm "
                "(check the units, `frame` and `bending_length`)"
            )

    def _refine_axis(
        self,
        start: list[float],
        per_axis: list[tuple[np.ndarray, np.ndarray]],
        dt: float,
        fixed: Sequence[float] | None = None,
    ) -> tuple[list[float], float]:
        """Output-error fit of one plane by variable projection.

        For given (omega, zeta) the simulated bend is linear in the gain, the offset and each
        segment's initial state, which are solved by linear least squares; (omega, zeta) are found
        by a coarse grid plus the ARX start, then refined by nonlinear least squares.
        ``fixed = (omega^2, 2 zeta omega)`` keeps the autonomous part and fits gain and offset only.
        """
        target = np.concatenate([b for b, _ in per_axis])
        scored = np.isfinite(target)
        target = target[scored]
        has_drive = any(np.any(d != 0) for _, d in per_axis)

        lengths = [b.size for b, _ in per_axis]
        n_max = max(lengths)
        driven = [i for i, (_, drive) in enumerate(per_axis) if np.any(drive != 0)]
        drives = np.zeros((n_max, len(driven)))
        for column, i in enumerate(driven):
            drives[: lengths[i], column] = per_axis[i][1]

        def design(omega: float, zeta: float) -> np.ndarray:
            # one batched simulation: the step and initial-state responses are shared by all
            # segments, the drive responses are one column per (zero-padded) segment
            Phi, Gamma = _discrete(omega**2, 2 * zeta * omega, 1.0, 1.0, dt)
            n_seg = len(per_axis)
            W = np.zeros((n_max, 3 + len(driven), 2))
            W[:, 0] = Gamma[:, 1]
            W[:, 3:] = drives[:, :, None] * Gamma[:, 0]
            X0 = np.zeros((3 + len(driven), 2))
            X0[1:3] = np.eye(2)
            columns = _lsim_many(Phi, W, X0)
            drive_column = {i: 3 + c for c, i in enumerate(driven)}
            M = np.zeros((scored.size, 2 + 2 * n_seg))
            row = 0
            for i, n in enumerate(lengths):
                if i in drive_column:
                    M[row : row + n, 0] = columns[:n, drive_column[i]]
                M[row : row + n, 1] = columns[:n, 0]
                M[row : row + n, 2 + 2 * i : 4 + 2 * i] = columns[:n, 1:3]
                row += n
            M = M[scored]
            return M if has_drive else M[:, 1:]

        def solve(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            M = design(*p)
            scale = np.linalg.norm(M, axis=0)
            scale[scale == 0] = 1.0
            Ms = M / scale
            normal = Ms.T @ Ms
            theta = np.linalg.solve(
                normal + 1e-12 * np.trace(normal) * np.eye(normal.shape[0]), Ms.T @ target
            )
            theta = theta / scale
            return theta, M @ theta - target

        nyquist = math.pi / dt
        if fixed is not None:
            p = np.array([math.sqrt(fixed[0]), fixed[1] / (2 * math.sqrt(fixed[0]))])
        else:
            candidates = [np.array([math.sqrt(start[0]), start[1] / (2 * math.sqrt(start[0]))])]
            candidates += [
                np.array([w, z]) for w in np.geomspace(2.0, 0.5 * nyquist, 8) for z in (0.05, 0.2, 0.6, 1.2)
            ]
            candidates = [np.clip(c, [0.2, 1e-3], [0.9 * nyquist, 3.0]) for c in candidates]
            p = min(candidates, key=lambda c: float(np.sum(solve(c)[1] ** 2)))
            result = scipy.optimize.least_squares(
                lambda q: solve(q)[1], p, bounds=([0.1, 1e-4], [nyquist, 3.0]), x_scale="jac"
            )
            p = result.x
        theta, residual = solve(p)
        gain, offset = (theta[0], theta[1]) if has_drive else (0.0, theta[0])
        omega, zeta = float(p[0]), float(p[1])
        return [omega**2, 2 * zeta * omega, float(gain), float(offset)], float(np.sqrt(np.mean(residual**2)))

    # ----------------------------------------------------------------- dynamics
    def _matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        A = np.zeros((4, 4))
        A[0, 2] = A[1, 3] = 1.0
        A[2, 0], A[3, 1] = -self.stiffness_
        A[2, 2], A[3, 3] = -self.damping_
        B = np.zeros((4, self.n_input_))
        B[2:] = self.gain_[:, None] * self.input_matrix_
        c = np.concatenate([np.zeros(2), self.offset_])
        return A, B, c

    def rhs(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        self._check_fitted()
        A, B, c = self._matrices()
        return batched(x, 4, "x") @ A.T + batched(u, self.n_input_, "u") @ B.T + c

    def rhs_jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self._check_fitted()
        x, u = batched(x, 4, "x"), batched(u, self.n_input_, "u")
        batch = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        A, B, _ = self._matrices()
        return np.broadcast_to(A, batch + A.shape).copy(), np.broadcast_to(B, batch + B.shape).copy()

    def rhs_symbolic(self, x: Any, u: Any) -> Any:
        import casadi

        self._check_fitted()
        A, B, c = self._matrices()
        return casadi.mtimes(casadi.DM(A), x) + casadi.mtimes(casadi.DM(B), u) + casadi.DM(c)

    def equilibrium_bend(self, u: np.ndarray) -> np.ndarray:
        """Static bends (..., 2) under a constant input: ``(gain * G u + offset) / omega^2``."""
        self._check_fitted()
        drive = batched(u, self.n_input_, "u") @ self.input_matrix_.T
        return (self.gain_ * drive + self.offset_) / self.stiffness_

    # ---------------------------------------------------------- encode / decode
    def encode(self, window: np.ndarray, inputs: np.ndarray | None = None) -> np.ndarray:
        """(bend, rate) from the last two measurements: inverse kinematics + backward difference."""
        self._check_fitted()
        window = np.asarray(window, dtype=float)
        n_out = len(self.measurement_names_)
        if window.shape != (2, n_out):
            raise ValueError(
                f"`window` must have shape (2, {n_out}) (n_history_, channels); received {window.shape}"
            )
        if not np.all(np.isfinite(window)):
            raise ValueError("`window` must be finite; received NaN or inf (a dropped tracker frame?)")
        bends = self.inverse_kinematics(window)
        return np.concatenate([bends[1], (bends[1] - bends[0]) / self.dt_])

    def encode_sequence(self, measurements: np.ndarray) -> np.ndarray:
        self._check_fitted()
        bends = self.inverse_kinematics(np.asarray(measurements, dtype=float))
        rates = np.vstack([np.zeros((1, 2)), np.diff(bends, axis=0) / self.dt_])
        return np.hstack([bends, rates])

    def decode(self, x: np.ndarray) -> np.ndarray:
        self._check_fitted()
        return self.forward_kinematics(batched(x, 4, "x")[..., :2])

    # ------------------------------------------------------------------ figures
    def summary(self) -> dict[str, Any]:
        info = super().summary()
        omega = np.sqrt(self.stiffness_)
        gain = self.gain_
        tension_inputs = all(n.startswith("tension") for n in self.input_names_) and self.n_input_ > 0
        stiffness = None
        if tension_inputs:
            # theta_static = L r dT / EI  =>  EI = L r omega^2 / gain  (N mm^2)
            stiffness = [
                float(self.bending_length * self.cable_radius * w2 / g) if g else None
                for w2, g in zip(self.stiffness_, gain, strict=True)
            ]
        info.update(
            frame=self.frame_,
            natural_frequency_hz=[float(w / (2 * math.pi)) for w in omega],
            damping_ratio=[float(c / (2 * w)) for c, w in zip(self.damping_, omega, strict=True)],
            static_gain_rad_per_input=[float(g / w2) for g, w2 in zip(gain, self.stiffness_, strict=True)],
            rest_bend_rad=[float(o / w2) for o, w2 in zip(self.offset_, self.stiffness_, strict=True)],
            bending_stiffness_Nmm2=stiffness,
            fit_rmse_rad=[float(e) for e in self.fit_rmse_rad_],
        )
        return info

    # -------------------------------------------------------------------- files
    @property
    def u_rest_(self) -> np.ndarray:
        """The rest input under its former name (``input_rest_``)."""
        return self.input_rest_

    def fitted_arrays(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        self._check_fitted()
        values = {
            "measurement_names": list(self.measurement_names_),
            "input_names": list(self.input_names_),
            "dt": float(self.dt_),
            "frame": self.frame_,
        }
        arrays = {
            "stiffness": self.stiffness_,
            "damping": self.damping_,
            "gain": self.gain_,
            "offset": self.offset_,
            "input_matrix": self.input_matrix_,
            "u_rest": self.input_rest_,
            "fit_rmse_rad": self.fit_rmse_rad_,
        }
        return values, arrays

    def load_fitted(self, values: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        self._validate()
        names = tuple(values["measurement_names"])
        unknown = [n for n in names if n not in POINT_CHANNELS]
        if unknown:
            raise ValueError(f"measurement channels must be among {list(POINT_CHANNELS)}; received {unknown}")
        if values["frame"] not in ("absolute", "relative"):
            raise ValueError(f"`frame` must be 'absolute' or 'relative'; received {values['frame']!r}")
        self.measurement_names_, self.input_names_ = names, tuple(values["input_names"])
        self.channel_index_ = [POINT_CHANNELS.index(n) for n in names]
        self.dt_, self.frame_ = float(values["dt"]), values["frame"]
        for name in ("stiffness", "damping", "gain", "offset", "fit_rmse_rad"):
            array = np.asarray(arrays[name], float)
            if array.shape != (2,):
                raise ValueError(f"array `{name}` must have shape (2,); received {array.shape}")
            setattr(self, f"{name}_", array)
        self.input_matrix_ = np.asarray(arrays["input_matrix"], float).reshape(2, len(self.input_names_))
        self.input_rest_ = np.asarray(arrays["u_rest"], float).reshape(len(self.input_names_))
        self.n_state_, self.n_input_, self.n_history_ = 4, len(self.input_names_), 2
