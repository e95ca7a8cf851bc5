"""What the candidates of one step of Algorithm 1 share in the H-polytope backend: the
Kolmanovsky-Gilbert difference of Lambda_{k+1} and the largest size of a candidate so far
(``PolytopeStepDifference``), the outer bound of a candidate's size by which Algorithm 1's
rejection is decided without the Minkowski sum (``outer_size``), and, up to dimension
EXACT_SIZE_MAX_DIM, the exact size without the sum (``exact_size``)."""

from __future__ import annotations

from typing import Callable

import numpy as np

from setreps.backend import CallableDifference
from setreps.boxes import Box

from .value import HPolytope
from .vertices import qhull_vertices_and_pairs, scaled_rows


class PolytopeStepDifference(CallableDifference[HPolytope]):
    """``HPolytopeBackend.difference``'s StepDifference: the difference and its batched
    ``empty``, plus the state ``HPolytopeBackend.candidate`` keeps across the candidates of
    the step: ``best``, the largest size of a candidate set it returned from the full
    eq. (13) (-inf before the first)."""

    __slots__ = ("best",)

    def __init__(self, call: Callable[..., HPolytope | None], empty: Callable[[np.ndarray], np.ndarray]) -> None:
        super().__init__(call, empty)
        self.best = -np.inf


def outer_size(image: HPolytope, generators: np.ndarray, box: Box, x: np.ndarray) -> float:
    """An upper bound of the inscribed max-norm ball radius about x of
    R = (image + <0, G>) intersect box (eq. (13), image = A_k^{-1} Phi + t).

    Every row H_i y <= h_i of the image holds on the sum with the offset raised by the
    support of the zonotope, h_i + ||H_i G||_1, so R lies in O = {H y <= h + |H G| 1} and the
    box; x + rho [-1, 1]^n inside O and the box needs rho <= (h_i + ||H_i G||_1 - H_i x) / ||H_i||_1
    for each row and rho <= the distance from x to each face of the box. The bound is the
    smallest of these (the exact radius when it is attained on a shifted row or the box)."""
    H = image.H
    rows = (image.h + np.abs(H @ generators).sum(axis=1) - H @ x) / np.abs(H).sum(axis=1)
    return float(min(rows.min(), (box.hi - x).min(), (x - box.lo).min()))


#: ``exact_size`` lists the facet normals of a Minkowski sum with a zonotope up to this
#: dimension (in 3-D from the edges of the image; beyond it the faces are too many to list).
EXACT_SIZE_MAX_DIM = 3


def sum_directions(rows: np.ndarray, edges: np.ndarray, generators: np.ndarray) -> np.ndarray:
    """Directions among which are all facet normals of P + <0, G> (dim <= 3), given the rows
    of P (its facet normals among them) and, in 3-D, directions among which are its edges.

    A facet of a sum is a sum of faces of the summands whose dimensions add to n - 1, so its
    normal is a facet normal of P, a facet normal of the zonotope <0, G> (g^perp in 2-D,
    g_k x g_l in 3-D) or, in 3-D, e x g for an edge e of P and a generator g. Both signs are
    listed; extra directions are harmless (``exact_size``)."""
    n = rows.shape[1]
    G = generators[:, np.linalg.norm(generators, axis=0) > 0].T
    if n == 1:
        extra = np.ones((1, 1))
    elif n == 2:
        extra = np.column_stack([-G[:, 1], G[:, 0]])
    else:
        a, b = np.triu_indices(len(G), 1)
        extra = np.vstack([np.cross(edges[:, None, :], G[None, :, :]).reshape(-1, 3), np.cross(G[a], G[b])])
    norms = np.linalg.norm(extra, axis=1)
    extra = extra[norms > 0] / norms[norms > 0, None]
    return np.vstack([rows, extra, -extra])


def exact_size(phi: HPolytope, A_inv: np.ndarray, t: np.ndarray, generators: np.ndarray, box: Box,
               x: np.ndarray) -> float:
    """The inscribed max-norm ball radius about x of R = (A_inv Phi + t + <0, G>) intersect box
    (eq. (13)) without the sum, for dim <= EXACT_SIZE_MAX_DIM, from one qhull enumeration of
    Phi (``qhull_vertices_and_pairs``, in Phi's scaled coordinates).

    For any direction d, x + rho [-1, 1]^n inside the sum S needs
    rho <= (h_S(d) - d x) / ||d||_1 with the support h_S(d) = max_v d v + ||d G||_1 over the
    vertices v of the image, and the facet normals of S attain the smallest of these, so any
    directions that include them (``sum_directions``) give the radius; the box adds its
    distances. In 3-D the edges of the image are A_inv (H_i x H_j) for the rows i, j of Phi
    tight together at a vertex. 0 if x is outside R. The vertices are qhull's, unpolished: the
    value ranks candidates and is never a set."""
    if phi.dim == 1:  # qhull needs two dimensions; an interval's vertices are its ends
        V, pairs = phi.vertices @ A_inv.T + t, np.zeros((0, 2), dtype=np.intp)
    else:
        c, d, A, b = scaled_rows(phi)
        Z, pairs = qhull_vertices_and_pairs(A, b)
        V = (c + Z * d) @ A_inv.T + t
    rows = np.linalg.solve(A_inv.T, phi.H.T).T  # the image's rows: H A_k
    edges = np.cross(phi.H[pairs[:, 0]], phi.H[pairs[:, 1]]) @ A_inv.T if phi.dim == 3 else np.zeros((0, 3))
    D = sum_directions(rows, edges, generators)
    support = (D @ V.T).max(axis=1) + np.abs(D @ generators).sum(axis=1)
    rho = ((support - D @ x) / np.abs(D).sum(axis=1)).min()
    return max(0.0, float(min(rho, (box.hi - x).min(), (x - box.lo).min())))
