"""Compiled kernels of the ellipsoid backend (Numba, cached on disk after the first run).

The iterative refinements of ``setreps_backends.ellipsoid_ops`` run many small steps (a few
dozen Newton steps of n^2 unknowns, a bisection of 40 halvings) whose NumPy call overhead
(microseconds per call) exceeded their arithmetic. The kernels below are those loops, one
compiled call each; ``ellipsoid_ops`` keeps the mathematics in its docstrings, calls these,
and checks their answers exactly as before. Sizes are small (n <= ~10), so the
factorizations are plain loops: a Cholesky factorization in loops is a few microseconds here,
and Numba's bindings of LAPACK would add seconds of compilation on a machine's first run.
"""

from __future__ import annotations

import numpy as np
from numba import njit, types

from .cholesky_kernels import cholesky_into, cholesky_solve

# One compiled signature per kernel (any layout, read-only or not), compiled when this module
# is first imported and cached on disk after that.
_M = types.Array(types.float64, 2, "A", readonly=True)
_V = types.Array(types.float64, 1, "A", readonly=True)
_F = types.float64
_I = types.int64


@njit(cache=True)
def spd_inverse(R: np.ndarray) -> np.ndarray:
    """A^{-1} from the Cholesky factor R of A (A = R R^T), column by column."""
    n = R.shape[0]
    out = np.empty((n, n))
    e = np.zeros(n)
    for j in range(n):
        e[j] = 1.0
        out[:, j] = cholesky_solve(R, e)
        e[j] = 0.0
    return out


@njit(cache=True)
def _barrier(X: np.ndarray, t: float, pp: np.ndarray, R: np.ndarray) -> float:
    """-t log det X - log det(I - X) - sum_i log(1 - p_i^T X p_i) (inf outside the domain)."""
    n = X.shape[0]
    if not cholesky_into(X, R):
        return np.inf
    logdet_x = 0.0
    for i in range(n):
        logdet_x += np.log(R[i, i])
    Y = -X
    for i in range(n):
        Y[i, i] += 1.0
    if not cholesky_into(Y, R):
        return np.inf
    logdet_y = 0.0
    for i in range(n):
        logdet_y += np.log(R[i, i])
    value = -2.0 * t * logdet_x - 2.0 * logdet_y
    x = X.ravel()
    for i in range(pp.shape[0]):
        s = 1.0 - np.dot(pp[i], x)
        if not s > 0.0:
            return np.inf
        value -= np.log(s)
    return value


@njit((_M, _M, _F, _F, _I, _F), cache=True)
def mvie_barrier(P: np.ndarray, X0: np.ndarray, growth: float, gap: float, newton_steps: int,
                 newton_tol: float) -> tuple[np.ndarray, bool]:
    """The barrier method of ``ellipsoid_ops.intersection_mvie`` (its docstring has the
    problem, the barrier, its gradient and Hessian on vec X): (X, True) at the end, or
    (X0, False) if the start is infeasible, a Hessian is not numerically positive definite,
    or a line search finds no decrease. Every accepted iterate has a finite barrier value,
    so it is strictly feasible."""
    n = P.shape[0]
    nn = n * n
    pp = np.empty((n, nn))  # rows vec(p_i p_i^T)
    for i in range(n):
        for a in range(n):
            for b in range(n):
                pp[i, a * n + b] = P[i, a] * P[i, b]
    R = np.empty((n, n))
    RH = np.empty((nn, nn))
    X = np.ascontiguousarray(X0).copy()
    t = 1.0
    value = _barrier(X.copy(), t, pp, R)
    if not np.isfinite(value):
        return X, False
    while True:
        for _ in range(newton_steps):
            cholesky_into(X, R)
            Xi = spd_inverse(R)
            Y = -X
            for i in range(n):
                Y[i, i] += 1.0
            cholesky_into(Y, R)
            Yi = spd_inverse(R)
            x = X.ravel()
            slack = np.empty(n)
            for i in range(n):
                slack[i] = 1.0 - np.dot(pp[i], x)
            grad = (-t * Xi + Yi).ravel().copy()
            H = np.empty((nn, nn))
            for a in range(n):
                for b in range(n):
                    for c in range(n):
                        for d in range(n):
                            H[a * n + b, c * n + d] = t * Xi[a, c] * Xi[b, d] + Yi[a, c] * Yi[b, d]
            for i in range(n):
                w = 1.0 / slack[i]
                w2 = w * w
                for u in range(nn):
                    grad[u] += pp[i, u] * w
                    for v in range(nn):
                        H[u, v] += pp[i, u] * pp[i, v] * w2
            if not cholesky_into(H, RH):
                return X, False
            step = -cholesky_solve(RH, grad)
            decrement = -np.dot(grad, step)
            if decrement <= 2.0 * newton_tol:
                break
            D = step.reshape((n, n))
            D = 0.5 * (D + D.T)
            alpha = 1.0
            new = np.inf
            while alpha > 1e-10:
                new = _barrier(X + alpha * D, t, pp, R)
                if new <= value - 0.25 * alpha * decrement:
                    break
                alpha *= 0.5
            if not alpha > 1e-10:
                return X, False
            X = X + alpha * D
            value = new
        if 2.0 * n / t <= gap:
            break
        t *= growth
        value = _barrier(X.copy(), t, pp, R)
    return X, True


