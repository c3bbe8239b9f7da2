"""Controller settings shared by every surrogate, and the MPC built from them.

The same settings (and the same tuning procedure) serve SSM-MPC, LK-MPC and CC-MPC. Weights are
normalised so that one set of numbers means the same for every model:

* the state cost weighs the model's :meth:`~ssmpc.models.SurrogateModel.tracking_mask`
  coordinates, each divided by its variance along the reference (so every tracked coordinate is
  O(1) whatever its units), times ``q_weight``; ``Qf = terminal_weight * Q``;
* the input cost is ``r_weight`` (and ``rate_weight`` for input changes) per input divided by the
  squared tension range, i.e. relative to pulling one cable from the floor to the maximum.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from typing import Any, Literal

import numpy as np

from ssmpc.control import DiscretisationWarning, MPCController, MPCProblem
from ssmpc.models.base import SurrogateModel

__all__ = ["TrackingSettings", "build_controller", "state_weights", "tip_weights"]


@dataclasses.dataclass(frozen=True)
class TrackingSettings:
    """MPC settings of a tracking controller (validated; ``to_dict``/``from_dict``)."""

    horizon: int = 20
    q_weight: float = 1.0
    terminal_weight: float = 1.0
    r_weight: float = 1e-2
    rate_weight: float = 0.0
    method: str | None = None
    substeps: int = 1
    mode: Literal["rti", "converged"] = "rti"
    compensate_latency: bool = True
    #: tension (N, one value or one per input) the input cost ``r_weight`` pulls towards;
    #: None: the model's fitted rest input (``input_rest_``)
    u_rest: float | tuple[float, ...] | None = None
    #: state estimate: "encoder" (the model's encoder on the raw window) or "ekf" (an extended
    #: Kalman filter on the model, see :mod:`ssmpc.closed_loop.estimation`)
    estimator: Literal["encoder", "ekf"] = "encoder"
    #: with "ekf": estimate a constant output disturbance (offset-free tracking)
    disturbance: bool = False
    #: "ekf" noise levels: tracker noise (mm), process noise (relative to each state's spread along
    #: the reference, per step), disturbance random walk (mm per step)
    measurement_noise_mm: float = 0.1
    process_noise: float = 0.05
    disturbance_noise_mm: float = 0.01
    #: what the state cost weighs: "state" (the tracked model coordinates, each over its variance
    #: along the reference; the paper) or "tip" (the decoded tip position error in mm, the same
    #: quantity for every model: ``Q = J' J / var`` with ``J`` the decoder's Jacobian) or "spot"
    #: (the laser spot's distance to the tumour point, :mod:`ssmpc.spot`; needs the laser-spot task)
    cost: Literal["state", "tip", "spot"] = "state"

    def __post_init__(self) -> None:
        if not (isinstance(self.horizon, int) and not isinstance(self.horizon, bool) and self.horizon >= 1):
            raise ValueError(f"`horizon` must be an integer >= 1; received {self.horizon!r}")
        for name in ("q_weight", "terminal_weight", "r_weight", "rate_weight"):
            value = getattr(self, name)
            if not (
                isinstance(value, int | float)
                and not isinstance(value, bool)
                and math.isfinite(value)
                and value >= 0
            ):
                raise ValueError(f"`{name}` must be a finite number >= 0; received {value!r}")
        if self.q_weight <= 0:
            raise ValueError(f"`q_weight` must be positive; received {self.q_weight!r}")
        if self.mode not in ("rti", "converged"):
            raise ValueError(f"`mode` must be 'rti' or 'converged'; received {self.mode!r}")
        if not (
            isinstance(self.substeps, int) and not isinstance(self.substeps, bool) and self.substeps >= 1
        ):
            raise ValueError(f"`substeps` must be an integer >= 1; received {self.substeps!r}")
        if self.cost not in ("state", "tip", "spot"):
            raise ValueError(f"`cost` must be 'state', 'tip' or 'spot'; received {self.cost!r}")
        if self.estimator not in ("encoder", "ekf"):
            raise ValueError(f"`estimator` must be 'encoder' or 'ekf'; received {self.estimator!r}")
        if not isinstance(self.disturbance, bool):
            raise ValueError(f"`disturbance` must be true or false; received {self.disturbance!r}")
        if self.disturbance and self.estimator != "ekf":
            raise ValueError("`disturbance`=true needs `estimator`='ekf'; received estimator='encoder'")
        for name in ("measurement_noise_mm", "process_noise", "disturbance_noise_mm"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)):
                raise ValueError(f"`{name}` must be a finite number >= 0; received {value!r}")
            if value < 0 or (name == "measurement_noise_mm" and value == 0):
                bound = "> 0" if name == "measurement_noise_mm" else ">= 0"
                raise ValueError(f"`{name}` must be a finite number {bound}; received {value!r}")
        if self.u_rest is not None:
            values = self.u_rest if isinstance(self.u_rest, list | tuple) else (self.u_rest,)
            if not values or not all(
                isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in values
            ):
                raise ValueError(
                    "`u_rest` must be None, a finite number or a list of finite numbers; "
                    f"received {self.u_rest!r}"
                )
            if isinstance(self.u_rest, list):
                object.__setattr__(self, "u_rest", tuple(float(v) for v in self.u_rest))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> TrackingSettings:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown tracking setting(s) {unknown}; expected some of {sorted(known)}")
        return cls(**values)


def state_weights(model: SurrogateModel, x_ref: np.ndarray) -> np.ndarray:
    """Diagonal state weights: tracked coordinates over their variance along the reference."""
    mask = model.tracking_mask()
    variance = np.var(np.asarray(x_ref, float), axis=0)
    floor = 1e-6 * max(float(np.max(variance * mask)), 1e-12)
    weights = mask / np.maximum(variance, floor)
    return weights / max(float(np.sum(mask)), 1.0)


def tip_weights(model: SurrogateModel, x_ref: np.ndarray) -> np.ndarray:
    """State weights (n_state, n_state) of the decoded tip position error: ``J' J / var``.

    ``J`` is d(tip_x, tip_y, tip_z)/dx of the model's decoder at the mean reference state and
    ``var`` the tip's variance along the reference (summed over the axes), so the cost is the
    squared Euclidean tip error relative to the reference's spread, whatever the model.
    """
    from ssmpc.closed_loop.estimation import decode_jacobian
    from ssmpc.datasets.trajectory import TIP_CHANNELS

    x_ref = np.asarray(x_ref, float)
    tip = [list(model.measurement_names_).index(c) for c in TIP_CHANNELS]
    J = decode_jacobian(model, np.mean(x_ref, axis=0))[tip]
    z = np.asarray(model.decode(x_ref), float)[:, tip]
    variance = max(float(np.sum(np.var(z, axis=0))), 1e-12)
    W = J.T @ J / variance
    return 0.5 * (W + W.T)


def build_controller(
    model: SurrogateModel,
    settings: TrackingSettings,
    dt: float,
    u_min: np.ndarray,
    u_max: np.ndarray,
    x_ref: np.ndarray,
    x_rest: np.ndarray | None = None,
    Q: np.ndarray | None = None,
) -> MPCController:
    """The MPC controller of ``model`` with ``settings`` for a reference ``x_ref`` (model states).

    ``Q`` (n_state, n_state), when given, is the state weight before ``q_weight`` (``cost="spot"``
    passes the spot's, :class:`ssmpc.spot.SpotCost`).
    """
    u_min, u_max = np.asarray(u_min, float), np.asarray(u_max, float)
    span2 = (u_max - u_min) ** 2
    if Q is not None:
        Q = settings.q_weight * np.asarray(Q, float)
    elif settings.cost == "spot":
        raise ValueError(
            "`cost`='spot' needs the laser-spot task's weights; run it with ssmpc.results.spot.run_laser_spot"
        )
    elif settings.cost == "tip":
        Q = settings.q_weight * tip_weights(model, x_ref)
    else:
        Q = settings.q_weight * np.diag(state_weights(model, x_ref))
    if settings.u_rest is None:
        u_rest = np.asarray(model.input_rest_, float)
    else:
        u_rest = np.broadcast_to(np.asarray(settings.u_rest, float), u_min.shape).copy()
    u_rest = np.clip(u_rest, u_min, u_max)
    with warnings.catch_warnings():
        # the stability check warns; the caller sees the report in the controller's problem
        warnings.simplefilter("ignore", DiscretisationWarning)
        problem = MPCProblem(
            model=model,
            dt=float(dt),
            horizon=settings.horizon,
            Q=Q,
            Qf=settings.terminal_weight * Q,
            R=np.diag(settings.r_weight / span2),
            R_rate=np.diag(settings.rate_weight / span2),
            u_min=u_min,
            u_max=u_max,
            u_rest=u_rest,
            method=settings.method,
            substeps=settings.substeps,
            x_rest=x_rest,
        )
    report = problem.stability()
    if report.model_stable and not report.discrete_stable:
        warnings.warn(
            f"{model.kind}: the {problem.method} discretisation at dt={dt:g} s is unstable at rest "
            f"(spectral radius {report.spectral_radius:.4f}); use method='rk4' or more substeps",
            DiscretisationWarning,
            stacklevel=2,
        )
    return MPCController(problem, mode=settings.mode)
