"""Compiled kernels of the zonotope backend's per-candidate path (Algorithm 1).

Each candidate box of Algorithm 1 costs one eq. (12) LP and, around it, a pseudo-inverse,
the assembly of eq. (11) and the exact-feasibility correction of its solution: a few dozen
small array operations whose NumPy call overhead (microseconds each) exceeded their
arithmetic. The kernels below do that arithmetic in one compiled call each (Numba, cached on
disk after the first run); ``setreps_backends.zonotope`` keeps the mathematics in its docstrings and
calls these. Sizes are small (n <= ~10 rows), so plain loops are used where LAPACK would
only add call overhead. The QR factorization is LAPACK's (``np.linalg.qr``: on the tall
G^T of a zonotope with hundreds of generators its blocked code is several times faster than a
loop); the small LU solves of ``eq11_basis_solution`` are loops, because Numba's binding of
``np.linalg.solve`` alone took about 7 s to compile, which the first run on a machine pays
before its first backward step.
"""

from __future__ import annotations

import numpy as np
from numba import njit, types

# One compiled signature per kernel (any layout, read-only or not: the arrays of validated sets
# are read-only), compiled when this module is first imported and cached on disk after that.
_M = types.Array(types.float64, 2, "A", readonly=True)
_V = types.Array(types.float64, 1, "A", readonly=True)
_F = types.float64

#: Status codes of ``eq11_setup``.
OK, NOT_COCENTRED, EMPTY = 0, 1, 2


@njit((_M, _F), cache=True)
def pinv_qr(G: np.ndarray, rank_tol: float) -> tuple[np.ndarray, bool]:
    """(G^+, True) = (Q R^{-T}, True) from the Householder QR G^T = Q R, for full-row-rank G
    (n x p); (empty, False) if p < n, R has a zero on its diagonal, or cond_F(R) =
    ||G||_F ||R^{-1}||_F exceeds 1/rank_tol (cond_F(R) lies between cond_2(G) and n cond_2(G))."""
    n, p = G.shape
    if p < n or n == 0:
        return np.empty((0, 0)), False
    q, r = np.linalg.qr(G.T)  # q (p, n), r (n, n)
    for j in range(n):
        if r[j, j] == 0.0:
            return np.empty((0, 0)), False
    r_inv = np.zeros((n, n))  # back substitution, column by column: R r_inv[:, j] = e_j
    for j in range(n):
        r_inv[j, j] = 1.0 / r[j, j]
        for i in range(j - 1, -1, -1):
            s = 0.0
            for l in range(i + 1, j + 1):
                s += r[i, l] * r_inv[l, j]
            r_inv[i, j] = -s / r[i, i]
    # the test is also False for inf and NaN
    if not np.sum(G * G) * np.sum(r_inv * r_inv) * rank_tol * rank_tol < 1.0:
        return np.empty((0, 0)), False
    gp = np.zeros((p, n))  # Q R^{-T}: gp[l, i] = sum_{j >= i} q[l, j] r_inv[i, j]
    for l in range(p):
        for i in range(n):
            s = 0.0
            for j in range(i, n):
                s += q[l, j] * r_inv[i, j]
            gp[l, i] = s
    return gp, True


@njit((_M,), cache=True)
def inf_norm(M: np.ndarray) -> float:
    """||M||_inf: the largest absolute row sum."""
    best = 0.0
    for i in range(M.shape[0]):
        s = 0.0
        for j in range(M.shape[1]):
            s += abs(M[i, j])
        best = max(best, s)
    return best


