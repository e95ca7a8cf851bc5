"""What the candidates of one step of Algorithm 1 share in the H-polytope backend: the
Kolmanovsky-Gilbert difference of Lambda_{k+1} and the largest size of a candidate so far
(``PolytopeStepDifference``), the outer bound of a candidate's size by which Algorithm 1's
rejection is decided without the Minkowski sum (``outer_size``), and, up to dimension
EXACT_SIZE_MAX_DIM, the exact size without the sum (``exact_size``)."""

from __future__ import annotations

from functools import lru_cache
from typing import Callable

import numpy as np

from scipy.optimize import nnls

from setreps.backend import CallableDifference
from setreps.boxes import Box

from . import kernels
from .tolerances import ZERO_ROW
from .value import HPolytope
from .vertices import isolated, qhull_vertices, qhull_vertices_and_pairs, scaled_rows


class PolytopeStepDifference(CallableDifference[HPolytope]):
    """``HPolytopeBackend.difference``'s StepDifference: the difference and its batched
    ``empty``, plus the state ``HPolytopeBackend.candidate`` and ``candidate_size`` keep
    across the candidates of the step: ``best``, the largest size of a candidate set it
    returned from the full eq. (13) (-inf before the first), and ``supports``, the vertex
    bases of the image's supports that ``exact_size`` found (``SupportBases``)."""

    __slots__ = ("best", "supports")

    def __init__(self, call: Callable[..., HPolytope | None], empty: Callable[[np.ndarray], np.ndarray]) -> None:
        super().__init__(call, empty)
        self.best = -np.inf
        self.supports = SupportBases()


class SupportBases:
    """The supports h_P(d) of the image P = {y : R y <= r} of one step's candidates (the rows R
    are the step's, the offsets r the candidate's) in given directions, exact, by a vertex
    basis kept from an earlier candidate where it still holds.

    For rows B (n of them, R_B invertible) with multipliers mu = R_B^{-T} d >= 0, weak duality
    gives h_P(d) <= mu r_B = d v, v = R_B^{-1} r_B, for every offset vector r; if v satisfies
    every row, v is in P and h_P(d) = d v. The basis of a direction is taken from a vertex
    enumeration of P (``record``: the rows tight at the vertex attaining h_P(d), reduced to n
    by non-negative least squares where more are tight) and re-used by the later candidates
    of the step (``lookup``) while both tests pass; where one fails the caller enumerates."""

    __slots__ = ("rows", "bases", "_H", "_A_inv")

    #: v may violate a row of P by this (relative to the largest slack of the row about the
    #: centre) and count as a vertex: the enumeration's own unpolished vertices are no closer.
    FEASIBLE = 1e-10
    #: A vertex's rows are the ones with a slack below this (relative, as FEASIBLE).
    TIGHT = 1e-8

    def __init__(self) -> None:
        self.rows: np.ndarray | None = None
        self.bases: dict[bytes, np.ndarray] = {}
        self._H: np.ndarray | None = None
        self._A_inv: np.ndarray | None = None

    def image_rows(self, H: np.ndarray, A_inv: np.ndarray) -> np.ndarray:
        """R = H A_k, the rows of the image A_k^{-1} Phi + t of Phi's rows H (C-contiguous):
        computed once while the candidates share Phi's rows and A_k^{-1}; the kept bases are
        dropped when the rows change."""
        if H is self._H and self.rows is not None and self._A_inv is not None and np.array_equal(A_inv, self._A_inv):
            return self.rows
        R = np.ascontiguousarray(np.linalg.solve(A_inv.T, H.T).T)
        if self.rows is None or self.rows.shape != R.shape or not np.array_equal(self.rows, R):
            self.bases = {}
        self.rows, self._H, self._A_inv = R, H, np.array(A_inv)
        return R

    @staticmethod
    def _key(d: np.ndarray) -> bytes:
        return np.round(d / np.linalg.norm(d), 8).tobytes()

    def lookup(self, r: np.ndarray, d: np.ndarray, scale: float) -> float | None:
        """h_P(d) from the kept basis of d's direction (None if there is none or it fails),
        over the rows of the last ``image_rows``."""
        B = self.bases.get(self._key(d))
        R = self.rows
        if B is None or R is None:
            return None
        try:
            value = kernels.basis_support(R, r, B, d, self.FEASIBLE * scale)
        except np.linalg.LinAlgError:
            return None
        return None if np.isnan(value) else value

    def record(self, r: np.ndarray, d: np.ndarray, vertex: np.ndarray, scale: float) -> None:
        """Keep the basis of the vertex at which the enumeration found h_P(d) (the rows of the
        last ``image_rows``)."""
        R = self.rows
        assert R is not None  # image_rows comes first
        tight = np.flatnonzero(r - R @ vertex <= self.TIGHT * scale)
        n = R.shape[1]
        if len(tight) > n:
            mu, residual = nnls(R[tight].T, d)
            if residual > 1e-9 * np.linalg.norm(d):
                return
            tight = tight[mu > 0]
        if len(tight) == n and np.linalg.matrix_rank(R[tight]) == n:
            self.bases[self._key(d)] = tight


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
#: Up to this many rows ``exact_size`` pairs every two rows (F (F - 1) / 2 directions per
#: generator, vectorized) instead of enumerating Phi for the pairs that meet.
ALL_PAIRS_MAX_ROWS = 200


def _box_distance(box: Box, x: np.ndarray) -> float:
    """The largest rho with x + rho [-1, 1]^n inside the box (negative if x is outside)."""
    return float(min((box.hi - x).min(), (x - box.lo).min()))


