"""The MPC controller: one :meth:`MPCController.step` per sampling instant, warm-started.

Between calls the controller keeps the previous plan and shifts it by one stage (the last
stage repeated) as the next linearisation point, together with the QP's active set, and
remembers the input it returned (``u_prev`` for the input-rate weight and the rate limit).

In RTI mode the step splits in two (:mod:`ssmpc.control.rti_split`): :meth:`MPCController.prepare`
(call it after the command is sent, while waiting for the next measurement) shifts the plan and
linearises and condenses there; :meth:`MPCController.feedback` (when the measurement arrives)
only solves the QP for the new state. ``step`` is ``prepare`` (unless already done) + ``feedback``
and gives the same iterates as the joint step (``split=False``).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Literal

import numpy as np

from ssmpc.control.problem import MPCProblem
from ssmpc.control.rti_split import SplitRTI
from ssmpc.control.sqp import SolveStatus, SQPResult, SQPSolver

__all__ = ["MPCController", "ControlStep"]


@dataclasses.dataclass
class ControlStep:
    """What one controller step returns: the input to apply now and the plan behind it."""

    u: np.ndarray
    status: SolveStatus
    result: SQPResult

    @property
    def solve_time_s(self) -> float:
        return self.result.solve_time_s

    @property
    def iterations(self) -> int:
        return self.result.iterations

    @property
    def clipped(self) -> bool:
        return self.result.clipped

    @property
    def u_plan(self) -> np.ndarray:
        return self.result.u

    @property
    def x_plan(self) -> np.ndarray:
        return self.result.x

    @property
    def cost(self) -> float:
        return self.result.cost

    def to_dict(self) -> dict[str, Any]:
        return {"u": self.u.tolist(), **self.result.to_dict()}


class MPCController:
    """Receding-horizon controller on an :class:`MPCProblem` solved by :class:`SQPSolver`.

    Parameters
    ----------
    problem : the MPC problem.
    mode : ``"rti"`` (one SQP iteration per step; the default) or ``"converged"``.
    cold_start : ``"converged"`` (default) iterates the first step after a reset to convergence,
        so that RTI starts from an optimal plan; ``"rti"`` does a single iteration from rest.
    split : in RTI mode (one iteration), solve in a preparation and a feedback phase (default
        True; ``False`` linearises after the measurement, the same iterates up to round-off).
    solver_options : further keyword arguments of :class:`SQPSolver` (``tol``, ...).
    """

    def __init__(
        self,
        problem: MPCProblem,
        mode: Literal["rti", "converged"] = "rti",
        cold_start: Literal["converged", "rti"] = "converged",
        split: bool = True,
        **solver_options: Any,
    ) -> None:
        if cold_start not in ("converged", "rti"):
            raise ValueError(f"`cold_start` must be 'converged' or 'rti'; received {cold_start!r}")
        if not isinstance(split, bool):
            raise ValueError(f"`split` must be True or False; received {split!r}")
        self.problem = problem
        self.mode = mode
        self.cold_start = cold_start
        self.solver_options = dict(solver_options)
        self.solver = SQPSolver(problem, mode=mode, **solver_options)
        cold_options = {k: v for k, v in solver_options.items() if k != "rti_iterations"}
        self._cold_solver = (
            SQPSolver(problem, mode="converged", **cold_options)
            if mode == "rti" and cold_start == "converged"
            else self.solver
        )
        one_iteration = mode == "rti" and self.solver.rti_iterations == 1
        #: the two-phase RTI (None: converged mode, several iterations or ``split=False``)
        self.split_rti = SplitRTI(self.solver) if split and one_iteration else None
        self.split = self.split_rti is not None
        self.reset()

    def reset(self) -> None:
        """Forget the warm start and the last input (the next step starts cold)."""
        self._u_ws: np.ndarray | None = None
        self._x_ws: np.ndarray | None = None
        self._active: np.ndarray | None = None
        self._active_rows: np.ndarray | None = None
        self._unshifted: SQPResult | None = None  # the last plan, shifted by the next prepare
        if self.split_rti is not None:
            self.split_rti.prepared = False
        self.u_prev_: np.ndarray | None = None
        self.prepare_time_s_ = 0.0
        self.steps_ = 0

    def reset_warm_start(self) -> None:
        """Forget the plan (after a failed solve, in the middle of a run): here the same as
        :meth:`reset`; a wrapper that keeps its own run state (the spot task's clock) keeps it."""
        self.reset()

    def step(self, x0: np.ndarray, x_ref_horizon: np.ndarray) -> ControlStep:
        """Input for the state ``x0`` and the reference ``x_ref_horizon`` (horizon + 1, n_state):
        :meth:`prepare` (unless called since the last step) and :meth:`feedback`."""
        if self._unshifted is not None or self._u_ws is None:
            self.prepare()
        return self.feedback(x0, x_ref_horizon)

    def prepare(self) -> bool:
        """Preparation phase: shift the last plan and, in RTI mode, linearise and condense there.

        Call it after the command is sent; the next :meth:`feedback` then only solves the QP for
        the measured state. Returns whether that feedback is prepared (not before the first step,
        after a reset, in converged mode or without the split; then feedback does a whole step).
        """
        start = time.perf_counter()
        if self._unshifted is not None:
            self._shift(self._unshifted)
            self._unshifted = None
        split = self.split_rti
        if split is None or self._u_ws is None or self._x_ws is None or self.u_prev_ is None:
            return False
        if not split.prepared:
            try:
                split.prepare(self._x_ws, self._u_ws, self.u_prev_, self._active, self._active_rows)
            except (np.linalg.LinAlgError, ArithmeticError, ValueError, RuntimeError):
                split.prepared = False  # feedback does the whole step (and reports its failure)
        self.prepare_time_s_ = time.perf_counter() - start
        return split.prepared

    def feedback(self, x0: np.ndarray, x_ref_horizon: np.ndarray) -> ControlStep:
        """Feedback phase: the input for the measured ``x0`` and the reference (horizon + 1, n_state)."""
        p = self.problem
        x0 = p.check_state(x0)
        x_ref = p.check_reference(x_ref_horizon)
        if self._unshifted is not None:  # no prepare since the last step
            self._shift(self._unshifted)
            self._unshifted = None
        split = self.split_rti
        if split is not None and split.prepared:
            result = split.feedback(x0, x_ref)
        else:
            solver = self.solver if self._u_ws is not None else self._cold_solver
            result = solver.solve(
                x0,
                x_ref,
                u_init=self._u_ws,
                x_init=self._x_ws,
                u_prev=self.u_prev_,
                active_init=self._active,
                active_rows_init=self._active_rows,
                check=False,
            )
        self._unshifted = result
        u = result.u[0].copy()
        self.u_prev_ = u
        self.steps_ += 1
        return ControlStep(u=u, status=result.status, result=result)

    def _shift(self, result: SQPResult) -> None:
        """The warm start of the next step: ``result``'s plan and active sets shifted by one stage."""
        m = self.problem.n_input
        u_plan, x_plan = result.u, result.x
        if self._u_ws is None:
            self._u_ws = np.empty_like(u_plan)
            self._x_ws = np.empty_like(x_plan)
            self._active = np.zeros(u_plan.size, np.int8)
            self._active_rows = np.zeros(u_plan.size, np.int8)
        # shift by one stage, repeating the last
        self._u_ws[:-1] = u_plan[1:]
        self._u_ws[-1] = u_plan[-1]
        self._x_ws[:-1] = x_plan[1:]
        self._x_ws[-1] = x_plan[-1]
        self._active[:-m] = result.active[m:]
        self._active[-m:] = result.active[-m:]
        self._active_rows[:-m] = result.active_rows[m:]
        self._active_rows[-m:] = result.active_rows[-m:]
