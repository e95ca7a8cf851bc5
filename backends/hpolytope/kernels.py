"""Compiled kernels of the H-polytope backend.

Every candidate of Algorithm 1 enumerates the vertices of three polytopes (the image of the
Kolmanovsky-Gilbert difference and the two partial Minkowski sums of eq. (13)); around each
qhull call, the de-duplication of its points and the pull of each vertex onto the set were a
dozen NumPy operations on (rows x vertices) arrays whose call overhead exceeded their
arithmetic. These loops do it in one compiled call each (Numba, cached on disk), with the
same floating-point operations in the same order as the element-wise NumPy code, so the
vertices are the same bit for bit; the matrix products stay NumPy's. Two loops of the step
are here too: the row-pair bound of ``step.exact_size`` (``pair_radius``) and the
farthest-first order of the vertex cap (``farthest_first``).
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


@njit(cache=True)
def pair_radius(rows: np.ndarray, offsets: np.ndarray, generators: np.ndarray, x: np.ndarray,
                i: np.ndarray, j: np.ndarray, zero_row: float) -> float:
    """The smallest bound (h(d) + ||d G||_1 - d x) / ||d||_1 over the Fourier-Motzkin rows
    d = |b_j| R_i + |b_i| R_j, h(d) = |b_j| r_i + |b_i| r_j, of the row pairs (i[p], j[p]) and
    the generators g (columns of G) with b_i b_j < 0, b = R g (``step.exact_size``); +inf if
    there is none. d G and d x are formed from R G and R x (linear in d). A pair with
    ||d||_1 <= zero_row (|b_j| ||R_i||_1 + |b_i| ||R_j||_1) (antiparallel rows) is skipped.
    i = j = empty arrays stand for every pair of rows."""
    F, n = rows.shape
    m = generators.shape[1]
    b = rows @ generators
    rx = rows @ x
    l1 = np.abs(rows).sum(axis=1)
    best = np.inf
    every = len(i) == 0
    for q in range(m):
        if every:
            plus = np.flatnonzero(b[:, q] > 0.0)
            minus = np.flatnonzero(b[:, q] < 0.0)
            count = len(plus) * len(minus)
        else:
            count = len(i)
        for p in range(count):
            if every:
                a, c = plus[p // len(minus)], minus[p % len(minus)]
            else:
                a, c = i[p], j[p]
            bi, bj = b[a, q], b[c, q]
            if not bi * bj < 0.0:
                continue
            wi, wj = abs(bj), abs(bi)
            norm = 0.0
            for k in range(n):
                norm += abs(wi * rows[a, k] + wj * rows[c, k])
            if not norm > zero_row * (wi * l1[a] + wj * l1[c]):
                continue
            s = wi * offsets[a] + wj * offsets[c] - (wi * rx[a] + wj * rx[c])
            for q2 in range(m):
                s += abs(wi * b[a, q2] + wj * b[c, q2])
            if s / norm < best:
                best = s / norm
    return best


@njit(cache=True)
def basis_support(rows: np.ndarray, offsets: np.ndarray, basis: np.ndarray, d: np.ndarray,
                  feasible: float) -> float:
    """d v for the vertex v = R_B^{-1} r_B of the basis B if mu = R_B^{-T} d >= 0 (relative
    -1e-12) and v satisfies every row within ``feasible``: then d v = h_P(d), P = {R y <= r}
    (``step.SupportBases``); NaN otherwise."""
    RB = np.ascontiguousarray(rows[basis])
    mu = np.linalg.solve(RB.T.copy(), d)
    if mu.min() < -1e-12 * np.abs(mu).max():
        return np.nan
    v = np.linalg.solve(RB, offsets[basis])
    if (rows @ v - offsets).max() > feasible:
        return np.nan
    return float(d @ v)


@njit(cache=True)
def farthest_first(Z: np.ndarray, mind: np.ndarray, mirror: np.ndarray, paired: np.ndarray, spacing: float,
                   budget: int) -> tuple[np.ndarray, np.ndarray]:
    """The +- groups of the vertex cap (``hpolytope_ops._pairs_farthest_first``), farthest
    first: repeatedly the point not taken farthest (Euclidean) from the points taken and the
    seeds (``mind``, the distances to the seeds, updated in place), with its mirror if
    ``paired`` and the mirror is not taken, until that distance is below ``spacing`` or the
    groups hold more than ``budget`` points. Returns the points in order and the end of
    each group in that order."""
    m, n = Z.shape
    taken = np.zeros(m, np.bool_)
    order = np.empty(m, np.int64)
    ends = np.empty(m, np.int64)
    count = 0
    groups = 0
    while count < m:
        j = -1
        for i in range(m):
            if not taken[i] and (j < 0 or mind[i] > mind[j]):
                j = i
        if mind[j] < spacing:
            break
        start = count
        order[count] = j
        count += 1
        taken[j] = True
        if paired[j] and mirror[j] != j and not taken[mirror[j]]:
            order[count] = mirror[j]
            count += 1
            taken[mirror[j]] = True
        ends[groups] = count
        groups += 1
        budget -= count - start
        if budget < 0:
            break
        for p in range(start, count):
            q = order[p]
            for i in range(m):
                s = 0.0
                for k in range(n):
                    s += (Z[i, k] - Z[q, k]) ** 2
                dist = np.sqrt(s)
                if dist < mind[i]:
                    mind[i] = dist
    return order[:count], ends[:groups]
