"""The exact H-polytope operators of eq. (13) (docs/operators.md#hpolytope): the
Kolmanovsky-Gilbert difference offsets, the Minkowski sum with a zonotope by Fourier-Motzkin
elimination of one segment at a time, and the intersection with a box."""

from __future__ import annotations

from typing import Callable

import numpy as np

from setreps.arrays import finite_array
from setreps.boxes import Box
from setreps.errors import InputError

from .hull import certify
from .tolerances import CENTRE_DRIFT, COCENTRED_TOL, THIN_REL, TINY_GENERATOR, ZERO_ROW
from .value import HPolytope
from .vertices import FAST, ROBUST, PolytopeComputationError, VRep, shared_vertices


def _fourier_motzkin(P: HPolytope, vr: VRep, g: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows of P + [-g, g] from the given rows of P: h_i + |b_i| for each, and
    (-b_j) H_i + b_i H_j for each pair sharing n - 1 vertices (a ridge) with b_i > 0 > b_j,
    b = H g."""
    H, h = P.H[rows], P.h[rows]
    b = H @ g
    b[np.abs(b) <= ZERO_ROW * np.linalg.norm(g)] = 0.0  # rounding of 0: tighter rows (inner)
    incidence = vr.incidence[rows]
    i, j, common = shared_vertices(incidence)
    ridge = (common >= max(P.dim - 1, 1)) & (b[i] > 0) & (b[j] < 0)
    i, j = i[ridge], j[ridge]
    wi, wj = -b[j], b[i]
    H_pair = wi[:, None] * H[i] + wj[:, None] * H[j]
    norms = np.linalg.norm(H_pair, axis=1)  # > 0: adjacent facets are never antiparallel
    return (np.vstack([H, H_pair / norms[:, None]]),
            np.r_[h + np.abs(b), (wi * h[i] + wj * h[j]) / norms])


def add_segment(P: HPolytope, g: np.ndarray) -> HPolytope:
    """P + [-g, g] (exact) by Fourier-Motzkin elimination of the segment's factor over the
    ridges of P, certified against the points {v + g, v - g : v vertex of P}.

    The facets of P are used (redundant rows dropped); the certificate shows the result is
    inside the exact sum. If it fails (the enumeration of P missed a ridge or a facet), the
    step is redone once with every row of P and with both enumerations (``ROBUST``): each
    output row is then a valid Fourier-Motzkin row, so the result contains the exact sum."""
    error: PolytopeComputationError | None = None
    for methods in (FAST, ROBUST):
        vr = P.vrep if methods is FAST else P.enumerate_again(ROBUST)
        rows = np.flatnonzero(vr.keep) if methods is FAST else np.arange(P.rows)
        out = HPolytope(*_fourier_motzkin(P, vr, g, rows), P.c, P.hull_radius() + np.abs(g))
        try:
            if methods is ROBUST:
                out.enumerate_again(ROBUST)
            return certify(out, np.vstack([vr.vertices + g, vr.vertices - g]))
        except PolytopeComputationError as exc:
            error = exc
    assert error is not None  # each of the two attempts returned or set it
    raise error


def minkowski_sum(P: HPolytope, center: np.ndarray, generators: np.ndarray,
                  cap: Callable[[HPolytope], HPolytope] | None = None) -> HPolytope:
    """P + <center, G>: one segment per generator, then a translation. Exact up to the
    certificate of each segment (``certify``): the result never leaves the exact sum and is
    inside it by at most an inward homothety of scaled excess VERIFY_TOL.

    ``cap``, if given, is applied to each partial sum before the next segment (an inner map,
    e.g. the backend's complexity cap): each of the m segments can double the vertices, so
    without it a sum with many generators (one per input) is enumerated at 2^m times the
    size of P before any cap applies (docs/operators.md#hpolytope-cap). With a cap the sum
    is inner: P + Q is monotone in P."""
    G = finite_array(generators, "zonotope generators", (P.dim, None))
    out = P
    segments = [g for g in G.T]
    for i, g in enumerate(segments):
        if np.max(np.abs(g) / out.scale_hint()) <= TINY_GENERATOR:
            continue  # a subset: dropping a negligible generator is inner
        out = add_segment(out, g)
        if cap is not None and i < len(segments) - 1:
            out = cap(out)
    return out.translate(finite_array(center, "zonotope centre", (P.dim,)))


def kept_centre(c: np.ndarray | None, box: Box) -> tuple[np.ndarray | None, bool]:
    """The centre ``intersect_box`` declares for P intersected with the box, from P's declared
    centre c and the box alone: (c, True) if they are co-centred; (the box centre, False) if
    they are apart by the rounding drift of x~_k under A_k^{-1} (the box centre x~_k is kept,
    which ends the drift); (None, False) otherwise (the intersection's centre is computed)."""
    if c is None:
        return None, False
    bc, br = box.center, box.radius
    if np.all(np.abs(c - bc) <= COCENTRED_TOL * (1.0 + np.abs(bc))):
        return c, True
    if br.min() > 0 and np.all(np.abs(c - bc) <= CENTRE_DRIFT * br):
        return bc, False
    return None, False


def intersect_box(P: HPolytope, box: Box) -> HPolytope | None:
    """P intersected with a box (exact): the 2n box rows stacked, rows implied by the box
    alone dropped. None if the intersection is empty or flat. Its declared centre is
    ``kept_centre``'s (an interior point the operators need; the symmetry about it is only a
    heuristic of the cap)."""
    lo, hi = box.lo, box.hi
    n = P.dim
    bc, br = box.center, box.radius
    implied = P.H @ bc + np.abs(P.H) @ br <= P.h
    H = np.vstack([P.H[~implied], np.eye(n), -np.eye(n)])
    h = np.r_[P.h[~implied], hi, -lo]
    d = np.minimum(P.hull_radius() if P.has_vertices() else P.scale_hint(), br)
    x, cocentred = kept_centre(P.c, box)
    if x is not None and cocentred:
        slack = np.r_[P.slack(x), br]
        if slack.min() <= THIN_REL * max(float(slack.max()), 0.0) or br.min() <= 0:
            return None
        return HPolytope(H, h, x, d)
    if x is not None:
        slack = h - H @ x
        if slack.min() <= THIN_REL * float(slack.max()):
            return None
        return HPolytope(H, h, x, d)
    try:
        out = HPolytope(H, h, None, np.maximum(d, THIN_REL * max(float(d.max()), 1e-300)))
        out.center()
    except InputError:
        return None
    return out


def pontryagin_box(H: np.ndarray, h: np.ndarray, absH: np.ndarray, w_bar: np.ndarray) -> np.ndarray:
    """Offsets of P(H, h) minus [[-w_bar, w_bar]]: h - |H| w_bar (Kolmanovsky and Gilbert 1998)."""
    return h - absH @ w_bar
