"""H-representations from points: the convex hull of points (``from_points``,
``hull_of_points``) and the certificate ``certify`` that every computed hull lies in the hull
of its points (shrunk by the measured excess), which makes each conversion inner."""

from __future__ import annotations


import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree

from setreps.arrays import finite_array
from setreps.errors import SolverError
from setreps.lp import solve_lp

from .tolerances import DUPLICATE_ROW, GAUGE_DIM, HULL_NEIGHBOURS, INCIDENCE_TOL, MATCH_TOL, THIN_REL, VERIFY_TOL
from .value import HPolytope
from .vertices import FACETS, PolytopeComputationError, VRep, _qhull_failures, _unique_points, isolated, scaled_rows


def certify(P: HPolytope, points: np.ndarray) -> HPolytope:
    """P, checked to lie in K = conv(points), then shrunk about its centre c by the measured
    excess (a homothety keeps the vertices and their incidence consistent).

    If every vertex of P is within MATCH_TOL (scaled max norm) of a point, with delta the
    largest such distance, P is inside K + delta B; P contains c + rho B, so K contains
    c + (rho - delta) B (support functions) and convexity gives c + theta (P - c) inside K for
    theta = 1 - delta / rho. Otherwise, in dimension <= GAUGE_DIM, theta = 1 / the largest
    gauge of a vertex of P in qhull's hull of the points; beyond that (or if qhull fails), an
    LP bounds each far vertex's distance to the hull of its nearest points (more points while
    the bound exceeds VERIFY_TOL) and delta is the largest bound. Raises
    ``PolytopeComputationError`` if the excess exceeds VERIFY_TOL (a facet of P is wrong: the
    enumeration of its input missed a ridge)."""
    vr = P.vrep
    c, d = P.center(), P.scale_hint()
    Zp = (points - c) / d
    Zv = (vr.vertices - c) / d
    _, _, A, b = scaled_rows(P)
    rho = float(np.min(b / np.abs(A).sum(axis=1)))  # inscribed radius about c, scaled
    tree = cKDTree(Zp)
    dist = tree.query(Zv, p=np.inf)[0]
    far = np.flatnonzero(dist > MATCH_TOL)
    theta = 1.0 - float(dist.max(initial=0.0)) / rho
    if far.size:
        gamma = _hull_gauge(Zp, Zv) if P.dim <= GAUGE_DIM else None
        if gamma is not None:
            theta = 1.0 / max(gamma, 1.0)
        else:
            excess = float(dist[dist <= MATCH_TOL].max(initial=0.0))
            for i in far:
                k = min(len(Zp), HULL_NEIGHBOURS)
                while True:  # more neighbours while the bound is too weak (a vertex on a wide face)
                    bound = _hull_distance(Zp[np.atleast_1d(tree.query(Zv[i], k=k, p=np.inf)[1])], Zv[i])
                    if bound <= VERIFY_TOL or k == len(Zp):
                        break
                    k = min(len(Zp), 8 * k)
                excess = max(excess, bound)
            theta = 1.0 - excess / rho
    excess = (1.0 - theta) * rho
    if excess > VERIFY_TOL:
        raise PolytopeComputationError(
            f"certificate failed: a vertex lies about {excess:.3g} (scaled) outside the hull of "
            "the points the set must be the hull of (a facet was missed)")
    if theta >= 1.0:
        return P
    out = P.with_offsets(P.H @ c + theta * P.slack(c), P.c, P.scale)
    out._cache["vrep"] = VRep(c + theta * (vr.vertices - c), vr.incidence, vr.keep)
    out._cache["excess"] = excess
    return out


def _hull_gauge(Z: np.ndarray, X: np.ndarray) -> float | None:
    """The largest gauge of the rows of X about 0 in qhull's hull of Z (None if qhull fails)."""
    try:
        eq = ConvexHull(Z).equations
    except (QhullError, ValueError):
        return None
    offset = -eq[:, -1]
    if offset.min() <= 0:
        return None
    return float(np.max((X @ eq[:, :-1].T) / offset))


