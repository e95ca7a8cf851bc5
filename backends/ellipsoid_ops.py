"""Numerical kernels of the ellipsoid backend (docs/operators.md#ellipsoid).

Ellipsoids are E(q, Q) = q + L B2 with Q = L L^T. Every inner operator below is either a
closed form with a proof in its docstring, or a semidefinite program whose answer is
re-checked (and shrunk until the check passes) before it becomes a set:

- ``ball_image_radius``: a certified upper bound on max_{||u|| <= 1} ||a + K u|| (the
  Lagrange dual of the trust-region problem; lossless by the S-lemma), the containment check
  "a + K B2 inside B2" used to verify SDP answers.
- Minkowski difference E minus a box: homothetic shrink, the Cauchy-Schwarz family and the
  exact maximum-volume inscribed ellipsoid of E minus the box (``DifferenceSDP``;
  docs/operators.md#ellipsoid-difference).
- Maxima over the 2^(n-1) vertex sign patterns of a box: enumerated up to VERTEX_MAX_DIM,
  certified O(n^3) bounds above it (``vertex_bound``, ``certified_family_scale``,
  ``inscribed_radius_bound``; docs/operators.md#ellipsoid-dimension).
- Minkowski sum E plus a zonotope: the closed-form best inner ellipsoid of a sum of two
  ellipsoids, vol factor prod(1 + sigma_i) (docs/operators.md#ellipsoid-sum).
- E intersected with a co-centred box: closed-form shrinks ((a), (b) and a per-axis variant;
  docs/operators.md#ellipsoid-box-intersection) and the maximum-volume inscribed ellipsoid
  (``IntersectionSDP``, Boyd and Vandenberghe 2004, §8.4.2).
- The controller problem of eq. (15) for an ellipsoidal target (an SOCP in u), solved exactly
  for m = 2 by bisection on ||u||_inf with an exact 2-D box-constrained least-squares test
  (``EllipsoidStepSolver``, docs/operators.md#ellipsoid-controller). It has no LP: of the
  controller LPs' shared rows (``setreps.controller_rows``) it uses the objective's reference
  input (``reference_input``).

All SDPs are posed in coordinates normalized by the minuend (its ellipsoid becomes the unit
ball), so their data is O(1) however thin the ellipsoid is.
"""

from __future__ import annotations

import warnings
from functools import lru_cache
from itertools import product
from typing import NamedTuple

import cvxpy as cp
import numpy as np
from scipy.linalg.lapack import dgeqrf, dtrtri
from scipy.optimize import lsq_linear

from setreps.backend import StepSolution
from setreps.controller_rows import reference_input
from setreps.errors import SolverError
from setreps.options import one_of
from setreps.tracking_lp import OBJECTIVES

from .ellipsoid_kernels import (
    box_qp_faces,
    closed_forms,
    dual_bisection,
    faces_bisection,
    family_newton,
    mvie_barrier,
    sum_factor,
    zonotope_sum,
)

#: Every closed-form inner result is scaled about its centre by (1 - ROUNDING_SHRINK): the
#: proofs are in exact arithmetic, the floating-point construction errs by ~n eps relative.
ROUNDING_SHRINK = 1e-12
#: An SDP answer is kept only if it passes its containment check with this relative slack
#: (in the normalized coordinates, where the containing set is the unit ball or unit box).
CONTAINMENT_MARGIN = 1e-9
#: A factor whose smallest |R_ii| in a QR factorization is below this times the largest is
#: treated as rank deficient (the set is not full-dimensional).
DEGENERATE_TOL = 1e-12
#: A set whose smallest semi-axis is below this times (1 + ||centre||_inf) is treated as empty:
#: membership of its points is then decided by rounding (1e-12 is ~5000 ulps of the centre).
RESOLUTION = 1e-12
#: Bisection steps of the scalar dual in ``ball_image_radius`` (the bound is valid at every
#: step; 40 make its relative excess ~4^-40, far below CONTAINMENT_MARGIN).
DUAL_BISECTIONS = 40
#: The controller's bisection on t = ||u - u_ref||_inf stops when the bracket is below this
#: times (1 + t): u is then optimal to that relative accuracy (its feasibility is exact).
T_TOL = 1e-10
#: Up to this many inputs the controller's box least squares is solved on the faces of the box
#: (3^m small systems in one compiled call, ``ellipsoid_kernels.box_qp_faces``: 15-70 us for
#: m = 3-5, where scipy's BVLS takes 45-170 us, some 30 times per bisection). At m = 6 the
#: faces cost what BVLS does. Above it, or if the faces' answer fails its optimality check, BVLS.
FACE_MAX_INPUTS = 5
#: ``box_qp_faces``: a face whose Cholesky pivot is below this times its largest diagonal entry
#: is not solved (its minimiser is on a smaller face), and the KKT check's relative slack.
FACE_PIVOT = 1e-12
FACE_KKT = 1e-9
#: scipy's BVLS stops after as many iterations as there are variables, and on about 0.1 % of
#: the controller's random test problems of 3-9 inputs that ends it before the optimum (a
#: ``SolverError``); with BVLS_ITERATIONS per input plus BVLS_ITERATIONS_EXTRA none did.
BVLS_ITERATIONS, BVLS_ITERATIONS_EXTRA = 20, 100
#: A returned control must put the next state at gauge <= s (1 + VERIFY_TOL) in the target
#: (s = 1, or the scaling asked for); otherwise the solver raises ``SolverError``.
VERIFY_TOL = 1e-9
#: SDP statuses whose answer is worth checking (the check decides, not the status).
SDP_USABLE = ("optimal", "optimal_inaccurate")
#: Newton steps of ``cauchy_schwarz_difference`` (it stops earlier when the Newton decrement
#: is below FAMILY_DECREMENT; each iterate is a valid member, so the cap only costs volume).
FAMILY_NEWTON_STEPS = 30
#: The Newton decrement (grad^T H^{-1} grad) below which ``cauchy_schwarz_difference`` stops:
#: the log-volume is then within about half of it of the family's maximum.
FAMILY_DECREMENT = 1e-10
#: ``intersection_mvie``: the barrier weight t grows by this factor per centring; the method
#: stops when the duality gap bound 2n / t (of log det X) is below BARRIER_GAP; each centring
#: takes at most BARRIER_NEWTON_STEPS Newton steps and stops at a Newton decrement below
#: 2 BARRIER_NEWTON_TOL.
BARRIER_GROWTH = 20.0
BARRIER_GAP = 1e-5
BARRIER_NEWTON_STEPS = 30
BARRIER_NEWTON_TOL = 1e-8
#: Up to this dimension the box operators take their maxima over the 2^(n-1) vertex sign
#: patterns of the box (``vertex_scales``, the vertex images that check the difference's
#: refinement, ``Ellipsoid.inscribed_radius``); above it, certified bounds in O(n^3)
#: (``vertex_bound``, ``certified_family_scale``, ``inscribed_radius_bound``;
#: docs/operators.md#ellipsoid-dimension). The studies have n <= 12: their results are those of
#: the enumeration.
VERTEX_MAX_DIM = 12
#: ``vertex_bound`` inflates its bound by the factor 1 + BOUND_ROUNDING (n + 2)^2, above its own
#: rounding error (at most about (n + 2)^2 eps relative, see its docstring).
BOUND_ROUNDING = 8.0 * float(np.finfo(float).eps)


