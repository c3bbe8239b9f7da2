"""Turn any surrogate model into the discrete-time map (and its Jacobians) the MPC needs."""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import Any, Literal

import numpy as np

from ssmpc.models.base import SurrogateModel

__all__ = ["DiscreteModel", "Linearizer", "discretize", "integrate", "make_linearizer", "METHODS"]

METHODS = ("euler", "rk4")

#: (x (N, n), u (N, m)) -> (F (N, n), dF/dx (N, n, n), dF/du (N, n, m))
Linearizer = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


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
        """(F(x, u), dF/dx, dF/du), batched: shapes (..., n), (..., n, n), (..., n, m)
        (:func:`make_linearizer` after broadcasting ``x`` and ``u`` to one batch shape)."""
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        batch = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        return self._linearizer(
            np.broadcast_to(x, batch + x.shape[-1:]), np.broadcast_to(u, batch + u.shape[-1:])
        )

    @functools.cached_property
    def _linearizer(self) -> Linearizer:
        """One batched propagator per discrete model (its RK4 templates kept between calls)."""
        return make_linearizer(self)

    def linear_stability(self, x: np.ndarray, u: np.ndarray) -> float:
        """Spectral radius of dF/dx at (x, u): below 1 means locally stable (NaN: not finite there)."""
        _, A, _ = self.jacobians(np.asarray(x, float), np.asarray(u, float))
        if not np.isfinite(A).all():
            return float("nan")
        return float(np.max(np.abs(np.linalg.eigvals(A))))


def make_linearizer(discrete: DiscreteModel) -> Linearizer:
    """A batched ``(x, u) -> (F, A, B)`` for ``discrete`` (exact, Euler or RK4 with substeps);
    ``x`` and ``u`` have one batch shape.

    The one sensitivity propagator: the sensitivities with respect to ``x`` and ``u`` travel
    together as one ``(batch, n, n + m)`` array, so each Runge-Kutta stage costs one ``rhs``, one
    ``rhs_jacobians`` and one batched matrix product. A model may offer the optional
    ``rhs_and_jacobians(x, u) -> (f, df/dx, df/du)`` (the same arrays, for ``x`` and ``u`` with
    equal batch shapes) to share work between the two; it is used when present.
    """
    model = discrete.model
    if discrete.method == "exact":

        def exact(x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            A, B = model.transition_jacobians(x, u)
            return model.transition(x, u), A, B

        return exact

    f, jac = model.rhs, model.rhs_jacobians
    fused = getattr(model, "rhs_and_jacobians", None)
    n, m = int(model.n_state_), int(model.n_input_)
    h = discrete.dt / discrete.substeps
    substeps = discrete.substeps

    def stage(xs: np.ndarray, S: np.ndarray | None, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """k = f(xs, u) and dk = df/dx @ S + [0 | df/du] (S = None means [I | 0])."""
        if fused is not None:
            k, J, Bu = fused(xs, u)
        else:
            k = f(xs, u)
            J, Bu = jac(xs, u)
        if S is None:
            return k, np.concatenate([J, np.broadcast_to(Bu, J.shape[:-1] + (m,))], axis=-1)
        dk = J @ S
        dk[..., n:] += Bu
        return k, dk

    if discrete.method == "euler":

        def euler(x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            S: Any = None  # [I | 0] until the first step
            for _ in range(substeps):
                k, dk = stage(x, S, u)
                x = x + h * k
                if S is None:
                    S = h * dk
                    S[..., :, :n] += np.eye(n)
                else:
                    S = S + h * dk
            return x, S[..., :n], S[..., n:]

        return euler

    templates: dict[tuple[int, ...], np.ndarray] = {}

    def rk4(x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # state and sensitivities side by side: X = [x | dx/dx0 | dx/du], K = [k | dk/dx0 | dk/du]
        batch = x.shape[:-1]
        X0 = templates.get(batch)
        if X0 is None:
            X0 = templates[batch] = np.zeros(batch + (n, 1 + n + m))
            X0[..., :, 1 : 1 + n] = np.eye(n)
        X = X0.copy()
        X[..., 0] = x
        for _ in range(substeps):
            acc: Any = None
            Xs = X
            for c, w in ((0.5, 1.0), (0.5, 2.0), (1.0, 2.0), (None, 1.0)):
                if fused is not None:
                    k, J, Bu = fused(Xs[..., 0], u)
                else:
                    xs = Xs[..., 0]
                    k = f(xs, u)
                    J, Bu = jac(xs, u)
                K = np.empty(X.shape)
                K[..., 0] = k
                np.matmul(J, Xs[..., 1:], out=K[..., 1:])
                K[..., 1 + n :] += Bu
                if acc is None:
                    acc = K
                elif w == 1.0:
                    acc += K
                else:
                    acc += w * K
                if c is not None:
                    Xs = X + (c * h) * K
            acc *= h / 6.0
            X = X + acc
        return np.ascontiguousarray(X[..., 0]), X[..., 1 : 1 + n], X[..., 1 + n :]

    return rk4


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
