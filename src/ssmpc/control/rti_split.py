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
  the gradient ``[P | G_r]' W (x_pred - x_ref)`` (two matrix-vector products with precomputed
  matrices) and the first PDAS iteration of :func:`~ssmpc.control.qp.solve_box_qp` from the
  warm-start guess by block elimination: one triangular solve with the prepared factor and an
  ``m x m`` Schur complement in ``B_0``. When that guess is not optimal, rate limits apply or a
  factor fails, the whole Hessian (first block row ``B_0' K1 B_0``, ``B_0' K2``) is assembled and
  the QP solved exactly as the joint step does.

Phase times (seconds, last call) are in ``prepare_times_`` / ``feedback_times_``; ``ssmpc bench
mpc`` prints their medians.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.linalg.lapack import dposv, dpotrf, dpotrs

from ssmpc.control.linearization import stage_block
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
        # work buffers of the preparation (large at long horizons: allocated once)
        k = n + (N - 1) * m
        self._PG = np.empty((N * n, k))  # predicted states per [delta + B_0 du_0; du_r]: [P | G_r]
        self._WPG = np.empty((N, n, k))
        self._Hrr = np.empty(((N - 1) * m, (N - 1) * m))
        self._stage = stage_block(solver._lin)
        # [B_0; I]: the first block's Schur complement is Z' S_big Z, its right-hand side -Z' q
        self._Z = np.zeros((n + m, m))
        self._Z[n:] = np.eye(m)
        # the active set of an all-free solution, shared by the results (read-only)
        self._all_free = np.zeros(N * m, np.int8)
        self._all_free.flags.writeable = False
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
        PG = self._PG
        k = PG.shape[1]
        PG.reshape(N, n, k)[:, :, :n] = s._T[:, :n, :n]  # P_i = A_i ... A_1
        PG[:, n:] = s._G_rows[:, m:]
        self._xpred = s._T_c.copy()  # the linearised rollout at du = 0 (reference zero)
        self._F0 = lin[0][0].copy()
        self._gaps, self._x1, self._xbar_tail = gaps, xbar[1].copy(), xbar[1:].copy()
        t2 = time.perf_counter()
        # H_rr: the joint step's (chunked, symmetric) Hessian product; its block row 0 holds B_0 at
        # the predicted state and is replaced in the feedback
        np.copyto(self._Hrr, s._qp_data(ubar, u_prev)[0][m:, m:])
        WPG = np.matmul(s._W, PG.reshape(N, n, k), out=self._WPG).reshape(N * n, k)
        K = PG[:, :n].T @ WPG  # [K1 | K2] = P' W [P | G_r]
        self._K1, self._K2 = K[:, :n], K[:, n:]
        # gradient y = [P | G_r]' W (x_pred - x_ref) = y_c + w, w = K' delta - (W [P | G_r])' x_ref_1..N
        # with delta = F_0 - F_0^prep (K1 is symmetric)
        self._y_c = WPG.T @ self._xpred.reshape(-1)
        self._KT, self._WPGT = K.T, WPG.T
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
        """The warm-start guess's elimination of the inputs of stages 1..N-1 (False: not possible).

        With ``v_r = a + Y v_0`` on the free inputs ``fr`` of stages 1..N-1 (``a = a0 - H_ff^{-1} w_r``,
        ``Y = -(M1 B_0 + M2)``), the first block's Schur complement is
        ``S = B_0' (S1 B_0 - S2) - S2' B_0 + S4`` and its right-hand side ``-(B_0' q_x + q_u)`` with
        ``q = g + [K2_fr; R_0fr] (a - a0)`` (plus ``w_p`` on ``q_x``).
        """
        m, n = self._m, self._n
        Nm = self._N * m
        lower = np.zeros(Nm, bool) if active is None else active < 0
        upper = np.zeros(Nm, bool) if active is None else active > 0
        free = ~(lower | upper)
        fixed_any = not free.all()
        fr_index = np.flatnonzero(free[m:])
        if fr_index.size == 0:
            return False
        fr: slice | np.ndarray = slice(None) if fr_index.size == Nm - m else fr_index
        vfix = np.zeros(Nm)
        vfix[lower] = self._lb[lower]
        vfix[upper] = self._ub[upper]
        Hff = self._Hrr if isinstance(fr, slice) else self._Hrr[np.ix_(fr, fr)]
        factor, info = dpotrf(Hff, lower=0, clean=0, overwrite_a=0)
        if info != 0:
            return False
        K2fr = np.ascontiguousarray(self._K2[:, fr])
        Rw0fr = np.ascontiguousarray(self._Rw0r[:, fr])
        vr_fix = vfix[m:]
        c0, cr = self._const[:m], self._const[m:]
        rhs = np.column_stack([K2fr.T, Rw0fr.T, (self._Hrr @ vr_fix + cr + self._y_c[n:])[fr]])
        M, info = dpotrs(factor, rhs, lower=0)
        if info != 0:
            return False
        M12, a0 = M[:, : n + m], -M[:, n + m]
        Kstack = np.vstack([K2fr, Rw0fr])
        # S_big = [[S1, -S2], [-S2', S4]] = blockdiag(K1, Rw00) - [K2fr; Rw0fr] [M1 | M2]
        # (S1 = K1 - K2fr M1, S2 = K2fr M2 = (Rw0fr M1)', S4 = Rw00 - Rw0fr M2), so S = Z' S_big Z
        Sbig = Kstack @ M12
        np.negative(Sbig, out=Sbig)
        Sbig[:n, :n] += self._K1
        Sbig[n:, n:] += self._Rw00
        self._Sbig = Sbig
        self._M12, self._a0, self._Kstack = np.ascontiguousarray(M12), a0, Kstack
        self._g = np.concatenate(
            [self._y_c[:n] + self._K2 @ vr_fix + K2fr @ a0, c0 + self._Rw0r @ vr_fix + Rw0fr @ a0]
        )
        self._factor, self._fr = factor, fr
        self._vfix, self._lower, self._upper, self._fixed_any = vfix, lower, upper, fixed_any
        f0 = np.flatnonzero(free[:m])
        self._f0 = slice(None) if f0.size == m else f0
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
        block = self._stage(x0, ubar[0])  # [F_0 | A_0 | B_0], valid until the next evaluation
        Z = self._Z
        Z[:n] = block[:, 1 + n :]
        B0 = Z[:n]
        delta = block[:, 0] - self._F0
        gaps = self._gaps  # this preparation's own array
        np.subtract(block[:, 0], self._x1, out=gaps[0])
        t1 = time.perf_counter()
        w = self._KT @ delta
        w -= self._WPGT @ x_ref[1:].reshape(-1)
        t2 = time.perf_counter()
        solved = self._fast_qp(w) if self._fast else None
        if solved is not None:
            self.fast_qps_ += 1
            du, active, B0du0 = solved
            qp_status, qp_it = QPStatus.SOLVED, 1
        else:
            self.full_qps_ += 1
            H, h = self._qp_data(B0, w)
            du, qp_status, qp_it, active, active_rows = s._solve_qp(
                H, h, ubar, self._u_prev, self._active, self._active_rows
            )
            B0du0 = None
        t3 = time.perf_counter()
        x = np.empty((N + 1, n))
        x[0] = x0
        if qp_status is not QPStatus.SOLVED and qp_status is not QPStatus.FALLBACK:
            x[1:] = self._xbar_tail  # the linearisation point, as the joint step keeps it
            result = s._finish(
                x, ubar.copy(), SolveStatus.QP_FAILED, 1, qp_it, active, active_rows, du, gaps,
                start, x_ref, self._u_prev,
            )  # fmt: skip
        else:
            if B0du0 is None:
                B0du0 = B0 @ du[:m]
            step = np.concatenate([delta + B0du0, du[m:]])
            np.add(self._xpred, (self._PG @ step).reshape(N, n), out=x[1:])
            u = ubar + du.reshape(N, m)
            if solved is not None:
                # within the box by construction: the clip only removes round-off of ubar + (bound - ubar)
                np.maximum(u, s.problem.u_min, out=u)
                np.minimum(u, s.problem.u_max, out=u)
                result = SQPResult(
                    u=u, x=x, status=SolveStatus.RTI_STEP, iterations=1, qp_iterations=1,
                    clipped=False, active=active, active_rows=self._all_free,
                    last_step=du.reshape(N, m), last_gaps=gaps,
                    solve_time_s=time.perf_counter() - start, x_ref=x_ref, u_prev=self._u_prev,
                    problem=s.problem,
                )  # fmt: skip
            else:
                result = s._finish(
                    x, u, SolveStatus.RTI_STEP, 1, qp_it, active, active_rows, du.reshape(N, m),
                    gaps, start, x_ref, self._u_prev,
                )  # fmt: skip
        times = self.feedback_times_
        times["stage0"], times["assemble"], times["qp"] = t1 - start, t2 - t1, t3 - t2
        times["expand"] = time.perf_counter() - t3
        return result

    def _qp_data(self, B0: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The whole condensed QP (Hessian, gradient), as the joint step builds it."""
        N, n, m = self._N, self._n, self._m
        y = self._y_c + w
        H = np.empty((N * m, N * m))
        H[:m, :m] = B0.T @ self._K1 @ B0 + self._Rw00
        H[:m, m:] = B0.T @ self._K2 + self._Rw0r
        H[m:, :m] = H[:m, m:].T
        H[m:, m:] = self._Hrr
        h = np.empty(N * m)
        h[:m] = B0.T @ y[:n]
        h[m:] = y[n:]
        h += self._const
        return H, h

    def _fast_qp(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The first PDAS iteration of :func:`~ssmpc.control.qp.solve_box_qp` from the warm-start
        guess by block elimination (see :meth:`_factorise`; ``B_0`` in ``self._Z``): the input
        steps, their active set and ``B_0 du_0``; None when that is not the answer (the caller
        then solves the whole QP, as the joint step does)."""
        n, m, fr, Z = self._n, self._m, self._fr, self._Z
        sol, info = dpotrs(self._factor, w[n:][fr], lower=0)
        if info != 0:
            return None
        qneg = self._Kstack @ sol
        qneg -= self._g
        qneg[:n] -= w[:n]
        rhs0 = Z.T @ qneg  # -(B_0' q_x + q_u)
        S = Z.T @ (self._Sbig @ Z)
        v0 = self._vfix[:m].copy()
        x0i = self._x0i
        if x0i.size < m:
            f0 = self._f0
            if x0i.size:
                rhs0 = rhs0[f0] - S[np.ix_(f0, x0i)] @ v0[x0i]  # type: ignore[arg-type]
                S = S[np.ix_(f0, f0)]  # type: ignore[arg-type]
            _, part, info = dposv(S, rhs0, lower=0)
            if info != 0:
                return None
            v0[f0] = part
        Zv0 = Z @ v0  # [B_0 v_0; v_0]
        vr_free = self._a0 - sol
        vr_free -= self._M12 @ Zv0
        if isinstance(fr, slice):
            vr = vr_free
        else:
            vr = self._vfix[m:].copy()
            vr[fr] = vr_free
        v = np.concatenate([v0, vr])
        lb, ub = self._lb, self._ub
        if not self._fixed_any:  # all-free guess: the unconstrained minimiser, if feasible
            if (v >= lb).all() and (v <= ub).all():
                return v, self._all_free, Zv0[:n]
            return None
        H, h = self._qp_data(Z[:n], w)
        grad = H @ v
        grad += h
        if not np.isfinite(grad.sum()):
            return None
        lower, upper = self._lower, self._upper
        new_lower = lower & (grad > 0)
        new_lower |= v < lb
        new_upper = upper & (grad < 0)
        new_upper |= v > ub
        if ((new_lower ^ lower) | (new_upper ^ upper)).any():
            return None
        state = new_upper.view(np.int8) - new_lower.view(np.int8)
        return v, state, Zv0[:n]