@lru_cache(maxsize=None)
def orthant_signs(n: int, half: bool = True) -> np.ndarray:
    """Sign patterns sigma in {-1, 1}^n (rows); with ``half`` only those with sigma_1 = 1,
    one of each +-pair (enough for a set symmetric about the point in question)."""
    signs = np.array(list(product((-1.0, 1.0), repeat=n)))
    if half:
        signs = signs[signs[:, 0] > 0]
    signs.setflags(write=False)
    return signs


@lru_cache(maxsize=None)
def support_signs(support: tuple[bool, ...]) -> np.ndarray:
    """(n, 2^(k-1)): the sign patterns of ``orthant_signs(k)`` on the k coordinates where
    ``support`` is True, zero elsewhere (transposed). Box vertices diag(w) sigma that differ
    only where w_i = 0 coincide, so these columns give each distinct +-pair of vertices once."""
    idx = np.flatnonzero(support)
    out = np.zeros((len(support), max(1, 2 ** (idx.size - 1))))
    if idx.size:
        out[idx] = orthant_signs(idx.size).T
    out.setflags(write=False)
    return out


def resolved(L: np.ndarray, q: np.ndarray) -> bool:
    """True if q + L B2 is a usable full-dimensional set: its smallest semi-axis (sigma_min(L))
    is at least RESOLUTION (1 + ||q||_inf), above the floating-point resolution of its points."""
    return bool(np.linalg.svd(L, compute_uv=False)[-1] >= RESOLUTION * (1.0 + np.abs(q).max()))


@lru_cache(maxsize=None)
def upper_mask(rows: int, cols: int) -> np.ndarray:
    """(min(rows, cols), cols): ones on and above the diagonal, zeros below (read-only)."""
    mask = np.triu(np.ones((min(rows, cols), cols)))
    mask.setflags(write=False)
    return mask


def lower_factor(G: np.ndarray) -> np.ndarray | None:
    """The Cholesky factor L (lower triangular, positive diagonal) of G G^T, computed from G
    by a QR factorization of G^T (G^T = Q R gives G G^T = R^T R) so that the condition number
    is not squared. None if G is rank deficient (relative to DEGENERATE_TOL). LAPACK's dgeqrf
    is called directly (``np.linalg.qr``'s wrapper costs ten times the factorization of a
    3 x 3 matrix); R is the upper triangle of its first min(k, n) rows."""
    packed, _, _, info = dgeqrf(np.asarray(G, float).T)
    if info != 0:
        return None
    R = packed[:min(packed.shape)] * upper_mask(*packed.shape)
    d = np.diag(R)
    scale = np.abs(d).max(initial=0.0)
    if scale == 0.0 or np.abs(d).min() <= DEGENERATE_TOL * scale or not np.all(np.isfinite(R)):
        return None
    return (R * np.sign(d)[:, None]).T


def log_abs_det_lower(L: np.ndarray) -> float:
    """log |det L| of a triangular L (= log vol(q + L B2) - log vol(B2))."""
    return float(np.log(np.abs(L.diagonal())).sum())


# ---------------------------------------------------------------------------------------------
# Containment certificate
# ---------------------------------------------------------------------------------------------


