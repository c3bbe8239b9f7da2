"""Dense convex QPs for the condensed MPC: box bounds (the fast path) and general rows (rate limits).

* :func:`solve_box_qp` - ``min 1/2 v'Hv + h'v  s.t.  lb <= v <= ub`` by a warm-started primal-dual
  active-set method (PDAS, Hintermueller-Ito-Kunisch): guess the active bounds, solve the
  reduced linear system by Cholesky, update the guess from primal and dual infeasibility. From a
  good guess (the previous sampling instant's) it ends in one or two factorisations. If the
  guesses cycle or the iteration limit is hit it falls back to the Goldfarb-Idnani dual
  active-set method below, which terminates.
* :func:`solve_qp` - adds general rows ``cl <= C v <= cu`` (input-rate limits): the same
  warm-started PDAS on all rows (Schur complement of ``H``), falling back to
  :func:`solve_qp_dual`, the Goldfarb-Idnani dual active-set method.

Both return a :class:`QPResult`; the result always satisfies the box (clipped if the fallback
itself failed, flagged by ``status``).
"""

from __future__ import annotations

import dataclasses
import enum

import numpy as np
import scipy.linalg
from scipy.linalg.blas import dtrsv
from scipy.linalg.lapack import dpotrf, dpotrs

__all__ = ["QPStatus", "QPResult", "solve_box_qp", "solve_qp", "solve_qp_dual"]


class QPStatus(enum.StrEnum):
    SOLVED = "solved"
    FALLBACK = "solved_fallback"  # solved by the safe fallback after PDAS cycled
    MAX_ITERATIONS = "max_iterations"
    NOT_CONVEX = "not_convex"  # H not positive definite (on the free variables)
    FAILED = "failed"


@dataclasses.dataclass
class QPResult:
    x: np.ndarray
    status: QPStatus
    iterations: int
    #: per variable: -1 at the lower bound, +1 at the upper bound, 0 free
    active: np.ndarray
    #: per general row of :func:`solve_qp` (same coding); empty for box QPs
    active_rows: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int8))

    @property
    def ok(self) -> bool:
        return self.status in (QPStatus.SOLVED, QPStatus.FALLBACK)


def _chol_solve(H: np.ndarray, rhs: np.ndarray) -> np.ndarray | None:
    c, info = dpotrf(H, lower=0, clean=0, overwrite_a=0)
    if info != 0:
        return None
    x, info = dpotrs(c, rhs, lower=0)
    return x if info == 0 else None


