"""Model predictive control with a tailored Gauss-Newton SQP (the paper's Step 4).

:class:`MPCProblem` describes the optimal control problem (model, horizon, weights, bounds,
discretisation); :class:`SQPSolver` solves it (RTI or to convergence) and
:class:`MPCController` runs it in a receding horizon with warm starts. The CasADi reference
(``ssmpc.control.casadi_reference``) and the synthetic models (``ssmpc.control.testing``) are
imported on demand.

Closed loop (the model's coordinates; the reference mapped through the encoder in advance)::

    problem = MPCProblem(model, dt=0.025, horizon=20, Q=np.eye(n), Qf=5 * np.eye(n), R=1e-3)
    controller = MPCController(problem)          # RTI, first step iterated to convergence
    x_ref = model.encode_sequence(reference)     # (samples, n_state)
    for k in range(steps):
        x = model.encode(window)                 # state estimate
        step = controller.step(x, x_ref[k : k + problem.horizon + 1])  # = feedback when prepared
        window = plant.step(step.u)              # step.status, step.solve_time_s, step.clipped
        controller.prepare()                     # linearise and condense for the next step

``controller.step`` is :meth:`MPCController.prepare` (unless done) + :meth:`MPCController.feedback`:
called after the command is sent, ``prepare`` leaves only the QP for the new state to the
feedback (:mod:`ssmpc.control.rti_split`); the iterates are those of the joint step.
"""

from ssmpc.control.controller import ControlStep, MPCController
from ssmpc.control.problem import DiscretisationWarning, MPCProblem, StabilityReport, discretisation_stability
from ssmpc.control.qp import QPResult, QPStatus, solve_box_qp, solve_qp
from ssmpc.control.sqp import MODES, SolveStatus, SQPResult, SQPSolver

__all__ = [
    "MODES",
    "ControlStep",
    "DiscretisationWarning",
    "MPCController",
    "MPCProblem",
    "QPResult",
    "QPStatus",
    "SQPResult",
    "SQPSolver",
    "SolveStatus",
    "StabilityReport",
    "discretisation_stability",
    "solve_box_qp",
    "solve_qp",
]
