"""The MPC controller: one :meth:`MPCController.step` per sampling instant, warm-started.

Between calls the controller keeps the previous plan and shifts it by one stage (the last
stage repeated) as the next linearisation point, together with the QP's active set, and
remembers the input it returned (``u_prev`` for the input-rate weight and the rate limit).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

import numpy as np

from ssmpc.control.problem import MPCProblem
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
    solver_options : further keyword arguments of :class:`SQPSolver` (``tol``, ...).
    """

    def __init__(
        self,
        problem: MPCProblem,
        mode: Literal["rti", "converged"] = "rti",
        cold_start: Literal["converged", "rti"] = "converged",
        **solver_options: Any,
    ) -> None:
        if cold_start not in ("converged", "rti"):
            raise ValueError(f"`cold_start` must be 'converged' or 'rti'; received {cold_start!r}")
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
        self.reset()

    def reset(self) -> None:
        """Forget the warm start and the last input (the next step starts cold)."""
        self._u_ws: np.ndarray | None = None
        self._x_ws: np.ndarray | None = None
        self._active: np.ndarray | None = None
        self._active_rows: np.ndarray | None = None
        self.u_prev_: np.ndarray | None = None
        self.steps_ = 0

    def step(self, x0: np.ndarray, x_ref_horizon: np.ndarray) -> ControlStep:
        """Input for the state ``x0`` and the reference ``x_ref_horizon`` (horizon + 1, n_state)."""
        p = self.problem
        x0 = p.check_state(x0)
        x_ref = p.check_reference(x_ref_horizon)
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
        m = p.n_input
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
        u = u_plan[0].copy()
        self.u_prev_ = u
        self.steps_ += 1
        return ControlStep(u=u, status=result.status, result=result)