def solve_box_qp(
    H: np.ndarray,
    h: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    active: np.ndarray | None = None,
    max_iterations: int = 30,
) -> QPResult:
    """Minimise ``1/2 v'Hv + h'v`` over ``lb <= v <= ub`` (``H`` symmetric positive definite).

    ``active`` is the warm-start guess (-1/0/+1 per variable, e.g. the previous solution's).
    """
    n = h.shape[0]
    if active is None or not active.any():
        # fast path: the unconstrained minimiser is often feasible
        sol = _chol_solve(H, -h)
        if sol is None:
            return QPResult(np.clip(np.zeros(n), lb, ub), QPStatus.NOT_CONVEX, 1, np.zeros(n, np.int8))
        if not np.isfinite(sol.sum()):
            return QPResult(np.clip(np.zeros(n), lb, ub), QPStatus.FAILED, 1, np.zeros(n, np.int8))
        if (sol >= lb).all() and (sol <= ub).all():
            return QPResult(sol, QPStatus.SOLVED, 1, np.zeros(n, np.int8))
        lower, upper = sol < lb, sol > ub  # the first PDAS update from the all-free guess
    else:
        lower, upper = active < 0, active > 0
    seen: set[bytes] = set()
    v = np.zeros(n)
    iteration = 0
    for iteration in range(1, max_iterations + 1):
        fixed = lower | upper
        v.fill(0.0)
        v[lower] = lb[lower]
        v[upper] = ub[upper]
        free = np.flatnonzero(~fixed)
        if free.size == n:
            sol = _chol_solve(H, -h)
            if sol is None:
                return QPResult(
                    np.clip(np.zeros(n), lb, ub), QPStatus.NOT_CONVEX, iteration, np.zeros(n, np.int8)
                )
            v[:] = sol
        elif free.size:
            rhs = (H @ v + h)[free]
            np.negative(rhs, out=rhs)
            sol = _chol_solve(H.take(free, axis=0).take(free, axis=1), rhs)  # faster than np.ix_
            if sol is None:
                break
            v[free] = sol
        grad = H @ v
        grad += h
        if not np.isfinite(grad.sum()):
            return QPResult(np.clip(np.zeros(n), lb, ub), QPStatus.FAILED, iteration, np.zeros(n, np.int8))
        new_lower = lower & (grad > 0)
        new_lower |= v < lb
        new_upper = upper & (grad < 0)
        new_upper |= v > ub
        if not ((new_lower ^ lower) | (new_upper ^ upper)).any():
            state = new_upper.view(np.int8) - new_lower.view(np.int8)
            return QPResult(v, QPStatus.SOLVED, iteration, state)
        if iteration > 2:
            key = np.packbits(np.concatenate([new_lower, new_upper])).tobytes()
            if key in seen:
                break
            seen.add(key)
        lower, upper = new_lower, new_upper
    # PDAS cycled: a primal active-set method from its last guess (one bound at a time, the
    # objective falls at every step), usually a few factorisations away from the solution
    primal = _primal_box_qp(H, h, lb, ub, v, lower, upper, max_iterations=4 * n)
    if primal is not None:
        x, state, steps = primal
        return QPResult(x, QPStatus.FALLBACK, iteration + steps, state)
    # safe fallback: the Goldfarb-Idnani dual active-set method (finite, no cycling)
    res = solve_qp_dual(H, h, lb, ub, np.zeros((0, n)), np.zeros(0), np.zeros(0))
    if res.status is not QPStatus.SOLVED:
        return QPResult(np.clip(v, lb, ub), QPStatus.FAILED, iteration + res.iterations, np.zeros(n, np.int8))
    return QPResult(res.x, QPStatus.FALLBACK, iteration + res.iterations, res.active)


def _primal_box_qp(
    H: np.ndarray,
    h: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    start: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    max_iterations: int,
) -> tuple[np.ndarray, np.ndarray, int] | None:
    """Primal active-set method for the box QP from the guess ``lower``/``upper`` and the point
    ``start`` (clipped into the box): Newton steps on the free variables, stopped at the first
    bound they hit (which joins the working set); at a subspace minimiser the bound with the most
    negative multiplier leaves it. None when it does not finish within ``max_iterations``
    (the caller falls back to the dual method) or a factorisation fails."""
    n = h.shape[0]
    lower, upper = lower.copy(), upper.copy()
    upper &= ~lower
    x = np.clip(np.where(np.isfinite(start), start, 0.0), lb, ub)
    x[lower], x[upper] = lb[lower], ub[upper]
    scale = 1.0 + float(np.abs(h).max()) + float(np.abs(H).max()) * float(np.abs(x).max())
    at_minimiser = False  # after a full Newton step x minimises over the free variables
    for iteration in range(1, max_iterations + 1):
        g = H @ x + h
        if not at_minimiser:
            free = np.flatnonzero(~(lower | upper))
            p = np.zeros(n)
            if free.size:
                step = _chol_solve(H.take(free, axis=0).take(free, axis=1), -g[free])
                if step is None or not np.isfinite(step.sum()):
                    return None
                p[free] = step
            with np.errstate(divide="ignore", invalid="ignore"):
                room = np.where(p < 0, (lb - x) / p, np.where(p > 0, (ub - x) / p, np.inf))
            blocking = int(np.argmin(room))
            alpha = min(1.0, max(0.0, float(room[blocking])))
            x += alpha * p
            if alpha < 1.0:
                if p[blocking] < 0:
                    x[blocking], lower[blocking] = lb[blocking], True
                else:
                    x[blocking], upper[blocking] = ub[blocking], True
            else:
                at_minimiser = True
            continue
        # a subspace minimiser: the fixed bounds' multipliers are the gradient (>= 0 at a lower
        # bound, <= 0 at an upper one)
        wrong = np.where(lower, -g, 0.0) + np.where(upper, g, 0.0)
        worst = int(np.argmax(wrong))
        if wrong[worst] <= 1e-12 * scale:
            state = upper.view(np.int8) - lower.view(np.int8)
            return x, state, iteration
        lower[worst] = upper[worst] = False
        at_minimiser = False
    return None


