"""The facet form of a zonotope Z = c + G B_p, and the exact largest box inside it.

Every facet normal of a full-dimensional zonotope in R^n is orthogonal to n - 1 of its
generators, so the normals a_S of the hyperplanes spanned by each (n-1)-subset S of the
columns of G (their cofactor vectors) describe Z exactly:

    Z = {y : |a_S^T (y - c)| <= sum_j |a_S^T g_j|  for every S}.

Subsets that do not span a facet only add valid inequalities (h_Z(a) is the support function
in any direction a), so no facet test is needed. There are C(p, n - 1) subsets: this form is
for few generators in low dimension (the steps table's exact inscribed radius of a Dubins chain:
n = 3, p <= 90, at most 4005 subsets, against one LP over 2^(n-1) box vertices per set).
"""

from __future__ import annotations

from itertools import combinations
from math import comb

import numpy as np

#: Largest C(p, n - 1) for which ``facet_normals`` enumerates the subsets.
MAX_FACET_SUBSETS = 50_000
#: A subset whose cofactor vector is at most this fraction of the product of its generators'
#: norms (Hadamard's bound) is numerically dependent and spans no facet: skipped.
DEPENDENT_SUBSET = 1e-13


def facet_normals(G: np.ndarray) -> np.ndarray | None:
    """Cofactor normals (rows, not normalised) of every independent (n-1)-subset of the columns
    of G (n, p); None where C(p, n - 1) exceeds ``MAX_FACET_SUBSETS``."""
    n, p = G.shape
    if n == 1:
        return np.ones((1, 1))
    if comb(p, n - 1) > MAX_FACET_SUBSETS:
        return None
    idx = np.array(list(combinations(range(p), n - 1)), dtype=np.intp).reshape(-1, n - 1)
    M = np.transpose(G[:, idx], (1, 0, 2))  # (subsets, n, n - 1)
    rows = np.arange(n)
    normals = np.stack([(-1.0) ** i * np.linalg.det(M[:, rows != i, :]) for i in range(n)], axis=1)
    bound = np.prod(np.linalg.norm(M, axis=1), axis=1)  # Hadamard: |a_S| <= prod |g_j|
    return normals[np.linalg.norm(normals, axis=1) > DEPENDENT_SUBSET * bound]


def inscribed_radius_by_facets(c: np.ndarray, G: np.ndarray, x: np.ndarray) -> float | None:
    """The largest rho >= 0 with x + rho [-1, 1]^n inside c + G B_p, from the facet form: a box
    about x lies in {y : a^T y <= h} iff a^T x + rho ||a||_1 <= h, so

        rho = max(0, min_S (sum_j |a_S^T g_j| - |a_S^T (x - c)|) / ||a_S||_1).

    Exact (the same value as the inscribed-box LP, to rounding); 0 for a flat zonotope (rank G
    below n); None where the subsets are too many (``facet_normals``)."""
    G = np.asarray(G, float)
    G = G[:, np.any(G != 0.0, axis=0)]
    n = G.shape[0]
    if G.shape[1] < n:
        return 0.0
    A = facet_normals(G)
    if A is None:
        return None
    if len(A) == 0 or np.linalg.matrix_rank(G) < n:
        return 0.0
    h = np.abs(A @ G).sum(axis=1)
    offset = np.abs(A @ (np.asarray(x, float) - np.asarray(c, float)))
    return max(0.0, float(np.min((h - offset) / np.abs(A).sum(axis=1))))
