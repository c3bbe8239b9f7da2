"""The real-time iteration in two phases: preparation (before the measurement) and feedback (after).

One RTI step of :class:`~ssmpc.control.sqp.SQPSolver` linearises at the shifted plan
``(xbar, ubar)`` with ``xbar_0 = x0`` and solves one condensed QP. Only stage 0 depends on the
measured state ``x0``, and the reference enters linearly, so the step splits exactly (the same
iterate up to round-off; acados calls the phases ``rti_phase`` 1 and 2):

* :meth:`SplitRTI.prepare` (after the command is sent): the discrete map and its Jacobians at the
  shifted plan, the condensed prediction ``x_pred = P (F_0 - F_0^prep) + x_pred^prep + G du``
  with ``P_i = A_i ... A_1``, the inputs of stages 1..N-1 in ``G_r``, the weighted products
  ``K1 = P'WP``, ``K2 = P'WG_r``, ``H_rr = G_r'WG_r + R_rr`` and, for the warm-start active set,
  the Cholesky factor of ``H_rr`` on its free inputs with ``H_rr^{-1} [K2' | R_r0]``;
* :meth:`SplitRTI.feedback` (when ``x0`` arrives): ``F_0, B_0`` at ``(x0, ubar_0)`` (one stage),
  the gradient ``[P | G_r]' W (x_pred - x_ref)`` (one product), the first block row of the Hessian
  (``B_0' K1 B_0``, ``B_0' K2``) and the first PDAS iteration of
  :func:`~ssmpc.control.qp.solve_box_qp` from the warm-start guess by block elimination (an
  ``m x m`` Schur complement). When that guess is not optimal, rate limits apply or a factor
  fails, the whole Hessian is assembled and the QP solved exactly as the joint step does.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.linalg.lapack import dpotrf, dpotrs

from ssmpc.control.qp import QPStatus
from ssmpc.control.sqp import SolveStatus, SQPResult, SQPSolver

__all__ = ["SplitRTI", "PREPARE_PHASES", "FEEDBACK_PHASES"]

#: where the preparation phase spends its time (seconds per phase in ``SplitRTI.prepare_times_``)
PREPARE_PHASES = ("linearise", "condense", "hessian", "factorise")
#: where the feedback phase spends its time (``SplitRTI.feedback_times_``)
FEEDBACK_PHASES = ("stage0", "assemble", "qp", "expand")


class SplitRTI:
    """One RTI iteration of ``solver`` (mode ``"rti"``, one iteration) as prepare + feedback."""

    def __init__(self, solver: SQPSolver) -> None:
        if not isinstance(solver, SQPSolver) or solver.mode != "rti" or solver.rti_iterations != 1:
            raise ValueError(
                f"`solver` must be an SQPSolver in mode 'rti' with one iteration; received {solver!r}"
            )
        self.solver = solver
        p = solver.problem
        N, n, m = p.horizon, p.n_state, p.n_input
        self._N, self._n, self._m = N, n, m
        Rw = solver._R_with_prev  # the previous input is always known after the first step
        self._Rw00 = Rw[:m, :m].copy()
        self._Rw0r = np.ascontiguousarray(Rw[:m, m:])
        self._Rwr0 = np.ascontiguousarray(Rw[m:, :m])
        self._Rwrr = np.ascontiguousarray(Rw[m:, m:])
        self._zero_ref = np.zeros((N + 1, n))
        self.prepared = False
        #: seconds per phase of the last prepare / feedback
        self.prepare_times_ = dict.fromkeys(PREPARE_PHASES, 0.0)
        self.feedback_times_ = dict.fromkeys(FEEDBACK_PHASES, 0.0)
        #: feedback QPs solved by the warm-start block elimination / by the full QP
        self.fast_qps_ = 0
        self.full_qps_ = 0

    # ---------------------------------------------------------------- prepare
    def prepare(
        self,
        x_init: np.ndarray,
        u_init: np.ndarray,
        u_prev: np.ndarray,
        active: np.ndarray | None,
        active_rows: np.ndarray | None,
    ) -> None:
        """Linearise and condense at the shifted plan ``(x_init, u_init)`` (stage 0 at ``x_init[0]``).

        ``u_prev`` is the input just sent; ``active``/``active_rows`` the shifted active sets.
        """
        self.prepared = False
        s, p = self.solver, self.solver.problem
        N, n, m = self._N, self._n, self._m
        t0 = time.perf_counter()
        ubar = np.minimum(np.maximum(u_init, p.u_min), p.u_max)
        xbar = np.array(x_init, dtype=float)
        lin = s._lin(xbar[:-1], ubar)
        t1 = time.perf_counter()
        _, gaps = s._condense(xbar, ubar, self._zero_ref, linearization=lin, from_stage_one=True)
        P = s._T[:, :n, :n]
        self._P2 = P.reshape(N * n, n) if P.flags.c_contiguous else np.ascontiguousarray(P).reshape(N * n, n)
        self._xpred = s._T_c.copy()  # the linearised rollout at du = 0 (reference zero)
        self._Gr = np.ascontiguousarray(s._G_rows[:, m:])  # (N n, (N - 1) m)
        self._F0 = lin[0][0].copy()
        self._gaps, self._x1, self._xbar_tail = gaps, xbar[1].copy(), xbar[1:].copy()
        t2 = time.perf_counter()
        Wh = s._Wh
        r = Wh.shape[1]
        Zp = np.matmul(Wh, self._P2.reshape(N, n, n)).reshape(N * r, n)
        Zr = np.matmul(Wh, self._Gr.reshape(N, n, (N - 1) * m)).reshape(N * r, (N - 1) * m)
        self._Wh = Wh
        self._K1 = Zp.T @ Zp
        self._K2 = Zp.T @ Zr
        self._Hrr = Zr.T @ Zr + self._Rwrr
        self._ZT = np.ascontiguousarray(np.hstack([Zp, Zr]).T)
        uf = ubar.reshape(-1)
        const = s._R_with_prev @ uf - s._c_rest
        const[:m] -= p.R_rate @ u_prev
        self._const = const
        self._lb, self._ub = s._lb - uf, s._ub - uf
        self._ubar, self._u_prev = ubar, u_prev
        self._active, self._active_rows = active, active_rows
        t3 = time.perf_counter()
        self._fast = N > 1 and p.rate_limit is None and self._factorise(active)
        t4 = time.perf_counter()
        times = self.prepare_times_
        times["linearise"], times["condense"] = t1 - t0, t2 - t1
        times["hessian"], times["factorise"] = t3 - t2, t4 - t3
        self.prepared = True

    def _factorise(self, active: np.ndarray | None) -> bool:
        """The warm-start guess's elimination of the inputs of stages 1..N-1 (False: not possible)."""
        m = self._m
        Nm = self._N * m
        lower = np.zeros(Nm, bool) if active is None else active < 0
        upper = np.zeros(Nm, bool) if active is None else active > 0
        free = ~(lower | upper)
        fr = np.flatnonzero(free[m:])
        if fr.size == 0:
            return False
        vfix = np.zeros(Nm)
        vfix[lower] = self._lb[lower]
        vfix[upper] = self._ub[upper]
        factor, info = dpotrf(self._Hrr[np.ix_(fr, fr)], lower=0, clean=0, overwrite_a=0)
        if info != 0:
            return False
        K2fr = np.ascontiguousarray(self._K2[:, fr])
        Rwr0_fr = self._Rwr0[fr]
        M, info = dpotrs(factor, np.hstack([K2fr.T, Rwr0_fr]), lower=0)
        vr_fix = vfix[m:]
        q = self._Hrr @ vr_fix
        a_const, info2 = dpotrs(factor, q[fr], lower=0)
        if info != 0 or info2 != 0:
            return False
        n = self._n
        self._factor, self._fr = factor, fr
        self._M1, self._M2 = np.ascontiguousarray(M[:, :n]), np.ascontiguousarray(M[:, n:])
        self._a_const = -a_const
        self._K2fr, self._Rw0fr = K2fr, np.ascontiguousarray(self._Rw0r[:, fr])
        self._k2v, self._rw0v = self._K2 @ vr_fix, self._Rw0r @ vr_fix
        self._vfix, self._lower, self._upper = vfix, lower, upper
        self._f0 = np.flatnonzero(free[:m])
        self._x0i = np.flatnonzero(~free[:m])
        return True

    # --------------------------------------------------------------- feedback
    def feedback(self, x0: np.ndarray, x_ref: np.ndarray) -> SQPResult:
        """The RTI step from the measured ``x0`` (validated) for the reference ``x_ref`` (N + 1, n)."""
        if not self.prepared:
            raise RuntimeError("SplitRTI.feedback needs a prepare() first")
        self.prepared = False
        start = time.perf_counter()
        s = self.solver
        N, n, m = self._N, self._n, self._m
        ubar = self._ubar
        F, _, B = s._lin(x0[None], ubar[:1])
        F0, B0 = F[0], B[0]
        t1 = time.perf_counter()
        delta = F0 - self._F0
        e = self._xpred - x_ref[1:]
        e += (self._P2 @ delta).reshape(N, n)
        y = self._ZT @ np.matmul(self._Wh, e[:, :, None]).reshape(-1)
        B0T = B0.T
        h0 = B0T @ y[:n] + self._const[:m]
        hr = y[n:] + self._const[m:]
        H00 = B0T @ self._K1 @ B0 + self._Rw00
        B0K2 = B0T @ self._K2
        H0r = B0K2 + self._Rw0r
        t2 = time.perf_counter()
        solved = self._fast_qp(B0, B0T, H00, H0r, B0K2, h0, hr) if self._fast else None
        if solved is not None:
            self.fast_qps_ += 1
            du, qp_status, qp_it, active, active_rows = solved
        else:
            self.full_qps_ += 1
            H = np.empty((N * m, N * m))
            H[:m, :m], H[:m, m:], H[m:, :m], H[m:, m:] = H00, H0r, H0r.T, self._Hrr
            h = np.concatenate([h0, hr])
            du, qp_status, qp_it, active, active_rows = s._solve_qp(
                H, h, ubar, self._u_prev, self._active, self._active_rows
            )
        t3 = time.perf_counter()
        gaps = self._gaps.copy()
        gaps[0] = F0 - self._x1
        x = np.empty((N + 1, n))
        x[0] = x0
        if qp_status is not QPStatus.SOLVED and qp_status is not QPStatus.FALLBACK:
            x[1:] = self._xbar_tail  # the linearisation point, as the joint step keeps it
            status, u = SolveStatus.QP_FAILED, ubar.copy()
        else:
            du = du.reshape(N, m)
            x[1:] = self._xpred + (self._P2 @ (delta + B0 @ du[0])).reshape(N, n)
            x[1:] += (self._Gr @ du[1:].reshape(-1)).reshape(N, n)
            status, u = SolveStatus.RTI_STEP, ubar + du
        result = s._finish(x, u, status, 1, qp_it, active, active_rows, du, gaps, start, x_ref, self._u_prev)
        times = self.feedback_times_
        times["stage0"], times["assemble"], times["qp"] = t1 - start, t2 - t1, t3 - t2
        times["expand"] = time.perf_counter() - t3
        return result

    def _fast_qp(
        self,
        B0: np.ndarray,
        B0T: np.ndarray,
        H00: np.ndarray,
        H0r: np.ndarray,
        B0K2: np.ndarray,
        h0: np.ndarray,
        hr: np.ndarray,
    ) -> tuple[np.ndarray, QPStatus, int, np.ndarray, None] | None:
        """The first PDAS iteration from the warm-start guess by block elimination; None when it is
        not the answer (the caller then solves the whole QP, as the joint step does)."""
        m, fr = self._m, self._fr
        sol, info = dpotrs(self._factor, hr[fr], lower=0)
        if info != 0:
            return None
        a = self._a_const - sol
        Y = -(self._M1 @ B0 + self._M2)
        H0r_fr = B0T @ self._K2fr + self._Rw0fr
        S = H00 + H0r_fr @ Y
        rhs0 = -h0 - (B0T @ self._k2v + self._rw0v) - H0r_fr @ a
        vfix = self._vfix
        v0 = vfix[:m].copy()
        f0 = self._f0
        if f0.size:
            x0i = self._x0i
            rhs = rhs0[f0] - S[np.ix_(f0, x0i)] @ v0[x0i] if x0i.size else rhs0
            Sff = S[np.ix_(f0, f0)] if x0i.size else S
            factor, info = dpotrf(0.5 * (Sff + Sff.T), lower=0, clean=0, overwrite_a=0)
            if info != 0:
                return None
            part, info = dpotrs(factor, rhs, lower=0)
            if info != 0:
                return None
            v0[f0] = part
        vr = vfix[m:].copy()
        vr[fr] = a + Y @ v0
        v = np.concatenate([v0, vr])
        grad = np.concatenate([H00 @ v0 + H0r @ vr + h0, B0K2.T @ v0 + self._Rwr0 @ v0 + self._Hrr @ vr + hr])
        if not np.isfinite(grad.sum()):
            return None
        lower, upper, lb, ub = self._lower, self._upper, self._lb, self._ub
        new_lower = lower & (grad > 0)
        new_lower |= v < lb
        new_upper = upper & (grad < 0)
        new_upper |= v > ub
        if ((new_lower ^ lower) | (new_upper ^ upper)).any():
            return None
        state = new_upper.view(np.int8) - new_lower.view(np.int8)
        return v, QPStatus.SOLVED, 1, state, None