def solve_qp_dual(
    H: np.ndarray,
    h: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    C: np.ndarray,
    cl: np.ndarray,
    cu: np.ndarray,
    max_iterations: int | None = None,
) -> QPResult:
    """Minimise ``1/2 v'Hv + h'v`` over ``lb <= v <= ub`` and ``cl <= C v <= cu``.

    Goldfarb-Idnani dual active-set method (the method of ``quadprog``): starts at the
    unconstrained minimum and adds the most violated constraint one at a time, staying dual
    feasible; it needs no feasible start, and reports infeasibility. The QR factorisation of
    the active constraints is updated by column inserts/deletes (``scipy.linalg.qr_insert``).
    It is used with rate limits and as the box solver's fallback.
    """
    n = h.shape[0]
    eye = np.eye(n)
    A = np.vstack([eye, -eye, C, -C])  # rows a_i' v >= b_i
    b = np.concatenate([lb, -ub, cl, -cu])
    finite = np.isfinite(b)
    A, b = A[finite], b[finite]
    if not (np.isfinite(H.sum()) and np.isfinite(h.sum())):
        return QPResult(np.clip(np.zeros(n), lb, ub), QPStatus.FAILED, 0, np.zeros(n, np.int8))
    try:
        L = scipy.linalg.cholesky(H, lower=True)
    except np.linalg.LinAlgError:
        return QPResult(np.clip(np.zeros(n), lb, ub), QPStatus.NOT_CONVEX, 0, np.zeros(n, np.int8))
    Linv = scipy.linalg.solve_triangular(L, eye, lower=True)
    V = Linv @ A.T  # columns L^{-1} a_i
    v = -(Linv.T @ (Linv @ h))
    scale = 1.0 + np.abs(b).max(initial=0.0)
    tol = 1e-11 * scale
    active: list[int] = []
    mult = np.zeros(0)
    VT = np.ascontiguousarray(V.T)  # rows: L^{-1} a_i
    # QR of the active columns V[:, active] = Qm Rm, updated by column inserts and deletes
    Qm, Rm = eye, np.zeros((n, 0))
    limit = max_iterations if max_iterations is not None else 10 * (A.shape[0] + n)
    status = QPStatus.MAX_ITERATIONS
    iteration = 0
    while iteration < limit:
        iteration += 1
        slack = A @ v - b
        j = int(np.argmin(slack))
        if slack[j] >= -tol:
            status = QPStatus.SOLVED
            break
        plus = np.append(mult, 0.0)
        added = False
        while iteration < limit and not added:
            q = len(active)
            Rq = Rm[:q, :q]
            d = VT[j] @ Qm
            z = Linv.T @ (Qm[:, q:] @ d[q:])
            r = dtrsv(Rq, d[:q], lower=0) if q else np.zeros(0)
            t1, k = np.inf, -1
            if q:
                pos = r > 1e-14
                if pos.any():
                    ratios = np.where(pos, plus[:q] / np.where(pos, r, 1.0), np.inf)
                    k = int(np.argmin(ratios))
                    t1 = float(ratios[k])
            az = float(A[j] @ z)
            t2 = (
                np.inf
                if float(z @ z) <= 1e-28 * max(1.0, float(v @ v)) or az <= 0
                else float(-(A[j] @ v - b[j]) / az)
            )
            t = min(t1, t2)
            if not np.isfinite(t):
                return QPResult(np.clip(v, lb, ub), QPStatus.FAILED, iteration, np.zeros(n, np.int8))
            if np.isfinite(t2):
                v = v + t * z
            plus[:q] -= t * r
            plus[q] += t
            if t2 <= t1:
                active.append(j)
                mult = plus
                added = True
                if q == 0:
                    Qm, Rm = np.linalg.qr(V[:, [j]], mode="complete")
                else:
                    Qm, Rm = scipy.linalg.qr_insert(Qm, Rm, VT[j], q, which="col", check_finite=False)
            else:
                active.pop(k)
                plus = np.delete(plus, k)
                iteration += 1
                if q == 1:
                    Qm, Rm = eye, np.zeros((n, 0))
                else:
                    Qm, Rm = scipy.linalg.qr_delete(Qm, Rm, k, which="col", check_finite=False)
    v = np.clip(v, lb, ub)
    working = np.flatnonzero(finite)[active].tolist() if active else []
    state, row_state = _states_from_rows(working, n, C.shape[0])
    return QPResult(v, status, iteration, state, row_state)


