"""Compiled kernels of the H-polytope vertex enumeration (``vertices.enumerate_vertices``).

Every candidate of Algorithm 1 enumerates the vertices of three polytopes (the image of the
Kolmanovsky-Gilbert difference and the two partial Minkowski sums of eq. (13)); around each
qhull call, the de-duplication of its points and the pull of each vertex onto the set were a
dozen NumPy operations on (rows x vertices) arrays whose call overhead exceeded their
arithmetic. These loops do it in one compiled call each (Numba, cached on disk), with the
same floating-point operations in the same order as the element-wise NumPy code, so the
vertices are the same bit for bit; the matrix products stay NumPy's.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def unique_points(Z: np.ndarray, tol: float) -> np.ndarray:
    """Indices of the points of Z that are not within tol (max norm) of an earlier point that
    is kept: point i is kept unless a kept point j < i has max_k |Z[i, k] - Z[j, k]| <= tol.
    Candidates are found in the points sorted by their first coordinate, in a window of
    half-width 2 tol (twice the width that can hold them, against the rounding of its ends)."""
    m, n = Z.shape
    order = np.argsort(Z[:, 0], kind="mergesort")
    first = Z[order, 0]
    drop = np.zeros(m, np.bool_)
    for i in range(m):
        if drop[i]:
            continue
        lo = np.searchsorted(first, Z[i, 0] - 2.0 * tol, side="left")
        for q in range(lo, m):
            j = order[q]
            if first[q] > Z[i, 0] + 2.0 * tol:
                break
            if j <= i or drop[j]:
                continue
            close = True
            for k in range(n):
                if not abs(Z[i, k] - Z[j, k]) <= tol:
                    close = False
                    break
            if close:
                drop[j] = True
    return np.flatnonzero(~drop)


@njit(cache=True)
def needs_refining(AZ: np.ndarray, b: np.ndarray, near: float, accurate: float) -> np.ndarray:
    """Per vertex (column of AZ = A Z^T): True if some row with |b_i - AZ_ij| <= near has a
    slack of absolute value above ``accurate``."""
    F, m = AZ.shape
    out = np.zeros(m, np.bool_)
    for j in range(m):
        for i in range(F):
            s = abs(b[i] - AZ[i, j])
            if s <= near and s > accurate:
                out[j] = True
                break
    return out


@njit(cache=True)
def pull_inside(Z: np.ndarray, AZ: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(Z theta, slack): each point z_j scaled by theta_j = min(1, min over rows with
    AZ_ij > 0 of b_i / AZ_ij), the largest factor <= 1 that puts it in {z : A z <= b}
    (AZ = A Z^T, 0 interior), and the slacks b_i - AZ_ij theta_j of the scaled points."""
    F, m = AZ.shape
    out = np.empty_like(Z)
    slack = np.empty((F, m))
    for j in range(m):
        theta = 1.0
        for i in range(F):
            if AZ[i, j] > 0:
                theta = min(theta, b[i] / AZ[i, j])
        for k in range(Z.shape[1]):
            out[j, k] = Z[j, k] * theta
        for i in range(F):
            slack[i, j] = b[i] - AZ[i, j] * theta
    return out, slack


@njit(cache=True)
def shared_vertex_pairs(incidence: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(i, j, count) of ``vertices.shared_vertices``, ascending in (i, j): each vertex adds one
    to every ordered pair of distinct rows it lies on (integers, exact)."""
    F, nv = incidence.shape
    on = np.zeros(nv, np.int64)
    for j in range(nv):
        for i in range(F):
            if incidence[i, j]:
                on[j] += 1
    keys = np.empty(int(np.sum(on * (on - 1))), np.int64)
    rows = np.empty(F, np.int64)
    p = 0
    for j in range(nv):
        c = 0
        for i in range(F):
            if incidence[i, j]:
                rows[c] = i
                c += 1
        for x in range(c):
            for y in range(c):
                if x != y:
                    keys[p] = rows[x] * F + rows[y]
                    p += 1
    total = p
    keys.sort()
    first = np.empty(total, np.int64)
    count = np.empty(total, np.int64)
    u = -1
    for q in range(total):
        if u < 0 or keys[q] != first[u]:
            u += 1
            first[u] = keys[q]
            count[u] = 0
        count[u] += 1
    first, count = first[:u + 1], count[:u + 1]
    return first // F, first % F, count