def _radii(directions: np.ndarray, support: np.ndarray, generators: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(h_S(d) - d x) / ||d||_1 per direction d of S = P + <0, G>, h_S(d) = h_P(d) + ||d G||_1."""
    return (support + np.abs(directions @ generators).sum(axis=1) - directions @ x) / np.abs(directions).sum(axis=1)


def exact_size(phi: HPolytope, A_inv: np.ndarray, t: np.ndarray, generators: np.ndarray, box: Box,
               x: np.ndarray, supports: SupportBases | None = None) -> float:
    """The inscribed max-norm ball radius about x of R = (P + <0, G>) intersect box, with
    P = A_inv Phi + t (eq. (13)), without the sum, for dim <= EXACT_SIZE_MAX_DIM.

    x + rho [-1, 1]^n lies in S = P + <0, G> iff rho <= (h_S(d) - d x) / ||d||_1 for every
    facet normal d of S, h_S(d) = h_P(d) + ||d G||_1. Every direction d gives a valid bound,
    also with an upper bound of h_P(d) in place of h_P(d), so any finite set of directions
    that holds the facet normals, each with an upper bound of its support that is exact on
    the facet normals, gives the radius as its minimum. A facet of S is F_P(d) + F_Z(d),
    faces whose dimensions add to n - 1, so d is (Fourier and Motzkin's rows of a sum with a
    segment, docs/operators.md#hpolytope):
    - a row n_i of P (its support is at most its offset h_i, equal on a facet);
    - for a face of P of dimension n - 2 (a vertex in 2-D, an edge in 3-D) and a segment g of
      Z: d is orthogonal to g and in the cone of two facets i, j of P that meet at that face,
      d = |n_j g| n_i + |n_i g| n_j with (n_i g)(n_j g) < 0, and h_P(d) <= |n_j g| h_i + |n_i g| h_j
      (the sum of the two rows' supports), equal when both rows are tight on a common point.
      Up to ALL_PAIRS_MAX_ROWS rows every pair of rows is taken (the pairs that meet among
      them); above it the pairs tight together at a vertex of Phi from one qhull call
      (``qhull_vertices_and_pairs``);
    - in 3-D, for a vertex of P and a 2-face of Z: +-(g_k x g_l), h_P(d) exact from a vertex
      basis the step's earlier candidates found (``supports``, ``SupportBases``) or else
      from the vertices of Phi (qhull).
    The box adds its distances; 0 if x is outside R. qhull's vertices are unpolished: the
    value ranks candidates and is never a set."""
    n = phi.dim
    bases = supports if supports is not None else SupportBases()
    rows = bases.image_rows(phi.H, A_inv)  # the image's rows H A_k, offsets h + H A_k t
    offsets = phi.h + rows @ t
    radii = [_radii(rows, offsets, generators, x)]
    if n == 1:  # an interval has no (n - 2)-faces to pair
        return max(0.0, min(float(radii[0].min()), _box_distance(box, x)))
    vertices: np.ndarray | None = None  # of the image, enumerated only where needed
    if len(rows) <= ALL_PAIRS_MAX_ROWS:
        i = j = np.zeros(0, np.int64)  # every pair of rows
    else:
        vertices, pairs = _image_vertices(phi, A_inv, t, pairs=True)
        assert pairs is not None  # asked for
        i, j = np.ascontiguousarray(pairs[:, 0]), np.ascontiguousarray(pairs[:, 1])
    radii.append(np.array([kernels.pair_radius(rows, offsets, np.ascontiguousarray(generators),
                                               np.ascontiguousarray(x, dtype=float), i, j, ZERO_ROW)]))
    if n == 3:
        G = generators[:, np.linalg.norm(generators, axis=0) > 0].T
        k, m = _all_pairs(len(G))
        a, b = G[k], G[m]  # the cross products g_k x g_l, as np.cross forms them
        D = np.column_stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                             a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]])
        D = np.vstack([D, -D])[np.r_[np.abs(D).sum(axis=1), np.abs(D).sum(axis=1)] > 0]
        scale = float((offsets - rows @ x).max())
        h = np.empty(len(D))
        for q, d in enumerate(D):
            value = bases.lookup(offsets, d, scale)
            if value is None:
                if vertices is None:
                    vertices, _ = _image_vertices(phi, A_inv, t, pairs=False)
                top = int(np.argmax(vertices @ d))
                value = float(vertices[top] @ d)
                bases.record(offsets, d, vertices[top], scale)
            h[q] = value
        radii.append(_radii(D, h, generators, x))
    rho = min(float(r.min(initial=np.inf)) for r in radii)
    return max(0.0, min(rho, _box_distance(box, x)))


@lru_cache(maxsize=8)
def _all_pairs(count: int) -> tuple[np.ndarray, np.ndarray]:
    """Every pair (i, j), i < j, of ``count`` items (read-only: shared between calls)."""
    i, j = np.triu_indices(count, 1)
    i.setflags(write=False)
    j.setflags(write=False)
    return i, j


def _image_vertices(phi: HPolytope, A_inv: np.ndarray, t: np.ndarray,
                    pairs: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """The vertices of A_inv Phi + t (qhull's, unpolished) and, if ``pairs``, the pairs of rows
    tight together at one of them (``qhull_vertices_and_pairs``; else None)."""
    c, d, A, b = scaled_rows(phi)
    Z, tight = isolated(qhull_vertices_and_pairs, A, b) if pairs else (isolated(qhull_vertices, A, b), None)
    return (c + Z * d) @ A_inv.T + t, tight
