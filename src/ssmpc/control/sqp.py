"""Gauss-Newton SQP for :class:`~ssmpc.control.problem.MPCProblem` (multiple shooting, condensed).

One iteration at the linearisation point ``(xbar, ubar)`` (``xbar_0 = x0``):

1. the discrete map and its Jacobians along the whole horizon in one batched call (by default
   CasADi's derivatives of the model's symbolic dynamics, evaluated in C, see ``derivatives``);
2. **condensing**: with ``M`` the block lower-bidiagonal matrix ``I - subdiag(A_1..A_{N-1})``,
   solving ``M [G | e] = [blockdiag(B) | c]`` (by recursive doubling: ceil(log2 N) rounds of two
   batched products, one on the band of ``G`` that round fills, one scanning the stages'
   homogeneous affine maps for the transition products and ``e``) gives the prediction matrix
   ``G`` (state deviations per input deviation) and the predicted tracking error ``e`` (it
   includes the shooting gaps); weighted by ``W^{1/2}`` (``Q`` per stage, ``Qf`` at the end),
   symmetric products over chunks of stages (``G`` is block lower triangular) give the
   Gauss-Newton Hessian ``G'WG`` and gradient ``G'We``;
3. the box-constrained QP in the ``N m`` input deviations (:func:`~ssmpc.control.qp.solve_box_qp`,
   warm-started with the previous active set; rate limits go to :func:`~ssmpc.control.qp.solve_qp`);
4. the step: full in RTI mode; in converged mode backtracking on the l1 merit function
   ``cost + mu * ||gaps||_1`` (``mu`` above the dynamics multipliers), until the step and the gaps
   are below ``tol``. When the merit cuts a step below full length (the Maratos effect of strongly
   curved dynamics, e.g. an SSM's smoothed ``|v|`` input features), the same inputs are also tried
   with their simulated states (single shooting, no gaps) on the plain cost, and the longer
   decreasing step is taken.

The returned inputs always satisfy the box: the QP's answer is clipped as a last resort (and
``clipped`` says so when that changed anything beyond rounding).
"""

from __future__ import annotations

import dataclasses
import enum
import time
from typing import Any, Literal

import numpy as np
from numpy.lib.stride_tricks import as_strided
from scipy.linalg.blas import dtrsv

from ssmpc.control.linearization import choose_linearizer
from ssmpc.control.problem import MPCProblem
from ssmpc.control.qp import QPStatus, solve_box_qp, solve_qp

__all__ = ["SQPSolver", "SQPResult", "SolveStatus", "MODES", "DERIVATIVES"]

MODES = ("rti", "converged")
DERIVATIVES = ("auto", "numpy", "casadi", "casadi-jit")


class SolveStatus(enum.StrEnum):
    """Outcome of one :meth:`SQPSolver.solve`."""

    #: converged mode: step and gaps below tolerance
    SOLVED = "solved"
    #: RTI mode: the requested iteration(s) were done and every QP was solved
    RTI_STEP = "rti_step"
    MAX_ITERATIONS = "max_iterations"
    LINE_SEARCH_FAILED = "line_search_failed"
    QP_FAILED = "qp_failed"
    NONFINITE = "nonfinite"

    @property
    def ok(self) -> bool:
        return self in (SolveStatus.SOLVED, SolveStatus.RTI_STEP)


@dataclasses.dataclass
class SQPResult:
    """The plan: inputs (N, m) within the bounds, states (N + 1, n) as the QP predicted them."""

    u: np.ndarray
    x: np.ndarray
    status: SolveStatus
    iterations: int
    qp_iterations: int
    clipped: bool
    #: per input variable (N m,): -1 lower bound active, +1 upper, 0 free (warm start of the next QP)
    active: np.ndarray
    #: per rate-limit row (N m,; block k is u_k - u_{k-1}): the same coding, zeros without limits
    active_rows: np.ndarray
    #: the last input step (N, m) and the shooting gaps it started from (N, n)
    last_step: np.ndarray | None
    last_gaps: np.ndarray | None
    solve_time_s: float
    x_ref: np.ndarray
    u_prev: np.ndarray | None
    problem: MPCProblem = dataclasses.field(repr=False)

    @property
    def step_norm(self) -> float:
        """Largest input change of the last iteration (N); small means converged."""
        return float("nan") if self.last_step is None else float(np.abs(self.last_step).max())

    @property
    def gap_norm(self) -> float:
        """Largest shooting gap at the last linearisation point."""
        return float("nan") if self.last_gaps is None else float(np.abs(self.last_gaps).max())

    @property
    def cost(self) -> float:
        """Objective at the returned (multiple-shooting) states and inputs."""
        return self.problem.cost(self.x, self.u, self.x_ref, self.u_prev)

    def to_dict(self) -> dict[str, Any]:
        return {
            "status": self.status.value,
            "iterations": self.iterations,
            "qp_iterations": self.qp_iterations,
            "clipped": self.clipped,
            "step_norm": self.step_norm,
            "gap_norm": self.gap_norm,
            "solve_time_s": self.solve_time_s,
            "cost": self.cost,
        }


