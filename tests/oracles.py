"""Exact oracles for soundness tests in low dimension (independent of the code under test)."""

from __future__ import annotations

from itertools import combinations

import numpy as np


def zonotope_hrep(c: np.ndarray, G: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Facets {x : H x <= h} of the zonotope c + G B_p in R^2 or R^3 (full-dimensional).

    Every facet normal of a zonotope is orthogonal to n-1 of its generators, so the candidate
    normals are the perpendiculars (n = 2) or cross products (n = 3) of generator pairs, both
    signs; the offset is the support function. Redundant rows do no harm."""
    n, p = G.shape
    G = G[:, np.linalg.norm(G, axis=0) > 1e-14]
    if n == 2:
        normals = np.stack([-G[1], G[0]], axis=1)
    elif n == 3:
        pairs = np.array(list(combinations(range(G.shape[1]), 2)))
        normals = np.cross(G[:, pairs[:, 0]].T, G[:, pairs[:, 1]].T)
    else:
        raise ValueError("oracle implemented for n = 2, 3")
    norms = np.linalg.norm(normals, axis=1)
    normals = normals[norms > 1e-12 * norms.max()] / norms[norms > 1e-12 * norms.max(), None]
    H = np.vstack([normals, -normals])
    h = H @ c + np.abs(H @ G).sum(axis=1)
    return H, h


def zonotope_support(c: np.ndarray, G: np.ndarray, H: np.ndarray) -> np.ndarray:
    """Support function of c + G B_p in each row direction of H."""
    return H @ c + np.abs(H @ G).sum(axis=1)


def inside_hrep(H: np.ndarray, h: np.ndarray, points: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Which points satisfy H x <= h (+ tol * (1 + |h|))."""
    return np.all(points @ H.T <= h + tol * (1.0 + np.abs(h)), axis=1)


def box_vertices(w: np.ndarray) -> np.ndarray:
    from itertools import product

    return np.array(list(product(*[(-a, a) for a in w])))
