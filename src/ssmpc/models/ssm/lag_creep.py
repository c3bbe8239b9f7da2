"""The SSM's input-driven states: the input lag ``a`` and the creep states ``c_i`` (held first-order
filters of the scaled inputs), their values after an input history, their quasi-static values, and
the prediction that carries them; the lag-and-creep mixin of :class:`~ssmpc.models.ssm.model.SSMModel`."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ssmpc.datasets.trajectory import Trajectory
from ssmpc.models.discretization import discretize
from ssmpc.models.prediction import check_predictable
from ssmpc.models.ssm.input_path import held_first_order
from ssmpc.models.ssm.state import SSMState

__all__ = ["SSMInputStates"]


class SSMInputStates(SSMState):
    """State layout ``[x, a, c_1, ..., c_k]``: the lag states ``a`` (``n_input_`` of them, with an
    input lag) and the creep states (time constant major, one per input feature)."""

    @property
    def _n_lag(self) -> int:
        return self.n_input_ if getattr(self, "input_lag_", 0.0) > 0 else 0

    @property
    def _n_creep(self) -> int:
        return int(np.size(getattr(self, "creep_time_constants_", ()))) * self._n_features

    @property
    def n_creep_(self) -> int:
        """Number of creep states (time constants x input features); 0 without creep."""
        self._check_fitted()
        return self._n_creep

    @property
    def _creep_rates(self) -> np.ndarray:
        """(n_creep,) 1 / tau of every creep state."""
        return np.repeat(1.0 / np.asarray(self.creep_time_constants_, dtype=float), self._n_features)

    @property
    def creep_matrices_(self) -> np.ndarray:
        """C_i (k, n_chart_, features): dx/dt per unit of each creep state (scaled input features:
        ``(u - input_offset_) / input_scale_``, and their smoothed magnitudes with ``"abs"``)."""
        self._check_fitted()
        F = self._n_features
        k = self._n_creep // max(F, 1)
        blocks = self.control_coefficients_[:, F:].reshape(self.n_chart_, k, F)
        return self.state_scale_[None, :, None] * np.transpose(blocks, (1, 0, 2))

    def _stages(self, us: np.ndarray, lag: float, creep: Sequence[float] | np.ndarray) -> np.ndarray:
        """(T, 3, features): the input features (lagged) and creep states of scaled inputs ``us``."""
        taus = np.asarray(creep, dtype=float)
        stage = self._features(self._lagged(us, lag))
        if taus.size:
            stage = np.concatenate([stage, self._creep_stages(us, taus)], axis=-1)
        return stage

    def _lagged(self, us: np.ndarray, lag: float) -> np.ndarray:
        """(T, 3, m): inputs (scaled) at the start, middle and end of each step, after a first-order
        lag of ``lag`` s from a start at rest on the first input (exact for inputs held per step)."""
        if lag <= 0:
            return np.repeat(us[:, None, :], 3, axis=1)
        return held_first_order(us, np.full(us.shape[1], 1.0 / lag), self.dt_, us[0])

    def _creep_stages(
        self, us: np.ndarray, taus: np.ndarray, initial: np.ndarray | None = None
    ) -> np.ndarray:
        """(T, 3, k * features): creep states at the start, middle and end of each step for scaled
        inputs ``us`` (T, m) held per step (exact), from ``initial`` (the states before the first
        step) or at rest on the first input's features. Layout: time constant major."""
        g = np.tile(self._features(us), taus.size)  # (T, k * F), time constant major
        rates = np.repeat(1.0 / taus, g.shape[1] // max(taus.size, 1))
        return held_first_order(g, rates, self.dt_, g[0] if initial is None else initial)

    def creep_states(self, inputs: np.ndarray, initial: np.ndarray | None = None) -> np.ndarray:
        """The creep states (``n_creep_``,) after the input history ``inputs`` (samples, n_input_),
        oldest first, each held for ``dt_``; starting from ``initial`` (the creep states before the
        first of them, e.g. those this returned one step earlier) or at rest on the first input.
        Empty without creep states.

        A controller that keeps only a short input history carries the creep states forward:
        ``c = model.creep_states(history)`` once, then ``c = model.creep_states(u[None], initial=c)``
        for every input ``u`` that enters the history, and ``model.encode(window, inputs, creep=c)``.
        """
        self._check_fitted()
        if not self._n_creep:
            return np.zeros(0)
        us = self._inputs(np.atleast_2d(inputs))
        if initial is not None:
            initial = np.asarray(initial, dtype=float)
            if initial.shape != (self._n_creep,):
                raise ValueError(
                    f"`initial` must have shape ({self._n_creep},) (the creep states); "
                    f"received {initial.shape}"
                )
        return self._creep_stages(us, self.creep_time_constants_, initial)[-1, 2]

    def lag_states(self, inputs: np.ndarray) -> np.ndarray:
        """The lag states ``a`` after the input history ``inputs`` (samples, n_input_), oldest first,
        each held for ``dt_``, starting at rest on the first input. Empty without an input lag.

        An MPC that knows the inputs it applied can set the last ``n_input_`` entries of the state
        with this instead of the quasi-static estimate :meth:`encode` makes.
        """
        self._check_fitted()
        if self.input_lag_ <= 0:
            return np.zeros(0)
        us = self._inputs(np.atleast_2d(inputs))
        return self._lagged(us, self.input_lag_)[-1, 2]

    def _with_lag_states(self, chart: np.ndarray) -> np.ndarray:
        """Append quasi-static input states: the lagged inputs that hold the chart state at rest, and
        the creep states at rest on them."""
        if not (self._n_lag or self._n_creep):
            return chart
        xs = chart / self.state_scale_
        a = -(self._dynamics_lib.transform(xs) @ self.dynamics_coefficients_.T) @ self._control_pinv.T
        parts = [chart]
        if self._n_lag:
            parts.append(a)
        if self._n_creep:
            parts.append(np.tile(self._features(a), len(self.creep_time_constants_)))
        return np.concatenate(parts, axis=-1)

    @property
    def n_memory_(self) -> int:
        """The creep states are the memory a caller carries (see :meth:`creep_states`)."""
        return self.n_creep_

    def memory_states(self, inputs: np.ndarray, initial: np.ndarray | None = None) -> np.ndarray:
        """:meth:`creep_states`."""
        return self.creep_states(inputs, initial=initial)

    def encode_with_memory(
        self, window: np.ndarray, inputs: np.ndarray | None, memory: np.ndarray | None
    ) -> np.ndarray:
        """:meth:`encode` with the carried creep states."""
        return self.encode(window, inputs, creep=None if memory is None or not np.size(memory) else memory)

    def _predict(self, trajectory: Trajectory, horizon: float | None = None) -> Trajectory:
        """Open-loop prediction as :meth:`SurrogateModel.predict`; with an input lag or creep states,
        those states at each (re)start come from the trajectory's own inputs (from its start, at rest
        on its first input; rest inputs when it has none)."""
        if not (getattr(self, "_n_lag", 0) or getattr(self, "_n_creep", 0)):
            return super()._predict(trajectory, horizon)
        check_predictable(self, trajectory)  # the checks and conventions of predict_trajectory
        h = self.n_history_
        dt = trajectory.sample_period
        step = discretize(self, dt)
        z = trajectory.measurements
        inputs = (
            trajectory.inputs
            if trajectory.inputs is not None
            else np.broadcast_to(self.input_rest_, (trajectory.n_samples, self.n_input_))
        )
        us = self._inputs(inputs)
        parts = []  # input-driven states at the start of each step: (T, n_lag + n_creep)
        if self._n_lag:
            parts.append(self._lagged(us, self.input_lag_ * dt / self.dt_)[:, 0])
        if self._n_creep:
            parts.append(self._creep_stages(us, self.creep_time_constants_ * self.dt_ / dt)[:, 0])
        driven = np.concatenate(parts, axis=-1)
        restart = trajectory.n_samples if horizon is None else max(1, int(round(horizon / dt)))
        predicted = np.array(z, dtype=float)
        x: Any = None
        for k in range(h - 1, trajectory.n_samples):
            if (k - (h - 1)) % restart == 0:
                x = self.encode(z[k - h + 1 : k + 1])
                x[self.n_chart_ :] = driven[k]
            else:
                x = step.step(x, inputs[k - 1])
            predicted[k] = self.decode(x)
        return trajectory.replace(
            measurements=predicted, metadata=dict(trajectory.metadata, predicted_by=self.kind)
        )
