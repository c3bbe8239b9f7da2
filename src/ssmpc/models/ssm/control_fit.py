"""The SSM's control fit on the forced runs: C_r by ridge regression on the derivative residual,
refined on the simulation error (``control_fit="simulation"``), and the optional R1 refit; the
control-fit mixin of :class:`~ssmpc.models.ssm.model.SSMModel`."""

from __future__ import annotations

from typing import Any, cast

import numpy as np

from ssmpc.datasets.trajectory import Trajectory
from ssmpc.models.ssm.configuration import LINEAR_REFIT_MARGIN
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

    def _segment(self) -> int | None:
        """``control_horizon`` in samples (None: whole runs)."""
        return None if self.control_horizon is None else max(1, round(self.control_horizon / self.dt_))

    def _fit_control(
        self,
        library: PolynomialFeatures,
        coefficients: np.ndarray,
        forced_data: list[Any],
        refine: bool = True,
    ) -> Any:
        """C_r (scaled) by ridge regression of the forced runs' residual x' - r(x) on u - u_rest,
        refined on the simulation error with ``control_fit="simulation"``.

        With ``refine=False`` returns the matrix; otherwise (matrix, mean squared output error).
        """
        if not forced_data:
            empty = np.zeros((self.n_chart_, self.n_input_))
            return empty if not refine else (empty, float("nan"))
        states = np.vstack([b.states for _, _, b, _, _ in forced_data])
        rates = np.vstack([b.derivatives for _, _, b, _, _ in forced_data])
        inputs = np.vstack([us[index] for _, us, _, index, _ in forced_data])
        residual = rates - library.transform(states) @ coefficients.T
        control = ridge(inputs, residual, float(self.control_alpha)).T
        if not refine:
            return control
        runs = [(xs, us, y) for xs, us, _, _, y in forced_data]
        iterations = 6 if self.control_fit == "simulation" else 0
        return refine_control_by_simulation(
            coefficients, library, control, runs, self.dt_, self._decode_scaled, self._segment(), iterations
        )

    def _control_cost(
        self, control: np.ndarray, forced_data: list[Any], coefficients: np.ndarray | None = None
    ) -> float:
        """Mean squared output error of the forced runs' segments with a given (scaled) C_r (and
        reduced dynamics ``coefficients``, default the fitted ones)."""
        runs = [(xs, us, y) for xs, us, _, _, y in forced_data]
        _, cost = refine_control_by_simulation(
            self.dynamics_coefficients_ if coefficients is None else coefficients,
            self._dynamics_lib,
            control,
            runs,
            self.dt_,
            self._decode_scaled,
            self._segment(),
            0,
        )
        return float(cost)

    def _choose_linear_refit(self, forced_data: list[Any]) -> None:
        """``linear_refit``: ``"forced"`` refits R1 with C_r on all forced runs; ``"cv"`` does so only
        when it lowers the held-out forced cost (two folds over the runs, each side's C_r fitted on
        the training fold) by more than ``LINEAR_REFIT_MARGIN``; with one forced run there is
        nothing to hold out and R1 stays from the decays."""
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
                control, _ = self._fit_control(library, decay_fit, train)
                held["none"].append(self._control_cost(control, test))
                coefficients, control, _ = self._refit_linear(train, decay_fit, control)
                held["forced"].append(self._control_cost(control, test, coefficients))
            costs = {key: float(np.mean(values)) for key, values in held.items()}
            info["held_out_costs"] = costs
            refit = (
                bool(np.isfinite(costs["forced"]))
                and costs["forced"] < (1.0 - LINEAR_REFIT_MARGIN) * costs["none"]
            )
        info["chosen"] = refit
        if refit:
            before = self._control_cost(self.control_coefficients_, forced_data)
            coefficients, control, stabilised = self._refit_linear(
                forced_data, decay_fit, self.control_coefficients_
            )
            after = self._control_cost(control, forced_data, coefficients)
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
        """R1 and C_r refitted on the forced runs' simulation error from (coefficients, control); R1
        stabilised again and, if that moved it, C_r refitted on the stabilised R1. Returns
        (coefficients, control, whether the stabilisation moved R1)."""
        runs = [(xs, us, y) for xs, us, _, _, y in forced_data]
        segment, library, n = self._segment(), self._dynamics_lib, self.n_chart_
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
