"""The same optimal control problem in CasADi, solved by IPOPT or by sqpmethod + qrqp.

For tests (our SQP must agree with IPOPT) and the benchmark (timed side by side). CasADi is a
test/benchmark dependency, imported only when a :class:`CasadiReference` is built.

Solvers: ``"ipopt"`` (interior point, exact Hessian, tight tolerances by default) and
``"qrqp-rti"`` (CasADi's ``sqpmethod`` with the ``qrqp`` active-set QP and ``max_iter=1``:
the real-time iteration, warm-started from the previous primal and dual solution).
``"qrqp"`` is ``sqpmethod`` iterated to convergence.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ssmpc.control.problem import MPCProblem
from ssmpc.models.discretization import integrate

__all__ = ["CasadiReference", "CASADI_SOLVERS"]

CASADI_SOLVERS = ("ipopt", "qrqp-rti", "qrqp")


def _symbolic_step(problem: MPCProblem, x: Any, u: Any) -> Any:
    if problem.method == "exact":
        return problem.model.transition_symbolic(x, u)
    return integrate(problem.model.rhs_symbolic, x, u, problem.dt, problem.method, problem.substeps)


class CasadiReference:
    """Multiple-shooting NLP of ``problem`` with parameters (x0, x_ref, u_prev, has_prev).

    ``solve`` warm-starts from the previous call's primal and dual solution shifted by one stage
    (like our controller) unless ``u_init``/``x_init`` are given; ``reset()`` forgets it.
    """

    def __init__(
        self,
        problem: MPCProblem,
        solver: str = "ipopt",
        tol: float = 1e-12,
        options: dict[str, Any] | None = None,
    ) -> None:
        if solver not in CASADI_SOLVERS:
            raise ValueError(f"`solver` must be one of {CASADI_SOLVERS}; received {solver!r}")
        import casadi as ca

        self.problem, self.solver_name, self.tol = problem, solver, tol
        p = problem
        N, n, m = p.horizon, p.n_state, p.n_input
        X = ca.SX.sym("X", n, N + 1)
        U = ca.SX.sym("U", m, N)
        x0 = ca.SX.sym("x0", n)
        xref = ca.SX.sym("xref", n, N + 1)
        u_prev = ca.SX.sym("u_prev", m)
        has_prev = ca.SX.sym("has_prev")
        xs, us = ca.SX.sym("xs", n), ca.SX.sym("us", m)
        F = ca.Function("F", [xs, us], [_symbolic_step(p, xs, us)])
        Q, Qf, R, S = (ca.DM(a) for a in (p.Q, p.Qf, p.R, p.R_rate))
        J = 0
        g = [X[:, 0] - x0]
        lbg, ubg = [np.zeros(n)], [np.zeros(n)]
        rate = p.rate_limit
        for k in range(N):
            e = X[:, k] - xref[:, k]
            J += ca.bilin(Q, e, e)
            du = U[:, k] - ca.DM(p.u_rest)
            J += ca.bilin(R, du, du)
            step = U[:, k] - (U[:, k - 1] if k > 0 else u_prev)
            J += (1 if k > 0 else has_prev) * ca.bilin(S, step, step)
            g.append(F(X[:, k], U[:, k]) - X[:, k + 1])
            lbg.append(np.zeros(n))
            ubg.append(np.zeros(n))
            if rate is not None:
                g.append(step if k > 0 else has_prev * step)
                lbg.append(-rate)
                ubg.append(rate)
        e = X[:, N] - xref[:, N]
        J += ca.bilin(Qf, e, e)
        w = ca.vertcat(ca.vec(X), ca.vec(U))
        par = ca.vertcat(x0, ca.vec(xref), u_prev, has_prev)
        nlp = {"x": w, "f": J, "g": ca.vertcat(*g), "p": par}
        self._lbg, self._ubg = np.concatenate(lbg), np.concatenate(ubg)
        big = 1e20
        self._lbw = np.concatenate([np.full(n * (N + 1), -big), np.tile(p.u_min, N)])
        self._ubw = np.concatenate([np.full(n * (N + 1), big), np.tile(p.u_max, N)])
        quiet: dict[str, Any] = {"print_time": False, "error_on_fail": False}
        if solver == "ipopt":
            opts = {
                **quiet,
                "ipopt": {
                    "print_level": 0,
                    "tol": tol,
                    "acceptable_tol": tol,
                    "constr_viol_tol": tol,
                    "max_iter": 500,
                    "sb": "yes",
                },
            }
            name = "ipopt"
        else:
            opts = {
                **quiet,
                "qpsol": "qrqp",
                "print_header": False,
                "print_iteration": False,
                "print_status": False,
                "qpsol_options": {
                    "print_iter": False,
                    "print_header": False,
                    "print_info": False,
                    "error_on_fail": False,
                },
            }
            if solver == "qrqp-rti":
                opts["max_iter"] = 1
            else:
                opts.update({"max_iter": 200, "tol_pr": tol, "tol_du": tol})
            name = "sqpmethod"
        opts.update(options or {})
        self._solver = ca.nlpsol("ref", name, nlp, opts)
        self._n_w = w.shape[0]
        self.reset()

    def reset(self) -> None:
        self._w: np.ndarray | None = None
        self._lam_g: np.ndarray | None = None
        self._lam_x: np.ndarray | None = None
        self.u_prev_: np.ndarray | None = None

    def _split(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = self.problem
        N, n, m = p.horizon, p.n_state, p.n_input
        x = w[: n * (N + 1)].reshape(N + 1, n)
        u = w[n * (N + 1) :].reshape(N, m)
        return x, u

    def _shifted(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p = self.problem
        N, n, m = p.horizon, p.n_state, p.n_input
        x, u = self._split(self._w)
        xs = np.vstack([x[1:], x[-1:]])
        us = np.vstack([u[1:], u[-1:]])
        w = np.concatenate([xs.ravel(), us.ravel()])
        lam_x = self._lam_x.copy()
        lx, lu = lam_x[: n * (N + 1)].reshape(N + 1, n), lam_x[n * (N + 1) :].reshape(N, m)
        lam_x = np.concatenate([np.vstack([lx[1:], lx[-1:]]).ravel(), np.vstack([lu[1:], lu[-1:]]).ravel()])
        # dual of the constraints: blocks per stage (initial condition, then dynamics [+ rate])
        lam_g = self._lam_g.copy()
        head, rest = lam_g[:n], lam_g[n:].reshape(N, -1)
        lam_g = np.concatenate([head, np.vstack([rest[1:], rest[-1:]]).ravel()])
        return w, lam_x, lam_g

    def solve(
        self,
        x0: np.ndarray,
        x_ref: np.ndarray,
        u_init: np.ndarray | None = None,
        x_init: np.ndarray | None = None,
        u_prev: np.ndarray | None = None,
        warm: bool = True,
    ) -> dict[str, Any]:
        """Solve; returns ``{"u", "x", "cost", "status", "success", "iterations", "solve_time_s"}``."""
        p = self.problem
        x0 = p.check_state(x0)
        x_ref = p.check_reference(x_ref)
        has_prev = 0.0 if u_prev is None else 1.0
        par = np.concatenate(
            [x0, x_ref.ravel(), np.zeros(p.n_input) if u_prev is None else u_prev, [has_prev]]
        )
        args: dict[str, Any] = {
            "p": par,
            "lbx": self._lbw,
            "ubx": self._ubw,
            "lbg": self._lbg,
            "ubg": self._ubg,
        }
        if u_init is not None or x_init is not None or not warm or self._w is None:
            u0 = np.tile(p.u_rest, (p.horizon, 1)) if u_init is None else np.asarray(u_init, float)
            xg = p.rollout(x0, u0) if x_init is None else np.asarray(x_init, float)
            args["x0"] = np.concatenate([xg.ravel(), u0.ravel()])
        else:
            w, lam_x, lam_g = self._shifted()
            args.update(x0=w, lam_x0=lam_x, lam_g0=lam_g)
        start = time.perf_counter()
        sol = self._solver(**args)
        elapsed = time.perf_counter() - start
        stats = self._solver.stats()
        self._w = np.asarray(sol["x"]).ravel()
        self._lam_g = np.asarray(sol["lam_g"]).ravel()
        self._lam_x = np.asarray(sol["lam_x"]).ravel()
        x, u = self._split(self._w)
        u = np.clip(u, p.u_min, p.u_max)  # the interior-point solution may sit 1e-9 outside
        return {
            "u": u,
            "x": x,
            "cost": float(sol["f"]),
            "status": str(stats.get("return_status", "")),
            "success": bool(stats.get("success", False)),
            "iterations": int(stats.get("iter_count", -1)),
            "solve_time_s": elapsed,
        }