def _states_from_rows(working: list[int], n: int, p: int) -> tuple[np.ndarray, np.ndarray]:
    """Active-set coding of working rows of [I; -I; C; -C] (-1 lower, +1 upper)."""
    state, row_state = np.zeros(n, np.int8), np.zeros(p, np.int8)
    for i in working:
        if i < n:
            state[i] = -1
        elif i < 2 * n:
            state[i - n] = 1
        elif i < 2 * n + p:
            row_state[i - 2 * n] = -1
        else:
            row_state[i - 2 * n - p] = 1
    return state, row_state


def _solve_qp_primal(
    H: np.ndarray,
    h: np.ndarray,
    A: np.ndarray,
    b: np.ndarray,
    warm: np.ndarray,
    max_iterations: int,
) -> tuple[np.ndarray, list[int], int] | None:
    """Primal active-set method (Nocedal & Wright, Alg. 16.3) on ``A v >= b`` from ``v = 0``.

    The working rows' Schur complement ``S = A_W H^{-1} A_W'`` is kept as a Cholesky factor,
    extended by one row when a constraint is added (recomputed when one is dropped).
    ``warm`` flags rows to start in the working set (kept if tight at 0 and independent).
    Returns (v, working rows, iterations), or None when ``v = 0`` is infeasible, a row is
    dependent or the iteration limit is hit (the caller falls back to the dual method).
    """
    n = h.shape[0]
    scale = 1.0 + np.abs(b).max(initial=0.0)
    tol = 1e-10 * scale
    if (b > tol).any():
        return None  # v = 0 is infeasible
    c, info = dpotrf(H, lower=0, clean=0, overwrite_a=0)
    if info != 0:
        return None
    working: list[int] = []
    Y = np.zeros((n, 0))  # H^{-1} A_W'
    LS = np.zeros((0, 0))  # lower Cholesky factor of A_W H^{-1} A_W'

    def add(i: int) -> bool:
        nonlocal Y, LS
        y, _ = dpotrs(c, A[i], lower=0)
        k = len(working)
        s_new = A[working] @ y if k else np.zeros(0)
        l_new = dtrsv(LS, s_new, lower=1) if k else np.zeros(0)
        d2 = float(A[i] @ y) - float(l_new @ l_new)
        if d2 <= 1e-12 * max(float(A[i] @ y), 1e-300):
            return False  # (nearly) dependent on the working rows
        grown = np.zeros((k + 1, k + 1))
        grown[:k, :k] = LS
        grown[k, :k] = l_new
        grown[k, k] = np.sqrt(d2)
        LS = grown
        Y = np.column_stack([Y, y])
        working.append(i)
        return True

    def drop(j: int) -> bool:
        nonlocal Y, LS
        working.pop(j)
        Y = np.delete(Y, j, axis=1)
        if not working:
            LS = np.zeros((0, 0))
            return True
        factor, info = dpotrf(A[working] @ Y, lower=1, clean=1, overwrite_a=0)
        LS = factor
        return info == 0

    start = [int(i) for i in np.flatnonzero(warm & (np.abs(b) <= tol))]
    if start:
        Y0, _ = dpotrs(c, A[start].T.copy(), lower=0)
        factor, info = dpotrf(A[start] @ Y0, lower=1, clean=1, overwrite_a=0)
        if info == 0:
            working[:], Y, LS = start, Y0, factor
        else:
            for i in start:
                add(i)  # one at a time: dependent warm rows are left out
    v = np.zeros(n)
    at_minimum = False
    for iteration in range(1, max_iterations + 1):
        g = H @ v + h
        Hg, _ = dpotrs(c, g, lower=0)
        if working:
            rhs = A[working] @ Hg
            lam = dtrsv(LS, dtrsv(LS, rhs, lower=1), lower=1, trans=1)
            step = Y @ lam - Hg
        else:
            lam, step = np.zeros(0), -Hg
        if at_minimum or np.abs(step).max(initial=0.0) <= 1e-12 * (1.0 + np.abs(v).max(initial=0.0)):
            if lam.size == 0 or lam.min() >= -1e-12 * (1.0 + np.abs(lam).max()):
                return v, working, iteration
            if not drop(int(np.argmin(lam))):
                return None
            at_minimum = False
            continue
        Ap = A @ step
        slack = A @ v - b
        blocking_rows = Ap < -1e-14 * (1.0 + np.abs(Ap).max())
        blocking_rows[working] = False
        alpha, blocking = 1.0, -1
        if blocking_rows.any():
            idx = np.flatnonzero(blocking_rows)
            ratios = np.maximum(slack[idx], 0.0) / -Ap[idx]
            for k in np.argsort(ratios):
                if ratios[k] >= 1.0:
                    break
                # a row (numerically) dependent on the working rows is skipped: a_i' step ~ 0
                if add(int(idx[k])):
                    alpha, blocking = float(ratios[k]), int(idx[k])
                    break
        v = v + alpha * step
        at_minimum = blocking < 0
    return None


