"""The Cholesky factorization and solve of small dense symmetric positive definite matrices in
plain compiled loops (Numba, cached on disk), shared by the ellipsoid backend's kernels and the
CZ backend's [G; A]^+ (``constrained_zonotope.pinv``): at the sizes these see (n <= ~40) a
loop is a few microseconds, and Numba's bindings of LAPACK would add seconds of compilation on
a machine's first run."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def cholesky_into(A: np.ndarray, R: np.ndarray) -> bool:
    """The lower Cholesky factor of the symmetric A (its lower triangle is read) into R;
    False if A is not numerically positive definite (a pivot <= 0, or not finite)."""
    n = A.shape[0]
    for j in range(n):
        d = A[j, j]
        for k in range(j):
            d -= R[j, k] * R[j, k]
        if not d > 0.0:
            return False
        R[j, j] = np.sqrt(d)
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= R[i, k] * R[j, k]
            R[i, j] = s / R[j, j]
        for i in range(j):
            R[i, j] = 0.0
    return True


@njit(cache=True)
def cholesky_solve(R: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x with R R^T x = b (R lower triangular): forward, then backward substitution."""
    n = b.size
    y = np.empty(n)
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= R[i, k] * y[k]
        y[i] = s / R[i, i]
    x = np.empty(n)
    for i in range(n - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, n):
            s -= R[k, i] * x[k]
        x[i] = s / R[i, i]
    return x
