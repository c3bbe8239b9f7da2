"""Ridge regression of the reduced dynamics, stable linear part, leave-one-trajectory-out CV.

All regressions work on scaled coordinates ``xs = x / scale`` (each coordinate O(1) on the
training data) so that the monomial features are O(1) and one ridge parameter fits all of them.
The ridge penalty is relative to the number of samples: ``(Phi^T Phi + alpha * N * I) W = Phi^T Y``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import numpy as np

from ssmpc.models.ssm.features import PolynomialFeatures

__all__ = [
    "TrajectoryBlock",
    "ridge",
    "stabilize_linear_part",
    "fit_reduced_dynamics",
    "loto_cross_validate",
    "simulate_scaled",
    "simulation_error",
    "refine_control_by_simulation",
    "refine_linear_and_control_by_simulation",
    "max_real_eigenvalue",
]


@dataclasses.dataclass(frozen=True)
class TrajectoryBlock:
    """One trajectory in scaled reduced coordinates: states (T, n) and their time derivatives."""

    states: np.ndarray
    derivatives: np.ndarray
    dt: float


def ridge(features: np.ndarray, targets: np.ndarray, alpha: float) -> np.ndarray:
    """Coefficients W (F, k) minimising ||targets - features W||^2 + alpha * N * ||W||^2."""
    gram = features.T @ features
    rows = max(features.shape[0], 1)
    return np.linalg.solve(gram + alpha * rows * np.eye(gram.shape[0]), features.T @ targets)


def max_real_eigenvalue(matrix: np.ndarray) -> float:
    return float(np.max(np.linalg.eigvals(matrix).real))


def stabilize_linear_part(linear: np.ndarray, min_damping: float) -> tuple[np.ndarray, bool]:
    """Project a linear part so every eigenvalue has damping ratio >= ``min_damping`` (> 0 real part).

    Eigenvalues ``a + ib`` that violate it get their real part moved to
    ``-min_damping |b| / sqrt(1 - min_damping^2)`` (complex) or ``-min_damping * max(|a|, 1e-2 rho)``
    (real; rho the spectral radius); eigenvectors are kept. Returns (matrix, changed).
    """
    eigenvalues, vectors = np.linalg.eig(linear)
    rho = float(np.max(np.abs(eigenvalues)))
    if not rho > 1e-150:  # a (numerically) zero linear part: damp on the unit scale, not underflow
        rho = 1.0
    zeta = max(float(min_damping), 1e-6)
    limit = np.where(
        np.abs(eigenvalues.imag) > 1e-12 * rho,
        -zeta * np.abs(eigenvalues.imag) / np.sqrt(1.0 - zeta**2),
        -zeta * np.maximum(np.abs(eigenvalues.real), 1e-2 * rho),
    )
    bad = eigenvalues.real > limit
    if not np.any(bad):
        return linear, False
    fixed = np.where(bad, limit + 1j * eigenvalues.imag, eigenvalues)
    shift = np.max(eigenvalues.real - limit) + 1e-9 * rho
    if np.linalg.cond(vectors) < 1e10:
        projected = (vectors @ np.diag(fixed) @ np.linalg.inv(vectors)).real
        if _damped(projected, zeta):
            return projected, True
    # (nearly) defective: the eigenvector projection is unreliable; shift the whole spectrum instead
    # (a defective eigenvalue splits by ~sqrt(eps) under rounding, hence the growing margin)
    for _ in range(60):
        projected = linear - shift * np.eye(linear.shape[0])
        if _damped(projected, zeta):
            break
        shift = 2.0 * shift + 1e-6 * rho
    return projected, True


def _damped(matrix: np.ndarray, zeta: float) -> bool:
    """Every eigenvalue has a negative real part and a damping ratio >= ``zeta`` (to rounding)."""
    eigenvalues = np.linalg.eigvals(matrix)
    return bool(
        np.all(eigenvalues.real < 0)
        and np.all(-eigenvalues.real >= zeta * np.abs(eigenvalues) * (1 - 1e-7) - 1e-10)
    )


def fit_reduced_dynamics(
    blocks: Sequence[TrajectoryBlock],
    library: PolynomialFeatures,
    alpha: float,
    min_damping: float,
) -> tuple[np.ndarray, dict[str, float | bool]]:
    """Coefficients A (n, F) of dxs/dt = A phi(xs) with a stable linear part.

    The unconstrained ridge fit comes first; when its linear part has an eigenvalue with damping
    below ``min_damping``, the linear part is projected (:func:`stabilize_linear_part`) and the
    nonlinear coefficients are refitted to the residual with the linear part fixed.
    """
    phi = np.vstack([library.transform(b.states) for b in blocks])
    target = np.vstack([b.derivatives for b in blocks])
    n = target.shape[1]
    coefficients = ridge(phi, target, alpha).T
    linear = coefficients[:, :n]
    unconstrained = max_real_eigenvalue(linear)
    stable, changed = stabilize_linear_part(linear, min_damping)
    if changed:
        coefficients = coefficients.copy()
        coefficients[:, :n] = stable
        if phi.shape[1] > n:
            residual = target - phi[:, :n] @ stable.T
            coefficients[:, n:] = ridge(phi[:, n:], residual, alpha).T
    info = {
        "unconstrained_max_real_eigenvalue": unconstrained,
        "stabilized": bool(changed),
        "max_real_eigenvalue": max_real_eigenvalue(coefficients[:, :n]),
    }
    return coefficients, info


def simulate_scaled(
    coefficients: np.ndarray,
    library: PolynomialFeatures,
    x0: np.ndarray,
    steps: int,
    dt: float,
    control: np.ndarray | None = None,
    inputs: np.ndarray | None = None,
) -> np.ndarray:
    """RK4 simulation of dxs/dt = A phi(xs) (+ B us[k], held over each step); (steps, ..., n).

    Batched over leading axes of ``x0``. Diverging states are clipped at 1e6 (scores become large,
    never NaN).
    """

    def f(x: np.ndarray, k: int) -> np.ndarray:
        out = library.transform(x) @ coefficients.T
        if control is not None and inputs is not None:
            out = out + inputs[k] @ control.T
        return out

    out = np.empty((steps,) + np.shape(x0))
    x = np.asarray(x0, dtype=float)
    out[0] = x
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(1, steps):
            k1 = f(x, k - 1)
            k2 = f(x + 0.5 * dt * k1, k - 1)
            k3 = f(x + 0.5 * dt * k2, k - 1)
            k4 = f(x + dt * k3, k - 1)
            x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            x = np.where(np.isfinite(x), np.clip(x, -1e6, 1e6), 1e6)
            out[k] = x
    return out


def simulation_error(
    coefficients: np.ndarray,
    library: PolynomialFeatures,
    states: np.ndarray,
    dt: float,
    control: np.ndarray | None = None,
    inputs: np.ndarray | None = None,
) -> float:
    """Mean ||x_sim - x|| / max ||x|| of an open-loop simulation from ``states[0]`` (inf if it diverges)."""
    simulated = simulate_scaled(coefficients, library, states[0], states.shape[0], dt, control, inputs)
    scale = np.nanmax(np.linalg.norm(states, axis=1)) or 1.0
    if np.max(np.abs(simulated)) > 1e5:
        return float("inf")
    error = float(np.nanmean(np.linalg.norm(simulated - states, axis=1)) / scale)
    return error if np.isfinite(error) else float("inf")


def refine_control_by_simulation(
    coefficients: np.ndarray,
    library: PolynomialFeatures,
    control: np.ndarray,
    runs: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
    dt: float,
    output: Callable[[np.ndarray], np.ndarray],
    segment_steps: int | None = None,
    iterations: int = 6,
) -> tuple[np.ndarray, float]:
    """Output-error refit of the control matrix B (n, m) of dxs/dt = A phi(xs) + B us.

    Gauss-Newton on the open-loop simulation error of the runs. ``runs`` holds (scaled states,
    scaled inputs, targets); the error is ``output(simulated) - targets`` (e.g. the decoder and the
    measurements). Inputs are (T, m), held over each step, or (T, 3, m): their values at the start,
    middle and end of each step (for lagged inputs). With ``segment_steps`` the runs are cut into
    segments of that many steps, each simulated from its measured state (multiple shooting, as the
    MPC restarts every sample); otherwise each run is one segment. The Jacobian is by finite
    differences of one batched simulation (all segments and perturbed copies at once); a step that
    does not lower the error ends the iteration. Returns (B, mean squared output error).
    """
    _, control, cost = _output_error_fit(
        coefficients, library, control, runs, dt, output, segment_steps, iterations, False
    )
    return control, cost


def refine_linear_and_control_by_simulation(
    coefficients: np.ndarray,
    library: PolynomialFeatures,
    control: np.ndarray,
    runs: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
    dt: float,
    output: Callable[[np.ndarray], np.ndarray],
    segment_steps: int | None = None,
    iterations: int = 6,
) -> tuple[np.ndarray, np.ndarray, float]:
    """As :func:`refine_control_by_simulation`, refitting the linear block of A (the first ``n``
    columns) with B; the nonlinear terms stay. The caller re-imposes stability. Returns (A, B,
    mean squared output error)."""
    return _output_error_fit(
        coefficients, library, control, runs, dt, output, segment_steps, iterations, True
    )


def _output_error_fit(
    coefficients: np.ndarray,
    library: PolynomialFeatures,
    control: np.ndarray,
    runs: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
    dt: float,
    output: Callable[[np.ndarray], np.ndarray],
    segment_steps: int | None,
    iterations: int,
    refine_linear: bool,
) -> tuple[np.ndarray, np.ndarray, float]:
    n, m = control.shape
    step = 1e-3
    x0s, us, targets = [], [], []
    for states, inputs, target in runs:
        if inputs.ndim == 2:
            inputs = np.repeat(inputs[:, None, :], 3, axis=1)
        length = (
            states.shape[0] - 1 if segment_steps is None else min(int(segment_steps), states.shape[0] - 1)
        )
        starts = np.arange(0, states.shape[0] - length, length)
        rows = starts[:, None] + np.arange(length + 1)[None, :]  # (S, L + 1)
        good = np.all(np.isfinite(states[starts]), axis=1)
        rows = rows[good]
        x0s.append(states[rows[:, 0]])
        us.append(inputs[rows])
        targets.append(target[rows])
    if not x0s or sum(len(x) for x in x0s) == 0:
        return coefficients, control, float("nan")
    groups = list(zip(x0s, us, targets, strict=True))
    nonlinear = coefficients[:, n:]
    p_linear = n * n if refine_linear else 0

    def simulate(theta: np.ndarray) -> list[np.ndarray]:
        # batched (P, ...) parameters: the linear block (refitted or fixed) and B
        b = theta[:, p_linear:].reshape(-1, n, m)
        linear = (
            theta[:, :p_linear].reshape(-1, n, n)
            if refine_linear
            else np.broadcast_to(coefficients[:, :n], (theta.shape[0], n, n))
        )
        out = []
        for x0, inputs, _ in groups:
            batch = theta.shape[0]
            x = np.broadcast_to(x0[None], (batch,) + x0.shape).copy()  # (B, S, n)
            traj = np.empty((inputs.shape[1], batch) + x0.shape)
            traj[0] = x

            def f(x: np.ndarray, k: int, stage: int, inputs: np.ndarray = inputs) -> np.ndarray:
                out = np.matmul(x, np.swapaxes(linear, 1, 2)) + np.matmul(
                    inputs[:, k, stage], np.swapaxes(b, 1, 2)
                )
                if nonlinear.shape[1]:
                    out = out + library.transform(x)[..., n:] @ nonlinear.T
                return out

            with np.errstate(over="ignore", invalid="ignore"):
                for k in range(1, inputs.shape[1]):
                    k1 = f(x, k - 1, 0)
                    k2 = f(x + 0.5 * dt * k1, k - 1, 1)
                    k3 = f(x + 0.5 * dt * k2, k - 1, 1)
                    k4 = f(x + dt * k3, k - 1, 2)
                    x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
                    x = np.where(np.isfinite(x), np.clip(x, -1e6, 1e6), 1e6)
                    traj[k] = x
            out.append(traj)
        return out

    def residuals(trajs: list[np.ndarray], index: int) -> np.ndarray:
        parts = []
        for (_, _, target), traj in zip(groups, trajs, strict=True):
            diff = output(traj[1:, index]) - np.swapaxes(target, 0, 1)[1:]
            parts.append(np.where(np.isfinite(diff), diff, 1e6).ravel())
        return np.concatenate(parts)

    theta = control.ravel()
    if refine_linear:
        theta = np.concatenate([coefficients[:, :n].ravel(), theta])
    p = theta.size
    r0 = residuals(simulate(theta[None]), 0)
    cost = float(r0 @ r0)
    for _ in range(iterations):
        perturbed = np.repeat(theta[None], p + 1, axis=0)
        perturbed[1 + np.arange(p), np.arange(p)] += step
        trajs = simulate(perturbed)
        r0 = residuals(trajs, 0)
        jac = np.column_stack([(residuals(trajs, j + 1) - r0) / step for j in range(p)])
        delta = _least_squares_step(jac, r0)
        r1 = residuals(simulate((theta + delta)[None]), 0)
        cost1 = float(r1 @ r1)
        if not np.isfinite(cost1) or cost1 >= cost:
            break
        improvement = cost - cost1
        theta, cost = theta + delta, cost1
        if improvement < 1e-6 * cost:
            break
    refined = coefficients.copy()
    if refine_linear:
        refined[:, :n] = theta[:p_linear].reshape(n, n)
    return refined, theta[p_linear:].reshape(n, m).copy(), cost / max(r0.size, 1)


def _least_squares_step(jac: np.ndarray, r0: np.ndarray) -> np.ndarray:
    """argmin ||jac d + r0|| by the normal equations (fast for the tall Jacobians here), solved in
    the eigenbasis of ``jac^T jac`` without the directions below 1e-12 of its largest eigenvalue
    (a truncated-SVD step: collinear regressors, e.g. overlapping creep filters, get no wild step)."""
    gram = jac.T @ jac
    w, v = np.linalg.eigh(gram)
    keep = w > 1e-12 * max(float(w[-1]), 1e-300)
    if not np.any(keep):
        return np.zeros(jac.shape[1])
    v = v[:, keep]
    return -(v @ ((v.T @ (jac.T @ r0)) / w[keep]))


def _prediction_error(coefficients: np.ndarray, library: PolynomialFeatures, block: TrajectoryBlock) -> float:
    return simulation_error(coefficients, library, block.states, block.dt)


def loto_cross_validate(
    blocks: Sequence[TrajectoryBlock],
    n_state: int,
    orders: Sequence[int],
    alphas: Sequence[float],
    min_damping: float,
    metric: str = "prediction",
) -> dict[str, object]:
    """Leave-one-trajectory-out CV of (order, alpha) for the autonomous reduced dynamics.

    ``metric="prediction"`` scores the open-loop simulation of each held-out trajectory from its
    first state (mean error over max norm, in scaled coordinates); ``"derivative"`` the relative
    residual of the held-out derivatives. Returns the best order and alpha and the score table.
    """
    if len(blocks) < 2:
        raise ValueError(f"cross-validation needs at least 2 trajectories; received {len(blocks)}")
    if metric not in ("prediction", "derivative"):
        raise ValueError(f"`cv_metric` must be 'prediction' or 'derivative'; received {metric!r}")
    scores = np.full((len(orders), len(alphas)), np.inf)
    for i, order in enumerate(orders):
        library = PolynomialFeatures(n_state, int(order))
        for j, alpha in enumerate(alphas):
            fold_errors = []
            for k, held in enumerate(blocks):
                train = [b for m, b in enumerate(blocks) if m != k]
                coefficients, _ = fit_reduced_dynamics(train, library, float(alpha), min_damping)
                if metric == "prediction":
                    fold_errors.append(_prediction_error(coefficients, library, held))
                else:
                    residual = held.derivatives - library.transform(held.states) @ coefficients.T
                    fold_errors.append(
                        float(np.linalg.norm(residual) / (np.linalg.norm(held.derivatives) or 1.0))
                    )
            scores[i, j] = float(np.mean(fold_errors))
    best = np.unravel_index(int(np.argmin(scores)), scores.shape)
    return {
        "order": int(orders[int(best[0])]),
        "alpha": float(alphas[int(best[1])]),
        "scores": scores,
        "orders": [int(o) for o in orders],
        "alphas": [float(a) for a in alphas],
        "metric": metric,
    }