def _hull_distance(Z: np.ndarray, z: np.ndarray) -> float:
    """An upper bound of the max-norm distance from z to conv(Z), certified by evaluation.

    The LP min t s.t. Z^T lam - z in [-t, t]^n, lam in the simplex (HiGHS), posed in
    coordinates centred at z and scaled by the distance to the nearest point (so that its
    feasibility tolerance is relative to that distance), only proposes lam; the affine
    combination on its support is re-solved exactly, and the bound is the distance from z to
    the resulting point of conv(Z), computed here, so no solver tolerance enters it. The
    distance to the nearest point of Z (also in conv(Z)) is the fallback."""
    k, n = Z.shape
    bound = float(np.abs(Z - z).max(axis=1).min())
    if bound == 0.0:
        return 0.0
    Y = (Z - z) / bound
    ones = np.ones((n, 1))
    args = (np.r_[np.zeros(k), 1.0], np.block([[Y.T, -ones], [-Y.T, -ones]]), np.zeros(2 * n),
            np.r_[np.ones(k), 0.0][None, :], np.ones(1))
    try:
        x = solve_lp(*args, lb=0.0, ub=np.inf, where="H-polytope certificate LP").x
    except SolverError:  # the point failed setreps.lp's residual check: try the other path
        from scipy.optimize import linprog

        x = linprog(args[0], A_ub=args[1], b_ub=args[2], A_eq=args[3], b_eq=args[4], bounds=(0, None),
                    method="highs-ds").x
    if x is None or not np.all(np.isfinite(x)):
        return bound
    lam = np.maximum(x[:k], 0.0)
    if lam.sum() <= 0:
        return bound
    candidates = [lam / lam.sum()]
    S = np.flatnonzero(lam > 1e-12 * lam.max())
    exact = np.linalg.lstsq(np.vstack([Y[S].T, np.ones(len(S))]), np.r_[np.zeros(n), 1.0], rcond=None)[0]
    if np.all(exact >= 0) and exact.sum() > 0:
        full = np.zeros(k)
        full[S] = exact / exact.sum()
        candidates.append(full)
    return min([bound] + [float(np.abs(w @ Z - z).max()) for w in candidates])


def pull_factor(P: HPolytope, V: np.ndarray) -> np.ndarray:
    """Per point, the largest theta <= 1 with c + theta (v - c) in P."""
    c = P.center()
    num = (V - c) @ P.H.T
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(num > 0, P.slack(c)[None, :] / num, np.inf)
    return np.minimum(1.0, ratio.min(axis=1))


def from_points(points: np.ndarray, centre: np.ndarray | None = None) -> HPolytope:
    """conv(points) as a certified HPolytope (facets by qhull, else pycddlib)."""
    points = finite_array(points, "points", (None, None))
    c = points.mean(axis=0) if centre is None else np.asarray(centre, float)
    d = np.abs(points - c).max(axis=0)
    if np.any(d <= THIN_REL * d.max()):
        raise PolytopeComputationError("from_points: the points are not full-dimensional")
    errors = []
    for method in FACETS:
        try:
            A, b = isolated(method, (points - c) / d)
            P = HPolytope(A / d, b + (A / d) @ c, c if centre is not None else None, d)
            return certify(P, points)
        except PolytopeComputationError as exc:
            errors.append(str(exc))
    raise PolytopeComputationError("facet enumeration failed: " + "; ".join(errors))


def _convex_hull(Z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """qhull's convex hull of the rows of Z: (equations, neighbours, vertices)."""
    with _qhull_failures("qhull convex hull"):
        hull = ConvexHull(Z)
    return hull.equations, hull.neighbors, hull.vertices


def hull_of_points(points: np.ndarray, centre: np.ndarray) -> HPolytope:
    """conv(points) from qhull's convex hull, without a vertex enumeration.

    Rows: the distinct facet planes of qhull's triangulated hull, each offset raised to the
    largest value over the points (so every point satisfies every row); vertices: qhull's
    hull vertices. The rows describe conv(points) exactly when the facet list closes up,
    which is checked: every ridge of the triangulation has a simplex on both sides (qhull's
    neighbours are all present). Raises ``PolytopeComputationError`` otherwise. From
    ``vertices.ISOLATED_DIM`` dimensions up qhull runs in a child process (``isolated``)."""
    points = finite_array(points, "points", (None, None))
    c = np.asarray(centre, float)
    d = np.abs(points - c).max(axis=0)
    if np.any(d <= THIN_REL * d.max()):
        raise PolytopeComputationError("hull_of_points: the points are not full-dimensional")
    Z = (points - c) / d
    equations, neighbors, vertices = isolated(_convex_hull, Z)
    if np.any(neighbors < 0):
        raise PolytopeComputationError("qhull convex hull: the facets do not close up")
    eq = equations[_unique_points(equations, DUPLICATE_ROW)]
    A = eq[:, :-1]
    b = np.max(Z @ A.T, axis=0)
    if b.min() <= 0:
        raise PolytopeComputationError("qhull convex hull: the centre is not interior")
    P = HPolytope(A / d, b + (A / d) @ c, c, d)
    V = points[vertices]
    V = c + (V - c) * pull_factor(P, V)[:, None]
    slack = b[:, None] - A @ ((V - c) / d).T
    P._cache["vrep"] = VRep(V, slack <= INCIDENCE_TOL, np.ones(len(b), bool))
    return P