@njit((_V, _M, _V, _V, _I), cache=True, error_model="numpy")
def dual_bisection(s2: np.ndarray, w: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                   steps: int) -> tuple[np.ndarray, np.ndarray]:
    """The bisection of ``ellipsoid_ops.ball_image_radius`` on D'(mu) for every column v of
    w (n, V) (w_iv = sigma_i^2 b_iv^2, s2 = sigma^2): ``steps`` halvings of [lo_v, hi_v], the
    upper end kept where sum_i w_iv / (mu - s2_i)^2 <= 1; returns (hi, sum_i w_iv / (hi_v - s2_i)).
    Division by zero gives inf or NaN as in NumPy (a NaN test is false: the lower end moves)."""
    n, V = w.shape
    hi = hi.copy()
    terms = np.empty(V)
    for v in range(V):
        a, b = lo[v], hi[v]
        for _ in range(steps):
            mid = 0.5 * (a + b)
            total = 0.0
            for i in range(n):
                d = mid - s2[i]
                total += w[i, v] / (d * d)
            if total <= 1.0:
                b = mid
            else:
                a = mid
        hi[v] = b
        total = 0.0
        for i in range(n):
            total += w[i, v] / (b - s2[i])
        terms[v] = total
    return hi, terms


@njit(cache=True)
def lu_solve(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, bool]:
    """x with A x = b by Gaussian elimination with partial pivoting; (x, False) if a pivot
    is zero or not finite."""
    n = b.size
    M = A.copy()
    x = b.copy()
    for j in range(n):
        p = j
        for i in range(j + 1, n):
            if abs(M[i, j]) > abs(M[p, j]):
                p = i
        if not (abs(M[p, j]) > 0.0 and np.isfinite(M[p, j])):
            return x, False
        if p != j:
            for c in range(n):
                M[j, c], M[p, c] = M[p, c], M[j, c]
            x[j], x[p] = x[p], x[j]
        for i in range(j + 1, n):
            f = M[i, j] / M[j, j]
            for c in range(j, n):
                M[i, c] -= f * M[j, c]
            x[i] -= f * x[j]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for c in range(i + 1, n):
            s -= M[i, c] * x[c]
        x[i] = s / M[i, i]
    return x, True


@njit(cache=True)
def _family_value(G: np.ndarray, theta: np.ndarray, R: np.ndarray) -> float:
    """f(theta) = n log theta_0 + log det(I - G diag(theta)^{-1} G^T), its Cholesky factor
    into R; -inf outside the domain (theta_0 <= 0, some theta_j <= 0, S not positive definite)."""
    n, k = G.shape
    th0 = 1.0 - theta.sum()
    if not (th0 > 0.0 and theta.min() > 0.0):
        return -np.inf
    S = np.empty((n, n))
    for a in range(n):
        for b in range(n):
            s = 0.0
            for j in range(k):
                s += G[a, j] * G[b, j] / theta[j]
            S[a, b] = (1.0 if a == b else 0.0) - s
    if not cholesky_into(S, R):
        return -np.inf
    logdet = 0.0
    for i in range(n):
        logdet += np.log(R[i, i])
    return n * np.log(th0) + 2.0 * logdet


