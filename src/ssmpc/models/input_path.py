"""One input path for every model kind: dead time, actuator lag, |u| features and creep filters
around any fitted surrogate.

:class:`InputPathModel` puts an inner model of any registered kind behind one set of filters, a
:class:`~ssmpc.models.path_inputs.PathFilters`: each input ``u_j`` passes through a lag
``a_j' = (u_j - a_j) / input_lag`` and the inner model sees the path's virtual inputs: the
features of the lagged input scaled about rest, ``g(a_s)`` (``[a_s, |a_s|]`` with
``input_features="abs"``, or ``"auto"`` choosing it), and creep states
``c_i' = (g(u_s) - c_i) / tau_i`` (``creep_time_constants``), named after the inputs
(``|tension_y_pos|``, ``creep0.5s(tension_y_pos)``); the state is ``[x_inner, a, c]``. With linear
features and no creep (the lag alone, the default) the path has rest 0 and scale 1, so the inner
model sees ``a`` itself and keeps the inputs' names and rest. ``input_lag = 0``: no lag states.

A continuous inner model gets the filters in its ``rhs``; a discrete one (Koopman) gets their exact
zero-order-hold updates (``a+ = u + (a - u) e``, ``e = exp(-dt / input_lag)``) and is driven over
the step by the step averages (``u + (a - u) c``, ``c = input_lag / dt (1 - e)``). The inner model
is fitted on the runs with their inputs replaced by those step averages (:func:`path_trajectory`,
exact for inputs held per step): for a discrete inner model fit and model agree exactly; a
continuous one sees ``a(t)`` itself in its ``rhs``, which the held step averages only approximate
(not closely when ``input_lag`` is comparable with ``dt``, so the lag is then partly absorbed by the
fit). Kinds whose input map is fixed by the physical inputs (CC) cannot take the virtual inputs:
asking for them is an error, and the selection (:func:`~ssmpc.models.delay.select_input_path`)
falls back to the lag alone
(:attr:`~ssmpc.models.base.SurrogateModel.virtual_inputs_unsupported`).

The lag and creep states are a function of the input history: :meth:`InputPathModel.encode`
rebuilds them from ``inputs``; the creep states (and the inner model's own memory states, if it
has any) are carried as memory states with the lag states beside them. The dead time stays the
base class's ``input_delay_`` (the inputs are delayed first, then lagged). Dead time and lag, then
the features and the creep set, are chosen by :func:`ssmpc.models.delay.select_input_path`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, ClassVar, Literal

import numpy as np

from ssmpc.datasets.trajectory import Trajectory
from ssmpc.models.base import SurrogateModel
from ssmpc.models.path_inputs import (
    PathFilters,
    check_creep_time_constants,
    check_input_features,
    choose_input_features,
    input_scale,
    rest_input,
    virtual_input_names,
)

__all__ = [
    "InputPathModel",
    "check_lag",
    "lag_trajectory",
    "path_trajectory",
    "virtual_inputs_reason",
]


def check_lag(value: Any) -> float:
    """A lag time constant (s) as a float, or a ValueError naming ``input_lag``."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"`input_lag` must be a number of seconds >= 0; received {value!r}")
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"`input_lag` must be a finite number of seconds >= 0; received {value!r}")
    return float(value)


def lag_trajectory(trajectory: Trajectory, input_lag: float) -> Trajectory:
    """The trajectory with its inputs replaced by the lag's step averages (at rest on the first):
    :func:`path_trajectory` through :meth:`~ssmpc.models.path_inputs.PathFilters.lag_only`."""
    return path_trajectory(trajectory, PathFilters.lag_only(input_lag, trajectory.n_inputs))


def path_trajectory(trajectory: Trajectory, path: PathFilters, dt: float | None = None) -> Trajectory:
    """The trajectory with its inputs replaced by the path's virtual inputs (step averages, the path at
    rest on its first input; ``dt`` for a trajectory of one sample), named by
    :func:`~ssmpc.models.path_inputs.virtual_input_names`."""
    if trajectory.inputs is None or trajectory.n_samples == 0:
        return trajectory
    if path.is_lag_only and (path.input_lag <= 0 or trajectory.n_samples < 2):
        return trajectory  # the lag alone passes these inputs unchanged (at rest on the first)
    period = trajectory.sample_period if trajectory.n_samples > 1 else dt
    if period is None:
        raise ValueError("`dt` is needed for a trajectory of one sample; received None")
    names = virtual_input_names(trajectory.input_names, path.features, path.taus)
    return trajectory.replace(inputs=path.run(trajectory.inputs, period).virtual, input_names=names)


