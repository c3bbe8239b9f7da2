"""Linear ARX baseline for open-loop prediction (the issue's yardstick, not an MPC model).

    y[k+1] = sum_{i=0..delays} A_i y[k-i] + B g(u[k]) + c

by least squares (or ridge) on one-step residuals of the forced runs, then simulated open loop
from the first ``delays + 1`` measured samples. ``g(u)`` is the scaled input ``u / max|u|``;
with ``creep_time_constants`` it also holds ``|u|`` and first-order low-pass filters of ``u`` and
``|u|`` (the shared input path's creep inputs, :mod:`ssmpc.models.path_inputs`), so a surrogate
behind that path can be compared with an ARX model that gets the same input features.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ssmpc.datasets.trajectory import Trajectory

__all__ = ["ARXBaseline"]


def _check_like(
    trajectory: Trajectory, name: str, like: str, n_channels: int, n_inputs: int, dt: float
) -> None:
    """``trajectory`` has ``n_channels`` channels and ``n_inputs`` inputs and is sampled uniformly
    within 1 % of ``dt`` (the coefficients are per step)."""
    if (trajectory.n_channels, trajectory.n_inputs) != (n_channels, n_inputs):
        raise ValueError(
            f"{name} must have {like} {n_channels} channels and {n_inputs} inputs; "
            f"received {trajectory.n_channels} and {trajectory.n_inputs}"
        )
    if not trajectory.is_uniform() or abs(trajectory.sample_period - dt) > 0.01 * dt:
        raise ValueError(
            f"{name} must be uniformly sampled within 1 % of {like} {dt:.6g} s (the coefficients "
            "are per step); resample it first"
        )


class ARXBaseline:
    """Linear ARX model with ``delays`` past outputs, fitted on forced runs.

    Parameters
    ----------
    delays : past output samples besides the current one (1: ``y[k]`` and ``y[k-1]``).
    creep_time_constants : time constants (s) of low-pass filters of ``u`` and ``|u|`` added to the
        inputs (with ``|u|`` itself); ``()`` for the plain model.
    ridge : ridge parameter relative to the number of rows (0: least squares).
    """

    def __init__(
        self, delays: int = 1, creep_time_constants: Sequence[float] = (), ridge: float = 0.0
    ) -> None:
        if isinstance(delays, bool) or not isinstance(delays, int | np.integer) or delays < 0:
            raise ValueError(f"`delays` must be an integer >= 0; received {delays!r}")
        numbers = (int, float, np.integer, np.floating)
        values = () if isinstance(creep_time_constants, str) else tuple(creep_time_constants)
        if isinstance(creep_time_constants, str) or any(
            isinstance(v, bool) or not isinstance(v, numbers) or not np.isfinite(v) or v <= 0 for v in values
        ):
            raise ValueError(
                f"`creep_time_constants` must be positive seconds; received {creep_time_constants!r}"
            )
        if isinstance(ridge, bool) or not isinstance(ridge, numbers) or not np.isfinite(ridge) or ridge < 0:
            raise ValueError(f"`ridge` must be a finite number >= 0; received {ridge!r}")
        taus = tuple(float(v) for v in values)
        self.delays = int(delays)
        self.creep_time_constants = taus
        self.ridge = float(ridge)

    def _features(self, trajectory: Trajectory) -> np.ndarray:
        u = np.asarray(trajectory.inputs, dtype=float) / self.input_scale_
        if not self.creep_time_constants:
            return u
        columns = [u, np.abs(u)]
        for signal in (u, np.abs(u)):
            for tau in self.creep_time_constants:
                gain = 1.0 - np.exp(-trajectory.sample_period / tau)  # exact for held inputs
                state, out = np.zeros(u.shape[1]), np.empty_like(u)
                for k in range(len(u)):
                    state = state + gain * (signal[k] - state)
                    out[k] = state
                columns.append(out)
        return np.hstack(columns)

    def _rows(self, y: np.ndarray, g: np.ndarray, k: int) -> np.ndarray:
        past = [y[k - i] for i in range(self.delays + 1)]
        return np.concatenate(past + [g[k], np.ones(1)])

    def fit(self, forced: Sequence[Trajectory]) -> ARXBaseline:
        """Least-squares fit on the forced runs (rows with a dropped frame are left out)."""
        forced = list(forced)
        if not forced or any(t.inputs is None for t in forced):
            raise ValueError("`forced` must hold at least one trajectory, each with inputs")
        first = forced[0]
        for i, t in enumerate(forced):
            _check_like(
                t, f"`forced[{i}]`", "`forced[0]`'s", first.n_channels, first.n_inputs, first.sample_period
            )
        self.n_channels_, self.n_input_, self.dt_ = first.n_channels, first.n_inputs, first.sample_period
        scale = np.max(np.abs(np.vstack([np.asarray(t.inputs) for t in forced])), axis=0)
        self.input_scale_ = np.where(scale > 0, scale, 1.0)
        rows, targets = [], []
        for t in forced:
            if t.n_samples < self.delays + 2:
                continue
            y, g = t.measurements, self._features(t)
            for k in range(self.delays, t.n_samples - 1):
                rows.append(self._rows(y, g, k))
                targets.append(y[k + 1])
        x, target = np.array(rows), np.array(targets)
        keep = np.all(np.isfinite(x), axis=1) & np.all(np.isfinite(target), axis=1)
        x, target = x[keep], target[keep]
        if len(x) <= x.shape[1]:
            raise ValueError(
                f"`forced` gives {len(x)} complete rows for {x.shape[1]} coefficients per channel; "
                "need more samples (or fewer delays and features)"
            )
        if self.ridge > 0:
            gram = x.T @ x + self.ridge * len(x) * np.eye(x.shape[1])
            self.coefficients_ = np.linalg.solve(gram, x.T @ target)
        else:
            self.coefficients_ = np.linalg.lstsq(x, target, rcond=None)[0]
        return self

    def predict(self, trajectory: Trajectory) -> Trajectory:
        """Open-loop simulation from the first ``delays + 1`` measured samples."""
        if not hasattr(self, "coefficients_"):
            raise RuntimeError("ARXBaseline is not fitted; call fit() first")
        if trajectory.inputs is None:
            raise ValueError(f"{trajectory!r} has no inputs to predict from")
        _check_like(trajectory, "`trajectory`", "the model's", self.n_channels_, self.n_input_, self.dt_)
        if trajectory.n_samples < self.delays + 2:
            raise ValueError(
                f"`trajectory` needs at least {self.delays + 2} samples to predict; "
                f"received {trajectory.n_samples}"
            )
        if not np.all(np.isfinite(trajectory.measurements[: self.delays + 1])):
            raise ValueError(
                f"`trajectory`'s first {self.delays + 1} samples (the initial condition) must be complete"
            )
        y, g = np.array(trajectory.measurements, dtype=float), self._features(trajectory)
        for k in range(self.delays, trajectory.n_samples - 1):
            y[k + 1] = self._rows(y, g, k) @ self.coefficients_
        return trajectory.replace(measurements=y, metadata=dict(trajectory.metadata, predicted_by="arx"))