@njit((_M, _V, _I, _F), cache=True)
def family_newton(G: np.ndarray, theta0: np.ndarray, steps: int,
                  decrement_tol: float) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """Newton's method of ``ellipsoid_ops.cauchy_schwarz_difference`` (its docstring has f,
    the gradient and the Hessian) from theta0 with a backtracking line search: (R, theta,
    theta_0, True) with theta the last accepted iterate, theta_0 = 1 - sum theta and R the
    Cholesky factor of S(theta), or (R, theta0, 0, False) if theta0 is outside the domain. Every
    accepted iterate has a finite f, so theta > 0, theta_0 > 0 and S is positive definite there."""
    n, k = G.shape
    R = np.zeros((n, n))
    theta = theta0.copy()
    f = _family_value(G, theta, R)
    if not np.isfinite(f):
        return R, theta, 0.0, False
    R_new = np.zeros((n, n))
    for _ in range(steps):
        th0 = 1.0 - theta.sum()
        Y = np.empty((n, k))  # R^{-1} G by forward substitution
        for j in range(k):
            for i in range(n):
                s = G[i, j]
                for c in range(i):
                    s -= R[i, c] * Y[c, j]
                Y[i, j] = s / R[i, i]
        B = np.empty((k, k))  # Y^T Y
        for j in range(k):
            for m in range(k):
                s = 0.0
                for i in range(n):
                    s += Y[i, j] * Y[i, m]
                B[j, m] = s
        grad = np.empty(k)
        H = np.empty((k, k))
        for j in range(k):
            grad[j] = -n / th0 + B[j, j] / (theta[j] * theta[j])
            for m in range(k):
                tj, tm = theta[j] * theta[j], theta[m] * theta[m]
                H[j, m] = -n / (th0 * th0) - B[j, m] * B[j, m] / (tj * tm)
            H[j, j] -= 2.0 * B[j, j] / (theta[j] * theta[j] * theta[j])
        step, ok = lu_solve(H, -grad)
        if not ok:
            break
        slope = np.dot(grad, step)
        if not slope > decrement_tol:
            break
        alpha = 1.0
        f_new = -np.inf
        while alpha > 1e-8:
            f_new = _family_value(G, theta + alpha * step, R_new)
            if f_new >= f + 0.25 * alpha * slope:
                break
            alpha *= 0.5
        if not alpha > 1e-8 or not np.isfinite(f_new):
            break
        theta = theta + alpha * step
        f = f_new
        R[:, :] = R_new
    return R, theta, 1.0 - theta.sum(), True


