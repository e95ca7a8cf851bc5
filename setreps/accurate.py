"""Error-free transformations and Dot2 (Ogita, Rump and Oishi, *Accurate sum and dot
product*, SIAM J. Sci. Comput. 26 (2005)): sums and dot products as accurate as if computed
in twice the working precision, then rounded once, with the error bound
|dot2(x, y) - x^T y| <= u |x^T y| + gamma_k^2 |x|^T |y| (k terms). Products use Dekker's
splitting (Veltkamp's constant), so no fused multiply-add is needed.

Used where a double-precision evaluation would lose to cancellation what a result relies on:
the residuals that decide what the controller accepts (``setreps.lp.residuals``) and the
reconditioned generators of a constrained zonotope
(``setreps_backends.constrained_zonotope.conditioning``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: The unit roundoff of double precision.
UNIT_ROUNDOFF = float(np.finfo(float).eps) / 2.0
#: Veltkamp's splitting constant 2^27 + 1 for doubles.
_SPLITTER = 134217729.0


@njit(cache=True)
def gamma(k: int) -> float:
    """gamma_k = k u / (1 - k u) (Higham eq. (3.8)); compiled, so kernels use it too."""
    ku = k * UNIT_ROUNDOFF
    return ku / (1.0 - ku)


@njit(cache=True)
def two_sum(a: float, b: float) -> tuple[float, float]:
    """(s, e) with s = fl(a + b) and s + e = a + b exactly (Knuth)."""
    s = a + b
    z = s - a
    return s, (a - (s - z)) + (b - z)


@njit(cache=True)
def two_product(a: float, b: float) -> tuple[float, float]:
    """(p, e) with p = fl(a b) and p + e = a b exactly (Dekker; no overflow in the split)."""
    p = a * b
    c = _SPLITTER * a
    ah = c - (c - a)
    al = a - ah
    c = _SPLITTER * b
    bh = c - (c - b)
    bl = b - bh
    return p, al * bl - (((p - ah * bh) - al * bh) - ah * bl)


@njit(cache=True)
def dot2(start: float, x: np.ndarray, y: np.ndarray) -> float:
    """start + x^T y by Dot2 (its x.size + 1 terms)."""
    s, c = start, 0.0
    for t in range(x.size):
        h, e = two_product(x[t], y[t])
        s, q = two_sum(s, h)
        c += q + e
    return s + c


@njit(cache=True)
def dot2_rows(A: np.ndarray, x: np.ndarray, b: np.ndarray, rows: np.ndarray, out: np.ndarray) -> None:
    """out[i] = A[i] x - b[i] by Dot2 for i in rows."""
    for i in rows:
        out[i] = dot2(-b[i], A[i], x)


@njit(cache=True)
def dot2_product_add(C: np.ndarray, V: np.ndarray, A: np.ndarray) -> np.ndarray:
    """C + V A, every entry by Dot2 (its k = V.shape[1] + 1 terms)."""
    out = np.empty_like(C)
    for i in range(C.shape[0]):
        for j in range(C.shape[1]):
            out[i, j] = dot2(C[i, j], V[i], A[:, j])
    return out
