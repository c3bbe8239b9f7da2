"""``cost="spot"``: the MPC weighs the distance from the predicted laser spot to the tumour point.

The objective is ``sum_i ||uv(x_i, tissue_i) - uv_T||^2 / var`` over the horizon plus the usual input
terms, with ``uv`` the spot of :mod:`ssmpc.spot.geometry` (from the model's decoded tip points) and
``uv_T`` the tumour point on the tissue face. It enters the tailored SQP's Gauss-Newton
linearisation like the decoder does for ``cost="tip"``: the state weight is ``Q = J' J / var``
(``J = d uv / dx`` at the mean reference state and the tissue at rest, ``var`` the spread of the tip
reference as for ``cost="tip"``), and at every step the spot residual is linearised about the
previous plan shifted by one stage, ``xbar_i``, which turns it into the state targets::

    x_target_i = xbar_i - J^+ (uv(xbar_i, tissue_i) - uv_T)

so that ``||J (x_i - x_target_i)||^2`` is the linearised spot error. The spot itself is evaluated
exactly at every stage (the tissue pose of that stage from the tumour source), so the fixed point
of the iteration puts the predicted spot on the tumour whatever ``J``'s approximation. Nothing here
depends on the kind of surrogate.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ssmpc.spot.geometry import TissueSurface, spot_jacobian_state, spot_uv_batch

__all__ = ["SpotCost", "SpotController"]


class SpotCost:
    """Spot residuals, state weights and linearised targets of one model, surface and tumour point."""

    def __init__(
        self,
        model: Any,
        surface: TissueSurface,
        tumour_point_tissue_mm: Any,
        x_nominal: np.ndarray,
        tissue_position_mm: np.ndarray,
        tissue_rotation: np.ndarray,
    ) -> None:
        from ssmpc.datasets.trajectory import TIP2_CHANNELS, TIP_CHANNELS

        self.model = model
        self.surface = surface
        self.target_uv = surface.uv(tumour_point_tissue_mm)
        names = list(model.measurement_names_)
        self._tip = [names.index(c) for c in TIP_CHANNELS]
        self._tip2 = [names.index(c) for c in TIP2_CHANNELS]
        _, J = spot_jacobian_state(model, x_nominal, tissue_position_mm, tissue_rotation, surface)
        if np.linalg.matrix_rank(J) < 2:
            raise ValueError(
                f"the {model.kind} model cannot move the spot in two directions at its nominal state "
                "(d spot / d state has rank < 2); cost='spot' needs a model that decodes both tip points"
            )
        self.jacobian = J
        self._pinv = np.linalg.pinv(J)

    def weights(self, variance: float) -> np.ndarray:
        """State weight ``J' J / variance`` (n_state, n_state)."""
        W = self.jacobian.T @ self.jacobian / max(float(variance), 1e-12)
        return 0.5 * (W + W.T)

    def residuals(
        self,
        x: np.ndarray,
        positions: np.ndarray,
        rotations: np.ndarray,
        disturbance: np.ndarray | None = None,
    ) -> np.ndarray:
        """Spot minus tumour ``uv`` (stages, 2) of states (stages, n) for tissue poses per stage.

        ``disturbance`` (channels,) is added to the decoded measurements (an output disturbance
        estimate: the measured tip points are ``decode(x) + d``). Non-finite where the ray misses
        the face at a stage (grazing or behind the tip).
        """
        z = np.asarray(self.model.decode(np.asarray(x, float)), float)
        if disturbance is not None:
            z = z + np.asarray(disturbance, float)
        with np.errstate(all="ignore"):
            uv = spot_uv_batch(z[:, self._tip], z[:, self._tip2], positions, rotations, self.surface)
        return uv - self.target_uv

    def targets(
        self,
        x_lin: np.ndarray,
        positions: np.ndarray,
        rotations: np.ndarray,
        disturbance: np.ndarray | None = None,
    ) -> np.ndarray:
        """State targets (stages, n) linearising the spot error about ``x_lin`` (see the module notes).

        A stage whose spot cannot be evaluated keeps its linearisation point as target (no pull).
        """
        r = self.residuals(x_lin, positions, rotations, disturbance)
        r = np.where(np.isfinite(r) & (np.abs(r) < 1e3), r, 0.0)
        return np.asarray(x_lin, float) - r @ self._pinv.T


class SpotController:
    """An :class:`~ssmpc.control.MPCController` whose state targets come from the spot cost.

    The closed loop calls ``step(x0, x_ref_horizon)`` as for any controller; ``x_ref_horizon`` is
    the tip reference's horizon (``base_reference[index]``, possibly shifted by an offset-free
    disturbance estimate) and only serves the first linearisation. With an estimator attached
    (:meth:`attach_estimator`, done by :func:`ssmpc.closed_loop.track`) that estimates an output
    disturbance ``d``, the spot is evaluated at ``decode(x) + d``, the measured tip points, exactly
    (the state shift ``-E d`` of the tip reference cannot represent a direction offset a model
    with few states gets wrong). The tissue poses over the horizon come from
    ``tumour.horizon(step)`` (known or predicted, :mod:`ssmpc.spot.tumour`).
    """

    def __init__(
        self,
        controller: Any,
        cost: SpotCost,
        tumour: Any,
        base_reference: np.ndarray,
        delay_steps: int,
    ) -> None:
        self.controller = controller
        self.cost = cost
        self.tumour = tumour
        self.base_reference = np.asarray(base_reference, float)
        self.delay_steps = int(delay_steps)
        self._estimator: Any = None
        self.reset()

    def attach_estimator(self, estimator: Any) -> None:
        """Read the output disturbance estimate (``estimator.disturbance_``) at every step."""
        self._estimator = estimator

    @property
    def problem(self) -> Any:
        return self.controller.problem

    def reset(self) -> None:
        """A new run: the controller, the tumour source and the step clock start again."""
        self.controller.reset()
        self.tumour.reset()
        self.steps_ = 0
        self._x_lin: np.ndarray | None = None

    def reset_warm_start(self) -> None:
        """After a failed solve: forget the plan only; the run's clock and the tumour history stay."""
        self.controller.reset()
        self._x_lin = None

    def prepare(self) -> bool:
        """The wrapped controller's RTI preparation (the spot targets enter at the feedback)."""
        return bool(self.controller.prepare())

    def step(self, x0: np.ndarray, x_ref_horizon: np.ndarray) -> Any:
        horizon = self.problem.horizon
        k = self.steps_
        self.steps_ += 1
        index = (k + self.delay_steps + np.arange(horizon + 1)) % self.base_reference.shape[0]
        x_ref_horizon = np.asarray(x_ref_horizon, float)
        disturbance = getattr(self._estimator, "disturbance_", None)
        shift = x_ref_horizon - self.base_reference[index] if disturbance is None else 0.0
        positions, rotations = self.tumour.horizon(k)
        x_lin = x_ref_horizon if self._x_lin is None else self._x_lin
        x_lin = np.array(x_lin, dtype=float)
        x_lin[0] = x0
        targets = self.cost.targets(x_lin, positions, rotations, disturbance) + shift
        result = self.controller.step(x0, targets)
        plan = np.asarray(result.x_plan, float)
        if np.all(np.isfinite(plan)):
            self._x_lin = np.vstack([plan[1:], plan[-1:]])
        return result
