"""The MPC's optimal control problem: a description, independent of the solver that solves it.

Multiple shooting over ``horizon`` stages of length ``dt``::

    min  sum_{i<N} ||x_i - xref_i||_Q^2 + ||x_N - xref_N||_Qf^2
         + sum_{i<N} ||u_i - u_rest||_R^2 + sum_{i<N} ||u_i - u_{i-1}||_R_rate^2
    s.t. x_0 = x0,  x_{i+1} = F(x_i, u_i),  u_min <= u_i <= u_max,
         |u_i - u_{i-1}| <= rate_limit  (optional; u_{-1} = the input applied last)

``F`` is the model's discrete map from :func:`ssmpc.models.discretize` (forward Euler as in the
paper, or RK4, with substeps; discrete-time models such as a linear Koopman model use their own
transition, method "exact"). ``x_ref`` is given in the model's coordinates (the closed loop maps the
reference through the encoder in advance).

**Input weights.** With more inputs than the state has controllable directions (four cables
moving a three-dimensional reduced state), many tension patterns give the same state trajectory
and the condensed QP is singular. A small ``R`` (around ``u_rest``, i.e. "do not pull for
nothing") or ``R_rate`` (smooth tensions) makes the solution unique; keep them small relative to
``Q`` so they do not bias the tracking. ``R_rate`` also penalises the first move relative to the
input applied last (when the solver is told that input).
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from typing import Any

import numpy as np

from ssmpc.models.base import SurrogateModel
from ssmpc.models.discretization import DiscreteModel, discretize

__all__ = ["MPCProblem", "StabilityReport", "discretisation_stability", "DiscretisationWarning"]


class DiscretisationWarning(UserWarning):
    """The chosen discretisation makes a stable model unstable (or the model is unstable)."""


def _weight(name: str, value: Any, size: int, allow_none: bool = False) -> np.ndarray | None:
    """A scalar, a diagonal (size,) or a full (size, size) symmetric positive semi-definite matrix."""
    if value is None and allow_none:
        return None
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"`{name}` must be a number, a vector or a matrix; received {value!r}") from None
    if array.ndim == 0:
        array = np.eye(size) * float(array)
    elif array.ndim == 1:
        if array.shape != (size,):
            raise ValueError(f"`{name}` as a diagonal must have {size} entries; received {array.shape[0]}")
        array = np.diag(array)
    elif array.shape != (size, size):
        raise ValueError(f"`{name}` must be a ({size}, {size}) matrix; received shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"`{name}` must be finite; received {array.tolist()}")
    if not np.allclose(array, array.T, rtol=1e-10, atol=1e-12):
        raise ValueError(f"`{name}` must be symmetric; received {array.tolist()}")
    array = 0.5 * (array + array.T)
    if size and np.linalg.eigvalsh(array).min() < -1e-10 * max(1.0, np.abs(array).max()):
        raise ValueError(
            f"`{name}` must be positive semi-definite; received eigenvalues "
            f"{np.linalg.eigvalsh(array).round(6).tolist()}"
        )
    array.setflags(write=False)
    return array


def _vector(name: str, value: Any, size: int) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"`{name}` must be a number or a vector of {size}; received {value!r}") from None
    if array.ndim == 0:
        array = np.full(size, float(array))
    if array.shape != (size,):
        raise ValueError(f"`{name}` must be a number or a vector of {size}; received shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"`{name}` must be finite; received {array.tolist()}")
    array = array.copy()
    array.setflags(write=False)
    return array


@dataclasses.dataclass(frozen=True)
class StabilityReport:
    """Linear stability at the rest point: of the model and of its discrete map at ``dt``."""

    method: str
    substeps: int
    dt: float
    #: largest real part of the continuous Jacobian's eigenvalues (None for discrete-time models)
    continuous_max_real: float | None
    #: spectral radius of dF/dx of the discrete map (below 1: stable)
    spectral_radius: float

    @property
    def model_stable(self) -> bool:
        if self.continuous_max_real is None:
            return self.spectral_radius < 1.0
        return self.continuous_max_real < 0.0

    @property
    def discrete_stable(self) -> bool:
        return self.spectral_radius < 1.0

    def to_dict(self) -> dict[str, Any]:
        return {
            **dataclasses.asdict(self),
            "model_stable": self.model_stable,
            "discrete_stable": self.discrete_stable,
        }


def discretisation_stability(
    model: SurrogateModel, dt: float, method: str, substeps: int, x_rest: np.ndarray, u_rest: np.ndarray
) -> StabilityReport:
    """Eigenvalues at (x_rest, u_rest) of the model and of its discretisation."""
    discrete = (
        discretize(model, dt, method, substeps)
        if model.time_domain == "continuous"
        else discretize(model, dt)
    )
    cont = None
    if model.time_domain == "continuous":
        J, _ = model.rhs_jacobians(np.asarray(x_rest, float), np.asarray(u_rest, float))
        cont = float(np.max(np.linalg.eigvals(J).real)) if np.isfinite(J).all() else float("nan")
    rho = discrete.linear_stability(x_rest, u_rest)
    if not (np.isfinite(rho) and (cont is None or np.isfinite(cont))):
        raise ValueError(
            f"the {type(model).__name__} model's linearisation at rest (x_rest, u_rest) must be finite; "
            f"received spectral radius {rho} of the discrete map"
            + ("" if cont is None else f" and largest real eigenvalue {cont} of the continuous one")
            + " (check the fitted model for a NaN or infinite coefficient)"
        )
    return StabilityReport(discrete.method, discrete.substeps, float(dt), cont, rho)


@dataclasses.dataclass(frozen=True, eq=False)
class MPCProblem:
    """Description of the MPC problem (see the module docstring); validated on construction.

    Weights accept a scalar, a diagonal or a full matrix and are stored as matrices; ``Qf=None``
    means ``Q``; ``u_rest=None`` means ``u_min`` (slack cables); ``x_rest=None`` means the model's
    :meth:`~ssmpc.models.base.SurrogateModel.rest_state` (the point the stability check linearises
    at: the origin, with any input-lag states at the rest input); ``method=None`` means ``"rk4"`` for
    continuous-time models and ``"exact"`` for discrete-time ones. Construction warns
    (:class:`DiscretisationWarning`) when the discretisation makes the stable model unstable,
    e.g. forward Euler at 40 Hz for a 3.3 Hz mode with damping ratio 0.09 (the Euler factor
    is ``|1 + h lambda| = 1.084``, RK4's is 0.963).
    """

    model: SurrogateModel
    dt: float
    horizon: int = 20
    Q: Any = 1.0
    Qf: Any = None
    R: Any = 1e-3
    R_rate: Any = 0.0
    u_min: Any = 0.5
    u_max: Any = 8.0
    u_rest: Any = None
    rate_limit: Any = None
    method: str | None = None
    substeps: int = 1
    x_rest: Any = None

    def __post_init__(self) -> None:
        model = self.model
        if not isinstance(model, SurrogateModel):
            raise TypeError(f"`model` must be a SurrogateModel; received {type(model).__name__}")
        model._check_fitted()
        n, m = int(model.n_state_), int(model.n_input_)
        if not (
            isinstance(self.horizon, int | np.integer)
            and not isinstance(self.horizon, bool)
            and self.horizon >= 1
        ):
            raise ValueError(f"`horizon` must be an integer >= 1; received {self.horizon!r}")
        if not (isinstance(self.dt, int | float) and math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"`dt` must be a positive number of seconds; received {self.dt!r}")
        set_ = object.__setattr__
        set_(self, "horizon", int(self.horizon))
        set_(self, "dt", float(self.dt))
        set_(self, "Q", _weight("Q", self.Q, n))
        set_(self, "Qf", self.Q if self.Qf is None else _weight("Qf", self.Qf, n))
        set_(self, "R", _weight("R", self.R, m))
        set_(self, "R_rate", _weight("R_rate", self.R_rate, m))
        set_(self, "u_min", _vector("u_min", self.u_min, m))
        set_(self, "u_max", _vector("u_max", self.u_max, m))
        if np.any(self.u_min >= self.u_max):
            raise ValueError(
                f"`u_min` must be below `u_max` for every input; received u_min={self.u_min.tolist()}, "
                f"u_max={self.u_max.tolist()}"
            )
        set_(self, "u_rest", self.u_min if self.u_rest is None else _vector("u_rest", self.u_rest, m))
        if np.any(self.u_rest < self.u_min) or np.any(self.u_rest > self.u_max):
            raise ValueError(f"`u_rest` must lie within [u_min, u_max]; received {self.u_rest.tolist()}")
        x_rest = model.rest_state() if self.x_rest is None else self.x_rest
        set_(self, "x_rest", _vector("x_rest", x_rest, n))
        if self.rate_limit is not None:
            set_(self, "rate_limit", _vector("rate_limit", self.rate_limit, m))
            if np.any(self.rate_limit <= 0):
                raise ValueError(
                    f"`rate_limit` must be positive (N per step); received {self.rate_limit.tolist()}"
                )
        if not (
            isinstance(self.substeps, int) and not isinstance(self.substeps, bool) and self.substeps >= 1
        ):
            raise ValueError(f"`substeps` must be an integer >= 1; received {self.substeps!r}")
        allowed = ("exact",) if model.time_domain == "discrete" else ("euler", "rk4")
        method = self.method if self.method is not None else allowed[-1]
        if method not in allowed:
            raise ValueError(
                f"`method` must be one of {allowed} for a {model.time_domain}-time model; received {method!r}"
            )
        set_(self, "method", method)
        # builds the discrete map (checks dt against a discrete-time model's sample period)
        set_(self, "_discrete", self._make_discrete())
        report = self.stability()
        if report.model_stable and not report.discrete_stable:
            warnings.warn(
                f"the {method} discretisation with {self.substeps} substep(s) at dt={self.dt:g} s makes the "
                f"stable {model.kind} model unstable at rest "
                f"(spectral radius {report.spectral_radius:.4f} > 1); "
                "use method='rk4' or more substeps",
                DiscretisationWarning,
                stacklevel=3,
            )

    def _make_discrete(self) -> DiscreteModel:
        if self.model.time_domain == "discrete":
            return discretize(self.model, self.dt)
        return discretize(self.model, self.dt, self.method, self.substeps)

    # ------------------------------------------------------------------ views
    @property
    def discrete(self) -> DiscreteModel:
        """The discrete map x+ = F(x, u) the problem uses."""
        return self._discrete  # type: ignore[attr-defined]

    @property
    def n_state(self) -> int:
        return int(self.model.n_state_)

    @property
    def n_input(self) -> int:
        return int(self.model.n_input_)

    def stability(self) -> StabilityReport:
        """Linear stability of the model and of the chosen discretisation at the rest point."""
        return discretisation_stability(
            self.model, self.dt, self.method, self.substeps, self.x_rest, self.u_rest
        )

    def check_reference(self, x_ref: np.ndarray) -> np.ndarray:
        """Validate a reference of shape (horizon + 1, n_state) (model coordinates)."""
        x_ref = np.asarray(x_ref, dtype=float)
        shape = (self.horizon + 1, self.n_state)
        if x_ref.shape != shape:
            raise ValueError(
                f"`x_ref` must have shape {shape} (horizon + 1, n_state); received {x_ref.shape}"
            )
        if not np.isfinite(x_ref.sum()):
            raise ValueError("`x_ref` must be finite")
        return x_ref

    def check_state(self, x0: np.ndarray) -> np.ndarray:
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (self.n_state,):
            raise ValueError(f"`x0` must have shape ({self.n_state},); received {x0.shape}")
        if not np.isfinite(x0.sum()):
            raise ValueError(f"`x0` must be finite; received {x0.tolist()}")
        return x0

    # ------------------------------------------------------------------ cost
    def rollout(self, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """States (horizon + 1, n_state) from ``x0`` under the inputs ``u`` (horizon, n_input)."""
        x = np.empty((u.shape[0] + 1, self.n_state))
        x[0] = x0
        for k in range(u.shape[0]):
            x[k + 1] = self.discrete.step(x[k], u[k])
        return x

    def cost(
        self, x: np.ndarray, u: np.ndarray, x_ref: np.ndarray, u_prev: np.ndarray | None = None
    ) -> float:
        """The objective at states ``x`` (N + 1, n) and inputs ``u`` (N, m)."""
        e = x - x_ref
        value = float(np.einsum("ij,jk,ik->", e[:-1], self.Q, e[:-1]) + e[-1] @ self.Qf @ e[-1])
        du = u - self.u_rest
        value += float(np.einsum("ij,jk,ik->", du, self.R, du))
        steps = np.diff(u, axis=0) if u_prev is None else np.diff(np.vstack([u_prev, u]), axis=0)
        value += float(np.einsum("ij,jk,ik->", steps, self.R_rate, steps))
        return value

    def cost_gradient(
        self, x: np.ndarray, u: np.ndarray, x_ref: np.ndarray, u_prev: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Gradient of :meth:`cost` with respect to ``x`` (N + 1, n) and ``u`` (N, m)."""
        e = x - x_ref
        gx = np.empty_like(e)
        gx[:-1] = 2.0 * e[:-1] @ self.Q
        gx[-1] = 2.0 * self.Qf @ e[-1]
        gu = 2.0 * (u - self.u_rest) @ self.R
        full = u if u_prev is None else np.vstack([u_prev, u])
        steps = np.diff(full, axis=0) @ self.R_rate * 2.0
        offset = full.shape[0] - u.shape[0]
        g_full = np.zeros_like(full)
        g_full[1:] += steps
        g_full[:-1] -= steps
        gu += g_full[offset:]
        return gx, gu

    def simulated_cost(
        self, x0: np.ndarray, u: np.ndarray, x_ref: np.ndarray, u_prev: np.ndarray | None = None
    ) -> float:
        """The objective of the input sequence ``u`` with states simulated from ``x0`` (no gaps)."""
        return self.cost(self.rollout(np.asarray(x0, float), np.asarray(u, float)), u, x_ref, u_prev)

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable configuration (the model is described by its summary only)."""

        def plain(value: Any) -> Any:
            return None if value is None else np.asarray(value).tolist()

        return {
            "model": {"kind": self.model.kind, "config": self.model.get_config()},
            "dt": self.dt,
            "horizon": self.horizon,
            "Q": plain(self.Q),
            "Qf": plain(self.Qf),
            "R": plain(self.R),
            "R_rate": plain(self.R_rate),
            "u_min": plain(self.u_min),
            "u_max": plain(self.u_max),
            "u_rest": plain(self.u_rest),
            "rate_limit": plain(self.rate_limit),
            "method": self.method,
            "substeps": self.substeps,
            "x_rest": plain(self.x_rest),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], model: SurrogateModel) -> MPCProblem:
        """Rebuild from :meth:`to_dict` with the (loaded) ``model``; unknown keys are an error."""
        fields = {f.name for f in dataclasses.fields(cls)} - {"model"}
        unknown = set(data) - fields - {"model"}
        if unknown:
            raise ValueError(
                f"unknown MPC problem field(s) {sorted(unknown)}; expected some of {sorted(fields)}"
            )
        return cls(model=model, **{k: v for k, v in data.items() if k != "model"})