def _block_view(
    buffer: np.ndarray, offset_elems: int, shape: tuple[int, int, int], strides: tuple[int, ...]
) -> Any:
    item = buffer.itemsize
    return as_strided(
        buffer.reshape(-1)[offset_elems:], shape=shape, strides=tuple(s * item for s in strides)
    )


class SQPSolver:
    """Gauss-Newton SQP on a fixed :class:`MPCProblem`; keeps its work buffers between calls.

    Parameters
    ----------
    problem : the MPC problem.
    mode : ``"rti"`` (one iteration per call, the real-time iteration) or ``"converged"``.
    max_iterations : SQP iterations in converged mode (RTI does ``rti_iterations``).
    tol : converged mode stops when the input step (inf-norm, N) and the gaps are below ``tol``.
    rti_iterations : iterations per call in RTI mode (1 = the classic RTI).
    qp_max_iterations : PDAS iterations before the safe fallback.
    derivatives : how the discrete map and its Jacobians are evaluated: ``"numpy"`` (the model's
        batched ``rhs``/``rhs_jacobians``), ``"casadi"`` (CasADi's algorithmic differentiation of
        ``rhs_symbolic``/``transition_symbolic``, evaluated in C; ~15x faster on the fitted SSM;
        needs casadi), ``"casadi-jit"`` (the same compiled by CasADi's JIT with the system's C
        compiler, once per model and process; another ~8x on the derivatives) or ``"auto"`` (the
        default: CasADi, compiled when a C compiler works, when casadi is importable, the model
        implements the symbolic method consistently with its numeric ones and both agree at the
        rest point, else NumPy; see :func:`~ssmpc.control.linearization.choose_linearizer`).
        The choice made is ``derivatives_``.
    """

    def __init__(
        self,
        problem: MPCProblem,
        mode: Literal["rti", "converged"] = "rti",
        max_iterations: int = 100,
        tol: float = 1e-10,
        rti_iterations: int = 1,
        qp_max_iterations: int = 30,
        derivatives: Literal["auto", "numpy", "casadi", "casadi-jit"] = "auto",
    ) -> None:
        if not isinstance(problem, MPCProblem):
            raise TypeError(f"`problem` must be an MPCProblem; received {type(problem).__name__}")
        if mode not in MODES:
            raise ValueError(f"`mode` must be one of {MODES}; received {mode!r}")
        for name, value in (
            ("max_iterations", max_iterations),
            ("rti_iterations", rti_iterations),
            ("qp_max_iterations", qp_max_iterations),
        ):
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"`{name}` must be an integer >= 1; received {value!r}")
        if not (isinstance(tol, int | float) and tol > 0):
            raise ValueError(f"`tol` must be a positive number; received {tol!r}")
        if derivatives not in DERIVATIVES:
            raise ValueError(f"`derivatives` must be one of {DERIVATIVES}; received {derivatives!r}")
        self.problem = problem
        self.mode = mode
        self.max_iterations = max_iterations
        self.tol = float(tol)
        self.rti_iterations = rti_iterations
        self.qp_max_iterations = qp_max_iterations
        self.derivatives = derivatives
        self._setup()

    # ----------------------------------------------------------------- setup
    def _setup(self) -> None:
        p = self.problem
        N, n, m = p.horizon, p.n_state, p.n_input
        self._N, self._n, self._m = N, n, m
        Nn, Nm = N * n, N * m
        x_check = np.stack([p.x_rest, p.x_rest + 1e-2 * np.arange(1, n + 1)])
        u_check = np.stack([p.u_rest, 0.5 * (p.u_min + p.u_max)])
        self._lin, self.derivatives_ = choose_linearizer(p.discrete, self.derivatives, x_check, u_check)
        # M' (C order; its transpose is M in Fortran order for BLAS), used for the multipliers of
        # the dynamics in converged mode: unit upper block-bidiagonal, block (i-1, i) = -A_i'
        self._MT = np.zeros((Nn, Nn))
        self._MT[np.diag_indices(Nn)] = 1.0
        self._MT_sub = _block_view(self._MT, n, (N - 1, n, n), (n * Nn + n, 1, Nn)) if N > 1 else None
        # G = M^{-1} blockdiag(B) as block rows (N, n, N m), row i nonzero in blocks 0..i only,
        # behind `pad` zero blocks on the left that make every doubling round one uniform banded
        # product; the stage maps e -> A_i e + c_i as homogeneous (n + 1)-matrices, scanned by the
        # same doubling, give the transition products P and the predicted error e (see _condense)
        self._offsets = [1 << k for k in range(max(N - 1, 1).bit_length()) if (1 << k) < N]
        pad = max(self._offsets[-1] - 1, 0) if self._offsets else 0
        width = (pad + N) * m
        self._Yb = np.zeros((N, n, width))
        self._Yb_diag = _block_view(self._Yb, pad * m, (N, n, m), (n * width + m, width, 1))
        self._G = self._Yb[:, :, pad * m :]  # (N, n, N m)
        self._G_rows = self._Yb.reshape(N * n, width)[:, pad * m :]  # (N n, N m)
        # doubling round s: rows i >= s, G_i[blocks i-2s+1..i-s] = P_i G_{i-s}[same blocks] (the
        # blocks G_{i-s} holds so far); the source and target bands never overlap
        self._bands = []
        for s_ in self._offsets:
            base = (pad + 1 - s_) * m  # column of block 1 - s in the padded row
            strides = (n * width + m, width, 1)
            source = _block_view(self._Yb, base, (N - s_, n, s_ * m), strides)
            target = _block_view(self._Yb, s_ * n * width + base, (N - s_, n, s_ * m), strides)
            self._bands.append((s_, source, target))
        self._T = np.zeros((N, n + 1, n + 1))
        self._T[:, n, n] = 1.0
        self._T_A, self._T_c, self._T_last = self._T[:, :n, :n], self._T[:, :n, n], self._T[:, n, :]
        self._unit_row = self._T[0, n, :].copy()

        # weights: W_i = Wh_i' Wh_i (Q for i < N, Qf for i = N), Wh_i (r, n) without the null space
        # of the weights (untracked states, e.g. input-lag states, add no rows to the Hessian product)
        def sqrt_psd(W: np.ndarray) -> np.ndarray:
            vals, vecs = np.linalg.eigh(W)
            keep = vals > 1e-14 * max(float(vals.max(initial=0.0)), 1e-300)
            return np.sqrt(vals[keep])[:, None] * vecs.T[keep]

        roots = sqrt_psd(p.Q), sqrt_psd(p.Qf)
        r = max(1, max(root.shape[0] for root in roots))
        Wh = np.zeros((N, r, n))
        Wh[:-1, : roots[0].shape[0]] = roots[0]
        Wh[-1, : roots[1].shape[0]] = roots[1]
        self._Wh = Wh
        self._WhT = np.ascontiguousarray(Wh.transpose(0, 2, 1))
        self._W = self._WhT @ Wh
        # diagonal weights (the usual case) select and scale rows instead of a batched product
        diagonal = all(np.count_nonzero(W - np.diag(np.diag(W))) == 0 for W in (p.Q, p.Qf))
        self._wdiag = None
        self._zsel: slice | np.ndarray = slice(None)
        if diagonal:
            wd = np.empty((N, n))
            wd[:] = np.sqrt(np.clip(np.diag(p.Q), 0.0, None))
            wd[-1] = np.sqrt(np.clip(np.diag(p.Qf), 0.0, None))
            weighted = np.flatnonzero(np.any(wd > 0.0, axis=0))
            if weighted.size == 0:
                weighted = np.arange(1)
            if weighted.size < n:
                contiguous = bool(np.all(np.diff(weighted) == 1))
                self._zsel = slice(int(weighted[0]), int(weighted[-1]) + 1) if contiguous else weighted
            wd = wd[:, weighted]
            self._wdiag = wd
            r = wd.shape[1]
            unit = np.all(wd == 1.0, axis=1)
            self._scaled_from = N if unit.all() else int(np.argmin(unit))  # leading unit stages
        else:
            self._Zg = np.zeros((N, n, Nm + 1))
        # Z = W^{1/2} [e | G] as block rows (N, r, 1 + N m); the Gauss-Newton Hessian is Z'Z. G is
        # block lower triangular: the rows of stages < b only reach the inputs of stages < b, so the
        # stages are cut into chunks of about 10 and each chunk's product covers its leading block
        # only (for many chunks about a third of the dense product's work)
        self._Z = np.zeros((N, r, Nm + 1))
        self._Haug = np.empty((Nm + 1, Nm + 1))
        bounds = np.linspace(0, N, max(1, round(N / 10)) + 1).round().astype(int)
        self._chunks = [
            (int(lo) * r, int(hi) * r, int(hi) * m + 1, np.empty((int(hi) * m + 1, int(hi) * m + 1)))
            for lo, hi in zip(bounds[:-2], bounds[1:-1], strict=True)
        ]
        self._last_rows = int(bounds[-2]) * r
        # input weights: R around u_rest, R_rate on differences (with / without the previous input)
        D = np.eye(Nm) - np.eye(Nm, k=-m)  # rows: u_k - u_{k-1}, first row u_0 (- u_prev)
        S = np.kron(np.eye(N), p.R_rate)
        Rblk = np.kron(np.eye(N), p.R)
        self._R_with_prev = Rblk + D.T @ S @ D
        D1 = D[m:]
        self._R_no_prev = Rblk + D1.T @ S[m:, m:] @ D1
        self._c_rest = Rblk @ np.tile(p.u_rest, N)
        self._lb = np.tile(p.u_min, N)
        self._ub = np.tile(p.u_max, N)
        self._span = np.maximum(self._ub - self._lb, 1.0)
        self._H = np.empty((Nm, Nm))
        if p.rate_limit is not None:
            self._D_full, self._D_inner = D, D1
            self._r_full, self._r_inner = np.tile(p.rate_limit, N), np.tile(p.rate_limit, N - 1)

    # ----------------------------------------------------------------- pieces
    def _condense(
        self,
        xbar: np.ndarray,
        ubar: np.ndarray,
        x_ref: np.ndarray,
        linearization: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
        from_stage_one: bool = False,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Linearise at (xbar, ubar) and condense into the buffers; returns (A, gaps).

        ``linearization`` is ``(F, A, B)`` at (xbar, ubar) when already evaluated.
        ``from_stage_one`` takes ``A_0 = I`` in the transition products (``P_i = A_i ... A_1``, for
        the preparation phase of :mod:`ssmpc.control.rti_split`; ``G`` does not depend on ``A_0``).

        Solves ``M [G | e] = [blockdiag(B) | c]`` (``Y_i = X_i + A_i Y_{i-1}``) by recursive
        doubling, ceil(log2 N) rounds of two batched products. Before the round with offset
        ``s``, row ``i`` of ``G`` holds its blocks ``i-s+1..i`` and ``T_i`` the homogeneous map
        of stages ``i-s+1..i`` (``[[P_i, t_i], [0, 1]]``, ``P_i = A_i ... A_{i-s+1}``); the round
        writes blocks ``i-2s+1..i-s`` as ``P_i G_{i-s}`` (assignment, so nothing is zeroed between
        calls) and scans ``T_i <- T_i T_{i-s}``. At the end ``t_i = e_i``.
        """
        N = self._N
        F, A, B = self._lin(xbar[:-1], ubar) if linearization is None else linearization
        self._Yb_diag[...] = B
        T, c = self._T, self._T_c
        self._T_A[...] = A
        if from_stage_one:
            self._T_A[0] = np.eye(self._n)
        self._T_last[...] = self._unit_row  # 0 * nan = nan: a non-finite call must not persist
        np.subtract(F, x_ref[1:], out=c)
        if N > 1:
            delta = xbar[1:-1] - x_ref[1:-1]
            c[1:] -= (A[1:] @ delta[:, :, None])[:, :, 0]
            n = self._n
            for s, source, target in self._bands:
                np.matmul(T[s:, :n, :n], source, out=target)
                np.matmul(T[s:], T[:-s], out=T[s:])  # in place: numpy buffers the overlap
        return A, F - xbar[1:]

    def _predict(self, du: np.ndarray) -> np.ndarray:
        """Predicted states minus the reference, G du + e, (N, n) for input steps du (N, m)."""
        pred = (self._G_rows @ du.reshape(-1)).reshape(self._N, self._n)
        pred += self._T_c
        return pred

    def _qp_data(self, ubar: np.ndarray, u_prev: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        N, m = self._N, self._m
        Nm = N * m
        Z = self._Z
        if self._wdiag is not None:
            sel = self._zsel
            Z[:, :, 0] = self._T_c[:, sel]
            Z[:, :, 1:] = self._G[:, sel]
            first = self._scaled_from  # stages before it have unit weights (e.g. Q = I, Qf = 5 I)
            if first < N:
                Z[first:] *= self._wdiag[first:, :, None]
        else:
            Zg = self._Zg
            Zg[:, :, 0] = self._T_c
            Zg[:, :, 1:] = self._G
            np.matmul(self._Wh, Zg, out=Z)
        Zr = Z.reshape(-1, Nm + 1)
        last = Zr[self._last_rows :]
        np.matmul(last.T, last, out=self._Haug)  # symmetric products: BLAS syrk
        for lo, hi, cols, buffer in self._chunks:
            chunk = Zr[lo:hi, :cols]
            np.matmul(chunk.T, chunk, out=buffer)
            self._Haug[:cols, :cols] += buffer
        Rw = self._R_no_prev if u_prev is None else self._R_with_prev
        H = np.add(self._Haug[1:, 1:], Rw, out=self._H)
        ub_flat = ubar.reshape(-1)
        h = self._Haug[1:, 0] + Rw @ ub_flat - self._c_rest
        if u_prev is not None:
            h[:m] -= self.problem.R_rate @ u_prev
        return H, h

    def _solve_qp(
        self,
        H: np.ndarray,
        h: np.ndarray,
        ubar: np.ndarray,
        u_prev: np.ndarray | None,
        active: np.ndarray | None,
        active_rows: np.ndarray | None,
    ) -> tuple[np.ndarray, QPStatus, int, np.ndarray, np.ndarray | None]:
        """QP in the input deviations; rate rows (N m of them, block k is u_k - u_{k-1}) if limited."""
        m = self._m
        ub_flat = ubar.reshape(-1)
        lb, ub = self._lb - ub_flat, self._ub - ub_flat
        if self.problem.rate_limit is None or (u_prev is None and self._N == 1):
            res = solve_box_qp(H, h, lb, ub, active, self.qp_max_iterations)
            return res.x, res.status, res.iterations, res.active, None
        if u_prev is None:
            C, r = self._D_inner, self._r_inner
            offset = C @ ub_flat
            rows_ws = None if active_rows is None else active_rows[m:]
        else:
            C, r = self._D_full, self._r_full
            offset = C @ ub_flat
            offset[:m] -= u_prev
            rows_ws = active_rows
        if rows_ws is None or not rows_ws.any():
            # often the rate limits are not binding: try the (fast, warm-started) box QP first
            res = solve_box_qp(H, h, lb, ub, active, self.qp_max_iterations)
            if res.ok and np.all(np.abs(C @ res.x + offset) <= r * (1.0 + 1e-12)):
                return res.x, res.status, res.iterations, res.active, np.zeros(self._N * m, np.int8)
        res = solve_qp(H, h, lb, ub, C, -r - offset, r - offset, active, rows_ws)
        rows = (
            res.active_rows if u_prev is not None else np.concatenate([np.zeros(m, np.int8), res.active_rows])
        )
        return res.x, res.status, res.iterations, res.active, rows

    def _merit(
        self, x: np.ndarray, u: np.ndarray, x_ref: np.ndarray, u_prev: np.ndarray | None, mu: float
    ) -> tuple[float, float]:
        gaps = self.problem.discrete.step(x[:-1], u) - x[1:]
        gap1 = float(np.abs(gaps).sum())
        return self.problem.cost(x, u, x_ref, u_prev) + mu * gap1, gap1

    def _merit_search(
        self,
        xbar: np.ndarray,
        ubar: np.ndarray,
        dx: np.ndarray,
        du: np.ndarray,
        x_ref: np.ndarray,
        u_prev: np.ndarray | None,
        mu: float,
        phi0: float,
        slope: float,
        alpha: float,
        smallest: float,
    ) -> tuple[float, bool, np.ndarray | None, np.ndarray | None]:
        """Backtracking (Armijo) on the l1 merit from ``alpha`` down to ``smallest``:
        (alpha, accepted, x, u); on failure the first step length not tried."""
        while alpha >= smallest:
            x_step = xbar.copy()
            x_step[1:] += alpha * dx
            u_step = ubar + alpha * du
            phi, _ = self._merit(x_step, u_step, x_ref, u_prev, mu)
            if phi <= phi0 + 1e-4 * alpha * min(slope, 0.0) + 1e-14 * max(1.0, abs(phi0)):
                return alpha, True, x_step, u_step
            alpha *= 0.5
        return alpha, False, None, None

    # ------------------------------------------------------------------ solve
    def solve(
        self,
        x0: np.ndarray,
        x_ref: np.ndarray,
        u_init: np.ndarray | None = None,
        x_init: np.ndarray | None = None,
        u_prev: np.ndarray | None = None,
        active_init: np.ndarray | None = None,
        check: bool = True,
        active_rows_init: np.ndarray | None = None,
    ) -> SQPResult:
        """Solve from state ``x0`` for the reference ``x_ref`` (N + 1, n).

        ``u_init`` (N, m) and ``x_init`` (N + 1, n) are the linearisation point (the shifted
        previous solution); missing, inputs start at ``u_rest`` and states at the rollout from
        ``x0``. ``u_prev`` is the input applied last (for ``R_rate`` and ``rate_limit``);
        ``active_init`` the previous QP's active set (and ``active_rows_init`` that of the rate rows).
        ``check=False`` skips input validation.
        """
        start = time.perf_counter()
        p = self.problem
        N, n, m = self._N, self._n, self._m
        if check:
            x0 = p.check_state(x0)
            x_ref = p.check_reference(x_ref)
            if u_prev is not None:
                u_prev = np.asarray(u_prev, dtype=float)
                if u_prev.shape != (m,) or not np.all(np.isfinite(u_prev)):
                    raise ValueError(f"`u_prev` must be a finite vector of {m}; received {u_prev!r}")
        if u_init is None:
            ubar = np.tile(p.u_rest, (N, 1))
        else:
            ubar = np.minimum(np.maximum(u_init, p.u_min), p.u_max)
            if ubar.shape != (N, m):
                raise ValueError(f"`u_init` must have shape {(N, m)}; received {ubar.shape}")
        if x_init is None:
            xbar = p.rollout(x0, ubar)
        else:
            xbar = np.array(x_init, dtype=float)
            if xbar.shape != (N + 1, n):
                raise ValueError(f"`x_init` must have shape {(N + 1, n)}; received {xbar.shape}")
        xbar[0] = x0
        if p.rate_limit is not None and u_prev is not None and check:
            if np.any(np.abs(u_prev - np.clip(u_prev, p.u_min, p.u_max)) > 0):
                raise ValueError(f"`u_prev` must lie within the bounds; received {u_prev.tolist()}")
        active = active_init
        active_rows = active_rows_init
        converged_mode = self.mode == "converged"
        iterations = self.max_iterations if converged_mode else self.rti_iterations
        status = SolveStatus.RTI_STEP if not converged_mode else SolveStatus.MAX_ITERATIONS
        qp_iterations = 0
        du = gaps = None
        mu = 0.0
        it = 0
        for it in range(1, iterations + 1):  # noqa: B007 (reported after the loop)
            A, gaps = self._condense(xbar, ubar, x_ref)
            H, h = self._qp_data(ubar, u_prev)
            du, qp_status, qp_it, active, active_rows = self._solve_qp(
                H, h, ubar, u_prev, active, active_rows
            )
            qp_iterations += qp_it
            if qp_status is not QPStatus.SOLVED and qp_status is not QPStatus.FALLBACK:
                status = SolveStatus.QP_FAILED
                break
            du = du.reshape(N, m)
            pred = self._predict(du)
            if not converged_mode:
                np.add(pred, x_ref[1:], out=xbar[1:])
                ubar += du
                continue
            x_new = pred + x_ref[1:]
            step_norm = float(np.abs(du).max())
            gap_norm = float(np.abs(gaps).max())
            dx = x_new - xbar[1:]
            # l1 merit: mu above the multipliers of the dynamics (M' lam = W (predicted error))
            werr = np.matmul(self._W, pred[:, :, None])
            if N > 1:
                np.negative(A[1:], out=self._MT_sub)
            lam = dtrsv(self._MT.T, werr.reshape(-1), lower=1, trans=1, diag=1)
            mu = max(mu, 4.0 * float(np.abs(lam).max()) + 1e-6)
            phi0, gap1 = self._merit(xbar, ubar, x_ref, u_prev, mu)
            # directional derivative of the merit along the step (the linearised gaps vanish)
            gx, gu = p.cost_gradient(xbar, ubar, x_ref, u_prev)
            slope = float((gx[1:] * dx).sum() + (gu * du).sum()) - mu * gap1
            alpha, accepted = 1.0, False
            scale = 1.0 + float(np.abs(ubar).max())
            if -slope <= 1e-12 * (1.0 + abs(phi0)) or step_norm <= 1e-7 * scale:
                # at this size the merit function is dominated by round-off; Gauss-Newton is in its
                # region of local convergence, take the full step
                x_try = xbar.copy()
                x_try[1:] += dx
                u_try = ubar + du
                accepted = True

            if not accepted:
                alpha, accepted, x_try, u_try = self._merit_search(
                    xbar, ubar, dx, du, x_ref, u_prev, mu, phi0, slope, 1.0, 0.5**3
                )
            if not accepted or alpha < 1.0:
                # single-shooting safeguard against the l1 merit's short steps (Maratos effect):
                # the step's inputs with the simulated states (no gaps), on the plain cost
                base_x = p.rollout(x0, ubar)
                base = p.cost(base_x, ubar, x_ref, u_prev)
                beta = 1.0
                while beta >= 1e-6 and (not accepted or beta > alpha):  # only a longer step helps
                    u_ss = np.minimum(np.maximum(ubar + beta * du, p.u_min), p.u_max)
                    x_ss = p.rollout(x0, u_ss)
                    c_ss = p.cost(x_ss, u_ss, x_ref, u_prev)
                    if c_ss < base - 1e-12 * max(1.0, abs(base)):
                        x_try, u_try, accepted, alpha = x_ss, u_ss, True, beta
                        break
                    beta *= 0.5
            if not accepted:
                alpha, accepted, x_try, u_try = self._merit_search(
                    xbar, ubar, dx, du, x_ref, u_prev, mu, phi0, slope, alpha, 1e-10
                )
            if not accepted:
                status = SolveStatus.LINE_SEARCH_FAILED
                break
            xbar, ubar = x_try, u_try
            if (
                alpha == 1.0
                and step_norm <= self.tol * scale
                and gap_norm <= self.tol * (1.0 + float(np.abs(xbar).max()))
            ):
                status = SolveStatus.SOLVED
                break
        return self._finish(
            xbar, ubar, status, it, qp_iterations, active, active_rows, du, gaps, start, x_ref, u_prev
        )

    def _finish(
        self,
        xbar: np.ndarray,
        ubar: np.ndarray,
        status: SolveStatus,
        it: int,
        qp_iterations: int,
        active: np.ndarray | None,
        active_rows: np.ndarray | None,
        du: np.ndarray | None,
        gaps: np.ndarray | None,
        start: float,
        x_ref: np.ndarray,
        u_prev: np.ndarray | None,
    ) -> SQPResult:
        """The result: inputs clipped to the box (``clipped`` when that mattered), non-finite -> rest."""
        p = self.problem
        N, m = self._N, self._m
        u_out = np.minimum(np.maximum(ubar, p.u_min), p.u_max)
        clipped = False
        if not np.isfinite(u_out.sum()):
            u_out = np.tile(p.u_rest, (N, 1))
            status = SolveStatus.NONFINITE
        elif (u_out != ubar).any():
            clipped = bool(np.abs(u_out - ubar).max() > 1e-9 * self._span.max())
        if active is None:
            active = np.zeros(N * m, np.int8)
        if active_rows is None:
            active_rows = np.zeros(N * m, np.int8)
        return SQPResult(
            u=u_out,
            x=xbar,
            status=status,
            iterations=it,
            qp_iterations=qp_iterations,
            clipped=clipped,
            active=active,
            active_rows=active_rows,
            last_step=du,
            last_gaps=gaps,
            solve_time_s=time.perf_counter() - start,
            x_ref=x_ref,
            u_prev=u_prev,
            problem=p,
        )