def virtual_inputs_reason(kind: str) -> str | None:
    """Why model ``kind`` cannot take the shared path's virtual inputs (None: it can)."""
    from ssmpc.models.io import model_class

    return model_class(kind).virtual_inputs_unsupported


class InputPathModel(SurrogateModel):
    """A surrogate of kind ``inner`` behind a first-order actuator lag of ``input_lag`` s per input,
    optionally fed |u| features and creep states (virtual inputs, see the module docstring).

    Parameters
    ----------
    inner : the wrapped model kind (a key of :data:`ssmpc.models.MODEL_KINDS`, not ``input_path``).
    inner_config : its hyper-parameters (``None``: the class defaults).
    input_lag : lag time constant in seconds, >= 0 (0: no lag states, the inner model as it is);
        with a continuous-time inner model 0 or at least half the sample period (the MPC integrates
        the lag explicitly).
    input_features : ``"linear"`` (the inputs themselves, default), ``"abs"`` (the scaled inputs and
        their smoothed magnitudes) or ``"auto"`` (``"abs"`` when every input swings both ways about
        rest, :func:`~ssmpc.models.path_inputs.choose_input_features`). Fitted: ``input_features_``.
    creep_time_constants : time constants (s) of creep filters of the scaled inputs' features, whose
        states the inner model gets as extra inputs; ``()`` (default) for none.

    With ``"linear"`` features and no creep the inner model sees the (lagged) inputs themselves.
    """

    kind: ClassVar[str] = "input_path"
    #: The fitted path's filters (the lag alone for linear features without creep).
    path_: PathFilters

    def __init__(
        self,
        inner: str = "ssm",
        inner_config: dict[str, Any] | None = None,
        input_lag: float = 0.0,
        input_features: str = "linear",
        creep_time_constants: Sequence[float] = (),
    ) -> None:
        self.inner = inner
        self.inner_config = inner_config
        self.input_lag = input_lag
        self.input_features = input_features
        self.creep_time_constants = creep_time_constants

    @property  # the inner model's, so a property of the instance
    def time_domain(self) -> Literal["continuous", "discrete"]:  # type: ignore[override]
        return self._inner_class().time_domain

    @property
    def label(self) -> str:
        """The inner kind behind the path, e.g. ``ssm+path``."""
        return f"{self.inner}+path"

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
        check_input_features(self.input_features)
        check_creep_time_constants(self.creep_time_constants)
        if self.inner_config is not None and not isinstance(self.inner_config, dict):
            raise ValueError(f"`inner_config` must be a mapping or None; received {self.inner_config!r}")
        return self._inner_class()(**dict(self.inner_config or {}))

    def _check_virtual(self, features: str, taus: tuple[float, ...]) -> None:
        """A ValueError naming the option when the inner kind cannot take virtual inputs."""
        reason = self._inner_class().virtual_inputs_unsupported
        if reason is None:
            return
        if taus:
            raise ValueError(
                f"`creep_time_constants` must be () for inner kind {self.inner!r} ({reason}); "
                f"received {self.creep_time_constants!r}"
            )
        chose = "" if self.input_features == features else f" (the rule chose {features!r} on these runs)"
        raise ValueError(
            f"`input_features` must be 'linear' for inner kind {self.inner!r} ({reason}); "
            f"received {self.input_features!r}{chose}"
        )

    @classmethod
    def upgrade_config(cls, config: dict[str, Any]) -> dict[str, Any]:
        """A file's configuration with the inner model's upgraded by the inner kind."""
        from ssmpc.models.io import MODEL_KINDS, model_class

        config = dict(config)
        inner, inner_config = config.get("inner"), config.get("inner_config")
        if inner in MODEL_KINDS and inner != cls.kind and isinstance(inner_config, dict):
            config["inner_config"] = model_class(inner).upgrade_config(inner_config)
        return config

    # -------------------------------------------------------------------- fit
    def _fit(self, decays: Sequence[Trajectory], forced: Sequence[Trajectory]) -> InputPathModel:
        """Fit the inner model on the trajectories with their inputs through the path."""
        inner = self._validate()
        tau = float(self.input_lag)
        taus = check_creep_time_constants(self.creep_time_constants)
        dt = min((t.sample_period for t in [*forced, *decays] if t.n_samples > 1), default=0.0)
        if inner.time_domain == "continuous" and 0 < tau < 0.5 * dt:
            raise ValueError(
                f"`input_lag` must be 0 or at least half the sample period ({0.5 * dt:.4g} s) for the "
                f"continuous-time {self.inner} model (its explicit integration is unstable below); "
                f"received {tau!r}"
            )
        names = next((t.input_names for t in forced if t.n_inputs), None) or next(
            (t.input_names for t in decays if t.n_inputs), ()
        )
        rest = rest_input(decays, len(names))
        scale = input_scale(forced, rest)
        features = choose_input_features(self.input_features, forced, rest, scale)
        lag_only = features == "linear" and not taus  # the inner model sees the (lagged) inputs themselves
        if lag_only:
            path = PathFilters.lag_only(tau, len(names))
        else:
            self._check_virtual(features, taus)
            if not names:
                raise ValueError("`forced` must have inputs for |u| features or creep filters; received none")
            path = PathFilters(tau, features, taus, rest, scale)
        inner.fit(
            [path_trajectory(t, path, dt) for t in decays], [path_trajectory(t, path, dt) for t in forced]
        )
        self._adopt(inner, None if lag_only else path, tuple(names))
        return self

    def _adopt(
        self, inner: SurrogateModel, path: PathFilters | None = None, names: tuple[str, ...] = ()
    ) -> None:
        """Take the fitted inner model behind ``path`` (None: the lag alone, over the inner model's
        inputs, whose names and rest it keeps)."""
        if path is None:
            path = PathFilters.lag_only(float(self.input_lag), int(inner.n_input_))
            names, n_input = tuple(inner.input_names_), inner.n_input_
            rest = np.asarray(inner.input_rest_, dtype=float)
        else:
            n_input, rest = len(names), np.asarray(path.rest, dtype=float)
        if int(inner.n_input_) != path.n_virtual:
            raise ValueError(
                f"the inner {self.inner} model must take the path's {path.n_virtual} virtual inputs; "
                f"it has {inner.n_input_}"
            )
        self.inner_, self.path_, self.input_features_ = inner, path, path.features
        self.measurement_names_ = tuple(inner.measurement_names_)
        self.virtual_input_names_ = tuple(inner.input_names_)
        self.input_names_, self.n_input_, self.input_rest_ = names, n_input, rest
        self.n_history_, self.dt_ = inner.n_history_, float(inner.dt_)
        self.n_lag_ = self.n_input_ if float(self.input_lag) > 0 else 0
        self.n_creep_ = path.n_creep
        self.n_inner_ = int(inner.n_state_)
        self.n_state_ = self.n_inner_ + self.n_lag_ + self.n_creep_

    # ------------------------------------------------------------- dynamics
    def _split(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(x, dtype=float)
        if x.shape[-1:] != (self.n_state_,):
            raise ValueError(f"`x` must have last axis of length {self.n_state_}; received shape {x.shape}")
        return x[..., : self.n_inner_], x[..., self.n_inner_ :]

    def _parts(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(inner state, lag states, creep states)."""
        xi, rest = self._split(x)
        return xi, rest[..., : self.n_lag_], rest[..., self.n_lag_ :]

    @staticmethod
    def _join(*parts: np.ndarray) -> np.ndarray:
        batch = np.broadcast_shapes(*(p.shape[:-1] for p in parts))
        return np.concatenate([np.broadcast_to(p, batch + p.shape[-1:]) for p in parts], axis=-1)

    def _creep_targets(self, us: np.ndarray) -> np.ndarray:
        """(..., n_creep) what the creep states tend to: the scaled input's features per bank."""
        return np.concatenate([self.path_.g(us)] * len(self.path_.taus), axis=-1)

    def _creep_target_jacobian(self, us: np.ndarray) -> np.ndarray:
        """(..., n_creep, m) d creep targets / d u."""
        path = self.path_
        return np.concatenate([path.g_jacobian(us) / path.scale] * len(path.taus), axis=-2)

    def _drive_jacobian(self, Bi: np.ndarray, s: np.ndarray) -> np.ndarray:
        """d inner / d drive (the lag state, its step average, or ``u`` without a lag) from the inner
        model's input Jacobian ``Bi``, at the scaled drive ``s``."""
        path = self.path_
        if path.is_lag_only:  # the inner inputs are the drive (a product with I would turn -0.0 into 0.0)
            return Bi[..., : path.n_features]
        return Bi[..., : path.n_features] @ (path.g_jacobian(s) / path.scale)

    def rhs(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        self._check_fitted()
        path = self.path_
        xi, a, c = self._parts(x)
        u = np.asarray(u, dtype=float)
        w = self._join(path.g(path.scaled(a if self.n_lag_ else u)), c)
        parts = [self.inner_.rhs(xi, w)]
        if self.n_lag_:
            parts.append((u - a) / float(self.input_lag))
        if self.n_creep_:
            parts.append((self._creep_targets(path.scaled(u)) - c) / path.creep_taus)
        return self._join(*parts)

    def rhs_jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self._check_fitted()
        path = self.path_
        xi, a, c = self._parts(x)
        u = np.asarray(u, dtype=float)
        s = path.scaled(a if self.n_lag_ else u)
        Ai, Bi = self.inner_.rhs_jacobians(xi, self._join(path.g(s), c))
        drive = self._drive_jacobian(Bi, s)  # d inner rhs / d (a or u)
        batch = np.broadcast_shapes(Ai.shape[:-2], u.shape[:-1], np.shape(x)[:-1])
        n, ni, m, nl = self.n_state_, self.n_inner_, self.n_input_, self.n_lag_
        A, B = np.zeros(batch + (n, n)), np.zeros(batch + (n, m))
        A[..., :ni, :ni] = Ai
        if nl:
            tau = float(self.input_lag)
            A[..., :ni, ni : ni + nl] = drive
            A[..., ni : ni + nl, ni : ni + nl] = -np.eye(m) / tau
            B[..., ni : ni + nl, :] = np.eye(m) / tau
        else:
            B[..., :ni, :] = drive
        if self.n_creep_:
            k = ni + nl
            rates = 1.0 / path.creep_taus
            A[..., :ni, k:] = Bi[..., path.n_features :]
            A[..., k:, k:] = -np.diag(rates)
            B[..., k:, :] = self._creep_target_jacobian(path.scaled(u)) * rates[:, None]
        return A, B

    def _step(
        self, x: np.ndarray, u: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(inner state, lag, creep, u, the scaled drive s, the virtual input w) of one step."""
        path = self.path_
        xi, a, c = self._parts(x)
        u = np.asarray(u, dtype=float)
        e, cl, ec, cc = path.coefficients(self.dt_)
        s = path.scaled(u + (a - u) * cl if self.n_lag_ else u)
        parts = [path.g(s)]
        if self.n_creep_:
            G = self._creep_targets(path.scaled(u))
            parts.append(G + (c - G) * cc)
        return xi, a, c, u, s, self._join(*parts)

    def transition(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        self._check_fitted()
        path = self.path_
        xi, a, c, u, _, w = self._step(x, u)
        e, _, ec, _ = path.coefficients(self.dt_)
        parts = [self.inner_.transition(xi, w)]
        if self.n_lag_:
            parts.append(u + (a - u) * e)
        if self.n_creep_:
            G = self._creep_targets(path.scaled(u))
            parts.append(G + (c - G) * ec)
        return self._join(*parts)

    def transition_jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self._check_fitted()
        path = self.path_
        xi, _, _, u, s, w = self._step(x, u)
        e, cl, ec, cc = path.coefficients(self.dt_)
        Ai, Bi = self.inner_.transition_jacobians(xi, w)
        F = path.n_features
        drive = self._drive_jacobian(Bi, s)  # d inner / d (step average of a, or u)
        batch = np.broadcast_shapes(Ai.shape[:-2], u.shape[:-1], np.shape(x)[:-1])
        n, ni, m, nl = self.n_state_, self.n_inner_, self.n_input_, self.n_lag_
        A, B = np.zeros(batch + (n, n)), np.zeros(batch + (n, m))
        A[..., :ni, :ni] = Ai
        if nl:
            A[..., :ni, ni : ni + nl] = drive * cl
            A[..., ni : ni + nl, ni : ni + nl] = e * np.eye(m)
            B[..., :ni, :] = drive * (1.0 - cl)
            B[..., ni : ni + nl, :] = (1.0 - e) * np.eye(m)
        else:
            B[..., :ni, :] = drive
        if self.n_creep_:
            k = ni + nl
            JG = self._creep_target_jacobian(path.scaled(u))
            A[..., :ni, k:] = Bi[..., F:] * cc
            B[..., :ni, :] += Bi[..., F:] @ (JG * (1.0 - cc)[:, None])
            A[..., k:, k:] = np.diag(ec)
            B[..., k:, :] = JG * (1.0 - ec)[:, None]
        return A, B

    def rhs_symbolic(self, x: Any, u: Any) -> Any:
        self._check_fitted()
        return self._symbolic(x, u, continuous=True)

    def transition_symbolic(self, x: Any, u: Any) -> Any:
        self._check_fitted()
        return self._symbolic(x, u, continuous=False)

    def _symbolic(self, x: Any, u: Any, continuous: bool) -> Any:
        """:meth:`rhs` (``continuous``) or :meth:`transition` on CasADi symbols."""
        import casadi

        path = self.path_
        ni, nl = self.n_inner_, self.n_lag_
        xi, a, c = x[:ni], x[ni : ni + nl], x[ni + nl :]
        rest, scale = casadi.DM(path.rest), casadi.DM(path.scale)
        g = path.g_symbolic
        G = casadi.vertcat(*[g((u - rest) / scale)] * len(path.taus)) if self.n_creep_ else None
        e, cl, ec, cc = path.coefficients(self.dt_)
        if continuous:
            drive = a if nl else u
            w = casadi.vertcat(g((drive - rest) / scale), c) if self.n_creep_ else g((drive - rest) / scale)
            parts = [self.inner_.rhs_symbolic(xi, w)]
            if nl:
                parts.append((u - a) / float(self.input_lag))
            if self.n_creep_:
                parts.append((G - c) / casadi.DM(path.creep_taus))
            return casadi.vertcat(*parts)
        drive = u + (a - u) * cl if nl else u
        w = g((drive - rest) / scale)
        if self.n_creep_:
            w = casadi.vertcat(w, G + (c - G) * casadi.DM(cc))
        parts = [self.inner_.transition_symbolic(xi, w)]
        if nl:
            parts.append(u + (a - u) * e)
        if self.n_creep_:
            parts.append(G + (c - G) * casadi.DM(ec))
        return casadi.vertcat(*parts)

    # ------------------------------------------------------ encoder / decoder
    def _path(self, inputs: np.ndarray | None) -> tuple[np.ndarray | None, np.ndarray]:
        """(inner inputs, ``[lag, creep]`` states) after an input history (None or empty: at rest)."""
        if inputs is None or np.size(inputs) == 0:
            return None, self._rest_states()
        run = self.path_.run(inputs, self.dt_)
        return run.virtual, self._driven(run.lag_end, run.creep_end)

    def rest_state(self) -> np.ndarray:
        """The inner model's rest state, the lag states at the rest input and the creep states at 0."""
        self._check_fitted()
        return self._at_rest(np.asarray(self.inner_.rest_state(), float))

    def _at_rest(self, xi: np.ndarray) -> np.ndarray:
        """Inner states (..., n_inner) with the lag and creep states at rest beside them."""
        driven = self._rest_states()
        return self._join(xi, driven) if driven.size else xi

    def _rest_states(self) -> np.ndarray:
        """The lag and creep states at the rest input (the creep states at the rest features, 0)."""
        return self._driven(self.input_rest_, np.zeros(self.n_creep_))

    def _driven(self, lag: np.ndarray, creep: np.ndarray) -> np.ndarray:
        """``[lag, creep]`` as the state holds them (no lag states without a lag)."""
        return np.concatenate([lag if self.n_lag_ else np.zeros(0), creep[..., : self.n_creep_]])

    def encode(self, window: np.ndarray, inputs: np.ndarray | None = None) -> np.ndarray:
        """Inner state from the window (and the path's inner inputs); lag and creep states from
        ``inputs`` (the inputs applied up to the latest measurement, oldest first, the path at rest
        on the first), else at the rest input."""
        self._check_fitted()
        v, driven = self._path(inputs)
        xi = np.asarray(self.inner_.encode(window, v), float)
        return self._join(xi, driven) if driven.size else xi

    @property
    def n_memory_(self) -> int:
        """The inner model's memory states, then the lag and creep states (when there are any of the
        inner's or creep states; a lag alone is rebuilt from the short input history)."""
        inner = int(self.inner_.n_memory_) if hasattr(self, "inner_") else 0
        creep = getattr(self, "n_creep_", 0)
        return inner + self.n_lag_ + creep if inner or creep else 0

    def memory_states(self, inputs: np.ndarray, initial: np.ndarray | None = None) -> np.ndarray:
        """``[inner memory, lag states, creep states]`` after the inputs, from ``initial`` or at rest."""
        self._check_fitted()
        if not self.n_memory_:
            return np.zeros(0)
        nm = self.n_memory_ - self.n_lag_ - self.n_creep_
        if initial is not None:
            initial = np.asarray(initial, dtype=float)
            if initial.shape != (self.n_memory_,):
                raise ValueError(
                    f"`initial` must have shape ({self.n_memory_},) (the memory states); "
                    f"received {initial.shape}"
                )
        lag0 = None if initial is None or not self.n_lag_ else initial[nm : nm + self.n_lag_]
        creep0 = None if initial is None else initial[nm + self.n_lag_ :]
        run = self.path_.run(inputs, self.dt_, lag0, creep0)
        v, driven = run.virtual, self._driven(run.lag_end, run.creep_end)
        inner = self.inner_.memory_states(v, None if initial is None else initial[:nm]) if nm else np.zeros(0)
        return np.concatenate([inner, driven])

    def encode_with_memory(
        self, window: np.ndarray, inputs: np.ndarray | None, memory: np.ndarray | None
    ) -> np.ndarray:
        if not self.n_memory_ or memory is None or not np.size(memory):
            return super().encode_with_memory(window, inputs, memory)
        memory = np.asarray(memory, dtype=float)
        if memory.shape != (self.n_memory_,):
            raise ValueError(
                f"`memory` must have shape ({self.n_memory_},) (the memory states); received {memory.shape}"
            )
        nm = self.n_memory_ - self.n_lag_ - self.n_creep_
        v, _ = self._path(inputs)
        xi = np.asarray(self.inner_.encode_with_memory(window, v, memory[:nm]), float)
        return self._join(xi, memory[nm:]) if memory.size > nm else xi

    def decode(self, x: np.ndarray) -> np.ndarray:
        self._check_fitted()
        return self.inner_.decode(self._split(x)[0])

    def tracking_mask(self) -> np.ndarray:
        """The inner model's mask; the lag and creep states are not part of the pose."""
        self._check_fitted()
        return np.concatenate([self.inner_.tracking_mask(), np.zeros(self.n_lag_ + self.n_creep_)])

    def encode_sequence(self, measurements: np.ndarray) -> np.ndarray:
        """The inner model's reference states, the lag and creep states at the rest input."""
        self._check_fitted()
        return self._at_rest(np.asarray(self.inner_.encode_sequence(measurements), float))

    def _predict(self, trajectory: Trajectory, horizon: float | None) -> Trajectory:
        """Open loop with this model's dynamics; each (re)start encodes the inputs applied so far."""
        from ssmpc.models.prediction import predict_trajectory

        if trajectory.inputs is None or trajectory.n_samples < 2:
            return predict_trajectory(self, trajectory, horizon)
        # the inner inputs, and the lag and creep states at sample k (after inputs[:k], at rest on inputs[0])
        run = self.path_.run(trajectory.inputs, trajectory.sample_period)
        v, driven = run.virtual, np.concatenate([run.lag[:, : self.n_lag_], run.creep], axis=1)

        def encode(k: int, window: np.ndarray) -> np.ndarray:
            xi = np.asarray(self.inner_.encode(window, v[: max(k, 1)]), float)
            return self._join(xi, driven[k]) if driven.shape[1] else xi

        return predict_trajectory(self, trajectory, horizon, encode=encode)

    # ---------------------------------------------------------------- files
    def get_config(self) -> dict[str, Any]:
        taus = self.creep_time_constants
        return {
            "inner": self.inner,
            "inner_config": None if self.inner_config is None else dict(self.inner_config),
            "input_lag": self.input_lag,
            "input_features": self.input_features,
            "creep_time_constants": taus if isinstance(taus, str) else [float(v) for v in taus],
        }

    def fitted_config(self) -> dict[str, Any]:
        """The configuration with the inner model's cross-validated choices (and the features
        ``"auto"`` chose) fixed."""
        self._check_fitted()
        return self.get_config() | {
            "inner_config": self.inner_.fitted_config(),
            "input_features": self.input_features_,
        }

    def fitted_arrays(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        self._check_fitted()
        values, arrays = self.inner_.fitted_arrays()
        out_values: dict[str, Any] = {"inner": values, "input_features": self.input_features_}
        out_arrays = {f"inner.{k}": v for k, v in arrays.items()}
        if not self.path_.is_lag_only:  # the lag alone keeps the inner model's inputs
            out_values["input_names"] = list(self.input_names_)
            out_arrays |= {"path.input_rest": self.path_.rest, "path.input_scale": self.path_.scale}
        return out_values, out_arrays

    def load_fitted(self, values: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        """Restore the fitted state; files written before the |u| features and creep filters (no
        ``input_features`` value) are the linear path without creep."""
        inner = self._validate()
        if not isinstance(values.get("inner"), dict):
            raise ValueError(
                f"`values` must hold the inner model's values under `inner`; received {values!r}"
            )
        inner.load_fitted(values["inner"], {k[6:]: v for k, v in arrays.items() if k.startswith("inner.")})
        features = values.get("input_features", "linear")
        if features not in ("linear", "abs") or self.input_features not in ("auto", features):
            raise ValueError(
                f"value `input_features` must be 'linear' or 'abs' and agree with the configuration's "
                f"{self.input_features!r}; received {features!r}"
            )
        taus = check_creep_time_constants(self.creep_time_constants)
        if features == "linear" and not taus:
            self._adopt(inner)
            return
        missing = [k for k in ("path.input_rest", "path.input_scale") if k not in arrays]
        names = values.get("input_names")
        if missing or not isinstance(names, list):
            raise ValueError(
                "a path with |u| features or creep filters needs the arrays `path.input_rest`, "
                f"`path.input_scale` and the value `input_names`; missing {missing}"
                + ("" if isinstance(names, list) else " and `input_names`")
            )
        rest = np.asarray(arrays["path.input_rest"], float).reshape(len(names))
        scale = np.asarray(arrays["path.input_scale"], float).reshape(len(names))
        if not np.all(scale > 0):
            raise ValueError(f"array `path.input_scale` must be > 0; received {scale.tolist()}")
        path = PathFilters(float(self.input_lag), features, taus, rest, scale)
        self._adopt(inner, path, tuple(str(n) for n in names))

    def summary(self) -> dict[str, Any]:
        info = super().summary()
        inner = self.inner_.summary()
        inner.pop("input_delay", None)
        return info | {
            "inner_kind": self.inner,
            "input_lag": float(self.input_lag),
            "input_features": self.input_features_,
            "creep_time_constants": [float(v) for v in self.creep_time_constants],
            "n_creep": int(self.n_creep_),
            "inner": inner,
        }
