"""One input path for every model kind: a first-order actuator lag around any fitted surrogate.

:class:`InputPathModel` wraps an inner model of any registered kind. Each input ``u_j`` passes
through a lag ``a_j' = (u_j - a_j) / input_lag`` before the inner model sees it; the state is
``[x_inner, a]``. A continuous inner model gets the lag in its ``rhs``; a discrete one (Koopman)
gets the exact zero-order-hold update ``a+ = u + (a - u) e`` (``e = exp(-dt / input_lag)``) and is
driven over the step by the lag's step average ``v = u + (a - u) c`` (``c = input_lag / dt (1 - e)``).
The inner model is fitted on the forced runs with their inputs replaced by those step averages
(:func:`lagged_inputs`, exact for inputs held per step): for a discrete inner model fit and model
agree exactly; a continuous one sees the lag state ``a(t)`` itself in its ``rhs``, which the held
step averages of the fit only approximate (same mean over each step; not close when ``input_lag`` is
comparable with ``dt``, so the lag is then partly absorbed by the fit). ``input_lag = 0``
is the inner model itself (no lag states).

The lag states are a function of the input history: :meth:`InputPathModel.encode` rebuilds them
from ``inputs``; the inner model's own memory states (an SSM's creep filters) are carried with the
lag states beside them. The dead time stays the base class's ``input_delay_`` (the inputs are
delayed first, then lagged). Dead time and lag are chosen together by
:func:`ssmpc.models.delay.select_input_path`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, ClassVar, Literal

import numpy as np
import scipy.signal

from ssmpc.datasets.trajectory import Trajectory
from ssmpc.models.base import SurrogateModel

__all__ = ["InputPathModel", "check_lag", "lag_coefficients", "lagged_inputs", "lag_trajectory"]


def check_lag(value: Any) -> float:
    """A lag time constant (s) as a float, or a ValueError naming ``input_lag``."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"`input_lag` must be a number of seconds >= 0; received {value!r}")
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"`input_lag` must be a finite number of seconds >= 0; received {value!r}")
    return float(value)


def lag_coefficients(input_lag: float, dt: float) -> tuple[float, float]:
    """``(e, c)``: the lag state's decay over one step of ``dt`` and the weight of ``a - u`` in its
    step average (both 0 for ``input_lag = 0``)."""
    if input_lag <= 0:
        return 0.0, 0.0
    e = math.exp(-dt / input_lag)
    return e, input_lag / dt * (1.0 - e)


