"""The discrete map and its Jacobians along the whole horizon in one batched evaluation.

Same numbers as :meth:`ssmpc.models.DiscreteModel.jacobians`, with fewer NumPy calls: the
sensitivities with respect to ``x`` and ``u`` are propagated together as one
``(batch, n, n + m)`` array, so each Runge-Kutta stage costs one model ``rhs``, one
``rhs_jacobians`` and one batched matrix product. A model may offer the optional method
``rhs_and_jacobians(x, u) -> (f, df/dx, df/du)`` (same arrays as ``rhs`` and ``rhs_jacobians``,
for ``x`` and ``u`` with equal batch shapes) to share work between the two; it is used when present.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ssmpc.models.discretization import DiscreteModel, integrate

__all__ = ["make_linearizer", "Linearizer"]

#: (x (N, n), u (N, m)) -> (F (N, n), dF/dx (N, n, n), dF/du (N, n, m))
Linearizer = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


def make_linearizer(discrete: DiscreteModel) -> Linearizer:
    """A batched ``(x, u) -> (F, A, B)`` for ``discrete`` (exact, Euler or RK4 with substeps)."""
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
            S = None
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
            acc = None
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


def make_casadi_linearizer(discrete: DiscreteModel) -> Linearizer:
    """The same ``(x, u) -> (F, A, B)`` compiled by CasADi from the model's symbolic dynamics.

    Optional accelerator (``SQPSolver(..., derivatives="casadi")``): the discrete map of
    :func:`ssmpc.models.discretize` (Euler/RK4 substeps or the exact transition) is built on
    CasADi SX symbols from ``rhs_symbolic``/``transition_symbolic``, differentiated by CasADi's
    algorithmic differentiation, and mapped over the horizon, so one call evaluates every
    stage in C. Needs casadi (imported here) and a model with the symbolic method.
    """
    import casadi as ca

    model = discrete.model
    n, m = int(model.n_state_), int(model.n_input_)
    xs, us = ca.SX.sym("x", n), ca.SX.sym("u", m)
    if discrete.method == "exact":
        xn = model.transition_symbolic(xs, us)
    else:
        xn = integrate(model.rhs_symbolic, xs, us, discrete.dt, discrete.method, discrete.substeps)
    # one output matrix [F | dF/dx | dF/du] per stage (n x (1 + n + m)), mapped over the batch
    stage = ca.Function("stage", [xs, us], [ca.horzcat(xn, ca.jacobian(xn, xs), ca.jacobian(xn, us))])
    maps: dict[int, ca.Function] = {}
    width = 1 + n + m

    def linearize(x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        batch = x.shape[:-1]
        count = int(np.prod(batch)) if batch else 1
        fmap = maps.get(count)
        if fmap is None:
            fmap = maps[count] = stage.map(count, "serial")
        out = fmap(x.reshape(count, n).T, np.broadcast_to(u, batch + (m,)).reshape(count, m).T)
        X = np.asarray(out).reshape(n, count, width).transpose(1, 0, 2).reshape(batch + (n, width))
        return np.ascontiguousarray(X[..., 0]), X[..., 1 : 1 + n], X[..., 1 + n :]

    return linearize
