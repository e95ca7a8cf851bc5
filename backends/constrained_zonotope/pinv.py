"""M^+ E for a full-row-rank M = [G; A] (Gamma0 of the Vinod difference, eq. (13); least-norm
factors of the inscribed radius): the normal equations by a Cholesky factor of M M^T with one
step of iterative refinement, accepted only if M X = E holds to PINV_RESIDUAL, else the pivoted
QR of M^T (backward stable, reveals the rank)."""

from __future__ import annotations

import numpy as np
import scipy.linalg
from numba import njit

from setreps.tolerances import RANK_TOL

from ..cholesky_kernels import cholesky_into, cholesky_solve

#: The Cholesky route to [G; A]^+ is used when the Gram factor's diagonal spans less than
#: 1/GRAM_TOL (condition of [G; A] below ~1e7) ...
GRAM_TOL = 1e-7
#: ... and its result satisfies [G; A] Gamma0 = [I; 0] to this, relative to |[G; A]| |Gamma0|
#: (the rounding floor of the product itself is ~ p ulps of it); else the QR route.
PINV_RESIDUAL = 1e-12
#: Up to this many rows the Cholesky route runs compiled in one call (``_pinv_cholesky_compiled``,
#: on ``cholesky_kernels``: a few microseconds, where LAPACK's calls through scipy cost tens);
#: above, LAPACK's blocked routines are faster.
COMPILED_MAX_ROWS = 40

#: LAPACK's Cholesky factorization and solve (double precision), called as
#: ``scipy.linalg.cho_factor(..., lower=True)`` and ``cho_solve`` call them, without their
#: per-call argument handling.
_POTRF, _POTRS = scipy.linalg.get_lapack_funcs(("potrf", "potrs"), (np.zeros((1, 1)),))


def residual_ok(M: np.ndarray, X: np.ndarray, E: np.ndarray) -> bool:
    """M X = E up to PINV_RESIDUAL relative to |M| |X| (entrywise)."""
    return bool(np.all(np.abs(M @ X - E) <= PINV_RESIDUAL * (1.0 + np.abs(M) @ np.abs(X))))


def pinv_cholesky(M: np.ndarray, E: np.ndarray) -> np.ndarray | None:
    """M^+ E for full-row-rank M by the normal equations: the lower Cholesky factor L of M M^T
    (None if it is not positive definite or its diagonal spans more than 1/GRAM_TOL), then
    M^T (L L^T)^{-1} E with one step of iterative refinement (None unless ``residual_ok``)."""
    if M.shape[0] <= COMPILED_MAX_ROWS:
        ok, X = _pinv_cholesky_compiled(np.ascontiguousarray(M, dtype=float), np.ascontiguousarray(E, dtype=float),
                                        GRAM_TOL, PINV_RESIDUAL)
        return X if ok else None
    L, info = _POTRF(M @ M.T, lower=1, overwrite_a=0, clean=0)
    if info != 0:
        return None
    d = np.abs(np.diag(L))
    if d.min() <= GRAM_TOL * d.max():
        return None
    X = M.T @ _cholesky_solve(L, E)
    X += M.T @ _cholesky_solve(L, E - M @ X)
    return X if residual_ok(M, X, E) else None


def _cholesky_solve(L: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(L L^T)^{-1} R for the lower Cholesky factor L (LAPACK potrs)."""
    X, info = _POTRS(L, R, lower=1, overwrite_b=0)
    if info != 0:
        raise ValueError(f"illegal value in argument {-info} of LAPACK potrs")
    return X


@njit(cache=True)
def _gram_solve(L: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(L L^T)^{-1} R, column by column (``cholesky_solve``)."""
    Y = np.empty_like(R)
    for c in range(R.shape[1]):
        Y[:, c] = cholesky_solve(L, np.ascontiguousarray(R[:, c]))
    return Y


@njit(cache=True)
def _pinv_cholesky_compiled(M: np.ndarray, E: np.ndarray, gram_tol: float, residual_tol: float):
    """(ok, X): ``pinv_cholesky``'s steps and acceptance tests in one compiled call."""
    gram = M @ M.T
    L = np.zeros_like(gram)
    if not cholesky_into(gram, L):
        return False, E
    d = np.abs(np.diag(L))
    if d.min() <= gram_tol * d.max():
        return False, E
    MT = np.ascontiguousarray(M.T)
    X = MT @ _gram_solve(L, E)
    X += MT @ _gram_solve(L, E - M @ X)
    ok = np.all(np.abs(M @ X - E) <= residual_tol * (1.0 + np.abs(M) @ np.abs(X)))
    return ok, X


def min_norm_solve(M: np.ndarray, R: np.ndarray) -> np.ndarray | None:
    """The least-norm X with M X = R (M of full row rank): Cholesky route, QR fallback."""
    X = pinv_cholesky(M, R)
    return pinv_qr(M, R) if X is None else X


def pinv_qr(M: np.ndarray, E: np.ndarray) -> np.ndarray | None:
    """M^+ E by the pivoted QR of M^T (M^+ = Q R^{-T} P^T), with one step of iterative
    refinement; None if M is rank deficient (RANK_TOL)."""
    Q, R, perm = scipy.linalg.qr(M.T, mode="economic", pivoting=True, check_finite=False)
    diag = np.abs(np.diag(R))
    if not diag.size or diag[-1] <= RANK_TOL * diag[0]:
        return None

    def apply(rhs: np.ndarray) -> np.ndarray:
        return Q @ scipy.linalg.solve_triangular(R, rhs[perm], trans="T", check_finite=False)

    X = apply(E)
    return X + apply(E - M @ X)
