"""Turn any surrogate model into the discrete-time map (and its Jacobians) the MPC needs."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any, Literal

import numpy as np

from ssmpc.models.base import SurrogateModel

__all__ = ["DiscreteModel", "discretize", "integrate", "METHODS"]

METHODS = ("euler", "rk4")


def integrate(rhs: Callable[[Any, Any], Any], x: Any, u: Any, dt: float, method: str, substeps: int) -> Any:
    """Forward Euler or RK4 over ``dt`` in ``substeps`` steps, ``u`` held.

    Only arithmetic is used, so ``x``/``u`` may be NumPy arrays (batched) or CasADi symbols.
    """
    h = dt / substeps
    for _ in range(substeps):
        if method == "euler":
            x = x + h * rhs(x, u)
        else:
            k1 = rhs(x, u)
            k2 = rhs(x + 0.5 * h * k1, u)
            k3 = rhs(x + 0.5 * h * k2, u)
            k4 = rhs(x + h * k3, u)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


@dataclasses.dataclass(frozen=True)
class DiscreteModel:
    """x[k+1] = F(x[k], u[k]) over one control period ``dt`` (batched over leading axes)."""

    model: SurrogateModel
    dt: float
    method: Literal["euler", "rk4", "exact"]
    substeps: int

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        if self.method == "exact":
            return self.model.transition(x, u)
        return integrate(self.model.rhs, x, u, self.dt, self.method, self.substeps)

    def jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(F(x, u), dF/dx, dF/du), batched: shapes (..., n), (..., n, n), (..., n, m)."""
        if self.method == "exact":
            A, B = self.model.transition_jacobians(x, u)
            return self.model.transition(x, u), A, B
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        n = x.shape[-1]
        eye = np.broadcast_to(np.eye(n), x.shape[:-1] + (n, n))
        h = self.dt / self.substeps
        f, jac = self.model.rhs, self.model.rhs_jacobians
        Ax = eye.copy()  # d x_current / d x0
        Bx = np.zeros(x.shape[:-1] + (n, u.shape[-1]))  # d x_current / d u
        for _ in range(self.substeps):
            if self.method == "euler":
                A1, B1 = jac(x, u)
                k1 = f(x, u)
                dk_dx = A1 @ Ax
                dk_du = A1 @ Bx + B1
                x = x + h * k1
                Ax = Ax + h * dk_dx
                Bx = Bx + h * dk_du
                continue
            stages = []
            xs, dxs_dx, dxs_du = x, Ax, Bx
            for coefficient in (0.5, 0.5, 1.0, None):
                k = f(xs, u)
                A, B = jac(xs, u)
                dk_dx = A @ dxs_dx
                dk_du = A @ dxs_du + B
                stages.append((k, dk_dx, dk_du))
                if coefficient is not None:
                    xs = x + coefficient * h * k
                    dxs_dx = Ax + coefficient * h * dk_dx
                    dxs_du = Bx + coefficient * h * dk_du
            weights = (1.0, 2.0, 2.0, 1.0)
            x = x + (h / 6.0) * sum(w * s[0] for w, s in zip(weights, stages, strict=True))
            Ax = Ax + (h / 6.0) * sum(w * s[1] for w, s in zip(weights, stages, strict=True))
            Bx = Bx + (h / 6.0) * sum(w * s[2] for w, s in zip(weights, stages, strict=True))
        return x, Ax, Bx

    def linear_stability(self, x: np.ndarray, u: np.ndarray) -> float:
        """Spectral radius of dF/dx at (x, u): below 1 means locally stable."""
        _, A, _ = self.jacobians(np.asarray(x, float), np.asarray(u, float))
        return float(np.max(np.abs(np.linalg.eigvals(A))))


def discretize(
    model: SurrogateModel,
    dt: float,
    method: Literal["euler", "rk4"] = "rk4",
    substeps: int = 1,
) -> DiscreteModel:
    """Discrete map of ``model`` over ``dt`` s.

    Continuous-time models are integrated by forward Euler (the paper) or RK4 with ``substeps``
    steps per period. Discrete-time models are used as they are and need ``dt == model.dt_``.
    """
    if not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"`dt` must be a positive number of seconds; received {dt!r}")
    if not (isinstance(substeps, int) and substeps >= 1):
        raise ValueError(f"`substeps` must be an integer >= 1; received {substeps!r}")
    if model.time_domain == "discrete":
        if not math.isclose(dt, model.dt_, rel_tol=1e-6):
            raise ValueError(
                f"`dt` must equal the sample period of the discrete-time {model.kind} model "
                f"({model.dt_:.6g} s); received {dt:.6g} s"
            )
        return DiscreteModel(model, float(dt), "exact", 1)
    if method not in METHODS:
        raise ValueError(f"`method` must be one of {METHODS}; received {method!r}")
    return DiscreteModel(model, float(dt), method, substeps)
