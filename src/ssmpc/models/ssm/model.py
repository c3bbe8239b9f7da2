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
   simulated measurement error over ``control_horizon`` segments (multiple shooting), and an
   input lag (actuator dynamics, tracker latency) is chosen from ``input_lag_grid`` (0 = none):
   with a lag ``tau`` the state is ``[x, a]`` with ``a' = (u_s - a) / tau`` and
   ``x' = r(x) + C_r a`` (``u_s`` the scaled ``u - u_rest``). ``input_lag=0`` and
   ``control_fit="derivative"`` give exactly the paper's model.
   **Slow input states** ("creep": the silicone's and the cables' slow relaxation, hysteresis):
   with ``creep_time_constants`` ``(tau_1, ..., tau_k)`` the state also holds ``c_i`` with
   ``c_i' = (g(u_s) - c_i) / tau_i``, ``g`` the input features (``u_s`` or ``[u_s, |u_s|]``), and
   ``x' = r(x) + C_r g(a) + sum_i C_i c_i``; ``C_i`` is fitted with ``C_r`` (same ridge and refinement).
   ``"cv"`` picks the set from ``creep_grid`` by two-fold cross-validation over the forced runs
   (or, with a single run, by its own simulation cost, as the input lag) with a parsimony rule.
   The creep states are functions of the input history alone (:meth:`creep_states`).
   ``input_features="auto"`` uses ``[u_s, |u_s|]`` for signed inputs.
   The automatic choices (``"cv"`` creep, ``"auto"`` features) act with the simulation fit only, so
   ``input_lag=0`` and ``control_fit="derivative"`` still give the paper's model.
5. **Decoder** (parametrisation): polynomial ``x -> y`` (current measurement), fitted on all data.
6. **Encoder** ``v_z`` (the paper's Eq. 3): polynomial map from the current, non-delayed
   measurement to ``x``, fitted on all data.

Which encoder is used where: :meth:`encode` (the measured initial state of predictions and of the
MPC) uses the delay embedding, which sees the velocity through the delayed sample; the non-delayed
:meth:`encode_measurement` (``v_z``) cannot see velocities and is a static map, so it is used, as
in the paper, only for references (:meth:`encode_sequence` with ``reference_encoder="vz"``):
a reference is a path of positions, and ``v_z`` maps it to the state that rests on the manifold
at that position. ``reference_encoder="embedding"`` uses the delay embedding for references too.

Layout: the hyper-parameters' checks and ``get_config`` live in :mod:`.configuration`, the input
features and held filters in :mod:`.input_path`, the resampling and dropped-frame filling in
:mod:`.measurements`, the model-file round trip in :mod:`.files`. This module is still over 600
lines (about 1,170) because the fit's steps (chart and order/alpha selection, control fit, lag and
creep selection, the R1 refit) and the dynamics share one class's state; splitting them into their
own modules (chart, dynamics fit, selection by CV) is the open part of issue 16.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar, Literal

import numpy as np

from ssmpc.datasets.trajectory import Trajectory
from ssmpc.models.base import SurrogateModel
from ssmpc.models.discretization import discretize
from ssmpc.models.prediction import check_predictable
from ssmpc.models.ssm.chart import SVDChart
from ssmpc.models.ssm.configuration import (
    ABS_SMOOTHING,
    CREEP_HELDOUT_PARSIMONY,
    CREEP_PARSIMONY,
    LINEAR_REFIT_MARGIN,
    SIGNED_FRACTION,
    SSMConfiguration,
)
from ssmpc.models.ssm.embedding import delay_embed, embed_window, time_derivative
from ssmpc.models.ssm.features import PolynomialFeatures
from ssmpc.models.ssm.files import SSMFiles
from ssmpc.models.ssm.input_path import held_first_order, input_feature_jacobian, input_feature_values
from ssmpc.models.ssm.measurements import fill_window, on_rate
from ssmpc.models.ssm.regression import (
    TrajectoryBlock,
    fit_reduced_dynamics,
    loto_cross_validate,
    max_real_eigenvalue,
    refine_control_by_simulation,
    refine_linear_and_control_by_simulation,
    ridge,
    simulate_scaled,
    simulation_error,
    stabilize_linear_part,
)

__all__ = ["SSMModel"]

