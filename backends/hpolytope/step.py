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
    return min(float(_radii(image.H, image.h, generators, x).min()), _box_distance(box, x))


#: ``exact_size`` lists the facet normals of a Minkowski sum with a zonotope up to this
#: dimension (beyond it the faces of the sum are too many kinds to list).
EXACT_SIZE_MAX_DIM = 3


def _box_distance(box: Box, x: np.ndarray) -> float:
    """The largest rho with x + rho [-1, 1]^n inside the box (negative if x is outside)."""
    return float(min((box.hi - x).min(), (x - box.lo).min()))


def _radii(directions: np.ndarray, support: np.ndarray, generators: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(h_S(d) - d x) / ||d||_1 per direction d of S = P + <0, G>, h_S(d) = h_P(d) + ||d G||_1."""
    return (support + np.abs(directions @ generators).sum(axis=1) - directions @ x) / np.abs(directions).sum(axis=1)


def exact_size(phi: HPolytope, A_inv: np.ndarray, t: np.ndarray, generators: np.ndarray, box: Box,
               x: np.ndarray) -> float:
    """The inscribed max-norm ball radius about x of R = (P + <0, G>) intersect box, with
    P = A_inv Phi + t (eq. (13)), without the sum, for dim <= EXACT_SIZE_MAX_DIM.

    x + rho [-1, 1]^n lies in S = P + <0, G> iff rho <= (h_S(d) - d x) / ||d||_1 for every
    facet normal d of S, h_S(d) = h_P(d) + ||d G||_1; any finite set of directions that holds
    the facet normals gives the radius as its minimum (every direction gives a valid bound).
    A facet of S is F_P(d) + F_Z(d), faces whose dimensions add to n - 1, so d is (Fourier and
    Motzkin's rows of a sum with a segment, docs/operators.md#hpolytope):
    - a row n_i of P (its support is its offset h_i: a redundant row only adds a bound);
    - for a face of P of dimension n - 2 (a vertex in 2-D, an edge in 3-D) and a segment g of
      Z: d is orthogonal to g and in the cone of two facets i, j of P that meet at that face,
      d = |n_j g| n_i + |n_i g| n_j with (n_i g)(n_j g) < 0, and h_P(d) = |n_j g| h_i + |n_i g| h_j
      (both rows are tight on the face). The pairs are the rows tight together at a vertex of
      Phi by one qhull call (``qhull_vertices_and_pairs``): every pair of facets meeting at
      an (n-2)-face is among them;
    - in 3-D, for a vertex of P and a 2-face of Z: +-(g_k x g_l), h_P(d) from the vertices.
    The box adds its distances; 0 if x is outside R. qhull's vertices are unpolished: the
    value ranks candidates and is never a set."""
    n = phi.dim
    rows = np.linalg.solve(A_inv.T, phi.H.T).T  # the image's rows H A_k, offsets h + H A_k t
    offsets = phi.h + rows @ t
    radii = [_radii(rows, offsets, generators, x)]
    if n > 1:  # qhull needs two dimensions; an interval has no (n - 2)-faces to pair
        c, d, A, b = scaled_rows(phi)
        Z, pairs = qhull_vertices_and_pairs(A, b)
        i, j = pairs[:, 0], pairs[:, 1]
        for g in generators.T:
            bi, bj = rows[i] @ g, rows[j] @ g
            apart = bi * bj < 0
            wi, wj = np.abs(bj[apart])[:, None], np.abs(bi[apart])[:, None]
            D = wi * rows[i[apart]] + wj * rows[j[apart]]
            radii.append(_radii(D, wi[:, 0] * offsets[i[apart]] + wj[:, 0] * offsets[j[apart]], generators, x))
        if n == 3:
            G = generators[:, np.linalg.norm(generators, axis=0) > 0].T
            k, m = np.triu_indices(len(G), 1)
            D = np.cross(G[k], G[m])
            D = np.vstack([D, -D])[np.r_[np.abs(D).sum(axis=1), np.abs(D).sum(axis=1)] > 0]
            V = (c + Z * d) @ A_inv.T + t
            radii.append(_radii(D, (D @ V.T).max(axis=1, initial=-np.inf), generators, x))
    rho = min(float(r.min(initial=np.inf)) for r in radii)
    return max(0.0, min(rho, _box_distance(box, x)))