@njit(cache=True)
def _matmul(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A @ B in loops (any layouts; small sizes)."""
    n, k = A.shape
    m = B.shape[1]
    out = np.zeros((n, m))
    for i in range(n):
        for c in range(k):
            a = A[i, c]
            for j in range(m):
                out[i, j] += a * B[c, j]
    return out


@njit(cache=True)
def _sum_factor(G1: np.ndarray, G1inv: np.ndarray, G2: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """``ellipsoid_ops.inner_sum_factor`` (its docstring has the proof): (F, F^{-1}, gain)."""
    M = _matmul(G1inv, G2)
    if M.shape[1] == 1:
        sigma = np.sqrt(np.sum(M * M))
        if sigma == 0.0:
            return G1.copy(), G1inv.copy(), 0.0
        u = M[:, 0] / sigma
        F = G1 + np.outer(G2[:, 0].copy(), u)
        w = _matmul(u.reshape((1, u.size)), G1inv)[0]  # u^T G1^{-1}
        Finv = G1inv - (sigma / (1.0 + sigma)) * np.outer(u, w)
        return F, Finv, np.log1p(sigma)
    U, sig, Vt = np.linalg.svd(M, full_matrices=False)
    F = G1 + _matmul(G2, _matmul(Vt.T, U.T))
    Finv = G1inv - _matmul(U * (sig / (1.0 + sig)), _matmul(U.T, G1inv))
    return F, Finv, np.sum(np.log1p(sig))


@njit((_M, _M, _M), cache=True)
def sum_factor(G1: np.ndarray, G1inv: np.ndarray, G2: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """``ellipsoid_ops.inner_sum_factor``, compiled: (F, F^{-1}, log|det F| - log|det G1|)."""
    return _sum_factor(G1, G1inv, G2)


@njit((_M, _M, _M), cache=True)
def zonotope_sum(G1: np.ndarray, G1inv: np.ndarray, Gz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``ellipsoid_ops.inner_zonotope_sum`` (its docstring has the candidates and the proof):
    the zero columns of Gz dropped, the candidate of largest gain, as (F, F^{-1})."""
    keep = np.zeros(Gz.shape[1], dtype=np.bool_)
    for j in range(Gz.shape[1]):
        keep[j] = np.sum(np.abs(Gz[:, j])) > 0.0
    Z = Gz[:, keep].copy()
    p = Z.shape[1]
    if p == 0:
        return G1.copy(), G1inv.copy()
    best, best_inv, best_gain = _sum_factor(G1, G1inv, Z)
    if p > 1:
        for reverse in (False, True):
            F, Finv, gain = G1.copy(), G1inv.copy(), 0.0
            for i in range(p):
                j = p - 1 - i if reverse else i
                F, Finv, g = _sum_factor(F, Finv, Z[:, j:j + 1])
                gain += g
            if gain > best_gain:
                best, best_inv, best_gain = F, Finv, gain
    return best, best_inv


@njit((_M, _M, _V), cache=True)
def closed_forms(F: np.ndarray, Finv: np.ndarray, r: np.ndarray) -> np.ndarray:
    """``ellipsoid_ops.intersection_closed_forms`` (its docstring has the three candidates
    (a), (b), (c) and their proofs): the factor of the largest log|det|, the first on ties."""
    n = r.size
    d = np.empty(n)
    for i in range(n):
        d[i] = min(1.0, r[i] / np.sqrt(np.sum(F[i] * F[i])))
    log_det = np.linalg.slogdet(F)[1]
    t = min(1.0, 1.0 / np.linalg.norm(Finv * r, 2))
    Fd = d.reshape((n, 1)) * F
    tau = min(1.0, 1.0 / np.linalg.norm(_matmul(Finv, Fd), 2))
    a = n * np.log(d.min()) + log_det
    b = n * np.log(t) + np.sum(np.log(r))
    c = n * np.log(tau) + np.sum(np.log(d)) + log_det
    if a >= b and a >= c:
        return d.min() * F
    if b >= c:
        return t * np.diag(r)
    return tau * Fd


@njit((_M, _V, _M), cache=True)
def box_radius(Linv: np.ndarray, a: np.ndarray, signs: np.ndarray) -> float:
    """``Ellipsoid.inscribed_radius`` for a = L^{-1}(x - q) with ||a|| < 1 (its docstring has
    the proof): the least positive root rho_sigma of ||b||^2 rho^2 + 2 (a.b) rho + ||a||^2 - 1
    over the sign patterns sigma (rows of ``signs``), b = L^{-1} sigma."""
    n = a.size
    a2 = 0.0
    for i in range(n):
        a2 += a[i] * a[i]
    best = np.inf
    for s in range(signs.shape[0]):
        b2 = 0.0
        ab = 0.0
        for i in range(n):
            bi = 0.0
            for j in range(n):
                bi += Linv[i, j] * signs[s, j]
            b2 += bi * bi
            ab += a[i] * bi
        rho = (-ab + np.sqrt(ab * ab + b2 * (1.0 - a2))) / b2
        best = min(best, rho)
    return best


#: Outcomes of ``box_cut``.
CUT, INSIDE, EMPTY_CUT, NOT_COCENTRED = 0, 1, 2, 3


@njit((_V, _V, _V, _M, _F, _F), cache=True)
def box_cut(q: np.ndarray, lo: np.ndarray, hi: np.ndarray, F: np.ndarray, center_tol: float,
            shrink: float) -> tuple[int, np.ndarray]:
    """The tests that open ``EllipsoidBackend._intersect_factor`` for E = q + F B2 and the box
    [lo, hi]: NOT_COCENTRED if max_i |q_i - (lo_i + hi_i) / 2| > center_tol (1 + ||q||_inf);
    else r = min(hi - q, q - lo) (the radius of the box about q inside [lo, hi], Lemma 2) and
    EMPTY_CUT if some r_i <= 0, INSIDE if every half-width ||F_i|| <= r_i (1 - shrink) (E lies
    in the box), CUT otherwise; returns (outcome, r)."""
    n = q.size
    offset, scale = 0.0, 0.0
    for i in range(n):
        offset = max(offset, abs(q[i] - (lo[i] + hi[i]) / 2.0))
        scale = max(scale, abs(q[i]))
    r = np.empty(n)
    if offset > center_tol * (1.0 + scale):
        return NOT_COCENTRED, r
    inside = True
    for i in range(n):
        r[i] = min(hi[i] - q[i], q[i] - lo[i])
        if not r[i] > 0.0:
            return EMPTY_CUT, r
        half = 0.0
        for j in range(F.shape[1]):
            half += F[i, j] * F[i, j]
        if not np.sqrt(half) <= r[i] * (1.0 - shrink):
            inside = False
    return (INSIDE if inside else CUT), r


@njit(cache=True)
def _box_qp_faces(H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, pivot_rel: float,
                  kkt_tol: float) -> tuple[np.ndarray, bool]:
    """argmin over lo <= u <= hi of u^T H u + 2 g^T u (H symmetric positive semidefinite, m
    small), by the faces of the box, and whether its optimality conditions hold.

    Some minimiser u* has the most coordinates at a bound among the minimisers; on the face F
    whose relative interior holds it (the other coordinates free), H_FF is nonsingular (a null
    direction of H_FF would lead from u* to a minimiser with one more bound reached), so u*
    solves H_FF u_F = -(g_F + H_FB u_B). Every face (each coordinate free, at lo or at hi;
    3^m of them, a coordinate with lo = hi only fixed) whose H_FF has Cholesky pivots above
    ``pivot_rel`` times its largest diagonal entry is solved; the feasible solution of least
    value is returned. Its KKT conditions are then checked (gradient r = H u + g: |r_i| small
    where lo_i < u_i < hi_i, r_i >= -small at lo_i, r_i <= small at hi_i, small = ``kkt_tol``
    times the gradient's scale); False means the caller must solve it another way."""
    m = g.size
    best = lo.copy()
    best_val = np.inf
    state = np.zeros(m, dtype=np.int64)  # 0: at lo, 1: at hi, 2: free
    u = np.empty(m)
    free = np.empty(m, dtype=np.int64)
    H_buf, R_buf, rhs_buf = np.empty((m, m)), np.empty((m, m)), np.empty(m)  # a face's blocks: views
    while True:
        nf = 0
        for i in range(m):
            if state[i] == 2:
                free[nf] = i
                nf += 1
            else:
                u[i] = lo[i] if state[i] == 0 else hi[i]
        ok = True
        if nf > 0:
            Hf, rhs = H_buf[:nf, :nf], rhs_buf[:nf]
            big = 0.0
            for a in range(nf):
                ia = free[a]
                s = -g[ia]
                for j in range(m):
                    if state[j] != 2:
                        s -= H[ia, j] * u[j]
                rhs[a] = s
                for b in range(nf):
                    Hf[a, b] = H[ia, free[b]]
                big = max(big, Hf[a, a])
            R = R_buf[:nf, :nf]  # cholesky_into writes every entry
            ok = big > 0.0 and cholesky_into(Hf, R)
            if ok:
                for a in range(nf):
                    if R[a, a] * R[a, a] < pivot_rel * big:
                        ok = False
            if ok:
                x = cholesky_solve(R, rhs)
                for a in range(nf):
                    ia = free[a]
                    if not (lo[ia] <= x[a] <= hi[ia]):
                        ok = False
                    u[ia] = x[a]
        if ok:
            val = 0.0
            for i in range(m):
                hu = 0.0
                for j in range(m):
                    hu += H[i, j] * u[j]
                val += u[i] * hu + 2.0 * g[i] * u[i]
            if val < best_val:
                best_val = val
                best[:] = u
        # the next face: count in base 3 over the coordinates that are not fixed
        i = 0
        while i < m:
            if hi[i] > lo[i] and state[i] < 2:
                state[i] += 1
                break
            state[i] = 0
            i += 1
        if i == m:
            break
    scale = 0.0
    r = np.empty(m)
    for i in range(m):
        s = g[i]
        t = abs(g[i])
        for j in range(m):
            s += H[i, j] * best[j]
            t += abs(H[i, j] * best[j])
        r[i] = s
        scale = max(scale, t)
    small = kkt_tol * max(scale, 1e-300)
    for i in range(m):
        if hi[i] <= lo[i]:
            continue
        if best[i] <= lo[i]:
            if r[i] < -small:
                return best, False
        elif best[i] >= hi[i]:
            if r[i] > small:
                return best, False
        elif abs(r[i]) > small:
            return best, False
    return best, True


@njit((_M, _V, _V, _V, _F, _F), cache=True)
def box_qp_faces(H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, pivot_rel: float,
                 kkt_tol: float) -> tuple[np.ndarray, bool]:
    """``_box_qp_faces`` (above), one compiled call."""
    return _box_qp_faces(H, g, lo, hi, pivot_rel, kkt_tol)


@njit(cache=True)
def _residual2(K: np.ndarray, a: np.ndarray, u: np.ndarray) -> float:
    """||a + K u||^2."""
    total = 0.0
    for i in range(a.size):
        r = a[i]
        for j in range(u.size):
            r += K[i, j] * u[j]
        total += r * r
    return total


@njit((_M, _V, _V, _V, _F, _F, _F, _F), cache=True)
def faces_bisection(K: np.ndarray, a: np.ndarray, lo: np.ndarray, hi: np.ndarray, s2: float, t_tol: float,
                    pivot_rel: float, kkt_tol: float) -> tuple[np.ndarray, int]:
    """The bisection of ``EllipsoidStepSolver._min_norm`` (argmin ||v||_inf over [lo, hi] with
    ||a + K v||^2 <= s2; lo <= 0 <= hi is not assumed) with every test by ``_box_qp_faces``, in one
    compiled call: (v, 0) the feasible end of the final bracket, (v, 1) infeasible (the box's
    minimum exceeds s2), (v, 2) a face solve failed its KKT check (the caller redoes it)."""
    n, m = K.shape
    H = np.zeros((m, m))
    g = np.zeros(m)
    for i in range(n):
        for j in range(m):
            g[j] += K[i, j] * a[i]
            for k in range(m):
                H[j, k] += K[i, j] * K[i, k]
    v, ok = _box_qp_faces(H, g, lo, hi, pivot_rel, kkt_tol)
    if not ok:
        return v, 2
    if _residual2(K, a, v) > s2:
        return v, 1
    t_lo = max(0.0, np.max(lo), np.max(-hi))
    t_hi = max(np.max(-lo), np.max(hi), t_lo)
    best = v
    v, ok = _box_qp_faces(H, g, np.maximum(lo, -t_lo), np.minimum(hi, t_lo), pivot_rel, kkt_tol)
    if not ok:
        return v, 2
    if _residual2(K, a, v) <= s2:
        return v, 0
    while t_hi - t_lo > t_tol * (1.0 + t_hi):
        t = 0.5 * (t_lo + t_hi)
        v, ok = _box_qp_faces(H, g, np.maximum(lo, -t), np.minimum(hi, t), pivot_rel, kkt_tol)
        if not ok:
            return v, 2
        if _residual2(K, a, v) <= s2:
            t_hi, best = t, v
        else:
            t_lo = t
    return best, 0