@njit((_V, _M, _V, _V, _F, _F, _F), cache=True)
def eq11_setup(c: np.ndarray, G: np.ndarray, lo: np.ndarray, hi: np.ndarray, epsilon: float,
               center_tol: float, rank_tol: float):
    """The data of the eq. (12) LP for Z = <c, G> and the box [[lo, hi]] (Lemma 7).

    Returns (status, offset, Ga, Gp, r, cost, lower, value): ``status`` is OK, NOT_COCENTRED
    (``offset`` = the largest centre offset) or EMPTY (G^+ does not exist or the box is
    empty); Ga = G without its zero columns, Gp = Ga^+, r = the radius of the box about c
    inside [[lo, hi]] (Lemma 2); the LP is in the variables (eta, xi / r): minimize ``cost``
    s.t. lower <= v, M v <= 1 with M = [[I_p, |Gp| r], [|Ga| / r, I_n]] (eq. (11)), whose
    column-wise values are ``value`` in the pattern of ``eq11_pattern``.
    """
    n, p_all = G.shape
    offset = 0.0
    scale = 0.0
    r = np.empty(n)
    for i in range(n):
        d = abs(c[i] - (lo[i] + hi[i]) / 2.0)
        offset = max(offset, d)
        scale = max(scale, abs(c[i]))
        r[i] = (hi[i] - lo[i]) / 2.0 - d
    if offset > center_tol * (1.0 + scale):
        return NOT_COCENTRED, offset, np.empty((0, 0)), np.empty((0, 0)), r, np.empty(0), np.empty(0), np.empty(0)
    alive = np.zeros(p_all, np.int64)
    p = 0
    for j in range(p_all):
        for i in range(n):
            if G[i, j] != 0.0:
                alive[p] = j
                p += 1
                break
    Ga = np.empty((n, p))  # a contiguous copy of G without its zero columns
    for b in range(p):
        for i in range(n):
            Ga[i, b] = G[i, alive[b]]
    gp, ok = pinv_qr(Ga, rank_tol)
    if not ok or r.min() <= 0.0:
        return EMPTY, offset, Ga, gp, r, np.empty(0), np.empty(0), np.empty(0)
    hull = 0.0
    for i in range(n):
        s = 0.0
        for j in range(p):
            s += abs(Ga[i, j])
        hull = max(hull, s)
    alpha_min = min(epsilon * r.min() / hull, 1.0)
    cost = np.empty(p + n)
    lower = np.empty(p + n)
    cost[:p] = -1.0
    lower[:p] = alpha_min
    cost[p:] = -r
    lower[p:] = 0.0
    # column j < p (eta_j): row j (1), rows p..p+n-1 (|Ga[:, j]| / r); column p + i (xi_i / r):
    # rows 0..p-1 (|Gp[:, i]| r_i), row p + i (1)
    value = np.empty(p * (n + 1) + n * (p + 1))
    for j in range(p):
        base = j * (n + 1)
        value[base] = 1.0
        for i in range(n):
            value[base + 1 + i] = abs(Ga[i, j]) / r[i]
    for i in range(n):
        base = p * (n + 1) + i * (p + 1)
        for j in range(p):
            value[base + j] = abs(gp[j, i]) * r[i]
        value[base + p] = 1.0
    return OK, offset, Ga, gp, r, cost, lower, value


