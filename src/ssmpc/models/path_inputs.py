"""The shared input path's filters: the lag, the inputs' features and the creep filters, for any kind.

The shared input path (:class:`ssmpc.models.input_path.InputPathModel`) hands the inner model
**virtual inputs** ``w = [g(a_s), c_1, ..., c_k]``:

* ``a_s = (a - u_rest) / input_scale``: the lagged input (the input itself without a lag) scaled
  about the rest input, ``input_scale`` its largest deviation from rest in the forced runs;
* ``g(v) = v`` (``"linear"``) or ``[v, |v|]`` (``"abs"``, the smoothed ``sqrt(v^2 + s^2) - s``);
* ``c_i`` (``"creep"``): first-order filters ``c_i' = (g(u_s) - c_i) / tau_i`` of the features of
  the scaled input ``u_s`` (not lagged), one bank per time constant (time constant major).

The lag alone (linear features, no creep: :meth:`PathFilters.lag_only`) has rest 0 and scale 1, so
its virtual inputs are the lagged inputs themselves, bit for bit.

For inputs held over each step of ``dt`` the filters are exact (zero-order hold): over a step the
lag goes ``a+ = u + (a - u) e`` with step average ``u + (a - u) c`` (``e = exp(-dt / tau)``,
``c = tau / dt (1 - e)``) and each creep state likewise; the virtual input of a step is
``[g(scaled step average of a), step averages of c_i]`` (:meth:`PathFilters.run`). A discrete inner
model is fitted on and driven by exactly these; a continuous one is fitted on them and sees
``[g(a_s(t)), c(t)]`` in its ``rhs``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any, NamedTuple

import numpy as np
import scipy.signal

from ssmpc.datasets.trajectory import Trajectory

__all__ = [
    "ABS_SMOOTHING",
    "CREEP_GRID",
    "INPUT_FEATURES",
    "SIGNED_FRACTION",
    "PathFilters",
    "PathRun",
    "check_creep_time_constants",
    "check_input_features",
    "choose_input_features",
    "creep_label",
    "input_feature_jacobian",
    "input_feature_values",
    "input_scale",
    "rest_input",
    "virtual_input_names",
]

#: ``input_features``: the inputs themselves, with their smoothed magnitudes, or by the signed-inputs
#: rule (:func:`choose_input_features`).
INPUT_FEATURES = ("linear", "abs", "auto")
#: ``"auto"``: ``"abs"`` when every input swings both ways about its rest value by at least this
#: fraction of its largest deviation (signed commands of antagonistic cable pairs).
SIGNED_FRACTION = 0.25
#: Smoothing of ``|v|`` in the ``"abs"`` features: ``sqrt(v^2 + d^2) - d`` on scaled inputs.
ABS_SMOOTHING = 0.05
#: The candidate creep sets the shared path compares by default. It stops at 3 s: forced runs with
#: zero-mean inputs (the real ones last 120 s) do not pin down the steady-state gain of slower
#: filters; with 20 and 100 s filters an SSM fitted on the real data predicted the held-out run
#: better (0.80 against 1.04 mm) while a 300-unit step moved its tip by 800-2600 mm after 120 s, and
#: an MPC on that model diverged (86 mm on its own plant).
CREEP_GRID: tuple[tuple[float, ...], ...] = ((), (0.5, 3.0))


def input_feature_values(v: np.ndarray, kind: str) -> np.ndarray:
    """The features (..., F) of scaled inputs ``v`` (..., m): ``v`` (``"linear"``) or ``[v, |v|]``
    (``"abs"``, ``|v|`` smoothed by :data:`ABS_SMOOTHING`)."""
    if kind == "linear":
        return v
    return np.concatenate([v, np.sqrt(v * v + ABS_SMOOTHING**2) - ABS_SMOOTHING], axis=-1)


def input_feature_jacobian(v: np.ndarray, kind: str) -> np.ndarray:
    """d features / d v: (..., F, m)."""
    m = v.shape[-1]
    eye = np.broadcast_to(np.eye(m), v.shape[:-1] + (m, m))
    if kind == "linear":
        return eye
    return np.concatenate([eye, eye * (v / np.sqrt(v * v + ABS_SMOOTHING**2))[..., None, :]], axis=-2)


def check_input_features(value: Any) -> str:
    """``input_features`` as given, or a ValueError naming it."""
    if not (isinstance(value, str) and value in INPUT_FEATURES):
        raise ValueError(f"`input_features` must be one of {list(INPUT_FEATURES)}; received {value!r}")
    return value


def check_creep_time_constants(value: Any, name: str = "creep_time_constants") -> tuple[float, ...]:
    """Distinct finite time constants (s) > 0 as a tuple of floats, or a ValueError naming ``name``."""
    numbers = (int, float, np.integer, np.floating)
    ok = not isinstance(value, str) and isinstance(value, Sequence | np.ndarray)
    ok = ok and all(
        isinstance(v, numbers) and not isinstance(v, bool) and math.isfinite(v) and v > 0 for v in value
    )
    ok = ok and len({float(v) for v in value}) == len(value)
    if not ok:
        raise ValueError(
            f"`{name}` must be a sequence of distinct finite time constants (s) > 0; received {value!r}"
        )
    return tuple(float(v) for v in value)


def creep_label(taus: Sequence[float]) -> str:
    """``"()"``, ``"(0.5, 3)"``: a creep set as the reports key it."""
    return "(" + ", ".join(f"{t:g}" for t in taus) + ")"


def rest_input(decays: Sequence[Trajectory], n_input: int) -> np.ndarray:
    """The rest input every kind uses: the mean input of the decays (zeros if they have none)."""
    with_inputs = [t.inputs for t in decays if t.inputs is not None and t.n_samples]
    return np.mean(np.vstack(with_inputs), axis=0) if with_inputs else np.zeros(n_input)


def input_scale(forced: Sequence[Trajectory], rest: np.ndarray) -> np.ndarray:
    """Per input, the largest deviation from ``rest`` in the forced runs (1 where there is none)."""
    runs = [t.inputs for t in forced if t.inputs is not None and t.n_samples]
    if not runs:
        return np.ones(np.size(rest))
    scale = np.max(np.abs(np.vstack(runs) - rest), axis=0)
    return np.where(scale > 0, scale, 1.0)


def choose_input_features(
    requested: str, forced: Sequence[Trajectory], rest: np.ndarray, scale: np.ndarray
) -> str:
    """``requested``, with ``"auto"`` resolved by the signed-inputs rule: ``"abs"`` when every input
    swings both ways about rest by at least ``SIGNED_FRACTION`` of its largest deviation (pulling
    either way shortens a manipulator driven by antagonistic cable pairs), else ``"linear"``
    (one-sided tensions, where ``|v| = v`` would only duplicate the inputs)."""
    check_input_features(requested)
    if requested != "auto":
        return requested
    runs = [t.inputs for t in forced if t.inputs is not None and t.n_samples]
    if not runs or not np.size(rest):
        return "linear"
    du = (np.vstack(runs) - rest) / scale
    signed = np.all(np.max(du, axis=0) >= SIGNED_FRACTION) and np.all(-np.min(du, axis=0) >= SIGNED_FRACTION)
    return "abs" if signed else "linear"


def virtual_input_names(names: Sequence[str], features: str, taus: Sequence[float]) -> tuple[str, ...]:
    """``name``, ``|name|`` (with ``"abs"``) and ``creep<tau>s(<feature>)`` per time constant."""
    feature_names = [*names, *(f"|{n}|" for n in names)] if features == "abs" else list(names)
    return tuple(feature_names) + tuple(f"creep{t:g}s({n})" for t in taus for n in feature_names)


class PathRun(NamedTuple):
    """The path over an input sequence (T, m) held per step: ``virtual`` (T, n_virtual) the inner
    model's inputs, ``lag`` / ``creep`` the states at the start of each step (T, m) / (T, n_creep),
    ``lag_end`` / ``creep_end`` after the last step."""

    virtual: np.ndarray
    lag: np.ndarray
    creep: np.ndarray
    lag_end: np.ndarray
    creep_end: np.ndarray


def _filter(signal: np.ndarray, decay: np.ndarray, start: np.ndarray) -> np.ndarray:
    """(T + 1, c) the held first-order filters ``s+ = signal + (s - signal) decay`` from ``start``."""
    out = np.empty((signal.shape[0] + 1, signal.shape[1]))
    out[0] = start
    for value in np.unique(decay):  # one lfilter per distinct decay (a lag, or one creep bank)
        cols = np.flatnonzero(decay == value)
        if value == 0:
            out[1:, cols] = signal[:, cols]
            continue
        ends, _ = scipy.signal.lfilter(
            [1.0 - value], [1.0, -value], signal[:, cols], axis=0, zi=(value * start[cols])[None, :]
        )
        out[1:, cols] = ends
    return out


@dataclass(frozen=True)
class PathFilters:
    """The fitted path's filters: lag ``input_lag`` (s, 0: none), ``features``, creep time constants
    ``taus`` (s), about ``rest`` with ``scale`` (both (m,))."""

    input_lag: float
    features: str
    taus: tuple[float, ...]
    rest: np.ndarray
    scale: np.ndarray

    @classmethod
    def lag_only(cls, input_lag: float, n_input: int) -> PathFilters:
        """The lag alone over ``n_input`` inputs: linear features, no creep, rest 0 and scale 1 (the
        virtual inputs are the lagged inputs themselves)."""
        return cls(float(input_lag), "linear", (), np.zeros(n_input), np.ones(n_input))

    @cached_property
    def is_lag_only(self) -> bool:
        """Linear features, no creep, rest 0 and scale 1 (:meth:`lag_only`)."""
        identity = bool(np.all(self.rest == 0) and np.all(self.scale == 1))
        return self.features == "linear" and not self.taus and identity

    @property
    def n_input(self) -> int:
        return int(np.size(self.rest))

    @property
    def n_features(self) -> int:
        return self.n_input * (2 if self.features == "abs" else 1)

    @property
    def n_creep(self) -> int:
        return len(self.taus) * self.n_features

    @property
    def n_virtual(self) -> int:
        return self.n_features + self.n_creep

    @property
    def creep_taus(self) -> np.ndarray:
        """(n_creep,) the time constant of every creep state."""
        return np.repeat(np.asarray(self.taus, dtype=float), self.n_features)

    def scaled(self, u: Any) -> Any:
        return (u - self.rest) / self.scale

    def g(self, v: np.ndarray) -> np.ndarray:
        """The features (..., n_features) of scaled inputs (..., m)."""
        return input_feature_values(v, self.features)

    def g_jacobian(self, v: np.ndarray) -> np.ndarray:
        """d g / d v: (..., n_features, m)."""
        return input_feature_jacobian(v, self.features)

    def g_symbolic(self, v: Any) -> Any:
        import casadi

        if self.features == "linear":
            return v
        return casadi.vertcat(v, casadi.sqrt(v * v + ABS_SMOOTHING**2) - ABS_SMOOTHING)

    def coefficients(self, dt: float) -> tuple[float, float, np.ndarray, np.ndarray]:
        """``(e, c)`` of the lag and ``(e_i, c_i)`` (n_creep,) of the creep states over one step."""
        e = math.exp(-dt / self.input_lag) if self.input_lag > 0 else 0.0
        c = self.input_lag / dt * (1.0 - e) if self.input_lag > 0 else 0.0
        taus = self.creep_taus
        ec = np.exp(-dt / taus)
        return e, c, ec, taus / dt * (1.0 - ec)

    def run(
        self,
        inputs: np.ndarray,
        dt: float,
        lag_start: np.ndarray | None = None,
        creep_start: np.ndarray | None = None,
    ) -> PathRun:
        """The path over ``inputs`` (T >= 1, m) held per step of ``dt``, from ``lag_start`` /
        ``creep_start`` or at rest on the first input (lag at it, creep at its features)."""
        u = np.atleast_2d(np.asarray(inputs, dtype=float))
        if u.shape[0] == 0:
            raise ValueError("the shared input path's states need at least one input; received none")
        e, c, ec, cc = self.coefficients(dt)
        us = self.scaled(u)
        if self.input_lag > 0:
            a0 = u[0] if lag_start is None else np.asarray(lag_start, dtype=float)
            lag = _filter(u, np.full(self.n_input, e), a0)
            average = u + (lag[:-1] - u) * c
            drive = self.scaled(average)
        else:
            lag = np.vstack([u[:1], u])  # no lag states; kept for a uniform layout
            drive = us
        parts = [self.g(drive)]
        if self.taus:
            G = np.tile(self.g(us), len(self.taus))
            c0 = G[0] if creep_start is None else np.asarray(creep_start, dtype=float)
            creep = _filter(G, ec, c0)
            parts.append(G + (creep[:-1] - G) * cc)
        else:
            creep = np.zeros((u.shape[0] + 1, 0))
        return PathRun(np.concatenate(parts, axis=1), lag[:-1], creep[:-1], lag[-1], creep[-1])
