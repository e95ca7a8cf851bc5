"""A compiled dual simplex for the small dense LPs the controller re-solves online (eq. 15).

The LP is that of ``setreps.lp.HighsModel``: min c^T v s.t. rl <= A v <= ru, lb <= v <= ub.
With the row activities w = A v as variables it reads [A, -I] (v, w) = 0 over the bounds
[lb; rl] <= (v, w) <= [ub; ru], and a basis is one status per variable (columns, then rows)
in HiGHS's encoding (``STATUS_*``), so a basis moves freely between HiGHS and this kernel.

The kernel is a fast path, never the last word. It starts from a given basis that must be
dual feasible (the optimal basis of a nearby LP with the same costs: the controller LP of the
nearest state solved before at the same step, ``setreps.lp.BasisMemory``), runs at most
``max_iter`` pivots of the bounded dual simplex (leaving row: largest primal infeasibility;
entering column: Harris's two-pass ratio test), and answers only "optimal": a start that is
not dual feasible, a singular basis, a row with no entering candidate (the LP may be
infeasible) or the pivot limit return their code and the caller asks HiGHS. The LPs have
tens of rows, so B^{-1} is kept dense and updated by each pivot (recomputed every REFRESH
pivots); the optimal point is returned only after its primal feasibility is checked here on
the point itself (A v against the row and column bounds, in double precision) and its dual
feasibility on the reduced costs (recomputed from a fresh inverse if the point fails). The
callers check the point against their constraints again.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: Basis status of a variable (HiGHS's ``HighsBasisStatus``): at its lower bound, basic, at its
#: upper bound, nonbasic and free at zero.
STATUS_LOWER, STATUS_BASIC, STATUS_UPPER, STATUS_ZERO = 0, 1, 2, 3
#: Result codes of ``dual_simplex``.
OPTIMAL, NOT_DUAL_FEASIBLE, SINGULAR, NO_ENTERING, ITERATION_LIMIT, BAD_BASIS, RESIDUAL = range(7)
CODES = ("optimal", "not dual feasible", "singular basis", "no entering column", "iteration limit",
         "bad basis", "residual")
#: A basis whose inverse solves B x_B = rhs or B^T y = c_B with a larger (relative) residual
#: counts as singular.
INVERSE_TOL = 1e-9
#: Pivots between two fresh inverses (in between, B^{-1} is updated by each pivot).
REFRESH = 64
#: Smallest |alpha_rj| accepted as a pivot in the ratio test.
PIVOT_TOL = 1e-9


@njit(cache=True)
def _inverse(B: np.ndarray) -> tuple[bool, np.ndarray]:
    """(ok, B^{-1}) by LAPACK; not ok if B is singular (its accuracy is checked by the
    residuals of the solutions computed with it, in ``_refresh``)."""
    n = B.shape[0]
    try:
        Binv = np.linalg.inv(B)
    except Exception:  # noqa: BLE001 (numba raises a bare LinAlgError for a singular matrix)
        return False, np.empty((n, n))
    return bool(np.all(np.isfinite(Binv))), np.ascontiguousarray(Binv)


@njit(cache=True)
def _accurate(B: np.ndarray, z: np.ndarray, b: np.ndarray) -> bool:
    """|B z - b| <= INVERSE_TOL (1 + |b|) entrywise, in the max norm."""
    return bool(np.abs(B @ z - b).max() <= INVERSE_TOL * (1.0 + np.abs(b).max())) if b.size else True


@njit(cache=True)
def _basis_matrix(At: np.ndarray, basic: np.ndarray) -> np.ndarray:
    """The columns ``basic`` of K = [A, -I]."""
    nv, nr = At.shape
    B = np.zeros((nr, nr))
    for k in range(nr):
        j = basic[k]
        if j < nv:
            B[:, k] = At[j]
        else:
            B[j - nv, k] = -1.0
    return B


@njit(cache=True)
def _refresh(At, basic, st, lo, hi, cost, x, d, tol):
    """A fresh B^{-1}, the basic solution x and the reduced costs d of the basis, in place;
    the code is OPTIMAL if the basis is dual feasible (fixed variables may have any sign)."""
    nv, nr = At.shape
    total = nv + nr
    B = _basis_matrix(At, basic)
    ok, Binv = _inverse(B)
    if not ok:
        return SINGULAR, Binv
    rhs = np.zeros(nr)  # x_B = -B^{-1} N x_N
    for j in range(total):
        s = st[j]
        if s == STATUS_BASIC:
            continue
        if s == STATUS_LOWER:
            x[j] = lo[j]
        elif s == STATUS_UPPER:
            x[j] = hi[j]
        elif s == STATUS_ZERO and lo[j] == -np.inf and hi[j] == np.inf:
            x[j] = 0.0
        else:
            return BAD_BASIS, Binv
        if not np.isfinite(x[j]):
            return BAD_BASIS, Binv
        if x[j] != 0.0:
            if j < nv:
                for i in range(nr):
                    rhs[i] -= At[j, i] * x[j]
            else:
                rhs[j - nv] += x[j]
    xB = Binv @ rhs
    cB = np.empty(nr)
    for k in range(nr):
        x[basic[k]] = xB[k]
        cB[k] = cost[basic[k]]
    y = cB @ Binv  # B^T y = c_B
    if not (_accurate(B, xB, rhs) and _accurate(B.T.copy(), y, cB)):
        return SINGULAR, Binv
    d[:nv] = cost[:nv] - At @ y  # d_j = c_j - K_j^T y
    d[nv:] = y
    for k in range(nr):
        d[basic[k]] = 0.0
    return (OPTIMAL if _dual_feasible(st, lo, hi, d, tol) else NOT_DUAL_FEASIBLE), Binv


@njit(cache=True)
def dual_simplex(c: np.ndarray, A: np.ndarray, rl: np.ndarray, ru: np.ndarray, lb: np.ndarray,
                 ub: np.ndarray, status: np.ndarray, max_iter: int, tol: float):
    """(code, v, status, pivots, y): the bounded dual simplex from ``status`` (see module
    docstring). ``tol`` is the primal and dual feasibility tolerance (absolute: the callers'
    rows are normalized). ``v``, the optimal ``status`` and the row duals ``y`` (HiGHS's
    convention: the reduced costs are c - A^T y) are meaningful only when code is OPTIMAL.
    B^{-1}, the point and the reduced costs are updated by each pivot (one pass over the
    matrix per pivot) and recomputed from scratch every REFRESH pivots (see the module
    docstring for when optimality is accepted)."""
    nr, nv = A.shape
    At = np.ascontiguousarray(A.T)
    total = nv + nr
    lo = np.concatenate((lb, rl))
    hi = np.concatenate((ub, ru))
    cost = np.zeros(total)
    cost[:nv] = c
    st = status.astype(np.int8)
    x = np.zeros(total)
    d = np.zeros(total)
    basic = np.empty(nr, np.int64)
    if st.size != total:
        return BAD_BASIS, x[:nv].copy(), st, 0, np.zeros(nr)
    count = 0
    for j in range(total):
        if st[j] == STATUS_BASIC:
            if count == nr:
                return BAD_BASIS, x[:nv].copy(), st, 0, np.zeros(nr)
            basic[count] = j
            count += 1
    if count != nr:
        return BAD_BASIS, x[:nv].copy(), st, 0, np.zeros(nr)
    code, Binv = _refresh(At, basic, st, lo, hi, cost, x, d, tol)
    if code != OPTIMAL:
        return code, x[:nv].copy(), st, 0, np.zeros(nr)
    pivots = 0
    since_refresh = 0
    alpha = np.zeros(total)
    move = np.zeros(total)
    while True:
        # leaving row: the largest primal infeasibility
        r = -1
        worst = tol
        for k in range(nr):
            j = basic[k]
            infeas = max(lo[j] - x[j], x[j] - hi[j])
            if infeas > worst:
                worst, r = infeas, k
        if r < 0 and (since_refresh == 0 or _dual_feasible(st, lo, hi, d, tol)):
            cB = np.empty(nr)
            for k in range(nr):
                cB[k] = cost[basic[k]]
            out = _certified(A, rl, ru, lb, ub, x, nv, st, pivots, tol, cB @ Binv)
            if out[0] == OPTIMAL or since_refresh == 0:
                return out
        if r < 0 or since_refresh >= REFRESH:
            code, Binv = _refresh(At, basic, st, lo, hi, cost, x, d, tol)  # accept on fresh data
            if code != OPTIMAL:
                return code, x[:nv].copy(), st, pivots, np.zeros(nr)
            since_refresh = 0
            continue
        if pivots == max_iter:
            return ITERATION_LIMIT, x[:nv].copy(), st, pivots, np.zeros(nr)
        rho = Binv[r].copy()
        leaving = basic[r]
        rise = x[leaving] < lo[leaving]  # x_r must rise to its lower bound (else fall to its upper)
        bound = lo[leaving] if rise else hi[leaving]
        # Harris pass 1: the largest dual step that keeps every reduced cost within tol/2 of its
        # sign; x_r changes by -alpha_j per unit move of the nonbasic x_j
        theta_max = np.inf
        alpha[:nv] = At @ rho  # alpha_j = K_j^T rho, K = [A, -I]
        alpha[nv:] = -rho
        for j in range(total):
            move[j] = 0.0
            a = alpha[j]
            if st[j] == STATUS_BASIC or lo[j] == hi[j] or abs(a) <= PIVOT_TOL:
                continue
            want = 1.0 if (a < 0.0) == rise else -1.0  # the move of x_j that helps x_r
            if (st[j] == STATUS_LOWER and want < 0.0) or (st[j] == STATUS_UPPER and want > 0.0):
                continue
            move[j] = want
            theta_max = min(theta_max, (max(d[j] * want, 0.0) + 0.5 * tol) / abs(a))
        if theta_max == np.inf:
            return NO_ENTERING, x[:nv].copy(), st, pivots, np.zeros(nr)
        # pass 2: among the columns within that step, the largest pivot
        q = -1
        for j in range(total):
            if move[j] != 0.0 and max(d[j] * move[j], 0.0) / abs(alpha[j]) <= theta_max:
                if q < 0 or abs(alpha[j]) > abs(alpha[q]):
                    q = j
        # dual update: d_j -= theta alpha_j, the leaving variable's reduced cost is -theta
        theta = d[q] / alpha[q]
        for j in range(total):
            if st[j] != STATUS_BASIC:
                d[j] -= theta * alpha[j]
        # primal update: x_q moves by t so that x_r reaches its bound; x_B changes by -w t
        if q < nv:
            w = Binv @ At[q]
        else:
            w = -Binv[:, q - nv]
        t = (x[leaving] - bound) / w[r]
        for k in range(nr):
            x[basic[k]] -= w[k] * t
        x[q] += t
        x[leaving] = bound
        d[q], d[leaving] = 0.0, -theta
        # B^{-1} <- E B^{-1} (product-form update)
        for col in range(nr):
            Binv[r, col] /= w[r]
        for i in range(nr):
            if i != r and w[i] != 0.0:
                f = w[i]
                for col in range(nr):
                    Binv[i, col] -= f * Binv[r, col]
        st[leaving] = STATUS_LOWER if rise else STATUS_UPPER
        st[q] = STATUS_BASIC
        basic[r] = q
        pivots += 1
        since_refresh += 1


@njit(cache=True)
def _dual_feasible(st: np.ndarray, lo: np.ndarray, hi: np.ndarray, d: np.ndarray, tol: float) -> bool:
    """The sign conditions of the reduced costs d (fixed variables may have any sign)."""
    for j in range(st.size):
        if st[j] == STATUS_BASIC or lo[j] == hi[j]:
            continue
        if ((st[j] == STATUS_LOWER and d[j] < -tol) or (st[j] == STATUS_UPPER and d[j] > tol)
                or (st[j] == STATUS_ZERO and abs(d[j]) > tol)):
            return False
    return True


@njit(cache=True)
def _certified(A, rl, ru, lb, ub, x, nv, st, it, tol, y):
    """OPTIMAL with the point if v = x[:nv] satisfies its bounds and rows within tol (in
    double precision, from v alone); RESIDUAL otherwise. ``y``: the row duals, passed on."""
    v = x[:nv].copy()
    viol = 0.0
    for j in range(nv):
        viol = max(viol, lb[j] - v[j], v[j] - ub[j])
    act = A @ v
    for i in range(act.size):
        viol = max(viol, rl[i] - act[i], act[i] - ru[i])
    return (OPTIMAL if viol <= tol else RESIDUAL), v, st, it, y


@njit(cache=True)
def nearest_row(keys: np.ndarray, count: int, key: np.ndarray) -> int:
    """The index of the row among the first ``count`` rows of ``keys`` nearest to ``key`` in
    the max norm (the recall of ``setreps.lp.BasisMemory``)."""
    best, best_dist = 0, np.inf
    for i in range(count):
        dist = 0.0
        for j in range(key.size):
            dist = max(dist, abs(keys[i, j] - key[j]))
        if dist < best_dist:
            best, best_dist = i, dist
    return best
