"""A compiled dual simplex for small dense LPs re-solved many times from nearby bases.

The LP is that of ``setreps.lp.model.HighsModel``: min c^T v s.t. rl <= A v <= ru, lb <= v <= ub.
With the row activities w = A v as variables it reads [A, -I] (v, w) = 0 over the bounds
[lb; rl] <= (v, w) <= [ub; ru], and a basis is one status per variable (columns, then rows)
in HiGHS's encoding (``STATUS_*``), so a basis moves freely between HiGHS and this kernel.

The kernel is a fast path, never the last word. It starts from a given basis that must be
dual feasible (e.g. the optimal basis of a nearby LP with the same costs), runs at most
``max_iter`` pivots of the bounded dual simplex (leaving row: dual steepest edge, with the
exact weights ||e_r^T B^{-1}||^2 of the explicit inverse; entering column: Harris's two-pass
ratio test), and answers only "optimal": a start that is not dual feasible, a singular basis,
a row with no entering candidate (the LP may be infeasible) or the pivot limit return their
code and the caller asks HiGHS. The LPs have tens of rows, so B^{-1} is kept dense and
updated by each pivot (recomputed every REFRESH updates). The inverse of the optimal basis is
returned with it, so that the next solve from that basis skips the O(m^3) inversion (the
largest cost of a call that needs few pivots): columns of A changed in between (``volatile``)
are put back by column replacements, and the inverse is used only after it solves the basis's
two systems to INVERSE_TOL. The optimal point is returned only after its primal feasibility
is checked here on the point itself (A v against the row and column bounds, in double
precision) and its dual feasibility on the reduced costs (recomputed from a fresh inverse if
the point fails). The callers check the point against their constraints again.

Two entry points: ``dual_simplex`` (Python) returns a ``DualSimplexResult``;
``dual_simplex_kernel`` (compiled) returns the same fields as a tuple, for compiled callers.
Both take the LP as the tuple (c, A, rl, ru, lb, ub) of C-contiguous float arrays.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from ..accurate import gamma

#: Basis status of a variable (HiGHS's ``HighsBasisStatus``): at its lower bound, basic, at its
#: upper bound, nonbasic and free at zero.
STATUS_LOWER, STATUS_BASIC, STATUS_UPPER, STATUS_ZERO = 0, 1, 2, 3
#: Result codes of ``dual_simplex``.
OPTIMAL, NOT_DUAL_FEASIBLE, SINGULAR, NO_ENTERING, ITERATION_LIMIT, BAD_BASIS, RESIDUAL, NO_START = range(8)
CODES = ("optimal", "not dual feasible", "singular basis", "no entering column", "iteration limit",
         "bad basis", "residual", "no start")
#: A basis whose inverse solves B x_B = rhs or B^T y = c_B with a larger (relative) residual
#: counts as singular.
INVERSE_TOL = 1e-9
#: Pivots between two fresh inverses (in between, B^{-1} is updated by each pivot).
REFRESH = 256
#: Smallest |alpha_rj| accepted as a pivot in the ratio test.
PIVOT_TOL = 1e-9
#: The start's inverse and changed columns of a start without a stored inverse.
NO_INVERSE = np.zeros((0, 0))
NO_COLUMNS = np.zeros(0, np.int64)


@njit(cache=True)
def _inverse(B: np.ndarray) -> tuple[bool, np.ndarray]:
    """(ok, B^{-1}) by LAPACK; not ok if B is singular (its accuracy is checked by the
    residuals of the solutions computed with it, in ``_point_and_duals``)."""
    n = B.shape[0]
    try:
        Binv = np.linalg.inv(B)
    except Exception:  # noqa: BLE001 (numba raises a bare LinAlgError for a singular matrix)
        return False, np.empty((n, n))
    return bool(np.all(np.isfinite(Binv))), np.ascontiguousarray(Binv)


@njit(cache=True)
def _basis_matrix(A: np.ndarray, basic: np.ndarray) -> np.ndarray:
    """The columns ``basic`` of K = [A, -I]."""
    nr, nv = A.shape
    B = np.zeros((nr, nr))
    for k in range(nr):
        j = basic[k]
        if j < nv:
            B[:, k] = A[:, j]
        else:
            B[j - nv, k] = -1.0
    return B


@njit(cache=True)
def _refresh(A, basic, st, lo, hi, cost, x, d, tol):
    """A fresh B^{-1}, the basic solution x and the reduced costs d of the basis, in place;
    the code is OPTIMAL if the basis is dual feasible (fixed variables may have any sign)."""
    B = _basis_matrix(A, basic)
    ok, Binv = _inverse(B)
    if not ok:
        return SINGULAR, Binv
    return _point_and_duals(A, Binv, basic, st, lo, hi, cost, x, d, tol), Binv


@njit(cache=True)
def _resume(A, basic, st, lo, hi, cost, x, d, tol, Binv0, age, volatile):
    """(code, B^{-1}, age) as ``_refresh`` gives them, from ``Binv0``: the inverse of this
    basis after ``age`` product-form updates, when the columns ``volatile`` of A may have held
    other values. Each basic volatile column is put back in place by a column replacement
    (the product-form update of a pivot, B^{-1} <- E B^{-1}), and the inverse is accepted only
    if it solves both systems of the basis to INVERSE_TOL. It is recomputed (age 0) if it has
    no rows, if it would be older than REFRESH updates, if a replacement is near singular or
    if it fails that check."""
    nr = basic.size
    if Binv0.shape[0] == nr and Binv0.shape[1] == nr and age + volatile.size <= REFRESH:
        Binv = Binv0.copy()
        usable = True
        for j in volatile:
            if st[j] != STATUS_BASIC:
                continue
            k = 0
            while basic[k] != j:
                k += 1
            w = Binv @ np.ascontiguousarray(A[:, j])
            if abs(w[k]) <= PIVOT_TOL * max(1.0, np.abs(w).max()):
                usable = False
                break
            _replace(Binv, w, k)
            age += 1
        if usable:
            code = _point_and_duals(A, Binv, basic, st, lo, hi, cost, x, d, tol)
            if code != SINGULAR:
                return code, Binv, age
    code, Binv = _refresh(A, basic, st, lo, hi, cost, x, d, tol)
    return code, Binv, 0


@njit(cache=True)
def _row_times(rho: np.ndarray, A: np.ndarray, out: np.ndarray) -> None:
    """out[:nv] = rho @ A, over the nonzeros of rho (a row of B^{-1}, often sparse)."""
    nr, nv = A.shape
    for j in range(nv):
        out[j] = 0.0
    for i in range(nr):
        f = rho[i]
        if f != 0.0:
            for j in range(nv):
                out[j] += f * A[i, j]


@njit(cache=True)
def _inverse_times(Binv: np.ndarray, a: np.ndarray) -> np.ndarray:
    """B^{-1} a, over the nonzeros of a (a column of A)."""
    nr = a.size
    idx = np.empty(nr, np.int64)
    count = 0
    for i in range(nr):
        if a[i] != 0.0:
            idx[count] = i
            count += 1
    w = np.empty(nr)
    for k in range(nr):
        acc = 0.0
        for t in range(count):
            acc += Binv[k, idx[t]] * a[idx[t]]
        w[k] = acc
    return w


@njit(cache=True)
def _replace(Binv: np.ndarray, w: np.ndarray, r: int) -> None:
    """B^{-1} <- E B^{-1} in place, for B with its column r replaced by a column a whose
    w = B^{-1} a (the product-form update of a pivot on w[r]), over the nonzeros of row r."""
    nr = w.size
    cols = np.empty(nr, np.int64)
    count = 0
    for col in range(nr):
        if Binv[r, col] != 0.0:
            Binv[r, col] /= w[r]
            cols[count] = col
            count += 1
    for i in range(nr):
        if i != r and w[i] != 0.0:
            f = w[i]
            for t in range(count):
                Binv[i, cols[t]] -= f * Binv[r, cols[t]]


@njit(cache=True)
def _point_and_duals(A, Binv, basic, st, lo, hi, cost, x, d, tol):
    """The basic solution x and the reduced costs d of the basis B (columns ``basic`` of
    [A, -I]) from its inverse Binv, in place. SINGULAR if Binv does not solve B x_B = rhs and
    B^T y = c_B to INVERSE_TOL (checked as K x = 0 and d_B = 0, without forming B), BAD_BASIS
    if a nonbasic status is not at a finite bound (or free at zero), else OPTIMAL or
    NOT_DUAL_FEASIBLE by the signs of d."""
    nr, nv = A.shape
    total = nv + nr
    for j in range(total):  # x_N: at their bounds (or free at zero)
        s = st[j]
        if s == STATUS_BASIC:
            x[j] = 0.0
        elif s == STATUS_LOWER:
            x[j] = lo[j]
        elif s == STATUS_UPPER:
            x[j] = hi[j]
        elif s == STATUS_ZERO and lo[j] == -np.inf and hi[j] == np.inf:
            x[j] = 0.0
        else:
            return BAD_BASIS
        if not np.isfinite(x[j]):
            return BAD_BASIS
    rhs = x[nv:] - A @ x[:nv]  # x_B = -B^{-1} N x_N, K = [A, -I]
    xB = Binv @ rhs
    cB = np.empty(nr)
    for k in range(nr):
        x[basic[k]] = xB[k]
        cB[k] = cost[basic[k]]
    y = cB @ Binv  # B^T y = c_B
    d[:nv] = cost[:nv] - y @ A  # d_j = c_j - K_j^T y
    d[nv:] = y
    # the residuals of both systems: K x = 0 (B x_B = rhs), and d_B = c_B - B^T y = 0
    scale = 1.0 + np.abs(rhs).max() if nr else 1.0
    if np.abs(A @ x[:nv] - x[nv:]).max() > INVERSE_TOL * scale:
        return SINGULAR
    scale = 1.0 + np.abs(cB).max() if nr else 1.0
    for k in range(nr):
        if abs(d[basic[k]]) > INVERSE_TOL * scale:
            return SINGULAR
        d[basic[k]] = 0.0
    return OPTIMAL if _dual_feasible(st, lo, hi, d, tol) else NOT_DUAL_FEASIBLE


@njit(cache=True)
def dual_simplex_kernel(lp, start, max_iter: int, tol: float):
    """The fields of ``DualSimplexResult`` as a tuple: the bounded dual simplex on the LP
    ``lp`` = (c, A, rl, ru, lb, ub) from ``start`` = (status, inverse, age, volatile) (see the
    module docstring). ``tol`` is the primal and dual feasibility tolerance (absolute: the
    callers' rows are normalized). ``inverse`` is B^{-1} of the start (what an earlier call
    returned for it, ``age`` updates old; no rows: none) and ``volatile`` lists the columns of
    A that may have changed since (see ``_resume``). B^{-1}, the point and the reduced costs
    are updated by each pivot (one pass over the matrix per pivot) and recomputed from
    scratch every REFRESH updates."""
    c, A, rl, ru, lb, ub = lp
    status, inverse, age, volatile = start
    nr, nv = A.shape
    A = np.ascontiguousarray(A)
    total = nv + nr
    lo = np.concatenate((lb, rl))
    hi = np.concatenate((ub, ru))
    cost = np.zeros(total)
    cost[:nv] = c
    st = status.astype(np.int8)
    x = np.zeros(total)
    d = np.zeros(total)
    basic = np.empty(nr, np.int64)
    none = np.zeros((0, 0))
    if st.size != total:
        return BAD_BASIS, x[:nv].copy(), st, 0, np.zeros(nr), none, 0
    count = 0
    for j in range(total):
        if st[j] == STATUS_BASIC:
            if count == nr:
                return BAD_BASIS, x[:nv].copy(), st, 0, np.zeros(nr), none, 0
            basic[count] = j
            count += 1
    if count != nr:
        return BAD_BASIS, x[:nv].copy(), st, 0, np.zeros(nr), none, 0
    code, Binv, since_refresh = _resume(A, basic, st, lo, hi, cost, x, d, tol, inverse, age, volatile)
    if code != OPTIMAL:
        return code, x[:nv].copy(), st, 0, np.zeros(nr), none, 0
    pivots = 0
    alpha = np.zeros(total)
    move = np.zeros(total)
    while True:
        # leaving row: dual steepest edge, the largest infeas_k^2 / ||e_k^T B^{-1}||^2
        r = -1
        worst = 0.0
        for k in range(nr):
            j = basic[k]
            infeas = max(lo[j] - x[j], x[j] - hi[j])
            if infeas > tol:
                weight = 0.0
                for col in range(nr):
                    weight += Binv[k, col] * Binv[k, col]
                score = infeas * infeas / weight
                if score > worst:
                    worst, r = score, k
        if r < 0 and (since_refresh == 0 or _dual_feasible(st, lo, hi, d, tol)):
            cB = np.empty(nr)
            for k in range(nr):
                cB[k] = cost[basic[k]]
            out = _certified(A, rl, ru, lb, ub, x, nv, st, pivots, tol, cB @ Binv)
            if out[0] == OPTIMAL or since_refresh == 0:  # B^{-1}'s rows in the order of the statuses
                return out[0], out[1], out[2], out[3], out[4], Binv[np.argsort(basic)], since_refresh
        if r < 0 or since_refresh >= REFRESH:
            code, Binv = _refresh(A, basic, st, lo, hi, cost, x, d, tol)  # accept on fresh data
            if code != OPTIMAL:
                return code, x[:nv].copy(), st, pivots, np.zeros(nr), none, 0
            since_refresh = 0
            continue
        if pivots == max_iter:
            return ITERATION_LIMIT, x[:nv].copy(), st, pivots, np.zeros(nr), none, 0
        rho = Binv[r].copy()
        leaving = basic[r]
        rise = x[leaving] < lo[leaving]  # x_r must rise to its lower bound (else fall to its upper)
        bound = lo[leaving] if rise else hi[leaving]
        _row_times(rho, A, alpha)  # alpha_j = K_j^T rho, K = [A, -I]
        alpha[nv:] = -rho
        q = _entering(alpha, st, lo, hi, d, move, rise, abs(x[leaving] - bound), tol)
        if q < 0:
            return NO_ENTERING, x[:nv].copy(), st, pivots, np.zeros(nr), none, 0
        _flip(A, Binv, basic, st, lo, hi, x, move)
        # dual update: d_j -= theta alpha_j, the leaving variable's reduced cost is -theta
        theta = d[q] / alpha[q]
        for j in range(total):
            if st[j] != STATUS_BASIC:
                d[j] -= theta * alpha[j]
        # primal update: x_q moves by t so that x_r reaches its bound; x_B changes by -w t
        if q < nv:
            w = _inverse_times(Binv, np.ascontiguousarray(A[:, q]))
        else:
            w = -Binv[:, q - nv]
        t = (x[leaving] - bound) / w[r]
        for k in range(nr):
            x[basic[k]] -= w[k] * t
        x[q] += t
        x[leaving] = bound
        d[q], d[leaving] = 0.0, -theta
        _replace(Binv, w, r)
        st[leaving] = STATUS_LOWER if rise else STATUS_UPPER
        st[q] = STATUS_BASIC
        basic[r] = q
        pivots += 1
        since_refresh += 1


@njit(cache=True)
def _entering(alpha, st, lo, hi, d, move, rise, slope, tol) -> int:
    """The entering column of the pivot on the leaving row whose pivot row is ``alpha``, by
    the bound-flipping ratio test with Harris's tolerance: the breakpoints of the dual
    objective along the ray are passed in groups (pass 1 of Harris: the largest dual step
    that keeps the group's reduced costs within tol/2 of their sign), and a group is passed
    whole, its boxed columns flipped to their other bound, while the slope (the leaving
    variable's infeasibility ``slope`` less |alpha_j| (hi_j - lo_j) per passed column) stays
    positive; in the group where it would not, the entering column is the one of largest
    |alpha_j| (pass 2). On return move[j] is +-1 (the direction of the move) for the columns
    to flip, 0 elsewhere; -1 if no column can enter (the LP may be infeasible)."""
    total = st.size
    ratio = np.full(total, np.inf)  # |d_j| / |alpha_j| of the candidates still ahead of the step
    for j in range(total):  # candidates: move[j] = the move of x_j that helps x_r
        move[j] = 0.0
        a = alpha[j]
        if st[j] == STATUS_BASIC or lo[j] == hi[j] or abs(a) <= PIVOT_TOL:
            continue
        want = 1.0 if (a < 0.0) == rise else -1.0
        if (st[j] == STATUS_LOWER and want < 0.0) or (st[j] == STATUS_UPPER and want > 0.0):
            continue
        move[j] = want
        ratio[j] = max(d[j] * want, 0.0) / abs(a)
    passed = np.zeros(total, np.bool_)
    while True:
        theta_max = np.inf
        for j in range(total):
            if ratio[j] < np.inf:
                theta_max = min(theta_max, (max(d[j] * move[j], 0.0) + 0.5 * tol) / abs(alpha[j]))
        if theta_max == np.inf:
            return -1
        drop, q = 0.0, -1
        for j in range(total):
            if ratio[j] <= theta_max:
                drop += abs(alpha[j]) * (hi[j] - lo[j])
                if q < 0 or abs(alpha[j]) > abs(alpha[q]):
                    q = j
        if not slope - drop > tol:
            for j in range(total):
                if not passed[j]:
                    move[j] = 0.0
            return q
        slope -= drop
        for j in range(total):  # the group is passed: its columns flip
            if ratio[j] <= theta_max:
                passed[j], ratio[j] = True, np.inf


@njit(cache=True)
def _flip(A, Binv, basic, st, lo, hi, x, move) -> None:
    """Move the columns with move[j] != 0 to their other bound, and the basic variables with
    them (x_B -= B^{-1} K_j dx_j, K = [A, -I])."""
    nr, nv = A.shape
    shift = np.zeros(nr)
    flipped = False
    for j in range(st.size):
        if move[j] == 0.0:
            continue
        flipped = True
        if st[j] == STATUS_LOWER:
            dx, st[j] = hi[j] - lo[j], STATUS_UPPER
        else:
            dx, st[j] = lo[j] - hi[j], STATUS_LOWER
        x[j] += dx
        if j < nv:
            for i in range(nr):
                shift[i] += A[i, j] * dx
        else:
            shift[j - nv] -= dx
    if flipped:
        dxB = Binv @ shift
        for k in range(nr):
            x[basic[k]] -= dxB[k]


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
    """OPTIMAL with the point if v = x[:nv] satisfies its bounds and rows within tol, the
    rows' activities counted with the rounding bound of their evaluation (gamma_(nv+1) |A| |v|
    and the bound's own ulps, as ``setreps.lp.residuals.certain_residual``), from v alone;
    RESIDUAL otherwise. ``y``: the row duals, passed on."""
    v = x[:nv].copy()
    viol = 0.0
    for j in range(nv):
        viol = max(viol, lb[j] - v[j], v[j] - ub[j])
    act = A @ v
    g = gamma(nv + 1) * (1.0 + 2.0 * gamma(nv + 1))  # as certain_residual's, the bound's ulps too
    size = np.abs(A) @ np.abs(v)
    for i in range(act.size):
        err = g * (size[i] + max(abs(rl[i]) if np.isfinite(rl[i]) else 0.0, abs(ru[i]) if np.isfinite(ru[i]) else 0.0))
        viol = max(viol, rl[i] - act[i] + err, act[i] - ru[i] + err)
    return (OPTIMAL if viol <= tol else RESIDUAL), v, st, it, y


class DualSimplexResult(NamedTuple):
    """The outcome of ``dual_simplex``: ``code`` (OPTIMAL, or why not: ``CODES[code]``) and
    ``pivots``; meaningful only when OPTIMAL: the point ``x``, the optimal basis ``status``,
    the row duals ``row_dual`` (HiGHS's convention: the reduced costs are c - A^T y), and the
    basis's ``inverse`` (rows in the order of the basic variables in ``status``) with its
    ``age`` in product-form updates (the start of a later solve from this basis)."""

    code: int
    x: np.ndarray
    status: np.ndarray
    pivots: int
    row_dual: np.ndarray
    inverse: np.ndarray
    age: int

    @property
    def optimal(self) -> bool:
        return self.code == OPTIMAL

    @property
    def reason(self) -> str:
        return CODES[self.code]


def dual_simplex(lp: tuple[np.ndarray, ...], status: np.ndarray, max_iter: int, tol: float,
                 inverse: np.ndarray = NO_INVERSE, age: int = 0, volatile: np.ndarray = NO_COLUMNS
                 ) -> DualSimplexResult:
    """The bounded dual simplex on ``lp`` = (c, A, rl, ru, lb, ub) from the basis ``status``
    (with its B^{-1} ``inverse``, ``age`` updates old, and the ``volatile`` columns of A that
    may have changed since; see ``dual_simplex_kernel``)."""
    return DualSimplexResult(*dual_simplex_kernel(lp, (status, inverse, age, volatile), max_iter, tol))
