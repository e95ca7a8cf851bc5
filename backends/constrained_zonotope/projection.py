"""Projection on two coordinates (an inner polygon, for plots) and sampling of a
constrained zonotope, by support LPs on one persistent model."""

from __future__ import annotations

import numpy as np

from setreps.geometry import polygon_of_points

from .value import ConstrainedZonotope

#: Relative tolerance of the 2-D projection (for plots): an edge is final when no support point
#: lies beyond it by more than this times the polygon's size, which bounds the Hausdorff gap.
#: 1e-3 is below a pixel of any figure and costs ~0.8 s for a 742-generator set (1e-9, exact to
#: LP precision, ~5 s).
PROJECTION_TOL = 1e-3
#: Support directions of the 2-D projection before the edge refinement.
PROJECTION_DIRECTIONS = 64
#: Largest number of support LPs spent on one 2-D projection.
MAX_PROJECTION_LPS = 4000


def project(s: ConstrainedZonotope, dims: tuple[int, int]) -> np.ndarray:
    """The projection on ``dims`` as a counter-clockwise polygon, inside the true projection and
    within PROJECTION_TOL times its size of it (Hausdorff distance; with a tiny tolerance this
    is exact vertex enumeration of the projection).

    Support points in PROJECTION_DIRECTIONS directions sorted by angle (each LP starts from its
    neighbour's optimal basis); then, for each edge of their hull, the support point along the
    edge's outward normal: if nothing lies beyond the edge by more than the tolerance, the edge
    is final, else the new point splits it. Every vertex is the projection of a point of the
    set (an LP solution), so the polygon is inner; the edge test bounds the gap. At most
    MAX_PROJECTION_LPS support LPs (then the polygon is still inner)."""
    idx = list(dims)
    Gp, cp = s.G[idx], s.c[idx]
    lp = s.factor_lp() if s.num_constraints else None

    def point(l2: np.ndarray) -> np.ndarray:
        if lp is None:
            return cp + Gp @ np.sign(Gp.T @ l2)
        return cp + Gp @ lp.maximize(Gp.T @ l2)

    angles = np.linspace(0, 2 * np.pi, PROJECTION_DIRECTIONS, endpoint=False)
    pts = [point(np.array([np.cos(a), np.sin(a)])) for a in angles]
    scale = max(1e-300, float(np.abs(np.array(pts) - cp).max()))
    done: set[tuple] = set()
    lps = len(pts)
    while True:
        poly = polygon_of_points(np.array(pts))
        if len(poly) < 3:
            return poly
        new = False
        for a, b in zip(poly, np.roll(poly, -1, axis=0)):
            key = (tuple(np.round(a / scale, 12)), tuple(np.round(b / scale, 12)))
            if key in done:
                continue
            e = b - a
            nrm = np.array([e[1], -e[0]])  # outward for a counter-clockwise polygon
            if not np.any(nrm):
                continue
            nrm = nrm / np.linalg.norm(nrm)
            q = point(nrm)
            lps += 1
            if nrm @ (q - a) > PROJECTION_TOL * scale:
                pts.append(q)
                new = True
            else:
                done.add(key)
            if lps >= MAX_PROJECTION_LPS:
                return polygon_of_points(np.array(pts))
        if not new:
            return poly


def sample(s: ConstrainedZonotope, rng: np.random.Generator, count: int) -> np.ndarray:
    """``count`` points of the set: half support points in random directions (extreme points),
    half random convex combinations of those and the centre (in the set by convexity)."""
    if count <= 0:
        return np.zeros((0, s.dim))
    k_ext = max(1, count // 2)
    dirs = rng.normal(size=(k_ext, s.dim))
    if s.num_constraints == 0:
        xi = np.sign(dirs @ s.G)
    else:
        lp = s.factor_lp()
        xi = np.array([lp.maximize(s.G.T @ d) for d in dirs])
    if s.is_centered:
        xi = np.vstack([xi, np.zeros(s.num_generators)])  # the centre (xi = 0)
    k_mix = count - k_ext
    weights = rng.dirichlet(np.full(len(xi), 0.5), size=k_mix) if k_mix else np.zeros((0, len(xi)))
    lam = np.vstack([xi[:k_ext], weights @ xi])
    return s.c + lam @ s.G.T
