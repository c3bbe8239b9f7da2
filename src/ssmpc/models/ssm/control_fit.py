"""The SSM's control fit on the forced runs: C_r (and C_i) by ridge regression refined on the
simulation error, the input features, the input lag, the creep time constants and the R1 refit,
each chosen from its grid; the control-fit mixin of :class:`~ssmpc.models.ssm.model.SSMModel`."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, cast

import numpy as np

from ssmpc.datasets.trajectory import Trajectory
from ssmpc.models.ssm.configuration import (
    CREEP_HELDOUT_PARSIMONY,
    CREEP_PARSIMONY,
    LINEAR_REFIT_MARGIN,
    SIGNED_FRACTION,
)
from ssmpc.models.ssm.features import PolynomialFeatures
from ssmpc.models.ssm.regression import (
    TrajectoryBlock,
    max_real_eigenvalue,
    refine_control_by_simulation,
    refine_linear_and_control_by_simulation,
    ridge,
    stabilize_linear_part,
)
from ssmpc.models.ssm.state import SSMState

__all__ = ["SSMControlFit"]


class SSMControlFit(SSMState):
    """How the forced runs shape the model (after the chart and the reduced dynamics)."""

    def _input_scale(self, forced: list[Trajectory]) -> np.ndarray:
        if not (forced and self.n_input_):
            return np.ones(self.n_input_)
        du = np.vstack([t.inputs - self.input_rest_ for t in forced])
        scale = np.max(np.abs(du), axis=0)
        return np.where(scale > 0, scale, 1.0)

    def _choose_input_features(self, forced: list[Trajectory]) -> str:
        if self.input_features != "auto":
            return str(self.input_features)
        if not (forced and self.n_input_) or self.control_fit == "derivative":
            return "linear"  # with the derivative fit "auto" is the paper's linear C_r u
        du = np.vstack([t.inputs - self.input_rest_ for t in forced]) / self.input_scale_
        signed = np.all(np.max(du, axis=0) >= SIGNED_FRACTION) and np.all(
            -np.min(du, axis=0) >= SIGNED_FRACTION
        )
        return "abs" if signed else "linear"

    def _forced_data(
        self, forced: list[Trajectory], forced_x: list[np.ndarray]
    ) -> list[tuple[np.ndarray, np.ndarray, TrajectoryBlock, np.ndarray, np.ndarray]]:
        """Per forced run: scaled states, scaled inputs (aligned), derivative block, its rows and
        the measurements relative to the equilibrium (aligned)."""
        out = []
        for t, x in zip(forced, forced_x, strict=True):
            inputs = cast(np.ndarray, t.inputs)  # forced runs have inputs (checked in fit)
            us = (inputs[self.delays :] - self.input_rest_) / self.input_scale_
            block = self._block(x, keep_index=True)
            if block is None:
                continue
            y = t.measurements[self.delays :] - self.equilibrium_
            out.append((x / self.state_scale_, us, block[0], block[1], y))
        return out

    def _fit_control(
        self,
        library: PolynomialFeatures,
        coefficients: np.ndarray,
        forced_data: list[Any],
        refine: bool = True,
        lag: float = 0.0,
        creep: Sequence[float] | np.ndarray = (),
    ) -> Any:
        """C_r (scaled) by ridge regression of the forced runs' residual x' - r(x) on u - u_rest
        (or on the lagged inputs), refined on the simulation error with ``control_fit="simulation"``.

        With ``creep`` time constants the regressors also hold the creep states (filtered input
        features, see :meth:`_creep_stages`), so the matrix gets their columns too.
        With ``refine=False`` returns the matrix; otherwise (matrix, mean squared output error).
        """
        taus = np.asarray(creep, dtype=float)
        if not forced_data:
            empty = np.zeros((self.n_chart_, self._n_features * (1 + taus.size)))
            return empty if not refine else (empty, float("nan"))
        stages = [self._stages(us, lag, taus) for _, us, _, _, _ in forced_data]
        segment = None if self.control_horizon is None else max(1, round(self.control_horizon / self.dt_))
        iterations = 6 if self.control_fit == "simulation" else 0

        states = np.vstack([b.states for _, _, b, _, _ in forced_data])
        rates = np.vstack([b.derivatives for _, _, b, _, _ in forced_data])
        inputs = np.vstack(
            [st[index, 0] for st, (_, _, _, index, _) in zip(stages, forced_data, strict=True)]
        )
        residual = rates - library.transform(states) @ coefficients.T
        control = ridge(inputs, residual, float(self.control_alpha)).T
        if not refine:
            return control
        runs = [(xs, st, y) for st, (xs, _, _, _, y) in zip(stages, forced_data, strict=True)]
        control, cost = refine_control_by_simulation(
            coefficients, library, control, runs, self.dt_, self._decode_scaled, segment, iterations
        )
        return control, cost

    def _control_cost(
        self,
        control: np.ndarray,
        forced_data: list[Any],
        lag: float,
        creep: Sequence[float] | np.ndarray,
        coefficients: np.ndarray | None = None,
    ) -> float:
        """Mean squared output error of the forced runs' segments with a given (scaled) C_r, C_i
        (and reduced dynamics ``coefficients``, default the fitted ones)."""
        runs = [(xs, self._stages(us, lag, creep), y) for xs, us, _, _, y in forced_data]
        segment = None if self.control_horizon is None else max(1, round(self.control_horizon / self.dt_))
        _, cost = refine_control_by_simulation(
            self.dynamics_coefficients_ if coefficients is None else coefficients,
            self._dynamics_lib,
            control,
            runs,
            self.dt_,
            self._decode_scaled,
            segment,
            0,
        )
        return float(cost)

    def _choose_input_lag(self, forced_data: list[Any]) -> float:
        """``input_lag`` (fixed, or from ``input_lag_grid`` by the forced runs' simulation cost) and
        C_r refitted with it; returns the chosen lag's cost."""
        lags = [float(v) for v in self.input_lag_grid] if self.input_lag == "cv" else [float(self.input_lag)]
        results = [
            self._fit_control(self._dynamics_lib, self.dynamics_coefficients_, forced_data, lag=lag)
            for lag in lags
        ]
        costs = [cost for _, cost in results]
        best_lag = int(np.nanargmin(costs)) if np.any(np.isfinite(costs)) else 0
        self.control_coefficients_, self.input_lag_ = results[best_lag][0], lags[best_lag]
        if len(lags) > 1:
            self.cv_.update({"input_lags": lags, "input_lag_costs": costs})
        return costs[best_lag]

    def _creep_wanted(self) -> bool:
        """Creep states are considered: explicit time constants, or "cv" with the simulation fit
        (with ``control_fit="derivative"``, ``"cv"`` means none: the paper's model)."""
        if isinstance(self.creep_time_constants, str):  # "cv" (validated)
            return self.control_fit == "simulation" and any(len(t) for t in self.creep_grid)
        return len(self.creep_time_constants) > 0

    def _choose_creep(self, forced_data: list[Any], base_cost: float) -> None:
        """Creep time constants (fixed or from ``creep_grid``) and C_r, C_i refitted with them.

        With ``"cv"`` and two or more forced runs, every candidate set (with the input lag chosen
        without creep) is scored by two-fold cross-validation over the runs (fit on the even runs,
        simulation cost on the odd ones, and vice versa); the smallest set within 5 % of the best
        held-out cost wins. With one forced run there is nothing to hold out: the sets are scored,
        like the input lag, by that run's own cost (``base_cost``: that of no creep), and as a
        larger set always fits it better, the smallest set within ``CREEP_PARSIMONY`` (60 %) of
        the best cost wins. The chosen set is then fitted on all runs.
        """
        if isinstance(self.creep_time_constants, str):  # "cv" (validated)
            grid = [tuple(float(v) for v in taus) for taus in self.creep_grid]
        else:
            grid = [tuple(float(v) for v in self.creep_time_constants)]
        lag = float(self.input_lag_)
        library, coefficients = self._dynamics_lib, self.dynamics_coefficients_
        results: dict[int, tuple[np.ndarray, float]] = {}
        if len(grid) > 1 and len(forced_data) >= 2:
            folds = (forced_data[0::2], forced_data[1::2])
            costs = []
            for taus in grid:
                held = []
                for train, test in (folds, folds[::-1]):
                    control, _ = self._fit_control(library, coefficients, train, lag=lag, creep=taus)
                    held.append(self._control_cost(control, test, lag, taus))
                costs.append(float(np.mean(held)))
            margin = CREEP_HELDOUT_PARSIMONY
        else:
            for i, taus in enumerate(grid):
                results[i] = (
                    (self.control_coefficients_, base_cost)
                    if not taus
                    else self._fit_control(library, coefficients, forced_data, lag=lag, creep=taus)
                )
            costs = [results[i][1] for i in range(len(grid))]
            margin = CREEP_PARSIMONY
        costs = [float(cost) if np.isfinite(cost) else np.inf for cost in costs]
        chosen = 0
        best = min(costs)
        if np.isfinite(best):
            near = [i for i, cost in enumerate(costs) if cost <= (1.0 + margin) * best]
            chosen = min(near, key=lambda i: (len(grid[i]), costs[i]))
        if len(grid) > 1:
            self.cv_.update({"creep_sets": [list(t) for t in grid], "creep_costs": costs})
        if chosen not in results:
            results[chosen] = (
                (self.control_coefficients_, base_cost)
                if not grid[chosen]
                else self._fit_control(library, coefficients, forced_data, lag=lag, creep=grid[chosen])
            )
        self.control_coefficients_ = results[chosen][0]
        self.creep_time_constants_ = np.array(grid[chosen], dtype=float)

    def _choose_linear_refit(self, forced_data: list[Any]) -> None:
        """``linear_refit``: ``"forced"`` refits R1 with C_r on all forced runs; ``"cv"`` does so only
        when it lowers the held-out forced cost (two folds over the runs, each side's C_r fitted on
        the training fold) by more than ``LINEAR_REFIT_MARGIN``; with one forced run there is
        nothing to hold out and R1 stays from the decays."""
        lag, taus = float(self.input_lag_), self.creep_time_constants_
        library, decay_fit = self._dynamics_lib, self.dynamics_coefficients_
        info: dict[str, Any] = {"mode": self.linear_refit}
        refit = self.linear_refit == "forced"
        if self.linear_refit == "cv":
            if len(forced_data) < 2:
                info["chosen"] = False
                info["reason"] = "one forced run: nothing to hold out"
                self.fit_info_["linear_refit"] = info
                return
            folds = (forced_data[0::2], forced_data[1::2])
            held: dict[str, list[float]] = {"none": [], "forced": []}
            for train, test in (folds, folds[::-1]):
                control, _ = self._fit_control(library, decay_fit, train, lag=lag, creep=taus)
                held["none"].append(self._control_cost(control, test, lag, taus))
                coefficients, control, _ = self._refit_linear(train, decay_fit, control)
                held["forced"].append(self._control_cost(control, test, lag, taus, coefficients))
            costs = {key: float(np.mean(values)) for key, values in held.items()}
            info["held_out_costs"] = costs
            refit = (
                bool(np.isfinite(costs["forced"]))
                and costs["forced"] < (1.0 - LINEAR_REFIT_MARGIN) * costs["none"]
            )
        info["chosen"] = refit
        if refit:
            before = self._control_cost(self.control_coefficients_, forced_data, lag, taus)
            coefficients, control, stabilised = self._refit_linear(
                forced_data, decay_fit, self.control_coefficients_
            )
            after = self._control_cost(control, forced_data, lag, taus, coefficients)
            info["stabilized"] = stabilised
            if np.isfinite(after) and after < before:
                self.dynamics_coefficients_, self.control_coefficients_ = coefficients, control
            else:  # the refit did not lower the forced cost: keep the decay fit
                info["chosen"] = False
            info["forced_cost_before"], info["forced_cost_after"] = float(before), float(after)
        info["max_real_eigenvalue"] = max_real_eigenvalue(self.dynamics_coefficients_[:, : self.n_chart_])
        self.fit_info_["linear_refit"] = info

    def _refit_linear(
        self, forced_data: list[Any], coefficients: np.ndarray, control: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, bool]:
        """R1 and C_r (with C_i) refitted on the forced runs' simulation error from (coefficients,
        control); R1 stabilised again and, if that moved it, C_r refitted on the stabilised R1.
        Returns (coefficients, control, whether the stabilisation moved R1)."""
        lag, taus = float(self.input_lag_), self.creep_time_constants_
        runs = [(xs, self._stages(us, lag, taus), y) for xs, us, _, _, y in forced_data]
        segment = None if self.control_horizon is None else max(1, round(self.control_horizon / self.dt_))
        library, n = self._dynamics_lib, self.n_chart_
        refined, control, _ = refine_linear_and_control_by_simulation(
            coefficients, library, control, runs, self.dt_, self._decode_scaled, segment, 6
        )
        linear, stabilised = stabilize_linear_part(refined[:, :n], float(self.min_damping))
        refined[:, :n] = linear
        if stabilised:
            control, _ = refine_control_by_simulation(
                refined, library, control, runs, self.dt_, self._decode_scaled, segment, 6
            )
        return refined, control, bool(stabilised)
