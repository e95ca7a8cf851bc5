"""Certain residuals: r = A x - b with a bound on its rounding error.

The checks that decide whether the controller accepts an LP's point (docs/floating_point.md)
compare constraint residuals with FEASIBILITY_TOL. Evaluated in double precision, A x - b
carries a rounding error of up to gamma_k |A| |x| (Higham, *Accuracy and Stability of
Numerical Algorithms*, 2nd ed., eq. (3.5); k the number of terms). On a well-scaled row that
is 1e-15 and immaterial; on a representation whose generators cancel (a constrained zonotope
whose zonotope part is 1e8 times the set, which a backward recursion through expansive
A_k^{-1} builds) it is of the order of the tolerance itself, so the double value can both
reject a point that meets its rows and accept one that does not.

``certain_residual`` returns the double residual with that bound where the bound is below
REFINE_ABOVE (relative to the row's scale), and elsewhere the residual as accurate as if
computed in twice the working precision (Ogita, Rump and Oishi, *Accurate sum and dot
product*, SIAM J. Sci. Comput. 26 (2005), Algorithm 5.3, Dot2: error-free products by
Dekker's splitting and error-free sums), with their bound for it, u |r| + gamma_k^2 |A| |x|.
A check that asks max(|r| + err) <= tol holds for the exact
residual of the floating-point point.
"""

from __future__ import annotations

import numpy as np

from ..accurate import UNIT_ROUNDOFF, dot2_rows, gamma

#: Rows whose double-precision bound exceeds this (relative to their scale) are evaluated
#: again by Dot2.
REFINE_ABOVE = 1e-12


def certain_residual(A: np.ndarray, x: np.ndarray, b: np.ndarray, scale: np.ndarray | float = 1.0
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(r, err) with |r - (A x - b)| <= err for the exact residual of the given doubles: the
    double value where its bound is below REFINE_ABOVE * scale, else Dot2 (module docstring)."""
    A = np.ascontiguousarray(A, dtype=float)
    x = np.ascontiguousarray(x, dtype=float)
    b = np.ascontiguousarray(b, dtype=float)
    k = x.size + 1
    size = np.abs(A) @ np.abs(x) + np.abs(b)
    r = A @ x - b
    err = gamma(k) * (1.0 + 2.0 * gamma(k)) * size  # the bound's own arithmetic rounds too
    refine = np.flatnonzero(err > REFINE_ABOVE * np.asarray(scale, dtype=float))
    if refine.size:
        dot2_rows(A, x, b, refine, r)
        err[refine] = UNIT_ROUNDOFF * np.abs(r[refine]) + gamma(k) ** 2 * size[refine]
        err[refine] *= 1.0 + 4.0 * UNIT_ROUNDOFF  # the rounding of the bound's own arithmetic
    return r, err


def equality_violation(A: np.ndarray, x: np.ndarray, b: np.ndarray, scale: np.ndarray | float = 1.0) -> float:
    """An upper bound of max_i |A_i x - b_i| / scale_i for the exact residual (0 for no rows)."""
    if not len(b):
        return 0.0
    r, err = certain_residual(A, x, b, scale)
    return float(np.max((np.abs(r) + err) / scale)) * (1.0 + 2.0 * UNIT_ROUNDOFF)


def inequality_violation(A: np.ndarray, x: np.ndarray, b: np.ndarray, scale: np.ndarray | float = 1.0) -> float:
    """An upper bound of max_i (A_i x - b_i) / scale_i for the exact residual (-inf for no rows)."""
    if not len(b):
        return -np.inf
    r, err = certain_residual(A, x, b, scale)
    v = (r + err) / scale
    return float(np.max(v + 2.0 * UNIT_ROUNDOFF * np.abs(v)))
