"""Linear Koopman model with inputs (Bruder et al. 2020), fitted with pykoop.

Lifted state ``z = [y_k, y_{k-1}, ..., y_{k-d}, psi(...), 1]``: the measured output, its delays,
basis functions of those and a constant. The dynamics are linear in ``z`` and in the scaled input,
``z+ = A z + B (u - u_rest) / u_scale``, discrete-time at the training sample period ``dt_``; the
output is the fixed projection ``y = C z`` with ``C = [I 0]``. The regression (least squares with
Tikhonov/ridge, optionally lasso) is pykoop's; only the deterministic Fourier lifting
(:class:`FourierLiftingFn`) is written here. ``encode`` re-lifts a measurement window with
NumPy from the stored fitted arrays, so a loaded model needs no pykoop objects (and no pickle).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, ClassVar, Literal

import numpy as np
import pykoop

from ssmpc.datasets.resample import resample_uniform
from ssmpc.datasets.trajectory import Trajectory
from ssmpc.models.base import SurrogateModel, batched

__all__ = ["KoopmanModel", "FourierLiftingFn", "fourier_features", "BASES", "prepare_training_data"]

BASES = ("fourier", "polynomial", "rbf", "none")
RBF_KINDS = tuple(pykoop.RbfLiftingFn._rbf_lookup)


# ------------------------------------------------------------------------- Fourier lifting
def fourier_features(
    states: np.ndarray, centre: np.ndarray, weights: np.ndarray, n_functions: int
) -> np.ndarray:
    """``[sin(w_1 . s), cos(w_1 . s), sin(w_2 . s), ...][:n_functions]`` with ``s = x - centre``."""
    phase = (np.asarray(states, float) - centre) @ weights.T
    features = np.stack([np.sin(phase), np.cos(phase)], axis=-1).reshape(*phase.shape[:-1], -1)
    return features[..., :n_functions]


class FourierLiftingFn(pykoop.EpisodeIndependentLiftingFn):
    """Deterministic sin/cos lifting on the principal directions of the (delayed) state.

    Frequencies are harmonics ``h = 1, 2, ...`` of ``frequency`` radians per standard deviation
    along each principal direction of the training states (largest variance first); features come
    as sin/cos pairs in that order and the first ``n_functions`` are kept. The original states
    stay first, so the output projection remains ``[I 0]``.
    """

    def __init__(self, n_functions: int = 6, frequency: float = 1.0) -> None:
        self.n_functions = n_functions
        self.frequency = frequency

    def _fit_one_ep(self, X: np.ndarray) -> tuple[int, int]:
        states = X[:, : self.n_states_in_]
        self.centre_ = states.mean(axis=0)
        _, singular, vt = np.linalg.svd(states - self.centre_, full_matrices=False)
        sigma = singular / math.sqrt(max(states.shape[0], 1))
        keep = sigma > 1e-9 * max(float(sigma.max(initial=0.0)), 1e-300)
        directions = vt[keep] / sigma[keep, None] if np.any(keep) else np.eye(self.n_states_in_)
        n_rows = (self.n_functions + 1) // 2
        rows = [h * self.frequency * d for h in range(1, n_rows + 1) for d in directions][:n_rows]
        self.weights_ = np.array(rows).reshape(n_rows, self.n_states_in_)
        return self.n_states_in_ + self.n_functions, self.n_inputs_in_

    def _transform_one_ep(self, X: np.ndarray) -> np.ndarray:
        states, inputs = X[:, : self.n_states_in_], X[:, self.n_states_in_ :]
        features = fourier_features(states, self.centre_, self.weights_, self.n_functions)
        return np.hstack([states, features, inputs])

    def _inverse_transform_one_ep(self, X: np.ndarray) -> np.ndarray:
        return np.hstack([X[:, : self.n_states_in_], X[:, self.n_states_out_ :]])

    def _validate_parameters(self) -> None:
        if not (isinstance(self.n_functions, int | np.integer) and self.n_functions >= 0):
            raise ValueError(
                f"Parameter `n_functions` must be an integer >= 0; received {self.n_functions!r}"
            )
        if not (self.frequency > 0):
            raise ValueError(f"Parameter `frequency` must be positive; received {self.frequency!r}")

    def _transform_feature_names(self, feature_names: np.ndarray, format: str | None = None) -> np.ndarray:
        offset = 1 if self.episode_feature_ else 0
        names = list(feature_names[: offset + self.n_states_in_])
        names += [f"{'sin' if i % 2 == 0 else 'cos'}{i // 2}" for i in range(self.n_functions)]
        names += list(feature_names[offset + self.n_states_in_ :])
        return np.array(names, dtype=object)


# --------------------------------------------------------------------- training data helpers
def _check_trajectories(decays: Sequence[Trajectory], forced: Sequence[Trajectory]) -> list[Trajectory]:
    for name, group in (("decays", decays), ("forced", forced)):
        if isinstance(group, Trajectory) or not isinstance(group, Sequence):
            raise TypeError(f"`{name}` must be a sequence of Trajectory; received {type(group).__name__}")
        for i, t in enumerate(group):
            if not isinstance(t, Trajectory):
                raise TypeError(f"`{name}[{i}]` must be a Trajectory; received {type(t).__name__}")
    every = list(decays) + list(forced)
    if not every:
        raise ValueError("`decays` and `forced` must hold at least one trajectory; received none")
    names = every[0].measurement_names
    for i, t in enumerate(every):
        if t.measurement_names != names:
            raise ValueError(
                f"all trajectories must have the channels {list(names)}; trajectory {i} has "
                f"{list(t.measurement_names)}"
            )
        if t.n_samples < 3:
            raise ValueError(f"trajectory {i} ({t!r}) must have at least 3 samples; received {t.n_samples}")
        if not t.is_uniform(rtol=0.02):
            steps = np.diff(t.time)
            raise ValueError(
                f"trajectory {i} ({t!r}) must be uniformly sampled (resample it first); received sample "
                f"periods from {steps.min():.4g} s to {steps.max():.4g} s"
            )
    for i, t in enumerate(forced):
        if t.inputs is None:
            raise ValueError(f"forced run {i} ({t!r}) must have inputs; received none")
        if t.input_names != forced[0].input_names:
            raise ValueError(
                f"forced run {i} must have the inputs {list(forced[0].input_names)}; "
                f"received {list(t.input_names)}"
            )
    return every


def prepare_training_data(
    decays: Sequence[Trajectory], forced: Sequence[Trajectory], split_at_nan: bool = True
) -> tuple[float, tuple[str, ...], np.ndarray, list[tuple[np.ndarray, np.ndarray, bool]]]:
    """Validated training data on one sample period.

    Returns ``(dt, input_names, u_rest, segments)``: ``dt`` is the median sample period of the
    forced runs (of the decays without forced runs); trajectories sampled otherwise (by more than
    0.1 %) are linearly resampled to it. ``u_rest`` is the mean input of the decays (zeros if they
    have none). ``segments`` are ``(measurements, inputs, is_forced)`` triples, split at NaN
    samples (dropped frames) unless ``split_at_nan`` is False; decays without inputs get ``u_rest``.
    """
    every = _check_trajectories(decays, forced)
    reference = list(forced) or list(decays)
    dt = float(np.median([t.sample_period for t in reference]))
    input_names = forced[0].input_names if forced else next((t.input_names for t in decays if t.n_inputs), ())
    m = len(input_names)
    with_inputs = [t.inputs for t in decays if t.inputs is not None]
    for t in decays:
        if t.inputs is not None and t.input_names != input_names:
            raise ValueError(
                f"the decays' `input_names` must be {list(input_names)}; received {list(t.input_names)}"
            )
    u_rest = np.mean(np.vstack(with_inputs), axis=0) if with_inputs else np.zeros(m)
    segments = []
    for index, t in enumerate(every):
        if not math.isclose(t.sample_period, dt, rel_tol=1e-3):
            t = resample_uniform(t, 1.0 / dt)
        u = t.inputs if t.inputs is not None else np.broadcast_to(u_rest, (t.n_samples, m))
        if not split_at_nan:
            segments.append((np.asarray(t.measurements), np.asarray(u, float), index >= len(decays)))
            continue
        finite = np.all(np.isfinite(t.measurements), axis=1)
        edges = np.flatnonzero(np.diff(np.concatenate([[0], finite.astype(int), [0]])))
        for start, stop in zip(edges[::2], edges[1::2], strict=True):
            segments.append(
                (
                    np.asarray(t.measurements[start:stop]),
                    np.asarray(u[start:stop], float),
                    index >= len(decays),
                )
            )
    return dt, tuple(input_names), np.asarray(u_rest, float), segments


# ------------------------------------------------------------------------------- the model
class KoopmanModel(SurrogateModel):
    """Linear Koopman model with inputs, ``z+ = A z + B u~``, ``y = [I 0] z``.

    Parameters
    ----------
    basis : "fourier" (default, the paper's), "polynomial", "rbf" or "none" (DMD with inputs).
    dimension : total lifted dimension (outputs and their delays, basis functions, constant).
        ``None`` means 10 for fourier and rbf (the paper's 10-dimensional model) and the full
        monomial set of degree 2..``polynomial_order`` for polynomial. Must be ``None`` for
        polynomial and "none" unless it equals their fixed dimension.
    delays : number of delayed outputs in the lifted state (``n_history_ = delays + 1``).
    alpha : Tikhonov (ridge) coefficient of pykoop's ``Edmd``.
    l1 : lasso coefficient; > 0 uses pykoop's ``EdmdMeta`` with scikit-learn's ``Lasso`` instead.
    fourier_frequency : base frequency of the Fourier lifting, rad per standard deviation.
    polynomial_order : highest monomial degree of the polynomial lifting.
    rbf_kind, rbf_shape : radial basis function (pykoop's names) and its shape parameter (1/mm);
        centres are pykoop's quasi-Monte-Carlo centres (seeded by ``seed``) in the data's box.
    """

    kind: ClassVar[str] = "koopman"
    time_domain: ClassVar[Literal["continuous", "discrete"]] = "discrete"

    def __init__(
        self,
        basis: str = "fourier",
        dimension: int | None = None,
        delays: int = 0,
        alpha: float = 1e-3,
        l1: float = 0.0,
        fourier_frequency: float = 1.0,
        polynomial_order: int = 2,
        rbf_kind: str = "gaussian",
        rbf_shape: float = 0.2,
        seed: int = 0,
    ) -> None:
        self.basis = basis
        self.dimension = dimension
        self.delays = delays
        self.alpha = alpha
        self.l1 = l1
        self.fourier_frequency = fourier_frequency
        self.polynomial_order = polynomial_order
        self.rbf_kind = rbf_kind
        self.rbf_shape = rbf_shape
        self.seed = seed

    # ------------------------------------------------------------ configuration
    def get_config(self) -> dict[str, Any]:
        return {
            "basis": self.basis,
            "dimension": self.dimension,
            "delays": self.delays,
            "alpha": self.alpha,
            "l1": self.l1,
            "fourier_frequency": self.fourier_frequency,
            "polynomial_order": self.polynomial_order,
            "rbf_kind": self.rbf_kind,
            "rbf_shape": self.rbf_shape,
            "seed": self.seed,
        }

    def _validate(self) -> None:
        if self.basis not in BASES:
            raise ValueError(f"`basis` must be one of {BASES}; received {self.basis!r}")
        if not (isinstance(self.delays, int) and self.delays >= 0):
            raise ValueError(f"`delays` must be an integer >= 0; received {self.delays!r}")
        if self.dimension is not None and not (isinstance(self.dimension, int) and self.dimension >= 2):
            raise ValueError(f"`dimension` must be None or an integer >= 2; received {self.dimension!r}")
        for name in ("alpha", "l1"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"`{name}` must be a finite number >= 0; received {value!r}")
        for name in ("fourier_frequency", "rbf_shape"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"`{name}` must be a positive number; received {value!r}")
        if not (isinstance(self.polynomial_order, int) and self.polynomial_order >= 2):
            raise ValueError(
                f"`polynomial_order` must be an integer >= 2; received {self.polynomial_order!r}"
            )
        if self.rbf_kind not in RBF_KINDS:
            raise ValueError(f"`rbf_kind` must be one of {RBF_KINDS}; received {self.rbf_kind!r}")

    def _n_basis(self, n_delayed: int) -> int:
        """Number of basis functions for ``n_delayed`` delayed outputs."""
        if self.basis in ("fourier", "rbf"):
            dimension = 10 if self.dimension is None else self.dimension
            n_basis = dimension - n_delayed - 1
            if n_basis < 0:
                raise ValueError(
                    f"`dimension` must be at least {n_delayed + 1} (outputs x (delays + 1) + constant) for "
                    f"{n_delayed} delayed outputs; received {dimension}"
                )
            return n_basis
        n_basis = (
            0
            if self.basis == "none"
            else math.comb(n_delayed + self.polynomial_order, n_delayed) - 1 - n_delayed
        )
        if self.dimension is not None and self.dimension != n_delayed + n_basis + 1:
            raise ValueError(
                f"`dimension` must be None (or {n_delayed + n_basis + 1}) for basis {self.basis!r}, "
                "whose size "
                f"is fixed by the data and `polynomial_order`; received {self.dimension}"
            )
        return n_basis

    # -------------------------------------------------------------------- fit
    def _fit(self, decays: Sequence[Trajectory], forced: Sequence[Trajectory]) -> KoopmanModel:
        """Least-squares Koopman fit on the decays (input at rest) and forced runs."""
        self._validate()
        dt, input_names, u_rest, triples = prepare_training_data(decays, forced)
        every = list(decays) + list(forced)
        n_out = every[0].n_channels
        n_delayed = n_out * (self.delays + 1)
        n_basis = self._n_basis(n_delayed)
        m = len(input_names)
        segments = [(y, u) for y, u, _ in triples if y.shape[0] >= self.delays + 2]
        if not segments:
            raise ValueError(f"no trajectory segment has the {self.delays + 2} finite samples the fit needs")
        n_rows = sum(y.shape[0] - self.delays - 1 for y, _ in segments)
        n_unknowns = n_delayed + n_basis + 1 + m
        if n_rows < n_unknowns:
            raise ValueError(
                f"too few samples: the lifted dimension {n_delayed + n_basis + 1} with {m} inputs needs at "
                f"least {n_unknowns} regression rows (samples after `delays` = {self.delays}); received "
                f"{n_rows}"
            )
        magnitude = max(float(np.max(np.abs(y))) for y, _ in segments)
        if magnitude > 1e12:
            raise ValueError(
                f"`measurements` must be below 1e12 in magnitude (mm); received {magnitude:.3g} "
                "(check the units)"
            )
        pooled_u = np.vstack([u for _, u in segments]) - u_rest if m else np.zeros((0, 0))
        u_scale = np.ones(m)
        if m:
            forced_u = np.vstack([np.asarray(t.inputs) for t in forced]) - u_rest if forced else pooled_u
            spread = np.std(forced_u, axis=0)
            u_scale = np.where(spread > 0, spread, 1.0)
        rows = [
            np.hstack([np.full((y.shape[0], 1), i), y, (u - u_rest) / u_scale])
            for i, (y, u) in enumerate(segments)
        ]
        X = np.vstack(rows)
        pipeline = self._pipeline(n_basis)
        pipeline.fit(X, n_inputs=m, episode_feature=True)
        coef = np.asarray(pipeline.regressor_.coef_).T
        p = n_delayed + n_basis + 1
        if coef.shape != (p, p + m):
            raise RuntimeError(
                f"pykoop returned a Koopman matrix of shape {coef.shape}; expected {(p, p + m)}"
            )
        A, B = coef[:, :p].copy(), coef[:, p:].copy()
        A[-1], B[-1] = 0.0, 0.0
        A[-1, -1] = 1.0  # the constant stays exactly 1
        self._store_lifting(pipeline, n_delayed, n_basis)
        self.A_, self.B_ = A, B
        self.C_ = np.hstack([np.eye(n_out), np.zeros((n_out, p - n_out))])
        self.input_rest_, self.u_scale_ = u_rest, u_scale
        self.measurement_names_ = tuple(every[0].measurement_names)
        self.input_names_ = tuple(input_names)
        self.n_state_, self.n_input_, self.n_history_ = p, m, self.delays + 1
        self.n_basis_ = n_basis
        self.dt_ = dt
        self.training_fit_ = self._one_step_error(segments)
        return self

    def _pipeline(self, n_basis: int) -> pykoop.KoopmanPipeline:
        state_fns: list[tuple[str, Any]] = []
        if self.basis == "fourier" and n_basis:
            state_fns.append(
                ("fourier", FourierLiftingFn(n_functions=n_basis, frequency=self.fourier_frequency))
            )
        elif self.basis == "rbf" and n_basis:
            centers = pykoop.QmcCenters(n_centers=n_basis, random_state=self.seed)
            state_fns.append(
                ("rbf", pykoop.RbfLiftingFn(rbf=self.rbf_kind, centers=centers, shape=self.rbf_shape))
            )
        elif self.basis == "polynomial":
            state_fns.append(("polynomial", pykoop.PolynomialLiftingFn(order=self.polynomial_order)))
        state_fns.append(("constant", pykoop.ConstantLiftingFn()))
        lifting: list[tuple[str, Any]] = []
        if self.delays:
            lifting.append(("delay", pykoop.DelayLiftingFn(n_delays_state=self.delays, n_delays_input=0)))
        lifting.append(("split", pykoop.SplitPipeline(lifting_functions_state=state_fns)))
        if self.l1 > 0:
            import sklearn.linear_model

            regressor: Any = pykoop.EdmdMeta(
                regressor=sklearn.linear_model.Lasso(alpha=self.l1, fit_intercept=False, max_iter=50_000)
            )
        else:
            regressor = pykoop.Edmd(alpha=self.alpha)
        return pykoop.KoopmanPipeline(lifting_functions=lifting, regressor=regressor)

    def _store_lifting(self, pipeline: pykoop.KoopmanPipeline, n_delayed: int, n_basis: int) -> None:
        split = dict(pipeline.lifting_functions_)["split"]
        fns = dict(split.lifting_functions_state_)
        self.lift_centre_ = np.zeros(n_delayed)
        self.lift_weights_ = np.zeros((0, n_delayed))
        self.rbf_offset_ = 0.0
        if "fourier" in fns:
            self.lift_centre_, self.lift_weights_ = fns["fourier"].centre_, fns["fourier"].weights_
        elif "rbf" in fns:
            self.lift_weights_ = np.asarray(fns["rbf"].centers_.centers_, float)  # centres
            self.rbf_offset_ = float(fns["rbf"].offset_)
        elif "polynomial" in fns:
            fn = fns["polynomial"]
            powers = fn.transformer_.powers_[fn.transform_order_]
            self.lift_weights_ = np.asarray(powers[n_delayed:], float)  # exponents of the basis terms
        self._pipeline_ = pipeline  # kept for tests only; not saved

    # ----------------------------------------------------------------- lifting
    def lift(self, delayed: np.ndarray) -> np.ndarray:
        """Lifted state from delayed outputs ``[y_k, y_{k-1}, ...]`` (batched)."""
        delayed = np.asarray(delayed, dtype=float)
        if self.basis == "fourier":
            basis = fourier_features(delayed, self.lift_centre_, self.lift_weights_, self.n_basis_)
        elif self.basis == "rbf":
            radii = self.rbf_shape * np.linalg.norm(delayed[..., None, :] - self.lift_weights_, axis=-1)
            basis = pykoop.RbfLiftingFn._rbf_lookup[self.rbf_kind](radii + self.rbf_offset_)
        elif self.basis == "polynomial":
            basis = np.prod(delayed[..., None, :] ** self.lift_weights_, axis=-1)
        else:
            basis = np.zeros(delayed.shape[:-1] + (0,))
        ones = np.ones(delayed.shape[:-1] + (1,))
        return np.concatenate([delayed, basis, ones], axis=-1)

    def tracking_mask(self) -> np.ndarray:
        """Only the measured-output part of the lifted state (``C = [I 0]``) describes the pose."""
        self._check_fitted()
        mask = np.zeros(self.n_state_)
        mask[: len(self.measurement_names_)] = 1.0
        return mask

    def encode(self, window: np.ndarray, inputs: np.ndarray | None = None) -> np.ndarray:
        """Lift the latest ``delays + 1`` measurements (oldest first) to the Koopman state."""
        self._check_fitted()
        window = np.asarray(window, dtype=float)
        n_out = len(self.measurement_names_)
        if window.ndim != 2 or window.shape != (self.n_history_, n_out):
            raise ValueError(
                f"`window` must have shape ({self.n_history_}, {n_out}) (n_history_, channels); "
                f"received {window.shape}"
            )
        if not np.all(np.isfinite(window)):
            raise ValueError("`window` must be finite; received NaN or inf (a dropped tracker frame?)")
        return self.lift(window[::-1].reshape(-1))

    def decode(self, x: np.ndarray) -> np.ndarray:
        self._check_fitted()
        return batched(x, self.n_state_, "x")[..., : len(self.measurement_names_)].copy()

    # ---------------------------------------------------------------- dynamics
    def _scaled_input(self, u: np.ndarray) -> np.ndarray:
        return (batched(u, self.n_input_, "u") - self.input_rest_) / self.u_scale_

    def transition(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        self._check_fitted()
        x = batched(x, self.n_state_, "x")
        return x @ self.A_.T + self._scaled_input(u) @ self.B_.T

    def transition_jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self._check_fitted()
        x, u = batched(x, self.n_state_, "x"), batched(u, self.n_input_, "u")
        batch = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        B = self.B_ / self.u_scale_
        return (
            np.broadcast_to(self.A_, batch + self.A_.shape).copy(),
            np.broadcast_to(B, batch + B.shape).copy(),
        )

    def transition_symbolic(self, x: Any, u: Any) -> Any:
        import casadi

        self._check_fitted()
        A, B = casadi.DM(self.A_), casadi.DM(self.B_ / self.u_scale_)
        return casadi.mtimes(A, x) + casadi.mtimes(B, u - casadi.DM(self.input_rest_))

    # ------------------------------------------------------------------ figures
    def _one_step_error(self, segments: list[tuple[np.ndarray, np.ndarray]]) -> float:
        """RMS one-step output error on the training segments (mm)."""
        errors = []
        d = self.delays
        for y, u in segments:
            windows = np.stack([y[k - d : k + 1][::-1].reshape(-1) for k in range(d, y.shape[0] - 1)])
            z_next = self.transition(self.lift(windows), u[d:-1])
            errors.append(np.linalg.norm(self.decode(z_next) - y[d + 1 :], axis=1))
        return float(np.sqrt(np.mean(np.concatenate(errors) ** 2)))

    def summary(self) -> dict[str, Any]:
        info = super().summary()
        # the constant's row is e_p, so A's other eigenvalues are those of A[:-1, :-1]
        eig = np.abs(np.linalg.eigvals(self.A_[:-1, :-1])) if self.n_state_ > 1 else np.zeros(1)
        info.update(
            basis=self.basis,
            dimension=int(self.n_state_),
            delays=int(self.delays),
            n_basis_functions=int(self.n_basis_),
            spectral_radius=float(eig.max()),
            one_step_rmse_mm=float(self.training_fit_),
        )
        return info

    # -------------------------------------------------------------------- files
    @property
    def u_rest_(self) -> np.ndarray:
        """The rest input under its former name (``input_rest_``)."""
        return self.input_rest_

    def fitted_arrays(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        self._check_fitted()
        values = {
            "measurement_names": list(self.measurement_names_),
            "input_names": list(self.input_names_),
            "dt": float(self.dt_),
            "n_basis": int(self.n_basis_),
            "rbf_offset": float(self.rbf_offset_),
            "training_fit": float(self.training_fit_),
        }
        arrays = {
            "A": self.A_,
            "B": self.B_,
            "u_rest": self.input_rest_,
            "u_scale": self.u_scale_,
            "lift_centre": self.lift_centre_,
            "lift_weights": self.lift_weights_,
        }
        return values, arrays

    def load_fitted(self, values: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        self._validate()
        self.measurement_names_ = tuple(values["measurement_names"])
        self.input_names_ = tuple(values["input_names"])
        self.dt_ = float(values["dt"])
        self.n_basis_ = int(values["n_basis"])
        self.rbf_offset_ = float(values["rbf_offset"])
        self.training_fit_ = float(values["training_fit"])
        self.A_, self.B_ = np.asarray(arrays["A"], float), np.asarray(arrays["B"], float)
        self.input_rest_, self.u_scale_ = (
            np.asarray(arrays["u_rest"], float),
            np.asarray(arrays["u_scale"], float),
        )
        self.lift_centre_ = np.asarray(arrays["lift_centre"], float)
        self.lift_weights_ = np.asarray(arrays["lift_weights"], float)
        n_out = len(self.measurement_names_)
        p, m = self.A_.shape[0], len(self.input_names_)
        if self.A_.shape != (p, p) or self.B_.shape != (p, m):
            raise ValueError(
                f"arrays `A`/`B` must be ({p}, {p})/({p}, {m}); received {self.A_.shape}/{self.B_.shape}"
            )
        if (p - 1 - self.n_basis_) % n_out:
            raise ValueError(
                f"lifted dimension {p} does not fit {n_out} outputs and {self.n_basis_} basis functions"
            )
        if (p - 1 - self.n_basis_) // n_out != self.delays + 1:
            raise ValueError(f"lifted dimension {p} does not match `delays`={self.delays}")
        self.C_ = np.hstack([np.eye(n_out), np.zeros((n_out, p - n_out))])
        self.n_state_, self.n_input_, self.n_history_ = p, m, self.delays + 1
