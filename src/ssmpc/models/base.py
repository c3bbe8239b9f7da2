"""The small interface every surrogate model (SSM, Koopman, constant curvature) offers.

The controller sees only this interface. Conventions:

* arrays are ``(samples, channels)``; model functions are **batched**: ``x`` may be ``(n_state,)``
  or ``(batch, n_state)`` and ``u`` likewise, and results keep the leading batch axis. The MPC
  evaluates a whole horizon in one call, so no per-stage Python loop is needed.
* ``u`` is the physical input (e.g. cable tensions in N) exactly as in the training data; a
  model that needs an offset (the input at rest) handles it inside.
* A model is continuous-time (``time_domain == "continuous"``: it implements ``rhs`` and
  ``rhs_jacobians``) or discrete-time (``"discrete"``: ``transition`` and
  ``transition_jacobians`` at its fixed sample period ``dt_``). :func:`ssmpc.models.discretize`
  turns either into the discrete map the MPC needs.
* The encoder maps the latest ``n_history_`` measurements (oldest first) to the model state.
* ``rhs_symbolic`` / ``transition_symbolic`` evaluate the same dynamics on CasADi symbols, so the
  same optimal control problem can be handed to IPOPT as a reference (tests and benchmarks only;
  casadi is imported lazily inside those methods).
"""

from __future__ import annotations

import abc
from collections.abc import Sequence
from typing import Any, ClassVar, Literal, Self

import numpy as np

from ssmpc.datasets.decays import free_decays
from ssmpc.datasets.trajectory import Trajectory

__all__ = ["SurrogateModel", "NotFittedError", "batched", "delay_inputs"]


class NotFittedError(RuntimeError):
    """A model was used before ``fit`` (or ``from_arrays``)."""