@njit((_M, _M, _V, _V), cache=True)
def eq11_finish(Ga: np.ndarray, gp: np.ndarray, x: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The generators [Ga diag(eta), diag(xi)] (zero xi columns left out) of Lemma 7's
    x + Ga diag(eta) B_p + [[-xi, xi]] from the LP solution x = (eta, xi / r), after scaling
    (eta, xi) by theta = min(1, 1 / largest row excess of eq. (11)) so that eq. (11) holds in
    floating point, not only up to the solver's tolerance."""
    n, p = Ga.shape
    v = np.maximum(x, 0.0)
    for i in range(n):
        v[p + i] *= r[i]
    excess = 0.0
    for j in range(p):
        s = v[j]
        for i in range(n):
            s += abs(gp[j, i]) * v[p + i]
        excess = max(excess, s)
    for i in range(n):
        s = v[p + i]
        for j in range(p):
            s += abs(Ga[i, j]) * v[j]
        excess = max(excess, s / r[i])
    theta = min(1.0, 1.0 / excess) if excess > 0.0 else 1.0
    rows = 0
    for i in range(n):
        if theta * v[p + i] > 0.0:
            rows += 1
    out = np.zeros((n, p + rows))
    for i in range(n):
        for j in range(p):
            out[i, j] = Ga[i, j] * (theta * v[j])
    col = p
    for i in range(n):
        xi = theta * v[p + i]
        if xi > 0.0:
            out[i, col] = xi
            col += 1
    return out


_W = types.Array(types.float64, 2, "C")
_I = types.Array(types.int64, 1, "C")


@njit((_W, _I), cache=True)
def lu_factor(K: np.ndarray, piv: np.ndarray) -> float:
    """LU factorization with partial pivoting, in place: P K = L U with L unit lower triangular
    (below the diagonal of K) and U upper triangular (on and above it), ``piv[k]`` the row
    swapped with row k at step k. Returns |det K| = prod |U_kk| (0 for a singular K).

    A plain loop instead of ``np.linalg.solve``: the same algorithm as LAPACK's getrf for
    these small systems, and Numba compiles it in a fraction of a second where its LAPACK
    binding takes several (the first run on a machine pays that compilation)."""
    n = K.shape[0]
    det = 1.0
    for k in range(n):
        p = k
        for i in range(k + 1, n):
            if abs(K[i, k]) > abs(K[p, k]):
                p = i
        piv[k] = p
        if p != k:
            for j in range(n):
                K[k, j], K[p, j] = K[p, j], K[k, j]
        det *= abs(K[k, k])
        if K[k, k] == 0.0:
            return 0.0
        for i in range(k + 1, n):
            K[i, k] /= K[k, k]
            m = K[i, k]
            for j in range(k + 1, n):
                K[i, j] -= m * K[k, j]
    return det


@njit((_W, _I, types.Array(types.float64, 1, "C"), types.boolean), cache=True)
def lu_solve(LU: np.ndarray, piv: np.ndarray, b: np.ndarray, transpose: bool) -> np.ndarray:
    """The solution x of K x = b (or K^T x = b if ``transpose``) from ``lu_factor``'s P K = L U."""
    n = LU.shape[0]
    x = b.copy()
    if not transpose:
        for k in range(n):  # P b, then L y = P b
            x[k], x[piv[k]] = x[piv[k]], x[k]
        for i in range(n):
            for j in range(i):
                x[i] -= LU[i, j] * x[j]
        for i in range(n - 1, -1, -1):  # U x = y
            for j in range(i + 1, n):
                x[i] -= LU[i, j] * x[j]
            x[i] /= LU[i, i]
        return x
    for i in range(n):  # K^T = U^T L^T P: U^T z = b, L^T y = z, x = P^T y
        for j in range(i):
            x[i] -= LU[j, i] * x[j]
        x[i] /= LU[i, i]
    for i in range(n - 1, -1, -1):
        for j in range(i + 1, n):
            x[i] -= LU[j, i] * x[j]
    for k in range(n - 1, -1, -1):
        x[k], x[piv[k]] = x[piv[k]], x[k]
    return x


_B = types.Array(types.boolean, 1, "A", readonly=True)


@njit((_B, types.boolean, _B, types.boolean), cache=True)
def _where(a: np.ndarray, a_value: bool, b: np.ndarray, b_value: bool) -> np.ndarray:
    """The indices i with a[i] == a_value and b[i] == b_value, in increasing order."""
    out = np.empty(a.size, np.int64)
    count = 0
    for i in range(a.size):
        if a[i] == a_value and b[i] == b_value:
            out[count] = i
            count += 1
    return out[:count]


@njit((_M, _M, _V, _F, _B, _B, _F), cache=True)
def eq11_basis_solution(Ga: np.ndarray, gp: np.ndarray, r: np.ndarray, alpha_min: float,
                        col_basic: np.ndarray, row_tight: np.ndarray, tol: float):
    """(True, x) if the basis (col_basic, row_tight) is optimal for the eq. (12) LP of
    ``eq11_setup``, with x its vertex; (False, empty) otherwise. The LP, in v = (eta, xi / r):

        min -1^T eta - r^T xi'  s.t.  eta + P xi' <= 1,  Q eta + xi' <= 1,  eta >= alpha_min,
        xi' >= 0,  with P = |Ga^+| diag(r), Q = diag(r)^{-1} |Ga|.

    A certificate check, not a solver: the candidates of Algorithm 1 give LPs whose previous
    optimal basis is usually still optimal (the simplex then needs no iteration). Fixing the
    nonbasic columns at their bounds and the tight rows at 1, eliminating the eta_j of rows
    that are tight with eta_j basic leaves a system K of size at most n + (degenerate rows)
    for the primal values (K u = .) and the row duals (K^T w = .). The basis is accepted only
    if, evaluated on the original rows, the point is primal feasible and the tight rows hold
    (within tol), and the duals are non-negative with non-negative reduced costs and zero
    reduced costs on the basic columns (within tol): then it is optimal by LP duality.
    """
    n, p = Ga.shape
    none = np.empty(0)
    basic_eta = col_basic[:p]
    basic_xi = col_basic[p:]
    tight_eta = row_tight[:p]
    tight_xi = row_tight[p:]
    J1 = _where(basic_eta, True, tight_eta, True)
    J2 = _where(basic_eta, True, tight_eta, False)
    J4 = _where(basic_eta, False, tight_eta, True)
    Ib = _where(basic_xi, True, basic_xi, True)
    Tn = _where(tight_xi, True, tight_xi, True)
    s = J2.size + Ib.size
    if s != J4.size + Tn.size or s > 3 * n + 3:
        return False, none
    P = np.empty((p, n))
    for j in range(p):
        for i in range(n):
            P[j, i] = abs(gp[j, i]) * r[i]
    Q = np.empty((n, p))
    for i in range(n):
        for j in range(p):
            Q[i, j] = abs(Ga[i, j]) / r[i]
    # K: rows (Tn, J4), columns (Ib, J2)
    K = np.zeros((s, s))
    rhs_p = np.empty(s)
    rhs_d = np.empty(s)
    for a in range(Tn.size):
        i = Tn[a]
        for b in range(Ib.size):
            l = Ib[b]
            acc = 1.0 if i == l else 0.0
            for jt in J1:
                acc -= Q[i, jt] * P[jt, l]
            K[a, b] = acc
        for b in range(J2.size):
            K[a, Ib.size + b] = Q[i, J2[b]]
        acc = 1.0  # eta_j = 1 - P_j xi' on J1, unknown on J2, alpha_min when nonbasic
        for j in range(p):
            if not basic_eta[j]:
                acc -= Q[i, j] * alpha_min
            elif tight_eta[j]:
                acc -= Q[i, j]
        rhs_p[a] = acc
    for a in range(J4.size):
        for b in range(Ib.size):
            K[Tn.size + a, b] = P[J4[a], Ib[b]]
        rhs_p[Tn.size + a] = 1.0 - alpha_min
    for b in range(Ib.size):
        l = Ib[b]
        acc = r[l]
        for jt in J1:
            acc -= P[jt, l]
        rhs_d[b] = acc
    for b in range(J2.size):
        rhs_d[Ib.size + b] = 1.0
    piv = np.empty(s, dtype=np.int64)
    if s > 0 and lu_factor(K, piv) < 1e-12:  # K is overwritten by its LU factors
        return False, none
    u = lu_solve(K, piv, rhs_p, False)
    w = lu_solve(K, piv, rhs_d, True)
    # primal point
    v = np.empty(p + n)
    v[:p] = alpha_min
    v[p:] = 0.0
    for b in range(Ib.size):
        v[p + Ib[b]] = u[b]
    for b in range(J2.size):
        v[J2[b]] = u[Ib.size + b]
    for jt in J1:
        acc = 1.0
        for i in range(n):
            acc -= P[jt, i] * v[p + i]
        v[jt] = acc
    for j in range(p):
        if v[j] < alpha_min - tol:
            return False, none
    for i in range(n):
        if v[p + i] < -tol:
            return False, none
    for j in range(p):  # eta rows: activity <= 1, = 1 where tight
        act = v[j]
        for i in range(n):
            act += P[j, i] * v[p + i]
        if act > 1.0 + tol or (tight_eta[j] and act < 1.0 - tol):
            return False, none
    for i in range(n):  # xi rows
        act = v[p + i]
        for j in range(p):
            act += Q[i, j] * v[j]
        if act > 1.0 + tol or (tight_xi[i] and act < 1.0 - tol):
            return False, none
    # duals: y (eta rows), z (xi rows), zero on rows that are not tight
    z = np.zeros(n)
    y = np.zeros(p)
    for a in range(Tn.size):
        z[Tn[a]] = w[a]
    for a in range(J4.size):
        y[J4[a]] = w[Tn.size + a]
    for jt in J1:
        acc = 1.0
        for i in range(n):
            acc -= Q[i, jt] * z[i]
        y[jt] = acc
    for i in range(n):
        if z[i] < -tol:
            return False, none
    for j in range(p):
        if y[j] < -tol:
            return False, none
    # reduced costs c + A^T (y, z): >= 0 on every column, = 0 on the basic ones
    for j in range(p):
        d = -1.0 + y[j]
        for i in range(n):
            d += Q[i, j] * z[i]
        if d < -tol or (basic_eta[j] and d > tol):
            return False, none
    for i in range(n):
        d = -r[i] + z[i]
        for j in range(p):
            d += P[j, i] * y[j]
        if d < -tol * max(1.0, r[i]) or (basic_xi[i] and d > tol * max(1.0, r[i])):
            return False, none
    return True, v