def ball_image_radius(A: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Upper bounds on max_{||u||_2 <= 1} ||a + K u||_2 for every column a of A (n, V).

    With K = U diag(sigma) W^T and b = U^T a, weak Lagrange duality gives, for every
    mu > sigma_max^2,

        max ||a + K u||^2 <= D(mu) = mu + ||a||^2 + sum_i sigma_i^2 b_i^2 / (mu - sigma_i^2),

    and the S-lemma makes min_mu D(mu) equal to the maximum (the trust-region problem has no
    duality gap). D is convex; its minimiser lies in [sigma_max^2, sigma_max^2 + sqrt(S)],
    S = sum sigma_i^2 b_i^2 (there D' >= 0); bisection on D' converges to it, and D is
    evaluated at the upper end of the bracket, a point where it is a valid bound (D is flat
    at its minimum, so DUAL_BISECTIONS halvings leave a relative excess of about 4^-steps).
    So ``a + K B2`` lies in the unit ball iff the returned value is <= 1 (up to rounding).
    The bisection is the compiled ``ellipsoid_kernels.dual_bisection``.
    """
    A = np.asarray(A, float)
    U, sig, _ = np.linalg.svd(np.asarray(K, float))
    s2 = (sig**2)[:, None]
    w = s2 * (U.T @ A) ** 2
    a2 = (A**2).sum(axis=0)
    smax = float(s2[0, 0]) if s2.size else 0.0
    S = w.sum(axis=0)
    live = S > 0
    lo = np.full(A.shape[1], smax)
    hi = smax + np.where(live, np.sqrt(S), 1.0)  # columns with S = 0 need no search
    hi, terms = dual_bisection(s2[:, 0], w, lo, hi, DUAL_BISECTIONS)
    return np.sqrt(np.where(live, hi + a2 + terms, smax + a2))


def fit_scale(A: np.ndarray, K: np.ndarray, limit: float) -> float:
    """A t in [0, 1] with max_v max_{||u|| <= 1} ||a_v + t K u|| <= limit (checked by
    ``ball_image_radius`` on t K), as large as one secant step allows (1 if t = 1 passes, 0 if
    none is found).

    f(t) = max_v max_u ||a_v + t K u|| is convex in t, so f(t) <= (1 - t) f(0) + t f(1) and the
    t at which this chord reaches ``limit`` is feasible; it is re-checked anyway."""
    f1 = float(ball_image_radius(A, K).max())
    if f1 <= limit:
        return 1.0
    f0 = float(np.sqrt((A**2).sum(axis=0)).max())
    if f0 >= limit:
        return 0.0
    t = (limit - f0) / (f1 - f0)
    return t if float(ball_image_radius(A, t * K).max()) <= limit else 0.0


# ---------------------------------------------------------------------------------------------
# Minkowski difference E(q, L L^T) minus the box [-w_bar, w_bar]
# ---------------------------------------------------------------------------------------------


def vertex_scales(Linv: np.ndarray, W: np.ndarray, signs: np.ndarray) -> np.ndarray:
    """s = 1 - max_v ||L^{-1} v|| over the vertices v of [-w, w], for each row w of W (K, n),
    by enumeration: ``signs`` (n, V) holds one sign pattern of each +-pair of vertices
    v = diag(w) sigma (``orthant_signs(n).T``; vertices that coincide where w_i = 0 give equal
    images). The maximum of the convex ||L^{-1} w|| over the box is at a vertex, and by symmetry
    one of each +-pair suffices: the exact s of ``homothetic_scales``."""
    images = (Linv[None, :, :] * W[:, None, :]) @ signs  # (K, n, V): L^{-1} diag(w) sigma
    return 1.0 - np.sqrt((images**2).sum(axis=1).max(axis=1))


def vertex_bound(P: np.ndarray, W: np.ndarray) -> np.ndarray:
    """Certified upper bounds (K,) on max over sigma in {-1, 1}^n of sigma^T M sigma,
    M = diag(w) P diag(w), for each row w of W (K, n) and P symmetric positive semidefinite, in
    O(n^3) per row. With P = L^{-T} L^{-1} this bounds max_v ||L^{-1} v||^2 over the vertices
    v = diag(w) sigma of the box [-w, w] (docs/operators.md#ellipsoid-dimension).

    The bound is min(sum_ij |M_ij|, k lambda_max(M)), k the number of non-zero w_i, inflated by
    1 + BOUND_ROUNDING (n + 2)^2. Proof: sigma^T M sigma = sum_ij M_ij sigma_i sigma_j <=
    sum_ij |M_ij| since |sigma_i sigma_j| = 1; and the rows and columns of M where w_i = 0
    vanish, so with S the support of w, sigma^T M sigma = sigma_S^T M_SS sigma_S <=
    lambda_max(M_SS) ||sigma_S||^2 = k lambda_max(M) (M_SS has the non-zero eigenvalues of M).

    Rounding: the computed P_ij errs by at most gamma_n (|L^{-1}|^T |L^{-1}|)_ij <=
    gamma_n sqrt(P_ii P_jj) (Cauchy-Schwarz), so M by at most gamma_(n+2) u_i u_j entrywise with
    u_i = |w_i| sqrt(P_ii), ||u||^2 = trace M. That moves sum_ij |M_ij| by at most
    gamma_(n+2) (sum u_i)^2 <= gamma_(n+2) k trace M and lambda_max by at most
    gamma_(n+2) trace M, plus the eigensolver's O(n eps lambda_max); trace M is below both
    bounds. So the relative error is about (n + 2)^2 eps at most, which the inflation covers."""
    n = P.shape[0]
    absW = np.abs(W)
    entrywise = ((absW @ np.abs(P)) * absW).sum(axis=1)
    M = W[:, :, None] * P[None, :, :] * W[:, None, :]
    spectral = np.count_nonzero(W, axis=1) * np.maximum(np.linalg.eigvalsh(M)[:, -1], 0.0)
    return np.minimum(entrywise, spectral) * (1.0 + BOUND_ROUNDING * (n + 2) ** 2)


def homothetic_scales(Linv: np.ndarray, W: np.ndarray) -> np.ndarray:
    """The homothetic scale s of the Minkowski difference of eq. (13) (the difference of
    Theorem 8's step, eq. (14)) for each row w of W (K, n): E(q, s^2 Q) + [-w, w] inside E(q, Q)
    for E = q + L B2 (docs/operators.md#ellipsoid-difference), s = 1 - max_v ||L^{-1} v|| over the
    box's vertices v. Up to VERTEX_MAX_DIM by enumeration (``vertex_scales`` on
    ``orthant_signs(n)``), above it s = 1 - sqrt(``vertex_bound``) with P = L^{-T} L^{-1}, a
    smaller s (docs/operators.md#ellipsoid-dimension).

    Proof (for any s <= 1 - max_v ||L^{-1} v||): for z = q + s L u (||u|| <= 1) and a box vertex
    v, ||L^{-1}(z + v - q)|| <= s + ||L^{-1} v|| <= 1; the box is the convex hull of its
    vertices and E is convex. With the exact maximum the shrink is exact within the homothets
    of E."""
    n = Linv.shape[0]
    if n <= VERTEX_MAX_DIM:
        return vertex_scales(Linv, W, orthant_signs(n).T)
    return 1.0 - np.sqrt(vertex_bound(Linv.T @ Linv, W))


def inscribed_radius_bound(Linv: np.ndarray, a: np.ndarray) -> float:
    """A certified lower bound on the largest rho with x + rho [-1, 1]^n inside E = q + L B2, in
    O(n^3), for a = L^{-1}(x - q) with ||a|| < 1 (``Ellipsoid.inscribed_radius`` above
    VERTEX_MAX_DIM; docs/operators.md#ellipsoid-dimension):

        rho = (1 - ||a||^2) / (c + sqrt(c^2 + B^2 (1 - ||a||^2))),   times 1 - ROUNDING_SHRINK,

    with c = ||L^{-T} a||_1 and B^2 = ``vertex_bound`` (w = 1) >= max_sigma ||L^{-1} sigma||^2.
    Proof: the box lies in E iff its vertices x + rho sigma do, and for each sign pattern
    ||a + rho L^{-1} sigma||^2 = ||a||^2 + 2 rho a^T L^{-1} sigma + rho^2 ||L^{-1} sigma||^2 <=
    ||a||^2 + 2 rho c + rho^2 B^2 (max_sigma sigma^T L^{-T} a = ||L^{-T} a||_1), which is 1 at the
    rho above (the positive root, in the form without cancellation). Since c <= ||a|| B
    (Cauchy-Schwarz), rho >= (1 - ||a||) / B, the triangle-inequality bound; about the centre
    both are 1 / B."""
    n = a.size
    B2 = float(vertex_bound(Linv.T @ Linv, np.ones((1, n)))[0])
    c = float(np.abs(Linv.T @ a).sum())
    slack = 1.0 - float(a @ a)
    return (1.0 - ROUNDING_SHRINK) * slack / (c + np.sqrt(c * c + B2 * slack))


class FamilyMember(NamedTuple):
    """A member of the Cauchy-Schwarz family (``cauchy_schwarz_difference``): the factor C
    (lower triangular) and its weights theta (k,) and theta_0 = 1 - sum theta_j."""

    factor: np.ndarray
    theta: np.ndarray
    theta0: float


def cauchy_schwarz_difference(G: np.ndarray) -> FamilyMember | None:
    """A factor C (lower triangular) with C B2 + G B_inf^k inside B2, with its weights
    (docs/operators.md#ellipsoid-difference), or None if no member of the family below was
    found. G (n, k): the normalized box generators L^{-1} w_j e_j (columns g_j).

    The family: for weights theta_j > 0 with theta_0 = 1 - sum theta_j > 0 and
    S(theta) = I - G diag(theta)^{-1} G^T positive definite, C C^T = theta_0 S(theta). Inner:
    C B2 + G B_inf lies in B2 iff ||C^T l|| + sum_j |g_j^T l| <= ||l|| for every l (support
    functions), and by Cauchy-Schwarz (a_0 + sum a_j)^2 <= a_0^2 / theta_0 + sum a_j^2 / theta_j
    = l^T S l + l^T G diag(theta)^{-1} G^T l = ||l||^2.

    The weights theta (k entries, theta_0 = 1 - sum theta_j) maximize the concave
    f(theta) = n log theta_0 + log det S(theta), S = I - G diag(theta)^{-1} G^T, over the open
    simplex where S is positive definite, by Newton's method with a backtracking line search
    (every iterate stays feasible, so every iterate's set is inner). With B = G^T S^{-1} G:

        df/dtheta_j = -n / theta_0 + B_jj / theta_j^2,
        d2f/dtheta_j dtheta_l = -n / theta_0^2 - B_jl^2 / (theta_j^2 theta_l^2) - delta_jl 2 B_jj / theta_j^3.

    The start is theta_j = tau ||g_j|| with tau = sqrt(mu / sum ||g_j||), mu the largest
    eigenvalue of sum_j ||g_j|| gh_j gh_j^T (gh_j = g_j / ||g_j||): feasible iff
    mu sum ||g_j|| < 1 (else None). The Newton iteration is the compiled
    ``ellipsoid_kernels.family_newton``."""
    norms = np.sqrt((G**2).sum(axis=0))
    total = float(norms.sum())
    if total <= 0.0:
        return None
    mu = float(np.linalg.eigvalsh((G / norms) @ G.T)[-1])
    if mu * total >= 1.0:
        return None
    R, theta, th0, ok = family_newton(G, np.sqrt(mu / total) * norms, FAMILY_NEWTON_STEPS, FAMILY_DECREMENT)
    return FamilyMember(np.sqrt(th0) * R, theta, th0) if ok else None


def certified_family_scale(K: np.ndarray, G: np.ndarray, member: FamilyMember, limit: float) -> float:
    """A t in [0, 1] with t K B2 + G B_inf^k inside limit B2, certified by the Cauchy-Schwarz
    inequality of the family with the member's weights, in O(n^3) (no vertex enumeration; the
    check of the difference's refinement above VERTEX_MAX_DIM, docs/operators.md#ellipsoid-dimension).
    0 if the certificate fails. K (n, n): the normalized factor actually stored, L^{-1} L';
    G (n, k): the normalized generators.

    Certificate: with omega = theta_0 + sum theta_j, T = (limit^2 / omega) I - G diag(theta)^{-1} G^T
    and X = T - (t^2 / theta_0) K K^T, if X is positive semidefinite then for every l

        (t ||K^T l|| + sum_j |g_j^T l|)^2 <= omega (t^2 ||K^T l||^2 / theta_0 + sum_j (g_j^T l)^2 / theta_j)
                                          <= limit^2 ||l||^2

    (Cauchy-Schwarz), so the support function of t K B2 + G B_inf^k is at most that of
    limit B2: the set is inside. With T = V diag(lambda) V^T (lambda > 0), X >= mu T for
    t^2 = (1 - mu) theta_0 / ||diag(lambda)^{-1/2} V^T K||_2^2; mu = 2 delta / lambda_min(T) makes
    X >= 2 delta I in exact arithmetic, and the computed X must pass lambda_min(X) >= delta,
    delta = 4 n (n + k + 2) eps: the entries of the terms of X err by at most (n + k) eps
    times products of square roots of their diagonals (whose traces are at most n limit^2 /
    omega), the eigenvalues by O(n eps ||X||). For the member itself, K K^T = theta_0 S(theta)
    and T = S(theta) - (1 - limit^2 / omega) I: 1 - t^2 is about
    (1 - limit^2 / omega) / lambda_min(S)."""
    n, k = G.shape
    delta = 4.0 * n * (n + k + 2) * float(np.finfo(float).eps)
    D = (G / member.theta) @ G.T
    omega = member.theta0 + float(member.theta.sum())
    T = (limit * limit / omega) * np.eye(n) - D
    lam, V = np.linalg.eigh(T)
    if not lam[0] > 4.0 * delta:
        return 0.0
    mu = 2.0 * delta / lam[0]
    t = min(1.0, float(np.sqrt((1.0 - mu) * member.theta0)
                       / np.linalg.norm((V.T @ K) / np.sqrt(lam)[:, None], 2)))
    X = T - (t * t / member.theta0) * (K @ K.T)
    return t if float(np.linalg.eigvalsh(X)[0]) >= delta else 0.0


class DifferenceSDP:
    """Maximum-volume ellipsoid C B2 (C symmetric PSD) with a_v + C B2 inside B2 for every
    column a_v of a parameter matrix (n, V) (docs/operators.md#ellipsoid-difference).

    In the coordinates x = q + L z of the minuend E(q, L L^T), "E' + box inside E" for a
    co-centred E' = q + L C B2 is "a_v + C B2 inside B2 for every box vertex image
    a_v = L^{-1} v" (the vertices suffice by convexity, one of each +-pair by symmetry). Each
    such containment is, by the S-procedure (lossless for one quadratic constraint), the LMI

        [[I, a_v, C], [a_v^T, 1 - lambda_v, 0], [C, 0, lambda_v I]] >= 0,  lambda_v >= 0,

    and log det C is maximised. The MVIE of the (centrally symmetric) difference is centred
    at q, so this is the exact maximum-volume inscribed ellipsoid of E minus the box. Built
    once per shape (n, V) with a cvxpy Parameter (DPP), re-solved per call; V = 2^(k-1) for a
    box with k non-zero half-widths (``support_signs``).
    """

    def __init__(self, n: int, V: int, solver: str) -> None:
        self.solver = solver
        self.vertices = cp.Parameter((n, V))
        self.C = cp.Variable((n, n), symmetric=True)
        lam = cp.Variable(V, nonneg=True)
        eye = np.eye(n)
        zero_col, zero_row = np.zeros((n, 1)), np.zeros((1, n))
        constraints = []
        for v in range(V):
            a = cp.reshape(self.vertices[:, v], (n, 1), order="F")
            one_minus = cp.reshape(1 - lam[v], (1, 1), order="F")
            lmi = cp.bmat([[eye, a, self.C], [a.T, one_minus, zero_row],
                           [self.C, zero_col, lam[v] * eye]])
            constraints.append(lmi >> 0)
        self.problem = cp.Problem(cp.Maximize(cp.log_det(self.C)), constraints)

    def solve(self, vertex_images: np.ndarray) -> tuple[np.ndarray | None, str]:
        """(C symmetric PSD, or None if the solver gave no usable answer; the status)."""
        self.vertices.value = vertex_images
        return _solve_symmetric(self.problem, self.C, self.solver)


def intersection_mvie(P: np.ndarray, X0: np.ndarray) -> np.ndarray | None:
    """The maximum-volume ellipsoid X^{1/2} B2 inside B2 and the slabs |p_i^T z| <= 1
    (P = (p_i^T), the problem of ``IntersectionSDP``) by a barrier method
    (docs/operators.md#ellipsoid-box-intersection), returned as a factor C (C C^T = X), or None
    if the iteration fails. X0: a strictly feasible start (0 < X0, X0 < I, p_i^T X0 p_i < 1).

    In X = C C^T the problem is max log det X s.t. X <= I and p_i^T X p_i <= 1 (C B2 lies in
    the slab iff ||C^T p_i|| <= 1, in B2 iff X <= I). For t = 1, BARRIER_GROWTH, ... the
    centring problem min -t log det X - log det(I - X) - sum_i log(1 - p_i^T X p_i) is solved
    by Newton's method (the Hessian is t X^{-1} (x) X^{-1} + (I - X)^{-1} (x) (I - X)^{-1} +
    sum_i vec(p_i p_i^T) vec(p_i p_i^T)^T / s_i^2 on vec X, positive definite; a backtracking
    line search keeps every iterate strictly feasible) until the barrier's gap, 2n / t, is
    below BARRIER_GAP. Every iterate is feasible, so the answer is inner whatever the
    accuracy; the caller still checks it exactly. The iteration is the compiled
    ``ellipsoid_kernels.mvie_barrier``."""
    X, ok = mvie_barrier(np.asarray(P, float), np.asarray(X0, float), BARRIER_GROWTH, BARRIER_GAP,
                         BARRIER_NEWTON_STEPS, BARRIER_NEWTON_TOL)
    if not ok:
        return None
    vals, vecs = np.linalg.eigh(X)
    if vals.min() <= 0.0:
        return None
    return vecs * np.sqrt(vals)


class IntersectionSDP:
    """Maximum-volume ellipsoid C B2 (C symmetric PSD) inside B2 and inside the slabs
    |p_i^T z| <= 1, with P = (p_i^T) a parameter (Boyd and Vandenberghe 2004, §8.4.2).

    With x = x~ + L z, E(x~, L L^T) is the unit ball and the co-centred box x~ + [-r, r] is
    {z : |p_i^T z| <= 1}, P = diag(r)^{-1} L. The MVIE of a symmetric set is co-centred; an
    ellipsoid C B2 lies in B2 iff C <= I (C symmetric PSD) and in the slab i iff
    ||C p_i|| <= 1 (its support function). Built once per dimension (DPP), re-solved per call.
    """

    def __init__(self, n: int, solver: str) -> None:
        self.solver = solver
        self.P = cp.Parameter((n, n))
        self.C = cp.Variable((n, n), symmetric=True)
        constraints = [np.eye(n) - self.C >> 0, cp.norm(self.P @ self.C, 2, axis=1) <= 1]
        self.problem = cp.Problem(cp.Maximize(cp.log_det(self.C)), constraints)

    def solve(self, P: np.ndarray) -> tuple[np.ndarray | None, str]:
        self.P.value = P
        return _solve_symmetric(self.problem, self.C, self.solver)


def _solve_symmetric(problem: cp.Problem, C: cp.Variable, solver: str) -> tuple[np.ndarray | None, str]:
    """Solve; return (the symmetric PSD factor with the same image of B2 (|eigenvalues|), the
    status), the factor None if the solver failed. The caller verifies containment."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "may be inaccurate": we verify
            problem.solve(solver=solver)
    except cp.error.SolverError:
        return None, "solver_error"
    if problem.status not in SDP_USABLE or C.value is None or not np.all(np.isfinite(C.value)):
        return None, str(problem.status)
    vals, vecs = np.linalg.eigh(0.5 * (C.value + C.value.T))
    return (vecs * np.abs(vals)) @ vecs.T, str(problem.status)


# ---------------------------------------------------------------------------------------------
# Minkowski sum with a zonotope, intersection with a box: closed forms
# ---------------------------------------------------------------------------------------------


def inner_sum_factor(G1: np.ndarray, G1inv: np.ndarray, G2: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The best inner ellipsoid of (G1 B2) + (G2 B2) among {(G1 + G2 S) B2 : ||S|| <= 1}
    (docs/operators.md#ellipsoid-sum): with the thin SVD G1^{-1} G2 = U Sigma V^T and S = V U^T,

        F = G1 + G2 V U^T = G1 (I + U Sigma U^T),   log|det F| = log|det G1| + sum log(1 + sigma_i),

    and F^{-1} = (I - U diag(sigma / (1 + sigma)) U^T) G1^{-1} (U has orthonormal columns).
    Inner: F u = G1 u + G2 (S u) with ||S u|| <= ||u||. G1 (n, n) invertible with its inverse
    G1inv, G2 (n, m). Returns (F, F^{-1}, log|det F| - log|det G1|); one generator (m = 1)
    needs no SVD (sigma = ||M||, U = M / sigma). Compiled: ``ellipsoid_kernels.sum_factor``."""
    return sum_factor(np.asarray(G1, float), np.asarray(G1inv, float), np.asarray(G2, float))


def inner_zonotope_sum(G1: np.ndarray, G1inv: np.ndarray, Gz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A factor F with F B2 inside (G1 B2) + (Gz B_inf^p) (an ellipsoid plus a zonotope), and
    F^{-1} (G1inv = G1^{-1}).

    Candidates (the largest volume wins): (i) the zonotope replaced by its inscribed
    ellipsoid Gz B2 (inside Gz B_inf, since B2 inside B_inf; for p = 2 generators this is the
    maximum-volume ellipsoid of the parallelogram) and ``inner_sum_factor``; (ii) the
    generators added one segment at a time (a segment g [-1, 1] = g B2^1 exactly), in the
    given and in the reversed order. Each candidate is inner by the same argument. Compiled:
    ``ellipsoid_kernels.zonotope_sum``."""
    return zonotope_sum(np.asarray(G1, float), np.asarray(G1inv, float), np.asarray(Gz, float))


def intersection_closed_forms(F: np.ndarray, Finv: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The largest-volume of three closed-form inner ellipsoids of E = x~ + F B2 intersected
    with x~ + [-r, r] (docs/operators.md#ellipsoid-box-intersection), as a factor (the set is
    x~ + factor B2); F is any invertible factor of E (L, or F = L O with O orthogonal: every
    quantity below depends on F F^T only), Finv its inverse:

    (a) s F, s = min(1, min_i r_i / ||F_i||) (||F_i|| = sqrt(Q_ii) = half-width of E along e_i);
    (b) t diag(r), t = min(1, 1 / ||F^{-1} diag(r)||_2) (the box's MVIE, shrunk into E);
    (c) tau diag(d) F, d_i = min(1, r_i / ||F_i||), tau = min(1, 1 / ||F^{-1} diag(d) F||_2)
        (each axis cut to the box, then shrunk back into E).

    Inner: G B2 lies in the box iff ||G_i|| <= r_i for every row i (support along +-e_i), and
    in E iff ||F^{-1} G||_2 <= 1; each candidate is scaled to meet both. The volumes are
    compared through log|det|: n log s + log|det F|, n log t + sum log r_i and
    n log tau + sum log d_i + log|det F| (the first of equal ones wins). Compiled:
    ``ellipsoid_kernels.closed_forms``."""
    return closed_forms(np.asarray(F, float), np.asarray(Finv, float), np.asarray(r, float))


# ---------------------------------------------------------------------------------------------
# The controller problem (eq. (15)) for an ellipsoidal target
# ---------------------------------------------------------------------------------------------


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def box_least_squares_2d(H: tuple[float, float, float], g: tuple[float, float], c: float,
                         lo: tuple[float, float], hi: tuple[float, float]) -> tuple[float, float, float]:
    """min over lo <= u <= hi of q(u) = u^T H u + 2 g^T u + c (H = K^T K, g = K^T a,
    c = ||a||^2, so q = ||a + K u||^2), exactly, for u in R^2. Returns (u1, u2, q).

    A convex quadratic on a box attains its minimum at the unconstrained minimiser if that lies
    in the box, otherwise on an edge (if the minimiser set is a line through the box, it also
    meets the boundary); on each edge the 1-D minimum is the clamped stationary point. All
    five candidates are evaluated and the smallest value wins."""
    h11, h12, h22 = H
    g1, g2 = g

    def q(u1: float, u2: float) -> float:
        return c + 2.0 * (g1 * u1 + g2 * u2) + h11 * u1 * u1 + 2.0 * h12 * u1 * u2 + h22 * u2 * u2

    cands = []
    det = h11 * h22 - h12 * h12
    if det > 0.0:
        u1, u2 = (h12 * g2 - h22 * g1) / det, (h12 * g1 - h11 * g2) / det
        if lo[0] <= u1 <= hi[0] and lo[1] <= u2 <= hi[1]:
            cands.append((u1, u2))
    for u1 in (lo[0], hi[0]):
        u2 = -(g2 + h12 * u1) / h22 if h22 > 0.0 else 0.0
        cands.append((u1, _clamp(u2, lo[1], hi[1])))
    for u2 in (lo[1], hi[1]):
        u1 = -(g1 + h12 * u2) / h11 if h11 > 0.0 else 0.0
        cands.append((_clamp(u1, lo[0], hi[0]), u2))
    best = min(cands, key=lambda u: q(*u))
    return best[0], best[1], max(q(*best), 0.0)


def box_least_squares(K: np.ndarray, a: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, float]:
    """min over lo <= u <= hi of ||a + K u||^2 for any m: up to FACE_MAX_INPUTS inputs on the
    faces of the box (``box_qp_faces`` on H = K^T K, g = K^T a, checked by its KKT conditions),
    else (or if that check fails) by bounded-variable least squares (Stark and Parker 1995, an
    exact active-set method; fixed coordinates are eliminated)."""
    if lo.size <= FACE_MAX_INPUTS:
        u, optimal = box_qp_faces(K.T @ K, K.T @ a, lo, hi, FACE_PIVOT, FACE_KKT)
        if optimal:
            u = np.clip(u, lo, hi)
            res = a + K @ u
            return u, float(res @ res)
    free = hi > lo
    u = lo.astype(float).copy()
    if free.any():
        rhs = -(a + K[:, ~free] @ lo[~free])
        sol = lsq_linear(K[:, free], rhs, bounds=(lo[free], hi[free]), method="bvls",
                         max_iter=BVLS_ITERATIONS * int(free.sum()) + BVLS_ITERATIONS_EXTRA)
        if not sol.success:
            raise SolverError(f"controller box least squares: {sol.message}", status=str(sol.status))
        u[free] = np.clip(sol.x, lo[free], hi[free])
    res = a + K @ u
    return u, float(res @ res)


class EllipsoidStepSolver:
    """``StepSolver`` (setreps.backend) for the target E(q, L L^T)
    (docs/operators.md#ellipsoid-controller):

        min objective over u in [lo, hi]  s.t.  ||L^{-1}(y + M u - q)||_2 <= s     (an SOCP)

    With a = L^{-1}(y - q), K = L^{-1} M the constraint is ||a + K u|| <= s. Objectives as in
    setreps.tracking_lp: "inf" min ||u||_inf, "tracking" min ||u - u~||_inf (u_ref from
    ``setreps.controller_rows.reference_input``), "interior" min the gauge ||a + K u||. The
    gauge problem is a box-constrained least squares, solved exactly (closed form for m = 2,
    ``box_least_squares`` otherwise: the faces of the box up to five inputs, else BVLS). For
    the two max-norm objectives, with u = u_ref + v, the smallest t for which the box
    [lo, hi] - u_ref intersected with [-t, t]^m contains a feasible v is found by bisection,
    each test being that exact least squares; the returned u is the feasible end of the final
    bracket (optimal to T_TOL). Every returned u is re-checked: u in the box, gauge <= s
    (1 + VERIFY_TOL).
    """

    def __init__(self, q: np.ndarray, Linv: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                 objective: str, u_nominal: np.ndarray) -> None:
        one_of("controller objective", objective, OBJECTIVES)
        self.q, self.Linv = q, Linv
        self.lo, self.hi = np.asarray(lo, float), np.asarray(hi, float)
        self.objective = objective
        m = self.lo.size
        self.ref = reference_input(objective, u_nominal, m)
        self.m = m

    def _reduce(self, y: np.ndarray, M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.Linv @ (np.asarray(y, float) - self.q), self.Linv @ np.asarray(M, float)

    def _box_ls(self, K: np.ndarray, a: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                quad) -> tuple[np.ndarray, float]:
        """min over [lo, hi] of ||a + K u||^2: the closed form for m = 2 (``quad`` = its
        precomputed H, g, c), ``box_least_squares`` otherwise (``quad`` None)."""
        if quad is None:
            return box_least_squares(K, a, lo, hi)
        H, g, c = quad
        u1, u2, val = box_least_squares_2d(H, g, c, (lo[0], lo[1]), (hi[0], hi[1]))
        return np.array([u1, u2]), val

    def _quad(self, K: np.ndarray, a: np.ndarray):
        if self.m != 2:
            return None
        H = K.T @ K
        g = K.T @ a
        return ((float(H[0, 0]), float(H[0, 1]), float(H[1, 1])), (float(g[0]), float(g[1])),
                float(a @ a))

    def _min_norm(self, a: np.ndarray, K: np.ndarray, s: float) -> np.ndarray | None:
        """argmin ||u - ref||_inf over u in [lo, hi] with ||a + K u|| <= s (None if empty);
        without the closed form of m = 2, up to FACE_MAX_INPUTS inputs, the whole bisection in
        one compiled call (``faces_bisection``), unless one of its face solves fails its KKT
        check."""
        a = a + K @ self.ref
        lo, hi = self.lo - self.ref, self.hi - self.ref
        s2 = s * s
        quad = self._quad(K, a)
        if quad is None and self.m <= FACE_MAX_INPUTS:
            v, status = faces_bisection(K, a, lo, hi, s2, T_TOL, FACE_PIVOT, FACE_KKT)
            if status != 2:
                return None if status == 1 else v + self.ref
        v, val = self._box_ls(K, a, lo, hi, quad)
        if val > s2:
            return None
        t_lo = max(0.0, float(np.max(lo)), float(np.max(-hi)))
        t_hi = max(float(np.max(-lo)), float(np.max(hi)), t_lo)
        best = v
        v, val = self._box_ls(K, a, np.maximum(lo, -t_lo), np.minimum(hi, t_lo), quad)
        if val <= s2:
            return v + self.ref
        while t_hi - t_lo > T_TOL * (1.0 + t_hi):
            t = 0.5 * (t_lo + t_hi)
            v, val = self._box_ls(K, a, np.maximum(lo, -t), np.minimum(hi, t), quad)
            if val <= s2:
                t_hi, best = t, v
            else:
                t_lo = t
        return best + self.ref

    def _verified(self, u: np.ndarray, y: np.ndarray, M: np.ndarray, s: float) -> StepSolution:
        u = np.clip(u, self.lo, self.hi)
        gauge = float(np.linalg.norm(self.Linv @ (np.asarray(y, float) + np.asarray(M, float) @ u - self.q)))
        if gauge > s * (1.0 + VERIFY_TOL):
            raise SolverError(f"ellipsoid controller: the returned input puts the next state at gauge "
                              f"{gauge:.12g} > {s:.12g}", status="residual")
        return StepSolution(u, gauge)

    def solve_scaled(self, y: np.ndarray, M: np.ndarray, s_max: float) -> StepSolution | None:
        a, K = self._reduce(y, M)
        if self.objective == "interior":
            u, val = self._box_ls(K, a, self.lo, self.hi, self._quad(K, a))
            if val > s_max * s_max:
                return None
        else:
            found = self._min_norm(a, K, s_max)
            if found is None:
                return None
            u = found
        return self._verified(u, y, M, s_max)

    def solve(self, y: np.ndarray, M: np.ndarray) -> StepSolution | None:
        return self.solve_scaled(y, M, 1.0)

    def gauge(self, y: np.ndarray, M: np.ndarray) -> float:
        """min over u in the box of ||L^{-1}(y + M u - q)|| (the target's gauge)."""
        a, K = self._reduce(y, M)
        _, val = self._box_ls(K, a, self.lo, self.hi, self._quad(K, a))
        return float(np.sqrt(val))


def triangular_inverse(L: np.ndarray) -> np.ndarray:
    """L^{-1} for lower-triangular L (LAPACK dtrtri; called directly because
    scipy.linalg.solve_triangular costs milliseconds per 3x3 call under a threaded OpenBLAS)."""
    inv, info = dtrtri(np.asarray(L, float), lower=1)
    if info != 0:
        raise SolverError(f"triangular inverse: LAPACK dtrtri info={info}", status=str(info))
    return inv
