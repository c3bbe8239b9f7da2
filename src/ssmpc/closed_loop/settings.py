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

__all__ = ["TrackingSettings", "build_controller", "state_weights"]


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

    def __post_init__(self) -> None:
        if not (isinstance(self.horizon, int) and not isinstance(self.horizon, bool) and self.horizon >= 1):
            raise ValueError(f"`horizon` must be an integer >= 1; received {self.horizon!r}")
        for name in ("q_weight", "terminal_weight", "r_weight", "rate_weight"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"`{name}` must be a finite number >= 0; received {value!r}")
        if self.q_weight <= 0:
            raise ValueError(f"`q_weight` must be positive; received {self.q_weight!r}")
        if self.mode not in ("rti", "converged"):
            raise ValueError(f"`mode` must be 'rti' or 'converged'; received {self.mode!r}")
        if not (isinstance(self.substeps, int) and self.substeps >= 1):
            raise ValueError(f"`substeps` must be an integer >= 1; received {self.substeps!r}")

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


def build_controller(
    model: SurrogateModel,
    settings: TrackingSettings,
    dt: float,
    u_min: np.ndarray,
    u_max: np.ndarray,
    x_ref: np.ndarray,
    x_rest: np.ndarray | None = None,
) -> MPCController:
    """The MPC controller of ``model`` with ``settings`` for a reference ``x_ref`` (model states)."""
    u_min, u_max = np.asarray(u_min, float), np.asarray(u_max, float)
    span2 = (u_max - u_min) ** 2
    Q = settings.q_weight * np.diag(state_weights(model, x_ref))
    u_rest = np.clip(np.asarray(getattr(model, "input_offset_", u_min), float), u_min, u_max)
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
