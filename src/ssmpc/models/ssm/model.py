"""The SSM surrogate model (the paper's Steps 1-3) as an estimator.

Pipeline (:meth:`SSMModel.fit`):

1. The equilibrium measurement is the mean of the decays' last samples and the rest input the
   mean of the decays' inputs (zeros when the decays have none); everything below works relative
   to them, so absolute (testbed) and equilibrium-relative (real) data are handled alike.
2. **Delay embedding** (causal, ``delays`` past samples, oldest first) of the decays and an
   **SVD chart**: ``x = V^T (y_embedded - y_eq_embedded)`` with the leading ``n_state`` right
   singular vectors (``n_state`` fixed, ``"svd"``: from the singular values, ``"cv"``: from the
   cross-validated prediction error of the decays).
3. **Reduced dynamics** ``x' = R1 x + R x^{2:nr}`` by ridge regression on monomials of the scaled
   state ``x / state_scale_`` (O(1) features), derivatives by finite differences. Order ``nr`` and
   ridge ``alpha`` by leave-one-trajectory-out CV over the decays. Every eigenvalue of R1 has a
   damping ratio >= ``min_damping`` (so a negative real part): projection of the linear part and a
   refit of the nonlinear terms when the unconstrained fit violates it.
4. **Control**: ``C_r`` by ridge regression of the residual ``x' - r(x)`` of the forced runs on
   ``u - u_rest`` (scaled), giving ``x' = r(x) + C_r (u - u_rest)`` (the paper). By default
   (``control_fit="simulation"``) that estimate is then refined by Gauss-Newton on the forced runs'
   simulated measurement error over ``control_horizon`` segments (multiple shooting);
   ``control_fit="derivative"`` gives exactly the paper's model. Optionally (``linear_refit``) R1 is
   refitted with C_r on the forced runs.
5. **Decoder** (parametrisation): polynomial ``x -> y`` (current measurement), fitted on all data.
6. **Encoder** ``v_z`` (the paper's Eq. 3): polynomial map from the current, non-delayed
   measurement to ``x``, fitted on all data.

Which encoder is used where: :meth:`encode` (the measured initial state of predictions and of the
MPC) uses the delay embedding, which sees the velocity through the delayed sample; the non-delayed
:meth:`encode_measurement` (``v_z``) cannot see velocities and is a static map, so it is used, as
in the paper, only for references (:meth:`encode_sequence` with ``reference_encoder="vz"``):
a reference is a path of positions, and ``v_z`` maps it to the state that rests on the manifold
at that position. ``reference_encoder="embedding"`` uses the delay embedding for references too.

The state is the chart (``n_state_ == n_chart_``) and the model takes its inputs as they are given:
dead time, actuator lag, |u| features and creep filters are the shared input path's, the same for
every kind (:class:`ssmpc.models.input_path.InputPathModel`; :func:`ssmpc.models.delay.fit_model`
puts the SSM behind it by default). Its memory of past inputs is none (``n_memory_ = 0``).

Layout: this module holds the estimator (hyper-parameters, :meth:`SSMModel.fit` as the sequence of
steps above, the chart and the encoders/decoder); each step lives in its own module:
:mod:`.measurements` (the training data's checks, the common sample rate, dropped-frame filling),
:mod:`.chart` (the SVD chart), :mod:`.selection` (chart dimension and order/alpha by CV, as
functions that return their choice and scores), :mod:`.regression` (the ridge, stabilised and
Gauss-Newton fits), :mod:`.control_fit` (C_r and the R1 refit), :mod:`.dynamics` (``rhs``, its
Jacobians and CasADi copy), :mod:`.configuration` (the hyper-parameters' checks, ``get_config``)
and :mod:`.files` (the model file, and earlier versions' files). ``SSMModel`` combines the stateful
steps as mixins: they share the fitted attributes, which :mod:`.state` declares for type checkers.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar, Literal

import numpy as np

from ssmpc.datasets.trajectory import Trajectory
from ssmpc.models.base import SurrogateModel
from ssmpc.models.ssm.chart import SVDChart
from ssmpc.models.ssm.configuration import SSMConfiguration
from ssmpc.models.ssm.control_fit import SSMControlFit
from ssmpc.models.ssm.dynamics import SSMDynamics
from ssmpc.models.ssm.embedding import delay_embed, embed_window, time_derivative
from ssmpc.models.ssm.features import PolynomialFeatures
from ssmpc.models.ssm.files import SSMFiles
from ssmpc.models.ssm.measurements import check_training_data, fill_window, on_rate
from ssmpc.models.ssm.regression import (
    TrajectoryBlock,
    fit_reduced_dynamics,
    ridge,
    simulation_error,
)
from ssmpc.models.ssm.selection import choose_chart_dimension, order_alpha_candidates, parsimonious_choice

__all__ = ["SSMModel"]

class SSMModel(SSMConfiguration, SSMFiles, SSMControlFit, SSMDynamics, SurrogateModel):
    """Spectral-submanifold surrogate: delay embedding, SVD chart, polynomial reduced dynamics.

    Parameters
    ----------
    n_state : chart dimension ``n`` (the paper: 3), ``"svd"`` (smallest n holding ``energy`` of the
        squared singular values) or ``"cv"`` (best LOTO decay prediction over ``n_state_grid``).
    delays : number of past samples in the causal delay embedding (the paper: 1).
    order : polynomial order ``nr`` of the reduced dynamics, or ``"cv"`` (over ``order_grid``).
    alpha : ridge parameter (relative to the number of samples), or ``"cv"`` (over ``alpha_grid``).
    decoder_order, encoder_order : polynomial orders of the decoder x -> y and of v_z: y -> x.
    control_alpha, map_alpha : ridge parameters of C_r and of the decoder/encoder regressions.
    min_damping : every eigenvalue of R1 gets a damping ratio >= this (> 0 real part).
    derivative : ``"fd4"`` (fourth-order central differences) or ``"central"``.
    control_fit : ``"derivative"`` (the paper: ridge on the residual x' - r(x)) or ``"simulation"``
        (that fit refined by Gauss-Newton on the open-loop simulation error of the forced runs;
        better when the forced response is slow and derivatives are noisy, as on the real robot).
    control_horizon : with ``control_fit="simulation"``, the length (s) of the segments simulated
        from measured states (multiple shooting, like the MPC's horizon); None: whole runs.
    decay_trim : seconds dropped at the start of every decay before fitting (a release transient,
        e.g. the cable tension still relaxing, is not on the SSM).
    linear_refit : ``"none"`` (the paper: R1 from the decays alone), ``"forced"`` or ``"cv"``.
        ``"forced"``: after C_r, R1 and C_r are refitted together on the forced runs' simulation
        error (``control_horizon`` segments; the nonlinear terms stay from the decays) and R1 is
        stabilised again; kept if it lowers the forced cost. ``"cv"``: the same, only when it lowers
        the held-out forced cost (two folds over the forced runs) by more than 5 %; with one forced
        run, none. For a manipulator whose forced response the decay-learned R1 does not explain
        (e.g. damping that changes under cable tension, or an input path the model does not
        capture: on the testbed it is the 30 ms lead-screw lag). Only with
        ``control_fit="simulation"``. Not the default: the refitted model predicts free decays
        worse, and it is no longer the decays' SSM. On the testbed (diamond_70A, seed 0, 12 decays
        and 4 forced runs, no dead-time search) ``"forced"`` cut the held-out whole-run forced error
        from 1.46 to 0.94 mm while the held-out decays' NMTE rose from 1.4 % to 11 %; without the
        lead-screw lag it gains nothing. Behind the shared input path the refit sees the path's
        (lagged) inputs. ``fit_info_["linear_refit"]`` records the choice and the costs.
    reference_encoder : ``"vz"`` or ``"embedding"``; what :meth:`encode_sequence` uses.
    cv_metric : ``"prediction"`` (held-out open-loop simulation) or ``"derivative"``.
    energy : fraction of squared singular values for ``n_state="svd"``.
    equilibrium : ``"decay_ends"`` (the mean of the last ``equilibrium_samples`` samples of the
        decays; the decays must come to rest) or ``"zero"`` (the data are already relative to it).
    equilibrium_samples : last samples of each decay averaged to estimate the equilibrium.

    Fitted attributes (besides the base class's): ``n_chart_`` (chart dimension, ``== n_state_``),
    ``order_``, ``alpha_``, ``equilibrium_``, ``input_offset_``, ``basis_``, ``singular_values_``,
    ``state_scale_``, ``input_scale_``, ``linear_part_`` (R1), ``control_matrix_`` (C_r),
    ``fit_info_`` (unconstrained and final largest real part of R1's eigenvalues, whether it was
    stabilised), ``cv_`` (cross-validation scores).
    """

    kind: ClassVar[str] = "ssm"
    time_domain: ClassVar[Literal["continuous", "discrete"]] = "continuous"

    def __init__(
        self,
        n_state: int | str = "svd",
        delays: int = 1,
        order: int | str = "cv",
        alpha: float | str = "cv",
        decoder_order: int = 2,
        encoder_order: int = 2,
        control_alpha: float = 1e-6,
        map_alpha: float = 1e-8,
        min_damping: float = 0.01,
        derivative: str = "fd4",
        control_fit: str = "simulation",
        control_horizon: float | None = 0.5,
        decay_trim: float = 0.0,
        linear_refit: str = "none",
        reference_encoder: str = "vz",
        cv_metric: str = "prediction",
        energy: float = 0.99,
        equilibrium: str = "decay_ends",
        equilibrium_samples: int = 5,
        order_grid: Sequence[int] = (1, 2, 3),
        alpha_grid: Sequence[float] = (1e-8, 1e-6, 1e-4, 1e-2),
        n_state_grid: Sequence[int] = (2, 3, 4, 5, 6),
    ) -> None:
        self.n_state = n_state
        self.delays = delays
        self.order = order
        self.alpha = alpha
        self.decoder_order = decoder_order
        self.encoder_order = encoder_order
        self.control_alpha = control_alpha
        self.map_alpha = map_alpha
        self.min_damping = min_damping
        self.derivative = derivative
        self.control_fit = control_fit
        self.control_horizon = control_horizon
        self.decay_trim = decay_trim
        self.linear_refit = linear_refit
        self.reference_encoder = reference_encoder
        self.cv_metric = cv_metric
        self.energy = energy
        self.equilibrium = equilibrium
        self.equilibrium_samples = equilibrium_samples
        self.order_grid = order_grid
        self.alpha_grid = alpha_grid
        self.n_state_grid = n_state_grid

    # ----------------------------------------------------------------- fitting
    def _fit(self, decays: Sequence[Trajectory], forced: Sequence[Trajectory]) -> SSMModel:
        """Learn the chart and reduced dynamics from ``decays``, the control matrix from ``forced``."""
        self._validate_config()
        decays, forced = check_training_data(decays, forced)
        # one common sample period: trajectories off by more than 0.1 % are resampled linearly, and
        # dropped tracker frames (NaN rows) are interpolated so derivatives and simulations see no gaps
        rate = 1.0 / float(np.median([t.sample_period for t in decays + forced]))
        decays, forced = ([on_rate(t, rate) for t in group] for group in (decays, forced))
        if self.decay_trim > 0:  # drop the release transient (not yet on the SSM)
            decays = [
                t.slice(int(np.searchsorted(t.time, t.time[0] + self.decay_trim - 1e-9))) for t in decays
            ]
            short = [i for i, t in enumerate(decays) if t.n_samples < 5]
            if short:
                raise ValueError(
                    f"`decay_trim` = {self.decay_trim} s leaves fewer than 5 samples in decays {short}"
                )
        first = decays[0]
        self.measurement_names_ = tuple(first.measurement_names)
        n_channels = first.n_channels
        self.dt_ = 1.0 / rate
        self.n_history_ = int(self.delays) + 1
        input_names = next((t.input_names for t in forced if t.n_inputs), None) or next(
            (t.input_names for t in decays if t.n_inputs), ()
        )
        self.input_names_ = tuple(input_names)
        self.n_input_ = len(self.input_names_)
        # 1. equilibrium and rest input
        if self.equilibrium == "zero":
            self.equilibrium_ = np.zeros(n_channels)
        else:
            ends = [np.nanmean(t.measurements[-int(self.equilibrium_samples) :], axis=0) for t in decays]
            self.equilibrium_ = np.nanmean(np.stack(ends), axis=0)
        with_inputs = [t.inputs for t in decays if t.inputs is not None]
        self.input_rest_ = (
            np.mean(np.vstack(with_inputs), axis=0) if with_inputs else np.zeros(self.n_input_)
        )
        # 2. embedding and chart
        decay_emb = [self._embed(t) for t in decays]
        forced_emb = [self._embed(t) for t in forced]
        offset = np.tile(self.equilibrium_, self.n_history_)
        snapshots = np.vstack([e[np.all(np.isfinite(e), axis=1)] for e in decay_emb])
        if snapshots.shape[0] < 3:
            raise ValueError(
                f"`decays` must hold at least 3 complete embedded samples; received {snapshots.shape[0]}"
            )
        embed_dim = n_channels * self.n_history_
        self.cv_ = {}
        # a refit starts from scratch
        for name in ("order_", "alpha_", "n_state_", "n_chart_"):
            if hasattr(self, name):
                delattr(self, name)
        n_state: int | None
        if self.n_state == "cv":
            n_state, scores = choose_chart_dimension(
                decay_emb,
                snapshots,
                offset,
                embed_dim,
                grid=self.n_state_grid,
                order=int(self.order) if self.order != "cv" else max(int(o) for o in self.order_grid),
                alpha=float(self.alpha) if self.alpha != "cv" else float(np.median(self.alpha_grid)),
                min_damping=float(self.min_damping),
                dt=self.dt_,
                derivative=self.derivative,
                n_history=self.n_history_,
                equilibrium=self.equilibrium_,
            )
            self.cv_.update(scores)
        else:
            n_state = None if self.n_state == "svd" else int(self.n_state)
            if n_state is not None and n_state > embed_dim:
                raise ValueError(
                    f"`n_state` must be <= the embedding dimension {embed_dim} "
                    f"({n_channels} channels x {self.n_history_} samples); received {n_state}"
                )
        chart = SVDChart(n_state, float(self.energy)).fit(snapshots, offset)
        self.basis_ = chart.basis_
        self.embedding_offset_ = offset
        self.singular_values_ = chart.singular_values_
        self.n_chart_ = chart.n_state_
        decay_x = [self._chart(e) for e in decay_emb]
        forced_x = [self._chart(e) for e in forced_emb]
        finite_x = np.vstack([x[np.all(np.isfinite(x), axis=1)] for x in decay_x])
        scale = np.max(np.abs(finite_x), axis=0)
        self.state_scale_ = np.where(scale > 0, scale, 1.0)
        # decoder (x -> y) and encoder v_z (y -> x), fitted on all data
        pairs_x, pairs_y = [], []
        for emb, x in zip(decay_emb + forced_emb, decay_x + forced_x, strict=True):
            keep = np.all(np.isfinite(emb), axis=1)
            pairs_x.append(x[keep] / self.state_scale_)
            pairs_y.append(emb[keep, -n_channels:] - self.equilibrium_)
        xs_all, y_all = np.vstack(pairs_x), np.vstack(pairs_y)
        meas_scale = np.max(np.abs(y_all), axis=0)
        self.measurement_scale_ = np.where(meas_scale > 0, meas_scale, 1.0)
        self._build_libraries()
        self.decoder_coefficients_ = ridge(
            self._decoder_lib.transform(xs_all), y_all, float(self.map_alpha)
        ).T
        self.encoder_coefficients_ = ridge(
            self._encoder_lib.transform(y_all / self.measurement_scale_), xs_all, float(self.map_alpha)
        ).T
        # 3. reduced dynamics
        blocks = [self._block(x) for x in decay_x]
        blocks = [b for b in blocks if b is not None]
        if not blocks:
            raise ValueError(
                "`decays` must hold a run of at least 5 complete embedded samples (to estimate derivatives); "
                "received none that long"
            )
        self.input_scale_ = self._input_scale(forced)
        forced_data = self._forced_data(forced, forced_x) if (forced and self.n_input_) else []
        self._fit_dynamics(blocks, forced_data)
        # 4. control: C_r refined on the simulation error, then the R1 refit
        if forced_data and self.control_fit == "simulation":
            self.control_coefficients_, _ = self._fit_control(
                self._dynamics_lib, self.dynamics_coefficients_, forced_data
            )
        if forced_data and self.linear_refit != "none":
            self._choose_linear_refit(forced_data)
        self.n_state_ = self.n_chart_
        self._build_libraries()
        return self

    def _fit_dynamics(self, blocks: list[TrajectoryBlock], forced_data: list[Any]) -> None:
        """Order, alpha, the reduced dynamics and a first C_r: per order its best alpha by LOTO CV
        over the decays, the forced runs' simulation error arbitrating between orders, the lowest
        order within 5 % of the best total."""
        candidates, decay_scores, record = order_alpha_candidates(
            blocks,
            self.n_chart_,
            self.order,
            self.alpha,
            self.order_grid,
            self.alpha_grid,
            float(self.min_damping),
            self.cv_metric,
        )
        self.cv_.update(record)
        fits, totals, forced_scores = [], [], []
        for (cand_order, cand_alpha), decay_score in zip(candidates, decay_scores, strict=True):
            library = PolynomialFeatures(self.n_chart_, cand_order)
            coefficients, info = fit_reduced_dynamics(blocks, library, cand_alpha, float(self.min_damping))
            control = self._fit_control(library, coefficients, forced_data, refine=False)
            forced_score = 0.0
            if len(candidates) > 1 and forced_data:
                forced_score = float(
                    np.mean(
                        [
                            simulation_error(coefficients, library, xs, self.dt_, control, us)
                            for xs, us, _, _, _ in forced_data
                        ]
                    )
                )
            forced_scores.append(forced_score)
            totals.append(decay_score + forced_score)
            fits.append((cand_order, cand_alpha, coefficients, info, control))
        chosen = parsimonious_choice(totals)
        if len(candidates) > 1 and forced_data:
            self.cv_["forced_scores"] = forced_scores
        order, alpha, self.dynamics_coefficients_, info, self.control_coefficients_ = fits[chosen]
        self.order_, self.alpha_ = int(order), float(alpha)
        self.fit_info_ = dict(info)
        self._build_libraries()

    def _embed(self, trajectory: Trajectory) -> np.ndarray:
        if trajectory.n_samples <= self.delays:
            raise ValueError(
                f"a trajectory needs more than `delays` = {self.delays} samples; received {trajectory!r}"
            )
        return delay_embed(trajectory.measurements, int(self.delays))

    def _chart(self, embedded: np.ndarray) -> np.ndarray:
        return (embedded - self.embedding_offset_) @ self.basis_

    def _block(self, x: np.ndarray, keep_index: bool = False) -> Any:
        """Scaled states and derivatives of one trajectory (edge samples and NaN rows dropped)."""
        if x.shape[0] < 5:
            return None
        xs = x / self.state_scale_
        dxs = time_derivative(xs, self.dt_, self.derivative)
        index = np.arange(1, x.shape[0] - 1)
        keep = np.all(np.isfinite(xs[index]), axis=1) & np.all(np.isfinite(dxs[index]), axis=1)
        index = index[keep]
        if index.size < 2:
            return None
        block = TrajectoryBlock(xs[index], dxs[index], self.dt_)
        return (block, index) if keep_index else block

    # ---------------------------------------------------------- encode/decode
    def fitted_config(self) -> dict[str, Any]:
        """The configuration with the cross-validated choices (n, order, alpha, whether R1 was
        refitted) fixed."""
        self._check_fitted()
        return self.get_config() | {
            "n_state": int(self.n_chart_),
            "order": int(self.order_),
            "alpha": float(self.alpha_),
            "linear_refit": (
                "forced" if self.fit_info_.get("linear_refit", {}).get("chosen", False) else "none"
            ),
        }

    def encode(self, window: np.ndarray, inputs: np.ndarray | None = None) -> np.ndarray:
        """State from the latest ``n_history_`` measurements (..., n_history_, channels), oldest first:
        the chart of the causal delay embedding (``inputs`` are not needed). A dropped frame (NaN
        row) in a window is replaced by the nearest complete row of that window.
        """
        self._check_fitted()
        w = np.asarray(window, dtype=float)
        if w.ndim >= 2 and w.shape[-2] > 1 and not np.all(np.isfinite(w)):
            w = fill_window(w)
        embedded = embed_window(w, self.n_history_, len(self.measurement_names_))
        return self._chart(embedded)

    def encode_measurement(self, z: np.ndarray) -> np.ndarray:
        """The paper's v_z: the state from the current measurement(s) alone (..., channels); sees no
        velocity."""
        self._check_fitted()
        z = np.asarray(z, dtype=float)
        if z.shape[-1:] != (len(self.measurement_names_),):
            raise ValueError(
                f"`z` must end with the {len(self.measurement_names_)} channels "
                f"{list(self.measurement_names_)}; "
                f"received shape {z.shape}"
            )
        zs = (z - self.equilibrium_) / self.measurement_scale_
        return (self._encoder_lib.transform(zs) @ self.encoder_coefficients_.T) * self.state_scale_

    def encode_sequence(self, measurements: np.ndarray) -> np.ndarray:
        """States of a measurement sequence (samples, channels): v_z or the delay embedding
        (``reference_encoder``); with the embedding, the first samples repeat the first measurement."""
        self._check_fitted()
        z = np.asarray(measurements, dtype=float)
        if self.reference_encoder == "vz":
            return self.encode_measurement(z)
        h = self.n_history_
        padded = np.vstack([np.repeat(z[:1], h - 1, axis=0), z]) if h > 1 else z
        return self._chart(delay_embed(padded, h - 1))

    def decode(self, x: np.ndarray) -> np.ndarray:
        """Current measurements (..., channels) from states (..., n_state_)."""
        self._check_fitted()
        xs = self._states(x)
        return self.equilibrium_ + self._decoder_lib.transform(xs) @ self.decoder_coefficients_.T