class SSMModel(SSMConfiguration, SSMFiles, SurrogateModel):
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
    input_lag : time constant (s) of a first-order lag between the input and its effect (actuator
        dynamics, tracker latency); 0 (the paper) applies ``u`` directly, ``"cv"`` picks it from
        ``input_lag_grid`` by the forced runs' prediction error. With a lag the state is
        ``[x, a]``: the chart coordinates and ``n_input_`` lagged scaled inputs
        ``a' = ((u - u_rest) / input_scale_ - a) / input_lag`` (see :meth:`lag_states`).
    decay_trim : seconds dropped at the start of every decay before fitting (a release transient,
        e.g. the cable tension still relaxing, is not on the SSM).
    input_features : ``"linear"`` (the paper: ``C_r u``) or ``"abs"``: ``C_r [v, |v|]`` with ``v`` the
        (lagged) scaled input and ``|v|`` smoothed (``sqrt(v^2 + 0.05^2) - 0.05``); for signed
        commands of antagonistic cable pairs, where pulling either way shortens the manipulator;
        ``"auto"``: ``"abs"`` when every input of the forced runs swings both ways about its rest
        value (each sign reaching 25 % of its largest deviation), else ``"linear"`` (one-sided
        tensions, where ``|v| = v`` would only duplicate the regressors); with
        ``control_fit="derivative"`` ``"auto"`` is ``"linear"`` (the paper). Fitted: ``input_features_``.
    creep_time_constants : time constants (s) of slow first-order filters of the input features whose
        outputs act on the dynamics like the input (creep / slow relaxation); ``()`` (the paper) for
        none, or ``"cv"``: from ``creep_grid``, by the simulation cost of held-out forced runs (two
        folds over the runs; the smallest set within 5 % of the best) or, with a single forced
        run, by its own cost (the smallest set within 60 % of the best). State layout
        ``[x, a, c_1, ..., c_k]``, each ``c_i`` with one entry per input feature (the lag states
        ``a`` only with an input lag). With ``control_fit="derivative"`` ``"cv"`` means none.
    creep_grid : candidate sets of time constants for ``creep_time_constants="cv"``. The default
        stops at 3 s: forced runs with zero-mean inputs (the real ones last 120 s) do not pin down
        the steady-state gain of slower filters, and with 20 and 100 s filters the fit on the real
        data predicted the held-out run better (0.80 against 1.04 mm) while a 300-unit step moved the
        tip by 800-2600 mm after 120 s, so an MPC on that model diverged (86 mm on its own plant).
    linear_refit : ``"none"`` (the paper: R1 from the decays alone), ``"forced"`` or ``"cv"``.
        ``"forced"``: after C_r, the input lag and the creep states are chosen, R1 and C_r are
        refitted together on the forced runs' simulation error (``control_horizon`` segments; the
        nonlinear terms stay from the decays) and R1 is stabilised again; kept if it lowers the
        forced cost. ``"cv"``: the same, only when it lowers the held-out forced cost (two folds
        over the forced runs) by more than 5 %; with one forced run, none. For a manipulator whose
        forced response the decay-learned R1 does not explain (e.g. damping that changes under
        cable tension, or an input path the lag does not capture: on the testbed it is the 30 ms
        lead-screw lag). Only with ``control_fit="simulation"``. Not the default: the refitted
        model predicts free decays worse, and it is no longer the decays' SSM. On the testbed
        (diamond_70A, seed 0, 12 decays and 4 forced runs, no dead-time search) ``"forced"`` cut
        the held-out whole-run forced error from 1.46 to 0.94 mm while the held-out decays' NMTE
        rose from 1.4 % to 11 %; without the lead-screw lag it gains nothing.
        ``fit_info_["linear_refit"]`` records the choice and the costs.
    reference_encoder : ``"vz"`` or ``"embedding"``; what :meth:`encode_sequence` uses.
    cv_metric : ``"prediction"`` (held-out open-loop simulation) or ``"derivative"``.
    energy : fraction of squared singular values for ``n_state="svd"``.
    equilibrium : ``"decay_ends"`` (the mean of the last ``equilibrium_samples`` samples of the
        decays; the decays must come to rest) or ``"zero"`` (the data are already relative to it).
    equilibrium_samples : last samples of each decay averaged to estimate the equilibrium.

    Fitted attributes (besides the base class's): ``n_chart_`` (chart dimension), ``input_lag_``
    (s, 0 = none; then ``n_state_ = n_chart_``, else ``n_chart_ + n_input_``; plus ``n_creep_``),
    ``creep_time_constants_`` (s, empty = none), ``n_creep_`` (creep states), ``order_``,
    ``alpha_``, ``equilibrium_``, ``input_offset_``, ``basis_``, ``singular_values_``,
    ``state_scale_``, ``input_scale_``, ``linear_part_`` (R1), ``control_matrix_`` (C_r),
    ``fit_info_`` (unconstrained and final largest real part of R1's eigenvalues, whether it was
    stabilised), ``cv_`` (cross-validation scores).
    """

    kind: ClassVar[str] = "ssm"
    time_domain: ClassVar[Literal["continuous", "discrete"]] = "continuous"
    #: an input lag can imitate a dead time: chosen again for every dead time compared
    #: (:func:`ssmpc.models.delay.select_input_delay`)
    delay_coupled_parameters: ClassVar[tuple[str, ...]] = ("input_lag",)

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
        input_lag: float | str = "cv",
        input_lag_grid: Sequence[float] = (0.0, 0.025, 0.05, 0.1, 0.15),
        decay_trim: float = 0.0,
        input_features: str = "auto",
        creep_time_constants: Sequence[float] | str = "cv",
        creep_grid: Sequence[Sequence[float]] = ((), (0.5, 3.0)),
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
        self.input_lag = input_lag
        self.input_lag_grid = input_lag_grid
        self.decay_trim = decay_trim
        self.input_features = input_features
        self.creep_time_constants = creep_time_constants
        self.creep_grid = creep_grid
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
        for name, group in (("decays", decays), ("forced", forced)):
            if isinstance(group, Trajectory | str) or not isinstance(group, Sequence):
                raise TypeError(f"`{name}` must be a sequence of Trajectory; received {type(group).__name__}")
        decays, forced = list(decays), list(forced)
        self._validate_data(decays, forced)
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
        for name in ("order_", "alpha_", "n_state_", "n_chart_", "input_lag_", "input_features_"):
            if hasattr(self, name):
                delattr(self, name)
        if self.n_state == "cv":
            n_state = self._choose_n_state(decay_emb, snapshots, offset, embed_dim)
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
        self.input_lag_ = 0.0
        self.creep_time_constants_ = np.zeros(0)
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
        self.input_features_ = self._choose_input_features(forced)
        forced_data = self._forced_data(forced, forced_x) if (forced and self.n_input_) else []
        order, alpha = self.order, self.alpha
        candidates = [(int(order) if order != "cv" else None, float(alpha) if alpha != "cv" else None)]
        if order == "cv" or alpha == "cv":
            orders = list(self.order_grid) if order == "cv" else [int(order)]
            alphas = list(self.alpha_grid) if alpha == "cv" else [float(alpha)]
            if len(blocks) >= 2:
                result = loto_cross_validate(
                    blocks, self.n_chart_, orders, alphas, float(self.min_damping), self.cv_metric
                )
                scores = result["scores"]
                self.cv_.update(
                    {"orders": result["orders"], "alphas": result["alphas"], "scores": scores.tolist()}
                )
                # per order its best alpha; the forced runs then arbitrate between orders
                candidates = [(o, alphas[int(np.argmin(scores[i]))]) for i, o in enumerate(orders)]
                decay_scores = [float(np.min(scores[i])) for i in range(len(orders))]
            else:
                candidates = [(orders[0], alphas[0])]
                decay_scores = [0.0]
        else:
            decay_scores = [0.0]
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
                            simulation_error(coefficients, library, xs, self.dt_, control, self._features(us))
                            for xs, us, _, _, _ in forced_data
                        ]
                    )
                )
            forced_scores.append(forced_score)
            totals.append(decay_score + forced_score)
            fits.append((cand_order, cand_alpha, coefficients, info, control))
        # parsimony: the lowest order within 5 % of the best score (higher orders extrapolate badly)
        best_total = min(totals)
        chosen = next(i for i, total in enumerate(totals) if total <= 1.05 * best_total + 1e-12)
        best = (totals[chosen], *fits[chosen])
        if len(candidates) > 1 and forced_data:
            self.cv_["forced_scores"] = forced_scores
        _, self.order_, self.alpha_, self.dynamics_coefficients_, info, self.control_coefficients_ = best
        self.order_, self.alpha_ = int(self.order_), float(self.alpha_)
        self.fit_info_ = dict(info)
        self._build_libraries()
        creep_wanted = self._creep_wanted()
        if forced_data and (self.control_fit == "simulation" or self.input_lag != 0 or creep_wanted):
            lags = (
                [float(v) for v in self.input_lag_grid] if self.input_lag == "cv" else [float(self.input_lag)]
            )
            results = [
                self._fit_control(self._dynamics_lib, self.dynamics_coefficients_, forced_data, lag=lag)
                for lag in lags
            ]
            costs = [cost for _, cost in results]
            best_lag = int(np.nanargmin(costs)) if np.any(np.isfinite(costs)) else 0
            self.control_coefficients_, self.input_lag_ = results[best_lag][0], lags[best_lag]
            if len(lags) > 1:
                self.cv_.update({"input_lags": lags, "input_lag_costs": costs})
            if creep_wanted:
                self._choose_creep(forced_data, costs[best_lag])
        if forced_data and self.linear_refit != "none":
            self._choose_linear_refit(forced_data)
        self.n_state_ = self.n_chart_ + self._n_lag + self._n_creep
        self._build_libraries()
        return self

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

    def _stages(self, us: np.ndarray, lag: float, creep: Sequence[float]) -> np.ndarray:
        """(T, 3, features): the input features (lagged) and creep states of scaled inputs ``us``."""
        taus = np.asarray(creep, dtype=float)
        stage = self._features(self._lagged(us, lag))
        if taus.size:
            stage = np.concatenate([stage, self._creep_stages(us, taus)], axis=-1)
        return stage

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
            held = {"none": [], "forced": []}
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

    def _control_cost(
        self,
        control: np.ndarray,
        forced_data: list[Any],
        lag: float,
        creep: Sequence[float],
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

    def _validate_data(self, decays: list[Trajectory], forced: list[Trajectory]) -> None:
        if not decays:
            raise ValueError("`decays` must hold at least one trajectory; received none")
        for group, trajectories in (("decays", decays), ("forced", forced)):
            for i, t in enumerate(trajectories):
                if not isinstance(t, Trajectory):
                    raise TypeError(f"`{group}[{i}]` must be a Trajectory; received {type(t).__name__}")
                if t.measurement_names != decays[0].measurement_names:
                    raise ValueError(
                        f"`{group}[{i}]` channels must be {list(decays[0].measurement_names)}; "
                        f"received {list(t.measurement_names)}"
                    )
                if t.n_samples < 3 or not t.is_uniform():
                    raise ValueError(
                        f"`{group}[{i}]` must be uniformly sampled with at least 3 samples "
                        f"(resample it first); received {t!r}"
                    )
                if group == "forced" and t.inputs is None:
                    raise ValueError(f"`forced[{i}]` must have inputs; received a trajectory without inputs")
        magnitude = max(float(np.nanmax(np.abs(t.measurements), initial=0.0)) for t in decays + forced)
        if magnitude > 1e12:
            raise ValueError(
                f"`measurements` must be below 1e12 in magnitude (mm); received {magnitude:.3g} "
                "(check the units)"
            )
        periods = np.array([t.sample_period for t in decays + forced])
        reference = float(np.median(periods))
        if np.any(np.abs(periods - reference) > 0.1 * reference):
            raise ValueError(
                "the trajectories' `sample_period` must agree within 10 % (resample them first); received "
                f"periods from {periods.min():.6g} s to {periods.max():.6g} s"
            )
        counts = {t.n_inputs for t in decays + forced if t.inputs is not None}
        if len(counts) > 1:
            raise ValueError(
                "every trajectory's `inputs` must have the same number of columns; received "
                f"{sorted(counts)}"
            )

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
            us = (t.inputs[self.delays :] - self.input_rest_) / self.input_scale_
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
        creep: Sequence[float] = (),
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

    def _choose_n_state(
        self, decay_emb: list[np.ndarray], snapshots: np.ndarray, offset: np.ndarray, embed_dim: int
    ) -> int:
        """n with the smallest LOTO decay prediction error in measurement space."""
        candidates = [int(n) for n in self.n_state_grid if int(n) <= embed_dim]
        if not candidates:
            raise ValueError(f"`n_state_grid` must hold a value <= the embedding dimension {embed_dim}")
        errors = []
        order = int(self.order) if self.order != "cv" else max(int(o) for o in self.order_grid)
        alpha = float(self.alpha) if self.alpha != "cv" else float(np.median(self.alpha_grid))
        for n in candidates:
            chart = SVDChart(n).fit(snapshots, offset)
            xs_list = [(e - offset) @ chart.basis_ for e in decay_emb]
            scale = np.max(np.abs(np.vstack([x[np.all(np.isfinite(x), axis=1)] for x in xs_list])), axis=0)
            scale = np.where(scale > 0, scale, 1.0)
            blocks, targets = [], []
            for x, e in zip(xs_list, decay_emb, strict=True):
                if x.shape[0] < 5 or not np.all(np.isfinite(e)):
                    continue
                xs = x / scale
                blocks.append(
                    TrajectoryBlock(xs[1:-1], time_derivative(xs, self.dt_, self.derivative)[1:-1], self.dt_)
                )
                targets.append(e[1:-1])
            library = PolynomialFeatures(n, order)
            fold = []
            for k, held in enumerate(blocks):
                train = [b for m, b in enumerate(blocks) if m != k]
                if not train:
                    continue
                coefficients, _ = fit_reduced_dynamics(train, library, alpha, float(self.min_damping))
                sim = simulate_scaled(coefficients, library, held.states[0], held.states.shape[0], self.dt_)
                recon = (sim * scale) @ chart.basis_.T + offset
                y, yhat = (
                    targets[k][:, -snapshots.shape[1] // self.n_history_ :],
                    recon[:, -snapshots.shape[1] // self.n_history_ :],
                )
                amplitude = np.max(np.linalg.norm(y - self.equilibrium_, axis=1)) or 1.0
                err = float(np.mean(np.linalg.norm(y - yhat, axis=1)) / amplitude)
                fold.append(err if np.isfinite(err) else np.inf)
            errors.append(float(np.mean(fold)) if fold else np.inf)
        self.cv_["n_state_grid"] = candidates
        self.cv_["n_state_scores"] = errors
        return candidates[int(np.argmin(errors))]

    def _decode_scaled(self, xs: np.ndarray) -> np.ndarray:
        """Decoder on scaled states, relative to the equilibrium."""
        return self._decoder_lib.transform(xs) @ self.decoder_coefficients_.T

    def _build_libraries(self) -> None:
        if hasattr(self, "order_"):
            self._dynamics_lib = PolynomialFeatures(self.n_chart_, self.order_)
        self._decoder_lib = PolynomialFeatures(self.n_chart_, int(self.decoder_order))
        self._encoder_lib = PolynomialFeatures(len(self.measurement_names_), int(self.encoder_order))
        if hasattr(self, "control_coefficients_") and self.control_coefficients_.size:
            # quasi-static input states: the a that holds x at rest, G a = -A phi(x), least squares,
            # with G the static gain of the linear input terms (creep states at rest equal them)
            m, F = self.n_input_, self._n_features
            gain = self.control_coefficients_[:, :m].copy()
            for i in range(self._n_creep // max(F, 1)):
                gain += self.control_coefficients_[:, F + i * F : F + i * F + m]
            self._control_pinv = np.linalg.pinv(gain, rcond=1e-6)

    @property
    def _n_features(self) -> int:
        return self.n_input_ * (2 if self._feature_kind == "abs" else 1)

    @property
    def _feature_kind(self) -> str:
        return getattr(self, "input_features_", self.input_features)

    def _features(self, v: np.ndarray) -> np.ndarray:
        return input_feature_values(v, self._feature_kind)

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

    @property
    def input_offset_(self) -> np.ndarray:
        """The rest input under its former name (kept for model files and older callers)."""
        return self.input_rest_

    @input_offset_.setter
    def input_offset_(self, value: np.ndarray) -> None:
        self.input_rest_ = value

    @property
    def _creep_rates(self) -> np.ndarray:
        """(n_creep,) 1 / tau of every creep state."""
        return np.repeat(1.0 / np.asarray(self.creep_time_constants_, dtype=float), self._n_features)

    # ---------------------------------------------------------------- dynamics
    @property
    def linear_part_(self) -> np.ndarray:
        """R1 in physical chart coordinates (n_chart_, n_chart_)."""
        self._check_fitted()
        s = self.state_scale_
        return s[:, None] * self.dynamics_coefficients_[:, : self.n_chart_] / s[None, :]

    @property
    def control_matrix_(self) -> np.ndarray:
        """C_r (n_chart_, n_input): dx/dt per unit of (u - input_offset_) (of the lagged input with a
        lag); with ``input_features="abs"`` the columns of the linear terms only."""
        self._check_fitted()
        linear = self.control_coefficients_[:, : self.n_input_]
        return self.state_scale_[:, None] * linear / self.input_scale_[None, :]

    @property
    def creep_matrices_(self) -> np.ndarray:
        """C_i (k, n_chart_, features): dx/dt per unit of each creep state (scaled input features:
        ``(u - input_offset_) / input_scale_``, and their smoothed magnitudes with ``"abs"``)."""
        self._check_fitted()
        F = self._n_features
        k = self._n_creep // max(F, 1)
        blocks = self.control_coefficients_[:, F:].reshape(self.n_chart_, k, F)
        return self.state_scale_[None, :, None] * np.transpose(blocks, (1, 0, 2))

    def linear_eigenvalues(self) -> np.ndarray:
        """Eigenvalues of R1 (1/s), sorted by imaginary part magnitude then real part."""
        values = np.linalg.eigvals(self.linear_part_)
        return values[np.lexsort((values.real, np.abs(values.imag)))]

    def _inputs(self, u: np.ndarray) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        if u.shape[-1:] != (self.n_input_,):
            raise ValueError(
                f"`u` must end with {self.n_input_} inputs {list(self.input_names_)}; "
                f"received shape {u.shape}"
            )
        return (u - self.input_rest_) / self.input_scale_

    def _states(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(scaled chart coordinates, lag states, creep states) of full states (..., n_state_)."""
        x = np.asarray(x, dtype=float)
        if x.shape[-1:] != (self.n_state_,):
            raise ValueError(f"`x` must end with the {self.n_state_} model states; received shape {x.shape}")
        nc, nl = self.n_chart_, self._n_lag
        return x[..., :nc] / self.state_scale_, x[..., nc : nc + nl], x[..., nc + nl :]

    def _rhs_parts(
        self, x: np.ndarray, u: np.ndarray, jacobians: bool
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """rhs and, with ``jacobians``, (d rhs/dx, d rhs/du); batched over leading axes."""
        self._check_fitted()
        xs, a, c = self._states(x)
        us = self._inputs(u)
        s = self.state_scale_
        nc, nl, ncr, n, m = self.n_chart_, self._n_lag, self._n_creep, self.n_state_, self.n_input_
        batch = np.broadcast_shapes(xs.shape[:-1], us.shape[:-1])
        if jacobians:
            phi, dphi = self._dynamics_lib.transform_and_jacobian(xs)
        else:
            phi, dphi = self._dynamics_lib.transform(xs), None
        dxs = phi @ self.dynamics_coefficients_.T
        F = self._n_features
        drive = a if nl else us
        if m:
            dxs = dxs + self._features(drive) @ self.control_coefficients_[:, :F].T
        if ncr:
            dxs = dxs + c @ self.control_coefficients_[:, F:].T
        parts = [np.broadcast_to(dxs * s, batch + (nc,))]
        if nl:
            parts.append(np.broadcast_to((us - a) / self.input_lag_, batch + (nl,)))
        rates = self._creep_rates if ncr else None
        if ncr:
            g = np.tile(self._features(us), len(self.creep_time_constants_))
            parts.append(np.broadcast_to((g - c) * rates, batch + (ncr,)))
        dx = np.concatenate(parts, axis=-1) if len(parts) > 1 else parts[0]
        if not jacobians:
            return dx, None, None
        A = np.zeros(batch + (n, n))
        B = np.zeros(batch + (n, m))
        A[..., :nc, :nc] = (s[:, None] / s[None, :]) * (self.dynamics_coefficients_ @ dphi)
        if m:
            d_drive = s[:, None] * (
                self.control_coefficients_[:, :F] @ input_feature_jacobian(drive, self._feature_kind)
            )
            if nl:
                A[..., :nc, nc : nc + nl] = d_drive
                A[..., nc : nc + nl, nc : nc + nl] = -np.eye(m) / self.input_lag_
                B[..., nc : nc + nl, :] = np.diag(1.0 / (self.input_lag_ * self.input_scale_))
            else:
                B[..., :nc, :] = d_drive / self.input_scale_
        if ncr:
            A[..., :nc, nc + nl :] = s[:, None] * self.control_coefficients_[:, F:]
            A[..., nc + nl :, nc + nl :] = -np.diag(rates)
            dg = input_feature_jacobian(us, self._feature_kind) / self.input_scale_  # (..., F, m)
            dg = np.concatenate([dg] * len(self.creep_time_constants_), axis=-2)
            B[..., nc + nl :, :] = rates[:, None] * dg
        return dx, A, B

    def rhs(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return self._rhs_parts(x, u, jacobians=False)[0]

    def rhs_jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        _, A, B = self._rhs_parts(x, u, jacobians=True)
        return A, B

    def rhs_and_jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rhs, d rhs/dx, d rhs/du) in one pass: the MPC's lineariser calls this on the hot path."""
        return self._rhs_parts(x, u, jacobians=True)

    def rhs_symbolic(self, x: Any, u: Any) -> Any:
        """:meth:`rhs` on CasADi column vectors (n_state_ x 1, n_input_ x 1)."""
        self._check_fitted()
        import casadi

        nc, nl, ncr, m = self.n_chart_, self._n_lag, self._n_creep, self.n_input_
        F = self._n_features
        xs = casadi.vertcat(*[x[i] / float(self.state_scale_[i]) for i in range(nc)])
        phi = casadi.vertcat(*self._dynamics_lib.symbolic(xs))
        dxs = casadi.mtimes(casadi.DM(self.dynamics_coefficients_), phi)

        def features(v: Any) -> Any:
            if self._feature_kind == "abs":
                d = ABS_SMOOTHING
                return casadi.vertcat(v, *[casadi.sqrt(v[j] ** 2 + d**2) - d for j in range(m)])
            return v

        us = None
        if m:
            us = casadi.vertcat(
                *[(u[j] - float(self.input_rest_[j])) / float(self.input_scale_[j]) for j in range(m)]
            )
            drive = casadi.vertcat(*[x[nc + j] for j in range(m)]) if nl else us
            dxs = dxs + casadi.mtimes(casadi.DM(self.control_coefficients_[:, :F]), features(drive))
        if ncr:
            c = casadi.vertcat(*[x[nc + nl + j] for j in range(ncr)])
            dxs = dxs + casadi.mtimes(casadi.DM(self.control_coefficients_[:, F:]), c)
        out = [dxs[i] * float(self.state_scale_[i]) for i in range(nc)]
        if nl:
            out += [(us[j] - x[nc + j]) / float(self.input_lag_) for j in range(m)]
        if ncr:
            g = features(us)
            rates = self._creep_rates
            out += [(g[j % F] - x[nc + nl + j]) * float(rates[j]) for j in range(ncr)]
        return casadi.vertcat(*out)

    # ---------------------------------------------------------- encode/decode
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

    def fitted_config(self) -> dict[str, Any]:
        """The configuration with the cross-validated choices (n, order, alpha, lag, creep, whether R1
        was refitted) fixed."""
        self._check_fitted()
        return self.get_config() | {
            "n_state": int(self.n_chart_),
            "order": int(self.order_),
            "alpha": float(self.alpha_),
            "input_lag": float(self.input_lag_),
            "creep_time_constants": [float(v) for v in self.creep_time_constants_],
            "input_features": self._feature_kind,
            "linear_refit": (
                "forced" if self.fit_info_.get("linear_refit", {}).get("chosen", False) else "none"
            ),
        }

    def tracking_mask(self) -> np.ndarray:
        """The chart coordinates; the input-lag and creep states (if any) are not part of the pose."""
        self._check_fitted()
        mask = np.zeros(self.n_state_)
        mask[: self.n_chart_] = 1.0
        return mask

    def encode(
        self, window: np.ndarray, inputs: np.ndarray | None = None, creep: np.ndarray | None = None
    ) -> np.ndarray:
        """State from the latest ``n_history_`` measurements (..., n_history_, channels), oldest first.

        The chart coordinates come from the causal delay embedding. The input-driven states (the
        lag states and the creep states, if any) come from ``inputs`` (the inputs applied up to the
        latest sample, oldest first, see :meth:`lag_states` and :meth:`creep_states`) when given, else
        from the quasi-static estimate (the lagged inputs that would hold the chart state at rest).
        ``creep`` (``n_creep_``,) gives the creep states directly (a controller that carries them
        forward; a short input history cannot hold the slow ones). A dropped frame (NaN row) in a
        window is replaced by the nearest complete row of that window.
        """
        self._check_fitted()
        w = np.asarray(window, dtype=float)
        if w.ndim >= 2 and w.shape[-2] > 1 and not np.all(np.isfinite(w)):
            w = fill_window(w)
        embedded = embed_window(w, self.n_history_, len(self.measurement_names_))
        chart = self._chart(embedded)
        nl, ncr = self._n_lag, self._n_creep
        if not (nl or ncr):
            return chart
        if inputs is None:
            state = self._with_lag_states(chart)
        else:
            parts = [chart]
            if nl:
                parts.append(np.broadcast_to(self.lag_states(inputs), chart.shape[:-1] + (nl,)))
            if ncr:
                parts.append(np.broadcast_to(self.creep_states(inputs), chart.shape[:-1] + (ncr,)))
            state = np.concatenate(parts, axis=-1)
        if creep is not None and ncr:
            creep = np.asarray(creep, dtype=float)
            if creep.shape[-1:] != (ncr,):
                raise ValueError(
                    f"`creep` must end with the {ncr} creep states; received shape {creep.shape}"
                )
            state = np.array(state)
            state[..., self.n_chart_ + nl :] = creep
        return state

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
        driven = []  # input-driven states at the start of each step: (T, n_lag + n_creep)
        if self._n_lag:
            driven.append(self._lagged(us, self.input_lag_ * dt / self.dt_)[:, 0])
        if self._n_creep:
            driven.append(self._creep_stages(us, self.creep_time_constants_ * self.dt_ / dt)[:, 0])
        driven = np.concatenate(driven, axis=-1)
        restart = trajectory.n_samples if horizon is None else max(1, int(round(horizon / dt)))
        predicted = np.array(z, dtype=float)
        x = None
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

    def encode_measurement(self, z: np.ndarray) -> np.ndarray:
        """The paper's v_z: the state from the current measurement(s) alone (..., channels); sees no
        velocity (with an input lag, the lag states are the quasi-static ones)."""
        self._check_fitted()
        z = np.asarray(z, dtype=float)
        if z.shape[-1:] != (len(self.measurement_names_),):
            raise ValueError(
                f"`z` must end with the {len(self.measurement_names_)} channels "
                f"{list(self.measurement_names_)}; "
                f"received shape {z.shape}"
            )
        zs = (z - self.equilibrium_) / self.measurement_scale_
        chart = (self._encoder_lib.transform(zs) @ self.encoder_coefficients_.T) * self.state_scale_
        return self._with_lag_states(chart)

    def encode_sequence(self, measurements: np.ndarray) -> np.ndarray:
        """States of a measurement sequence (samples, channels): v_z or the delay embedding
        (``reference_encoder``); with the embedding, the first samples repeat the first measurement."""
        self._check_fitted()
        z = np.asarray(measurements, dtype=float)
        if self.reference_encoder == "vz":
            return self.encode_measurement(z)
        h = self.n_history_
        padded = np.vstack([np.repeat(z[:1], h - 1, axis=0), z]) if h > 1 else z
        return self._with_lag_states(self._chart(delay_embed(padded, h - 1)))

    def decode(self, x: np.ndarray) -> np.ndarray:
        """Current measurements (..., channels) from states (..., n_state_)."""
        self._check_fitted()
        xs = self._states(x)[0]
        return self.equilibrium_ + self._decoder_lib.transform(xs) @ self.decoder_coefficients_.T

