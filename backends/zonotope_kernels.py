"""Compiled kernels of the zonotope backend's per-candidate path (Algorithm 1).

Each candidate box of Algorithm 1 costs one eq. (12) LP and, around it, a pseudo-inverse,
the assembly of eq. (11) and the exact-feasibility correction of its solution: a few dozen
small array operations whose NumPy call overhead (microseconds each) exceeded their
arithmetic. The kernels below do that arithmetic in one compiled call each (Numba, cached on
disk after the first run); ``setreps_backends.zonotope`` keeps the mathematics in its docstrings and
calls these. Sizes are small (n <= ~10 rows), so plain loops are used where LAPACK would
only add call overhead; the QR factorization itself is LAPACK's (through ``np.linalg.qr``).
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
    alive = np.zeros(p_all, np.bool_)
    for j in range(p_all):
        for i in range(n):
            if G[i, j] != 0.0:
                alive[j] = True
                break
    Ga = G[:, alive]  # a contiguous copy
    n, p = Ga.shape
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


@njit((_M, _M, _V, _F, types.Array(types.boolean, 1, "A", readonly=True),
       types.Array(types.boolean, 1, "A", readonly=True), _F), cache=True)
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
    J1 = np.flatnonzero(basic_eta & tight_eta)
    J2 = np.flatnonzero(basic_eta & ~tight_eta)
    J4 = np.flatnonzero(~basic_eta & tight_eta)
    Ib = np.flatnonzero(basic_xi)
    Tn = np.flatnonzero(tight_xi)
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
    if s > 0:
        if abs(np.linalg.det(K)) < 1e-12:
            return False, none
        u = np.linalg.solve(K, rhs_p)
        w = np.linalg.solve(K.T.copy(), rhs_d)
    else:
        u = np.empty(0)
        w = np.empty(0)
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