def lagged_inputs(
    inputs: np.ndarray, input_lag: float, dt: float, start: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """``(v, a)`` for inputs (T, m) held per step of ``dt``: ``v`` (T, m) the lag's step averages
    (what the inner model sees), ``a`` (m,) the lag state after the last input; the lag starts at
    ``start`` or at rest on the first input."""
    v, _, end = _lag_run(inputs, input_lag, dt, start)
    return v, end


def _lag_run(
    inputs: np.ndarray, input_lag: float, dt: float, start: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(step averages (T, m), lag states at the start of every step (T, m), lag state at the end)."""
    u = np.asarray(inputs, dtype=float)
    if u.shape[0] == 0:
        if start is None:
            raise ValueError("the lag states need at least one input (or a `start` state); received none")
        return u, u, np.asarray(start, dtype=float)
    a0 = u[0] if start is None else np.asarray(start, dtype=float)
    if input_lag <= 0:
        return u, np.vstack([a0[None, :], u[:-1]]), u[-1]
    e, c = lag_coefficients(input_lag, dt)
    # a[k+1] = e a[k] + (1 - e) u[k]
    ends, _ = scipy.signal.lfilter([1.0 - e], [1.0, -e], u, axis=0, zi=(e * a0)[None, :])
    starts = np.vstack([a0[None, :], ends[:-1]])
    return u + (starts - u) * c, starts, ends[-1]


def lag_trajectory(trajectory: Trajectory, input_lag: float) -> Trajectory:
    """The trajectory with its inputs replaced by the lag's step averages (at rest on the first)."""
    if input_lag <= 0 or trajectory.inputs is None or trajectory.n_samples < 2:
        return trajectory
    v, _ = lagged_inputs(trajectory.inputs, input_lag, trajectory.sample_period)
    return trajectory.replace(inputs=v)


class InputPathModel(SurrogateModel):
    """A surrogate of kind ``inner`` behind a first-order actuator lag of ``input_lag`` s per input.

    Parameters
    ----------
    inner : the wrapped model kind (a key of :data:`ssmpc.models.MODEL_KINDS`, not ``input_path``).
    inner_config : its hyper-parameters (``None``: the class defaults).
    input_lag : lag time constant in seconds, >= 0 (0: no lag states, the inner model as it is);
        with a continuous-time inner model 0 or at least half the sample period (the MPC integrates
        the lag explicitly).
    """

    kind: ClassVar[str] = "input_path"

    def __init__(
        self, inner: str = "ssm", inner_config: dict[str, Any] | None = None, input_lag: float = 0.0
    ) -> None:
        self.inner = inner
        self.inner_config = inner_config
        self.input_lag = input_lag

    @property  # the inner model's, so a property of the instance
    def time_domain(self) -> Literal["continuous", "discrete"]:  # type: ignore[override]
        return self._inner_class().time_domain

    def _inner_class(self) -> type[SurrogateModel]:
        from ssmpc.models.io import model_class

        if self.inner == self.kind or not isinstance(self.inner, str):
            raise ValueError(
                f"`inner` must be a model kind other than {self.kind!r}; received {self.inner!r}"
            )
        return model_class(self.inner)

    def _validate(self) -> SurrogateModel:
        """The unfitted inner model, after checking the hyper-parameters."""
        check_lag(self.input_lag)
        if self.inner_config is not None and not isinstance(self.inner_config, dict):
            raise ValueError(f"`inner_config` must be a mapping or None; received {self.inner_config!r}")
        return self._inner_class()(**dict(self.inner_config or {}))

    # -------------------------------------------------------------------- fit
    def _fit(self, decays: Sequence[Trajectory], forced: Sequence[Trajectory]) -> InputPathModel:
        """Fit the inner model on the trajectories with their inputs through the lag."""
        inner = self._validate()
        tau = float(self.input_lag)
        dt = min((t.sample_period for t in [*forced, *decays] if t.n_samples > 1), default=0.0)
        if inner.time_domain == "continuous" and 0 < tau < 0.5 * dt:
            raise ValueError(
                f"`input_lag` must be 0 or at least half the sample period ({0.5 * dt:.4g} s) for the "
                f"continuous-time {self.inner} model (its explicit integration is unstable below); "
                f"received {tau!r}"
            )
        inner.fit([lag_trajectory(t, tau) for t in decays], [lag_trajectory(t, tau) for t in forced])
        self._adopt(inner)
        return self

    def _adopt(self, inner: SurrogateModel) -> None:
        self.inner_ = inner
        self.measurement_names_ = tuple(inner.measurement_names_)
        self.input_names_ = tuple(inner.input_names_)
        self.n_input_, self.n_history_, self.dt_ = inner.n_input_, inner.n_history_, float(inner.dt_)
        self.input_rest_ = np.asarray(inner.input_rest_, dtype=float)
        self.n_lag_ = self.n_input_ if float(self.input_lag) > 0 else 0
        self.n_inner_ = int(inner.n_state_)
        self.n_state_ = self.n_inner_ + self.n_lag_

    # ------------------------------------------------------------- dynamics
    def _split(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(x, dtype=float)
        if x.shape[-1:] != (self.n_state_,):
            raise ValueError(f"`x` must have last axis of length {self.n_state_}; received shape {x.shape}")
        return x[..., : self.n_inner_], x[..., self.n_inner_ :]

    @staticmethod
    def _join(*parts: np.ndarray) -> np.ndarray:
        batch = np.broadcast_shapes(*(p.shape[:-1] for p in parts))
        return np.concatenate([np.broadcast_to(p, batch + p.shape[-1:]) for p in parts], axis=-1)

    def rhs(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        self._check_fitted()
        if not self.n_lag_:
            return self.inner_.rhs(x, u)
        xi, a = self._split(x)
        return self._join(self.inner_.rhs(xi, a), (np.asarray(u, float) - a) / float(self.input_lag))

    def rhs_jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self._check_fitted()
        if not self.n_lag_:
            return self.inner_.rhs_jacobians(x, u)
        xi, a = self._split(x)
        Ai, Bi = self.inner_.rhs_jacobians(xi, a)
        batch = np.broadcast_shapes(Ai.shape[:-2], np.shape(u)[:-1])
        n, ni, m = self.n_state_, self.n_inner_, self.n_input_
        A, B = np.zeros(batch + (n, n)), np.zeros(batch + (n, m))
        A[..., :ni, :ni], A[..., :ni, ni:] = Ai, Bi
        A[..., ni:, ni:] = -np.eye(m) / float(self.input_lag)
        B[..., ni:, :] = np.eye(m) / float(self.input_lag)
        return A, B

    def transition(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        self._check_fitted()
        if not self.n_lag_:
            return self.inner_.transition(x, u)
        xi, a = self._split(x)
        u = np.asarray(u, dtype=float)
        e, c = lag_coefficients(float(self.input_lag), self.dt_)
        return self._join(self.inner_.transition(xi, u + (a - u) * c), u + (a - u) * e)

    def transition_jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self._check_fitted()
        if not self.n_lag_:
            return self.inner_.transition_jacobians(x, u)
        xi, a = self._split(x)
        u = np.asarray(u, dtype=float)
        e, c = lag_coefficients(float(self.input_lag), self.dt_)
        Ai, Bi = self.inner_.transition_jacobians(xi, u + (a - u) * c)
        batch = np.broadcast_shapes(Ai.shape[:-2], u.shape[:-1])
        n, ni, m = self.n_state_, self.n_inner_, self.n_input_
        A, B = np.zeros(batch + (n, n)), np.zeros(batch + (n, m))
        A[..., :ni, :ni], A[..., :ni, ni:] = Ai, Bi * c
        A[..., ni:, ni:] = e * np.eye(m)
        B[..., :ni, :], B[..., ni:, :] = Bi * (1.0 - c), (1.0 - e) * np.eye(m)
        return A, B

    def rhs_symbolic(self, x: Any, u: Any) -> Any:
        import casadi

        self._check_fitted()
        if not self.n_lag_:
            return self.inner_.rhs_symbolic(x, u)
        ni = self.n_inner_
        xi, a = x[:ni], x[ni:]
        return casadi.vertcat(self.inner_.rhs_symbolic(xi, a), (u - a) / float(self.input_lag))

    def transition_symbolic(self, x: Any, u: Any) -> Any:
        import casadi

        self._check_fitted()
        if not self.n_lag_:
            return self.inner_.transition_symbolic(x, u)
        ni = self.n_inner_
        xi, a = x[:ni], x[ni:]
        e, c = lag_coefficients(float(self.input_lag), self.dt_)
        return casadi.vertcat(self.inner_.transition_symbolic(xi, u + (a - u) * c), u + (a - u) * e)

    # ------------------------------------------------------ encoder / decoder
    def _lag(self, inputs: np.ndarray | None) -> tuple[np.ndarray | None, np.ndarray]:
        """(inner inputs, lag state) after an input history (None or empty: at rest)."""
        if inputs is None or np.size(inputs) == 0:
            return None, self.input_rest_
        u = np.atleast_2d(np.asarray(inputs, dtype=float))
        return lagged_inputs(u, float(self.input_lag), self.dt_)

    def encode(self, window: np.ndarray, inputs: np.ndarray | None = None) -> np.ndarray:
        """Inner state from the window (and the lagged inputs); lag states from ``inputs`` (the inputs
        applied up to the latest measurement, oldest first, the lag at rest on the first), else at
        the rest input."""
        self._check_fitted()
        v, a = self._lag(inputs)
        xi = np.asarray(self.inner_.encode(window, v), float)
        return self._join(xi, a) if self.n_lag_ else xi

    @property
    def n_memory_(self) -> int:
        """The inner model's memory states, and beside them the lag states (if it has any)."""
        inner = int(self.inner_.n_memory_) if hasattr(self, "inner_") else 0
        return inner + self.n_lag_ if inner else 0

    def memory_states(self, inputs: np.ndarray, initial: np.ndarray | None = None) -> np.ndarray:
        """``[inner memory, lag states]`` after the inputs, from ``initial`` or at rest."""
        self._check_fitted()
        if not self.n_memory_:
            return np.zeros(0)
        nm = self.n_memory_ - self.n_lag_
        if initial is not None:
            initial = np.asarray(initial, dtype=float)
            if initial.shape != (self.n_memory_,):
                raise ValueError(
                    f"`initial` must have shape ({self.n_memory_},) (the memory states); "
                    f"received {initial.shape}"
                )
        u = np.atleast_2d(np.asarray(inputs, dtype=float))
        start = None if initial is None or not self.n_lag_ else initial[nm:]
        v, a = lagged_inputs(u, float(self.input_lag), self.dt_, start)
        inner = self.inner_.memory_states(v, None if initial is None else initial[:nm])
        return np.concatenate([inner, a if self.n_lag_ else np.zeros(0)])

    def encode_with_memory(
        self, window: np.ndarray, inputs: np.ndarray | None, memory: np.ndarray | None
    ) -> np.ndarray:
        if not self.n_memory_ or memory is None or not np.size(memory):
            return super().encode_with_memory(window, inputs, memory)
        memory = np.asarray(memory, dtype=float)
        nm = self.n_memory_ - self.n_lag_
        v, _ = self._lag(inputs)
        xi = np.asarray(self.inner_.encode_with_memory(window, v, memory[:nm]), float)
        return self._join(xi, memory[nm:]) if self.n_lag_ else xi

    def decode(self, x: np.ndarray) -> np.ndarray:
        self._check_fitted()
        return self.inner_.decode(self._split(x)[0])

    def tracking_mask(self) -> np.ndarray:
        """The inner model's mask; the lag states are not part of the pose."""
        self._check_fitted()
        return np.concatenate([self.inner_.tracking_mask(), np.zeros(self.n_lag_)])

    def encode_sequence(self, measurements: np.ndarray) -> np.ndarray:
        """The inner model's reference states, the lag states at the rest input."""
        self._check_fitted()
        xi = np.asarray(self.inner_.encode_sequence(measurements), float)
        return self._join(xi, self.input_rest_) if self.n_lag_ else xi

    def _predict(self, trajectory: Trajectory, horizon: float | None) -> Trajectory:
        """Open loop with this model's dynamics; each (re)start encodes the inputs applied so far."""
        from ssmpc.models.prediction import predict_trajectory

        if trajectory.inputs is None or trajectory.n_samples < 2:
            return predict_trajectory(self, trajectory, horizon)
        inputs = np.asarray(trajectory.inputs, dtype=float)
        # the inner inputs, and the lag state at sample k (after inputs[:k], from rest on inputs[0])
        v, states, _ = _lag_run(inputs, float(self.input_lag), trajectory.sample_period)

        def encode(k: int, window: np.ndarray) -> np.ndarray:
            xi = np.asarray(self.inner_.encode(window, v[: max(k, 1)]), float)
            return self._join(xi, states[k]) if self.n_lag_ else xi

        return predict_trajectory(self, trajectory, horizon, encode=encode)

    # ---------------------------------------------------------------- files
    def get_config(self) -> dict[str, Any]:
        return {
            "inner": self.inner,
            "inner_config": None if self.inner_config is None else dict(self.inner_config),
            "input_lag": self.input_lag,
        }

    def fitted_config(self) -> dict[str, Any]:
        """The configuration with the inner model's cross-validated choices fixed."""
        self._check_fitted()
        return self.get_config() | {"inner_config": self.inner_.fitted_config()}

    def fitted_arrays(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        self._check_fitted()
        values, arrays = self.inner_.fitted_arrays()
        return {"inner": values}, {f"inner.{k}": v for k, v in arrays.items()}

    def load_fitted(self, values: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        inner = self._validate()
        if not isinstance(values.get("inner"), dict):
            raise ValueError(
                f"`values` must hold the inner model's values under `inner`; received {values!r}"
            )
        inner.load_fitted(values["inner"], {k[6:]: v for k, v in arrays.items() if k.startswith("inner.")})
        self._adopt(inner)

    def summary(self) -> dict[str, Any]:
        info = super().summary()
        inner = self.inner_.summary()
        inner.pop("input_delay", None)
        return info | {"inner_kind": self.inner, "input_lag": float(self.input_lag), "inner": inner}