class SurrogateModel(abc.ABC):
    """Base class: hyper-parameters in ``__init__``, fitted attributes end in ``_``.

    Fitted attributes every model sets in :meth:`fit` (and restores in :meth:`load_fitted`):
    ``measurement_names_``, ``input_names_``, ``n_state_``, ``n_input_``, ``n_history_``
    (measurements the encoder needs), ``dt_`` (sample period of the training data, s),
    ``input_rest_`` ((n_input_,) the input at rest, N: what an MPC's input cost pulls towards and
    what a loop holds before its first command) and ``input_delay_`` (dead time, samples).

    Input memory the caller must carry (states too slow for a short input history, e.g. the shared
    input path's creep filters): :attr:`n_memory_` of them, advanced by :meth:`memory_states` and
    handed to :meth:`encode_with_memory`. Models without such states keep the defaults (none).

    Subclasses implement :meth:`_fit`; the public :meth:`fit` applies the dead time around it.
    """

    #: Name used in model files and on the command line ("ssm", "koopman", "cc").
    kind: ClassVar[str]
    time_domain: ClassVar[Literal["continuous", "discrete"]]
    #: Why the model cannot be fitted on inputs other than the physical ones (the shared input
    #: path's virtual inputs: |u| features, creep states); None: it can. Set by kinds whose input map
    #: is fixed by the input names or by their hyper-parameters.
    virtual_inputs_unsupported: ClassVar[str | None] = None
    #: Input dead time in samples: the input applied at sample k acts from sample k + input_delay_.
    #: Set by :meth:`fit` (its ``input_delay``); 0 for a model fitted without one.
    input_delay_: int = 0
    #: The input at rest (n_input_,), set by :meth:`fit`.
    input_rest_: np.ndarray
    # the other fitted attributes (see the class docstring), declared for type checkers
    measurement_names_: tuple[str, ...]
    input_names_: tuple[str, ...]
    n_state_: int
    n_input_: int
    n_history_: int
    dt_: float

    # ---------------------------------------------------------------- fitting
    def fit(
        self, decays: Sequence[Trajectory] = (), forced: Sequence[Trajectory] = (), input_delay: int = 0
    ) -> Self:
        """Learn from free decays (autonomous dynamics) and forced runs (input effect).

        Decays recorded with a hold before their release (``metadata["released_at_s"]``, a rig's)
        are used from the release on (:func:`ssmpc.datasets.free_decay`).

        ``input_delay`` (samples): the forced runs' inputs are taken to act that many samples late
        (see :mod:`ssmpc.models.delay`); recorded as ``input_delay_`` and applied by :meth:`predict`.
        """
        if not (isinstance(input_delay, int | np.integer) and not isinstance(input_delay, bool)):
            raise ValueError(f"`input_delay` must be an integer >= 0; received {input_delay!r}")
        if input_delay < 0:
            raise ValueError(f"`input_delay` must be an integer >= 0; received {input_delay!r}")
        if input_delay:
            forced = [delay_inputs(t, int(input_delay)) for t in forced]
        if not (isinstance(decays, Trajectory | str) or not isinstance(decays, Sequence)):
            decays = free_decays(decays)
        self.input_delay_ = 0
        self._fit(decays, forced)
        self.input_delay_ = int(input_delay)
        return self

    @abc.abstractmethod
    def _fit(self, decays: Sequence[Trajectory], forced: Sequence[Trajectory]) -> Any:
        """Learn from decays and forced runs whose inputs already carry the dead time."""

    def _check_fitted(self) -> None:
        if not hasattr(self, "n_state_"):
            raise NotFittedError(f"{type(self).__name__} is not fitted; call fit() first")

    # --------------------------------------------------------------- dynamics
    def rhs(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Continuous-time dynamics dx/dt = f(x, u) (batched)."""
        raise TypeError(f"{type(self).__name__} is a {self.time_domain}-time model; it has no rhs()")

    def rhs_jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(df/dx, df/du), shapes (..., n_state, n_state) and (..., n_state, n_input)."""
        raise TypeError(
            f"{type(self).__name__} is a {self.time_domain}-time model; it has no rhs_jacobians()"
        )

    def transition(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Discrete-time map x[k+1] = F(x[k], u[k]) at ``dt_`` (batched)."""
        raise TypeError(f"{type(self).__name__} is a {self.time_domain}-time model; it has no transition()")

    def transition_jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(dF/dx, dF/du) of :meth:`transition`."""
        raise TypeError(
            f"{type(self).__name__} is a {self.time_domain}-time model; it has no transition_jacobians()"
        )

    def rhs_symbolic(self, x: Any, u: Any) -> Any:
        """:meth:`rhs` on CasADi symbols (column vectors); used to check our solver against IPOPT."""
        raise TypeError(f"{type(self).__name__} has no symbolic rhs (it is {self.time_domain}-time)")

    def transition_symbolic(self, x: Any, u: Any) -> Any:
        """:meth:`transition` on CasADi symbols (column vectors)."""
        raise TypeError(f"{type(self).__name__} has no symbolic transition (it is {self.time_domain}-time)")

    # ----------------------------------------------------- encoder / decoder
    @abc.abstractmethod
    def encode(self, window: np.ndarray, inputs: np.ndarray | None = None) -> np.ndarray:
        """State from the latest ``n_history_`` measurements, shape (n_history_, channels).

        ``inputs`` (samples, n_input), oldest first, are the inputs applied up to the latest
        measurement; a model whose state holds input dynamics (an actuator lag) uses them, the
        others ignore them.
        """

    # ------------------------------------------------------------ input memory
    @property
    def n_memory_(self) -> int:
        """Number of input-memory states the caller carries (0: the encoder needs no memory)."""
        return 0

    def memory_states(self, inputs: np.ndarray, initial: np.ndarray | None = None) -> np.ndarray:
        """The memory states (``n_memory_``,) after the inputs (samples, n_input_), oldest first,
        starting from ``initial`` (the states one call earlier) or at rest. Empty by default."""
        return np.zeros(0)

    def encode_with_memory(
        self, window: np.ndarray, inputs: np.ndarray | None, memory: np.ndarray | None
    ) -> np.ndarray:
        """:meth:`encode` with the carried memory states (None or empty: none carried)."""
        if memory is not None and np.size(memory) and not self.n_memory_:
            raise ValueError(
                f"{type(self).__name__} carries no memory states; "
                f"received `memory` of shape {np.shape(memory)}"
            )
        return self.encode(window, inputs)

    def tracking_mask(self) -> np.ndarray:
        """(n_state,) 1 for the state coordinates a tracking cost should weigh, 0 for the others.

        All coordinates by default; a model whose state also carries auxiliary coordinates
        (input-lag states, lifted basis functions) weighs only those that describe the pose.
        """
        self._check_fitted()
        return np.ones(self.n_state_)

    def rest_state(self) -> np.ndarray:
        """(n_state,) the state an MPC starts from when it is given none: the origin of the model's
        coordinates, with any input states at the rest input. Not every kind's origin is a pose it
        can reach (a Koopman lifting's constant coordinate is 1 at every pose); the closed loop
        passes the encoded rest measurement instead."""
        self._check_fitted()
        return np.zeros(self.n_state_)

    def encode_sequence(self, measurements: np.ndarray) -> np.ndarray:
        """States along a measurement sequence (samples, channels) -> (samples, n_state).

        Used to map a reference into model coordinates in advance. The first samples, which
        lack history, repeat the first measurement.
        """
        self._check_fitted()
        z = np.asarray(measurements, dtype=float)
        h = self.n_history_
        padded = np.vstack([np.repeat(z[:1], h - 1, axis=0), z]) if h > 1 else z
        return np.stack([self.encode(padded[k : k + h]) for k in range(z.shape[0])])

    @abc.abstractmethod
    def decode(self, x: np.ndarray) -> np.ndarray:
        """Measurements predicted from the state (batched): (..., n_state) -> (..., channels)."""

    # ------------------------------------------------------------- prediction
    def simulate(self, x0: np.ndarray, inputs: np.ndarray, dt: float) -> np.ndarray:
        """Open-loop states (samples, n_state) from ``x0`` under ``inputs`` (samples, n_input)."""
        from ssmpc.models.discretization import discretize

        step = discretize(self, dt)
        inputs = np.asarray(inputs, dtype=float)
        states = np.empty((inputs.shape[0], self.n_state_))
        states[0] = x0
        for k in range(inputs.shape[0] - 1):
            states[k + 1] = step.step(states[k], inputs[k])
        return states

    def predict(self, trajectory: Trajectory, horizon: float | None = None) -> Trajectory:
        """Open-loop prediction of a trajectory's measurements from its own inputs.

        Starts from the encoded first window; with ``horizon`` (s), restarts from the measured
        state every ``horizon`` seconds. Returns a trajectory of predicted measurements on the
        same time stamps (the first ``n_history_ - 1`` samples copy the measurements). The
        model's input dead time (``input_delay_`` samples) is applied to the inputs first.
        """
        return self._predict(delay_inputs(trajectory, self.input_delay_), horizon)

    def _predict(self, trajectory: Trajectory, horizon: float | None) -> Trajectory:
        """:meth:`predict` on inputs that already carry the dead time; models may override it."""
        from ssmpc.models.prediction import predict_trajectory

        return predict_trajectory(self, trajectory, horizon)

    # ------------------------------------------------------------------ files
    @abc.abstractmethod
    def get_config(self) -> dict[str, Any]:
        """Hyper-parameters as a JSON-serialisable dict (``type(self)(**config)`` rebuilds it)."""

    @abc.abstractmethod
    def fitted_arrays(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """Fitted state as (JSON-serialisable scalars/lists, named NumPy arrays)."""

    @abc.abstractmethod
    def load_fitted(self, values: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        """Restore the fitted state written by :meth:`fitted_arrays`."""

    @classmethod
    def upgrade_config(cls, config: dict[str, Any]) -> dict[str, Any]:
        """A model file's configuration in this version's terms (default: as it is). A kind whose
        hyper-parameters changed drops or converts those of earlier versions here (its
        :meth:`load_fitted` checks what was fitted with them); what it cannot take raises a
        ValueError naming the field."""
        return dict(config)

    def fitted_config(self) -> dict[str, Any]:
        """Hyper-parameters with every cross-validated choice replaced by the value chosen.

        Refitting ``type(self)(**model.fitted_config())`` skips the search (used to compare
        input delays quickly); models without searched hyper-parameters return ``get_config()``.
        """
        return self.get_config()

    @property
    def label(self) -> str:
        """A short name for printouts: the kind (a wrapper adds what it wraps)."""
        return self.kind

    def summary(self) -> dict[str, Any]:
        """Short JSON-serialisable description (kind, dimensions, fit figures)."""
        self._check_fitted()
        return {
            "kind": self.kind,
            "n_state": int(self.n_state_),
            "n_input": int(self.n_input_),
            "n_history": int(self.n_history_),
            "input_delay": int(self.input_delay_),
            "input_rest": [float(v) for v in np.ravel(self.input_rest_)],
            "dt": float(self.dt_),
            "measurement_names": list(self.measurement_names_),
            "input_names": list(self.input_names_),
        }


def batched(x: np.ndarray, n: int, name: str) -> np.ndarray:
    """``x`` as floats, checked to end with an axis of length ``n`` (``name`` in the error)."""
    x = np.asarray(x, dtype=float)
    if x.shape[-1:] != (n,):
        raise ValueError(f"`{name}` must have last axis of length {n}; received shape {x.shape}")
    return x


def delay_inputs(trajectory: Trajectory, steps: int) -> Trajectory:
    """The trajectory with inputs delayed by ``steps`` samples (the first input held before)."""
    if not (isinstance(steps, int | np.integer) and steps >= 0):
        raise ValueError(f"`steps` must be an integer >= 0; received {steps!r}")
    if steps == 0 or trajectory.inputs is None:
        return trajectory
    inputs = trajectory.inputs
    shifted = np.vstack(
        [np.repeat(inputs[:1], min(steps, len(inputs)), axis=0), inputs[: len(inputs) - steps]]
    )
    return trajectory.replace(inputs=shifted[: len(inputs)])