def solve_qp(
    H: np.ndarray,
    h: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    C: np.ndarray,
    cl: np.ndarray,
    cu: np.ndarray,
    active: np.ndarray | None = None,
    active_rows: np.ndarray | None = None,
    max_iterations: int = 300,
) -> QPResult:
    """Minimise ``1/2 v'Hv + h'v`` over ``lb <= v <= ub`` and ``cl <= C v <= cu``.

    Primal active-set method from ``v = 0`` (feasible when the linearisation point is, as in
    the SQP), warm-started with the working set ``active`` (per variable) and ``active_rows``
    (per row of ``C``); each iteration solves the equality-constrained QP of the working rows
    through the Schur complement of ``H``. When ``v = 0`` is infeasible, the working rows are
    dependent or the limit is hit, it falls back to :func:`solve_qp_dual` (Goldfarb-Idnani),
    which needs no feasible start and terminates.
    """
    n, p = h.shape[0], C.shape[0]
    if not (np.isfinite(H.sum()) and np.isfinite(h.sum())):
        return QPResult(
            np.clip(np.zeros(n), lb, ub), QPStatus.FAILED, 0, np.zeros(n, np.int8), np.zeros(p, np.int8)
        )
    eye = np.eye(n)
    A = np.vstack([eye, -eye, C, -C])  # rows a_i' v >= b_i
    b = np.concatenate([lb, -ub, cl, -cu])
    warm = np.zeros(2 * (n + p), bool)
    if active is not None:
        warm[:n] = active < 0
        warm[n : 2 * n] = active > 0
    if active_rows is not None:
        warm[2 * n : 2 * n + p] = active_rows < 0
        warm[2 * n + p :] = active_rows > 0
    iteration = 0
    if np.all(np.isfinite(b)):
        out = _solve_qp_primal(H, h, A, b, warm, max_iterations)
        if out is not None:
            v, working, iteration = out
            state, row_state = _states_from_rows(working, n, p)
            return QPResult(np.clip(v, lb, ub), QPStatus.SOLVED, iteration, state, row_state)
    res = solve_qp_dual(H, h, lb, ub, C, cl, cu)
    status = QPStatus.FALLBACK if res.status is QPStatus.SOLVED else res.status
    return QPResult(res.x, status, iteration + res.iterations, res.active, res.active_rows)
