"""Backend-neutral geometry on ``LinearEncoding`` sets (LPs) and on planar polygons.

Any polyhedral backend gets exact membership, support points, interval hulls and the exact
largest inscribed box from its ``linear_encoding``; the functions here are the one place
those LPs are written.
"""

from __future__ import annotations

from itertools import product

import numpy as np
from scipy import sparse
from scipy.spatial import ConvexHull, QhullError

from .backend import LinearEncoding
from .errors import SolverError
from .lp import solve_lp


def _blocks(enc: LinearEncoding):
    n, q, ne, npr = enc.n, enc.q, enc.e.size, enc.p0.size
    Ex = enc.Ex.reshape(ne, n)
    El = enc.El.reshape(ne, q)
    Px = enc.Px.reshape(npr, n)
    Pl = enc.Pl.reshape(npr, q)
    return n, q, Ex, El, Px, Pl


def gauge(enc: LinearEncoding, x: np.ndarray) -> float:
    """min s such that x lies in the set scaled by s about its centre (inf if impossible).

    x is in the set iff gauge <= 1 (up to solver tolerance).
    """
    n, q, Ex, El, Px, Pl = _blocks(enc)
    x = np.asarray(x, float)
    cost = np.r_[np.zeros(q), 1.0]
    A_eq = np.hstack([El, np.zeros((El.shape[0], 1))])
    b_eq = enc.e - Ex @ x
    A_ub = np.hstack([Pl, -enc.p1[:, None]])
    b_ub = enc.p0 - Px @ x
    res = solve_lp(cost, A_ub, b_ub, A_eq if b_eq.size else None, b_eq if b_eq.size else None,
                   lb=np.r_[np.full(q, -np.inf), 0.0], ub=np.inf, where="membership gauge LP")
    if res.status == "infeasible":
        return np.inf
    if not res.optimal:
        raise SolverError(f"membership gauge LP: {res.status}", status=res.status)
    assert res.x is not None  # an optimal LP has a solution
    return float(res.x[-1])


def support_point(enc: LinearEncoding, direction: np.ndarray) -> np.ndarray:
    """argmax over the set of direction^T x (a boundary point; a vertex for a simplex basis)."""
    n, q, Ex, El, Px, Pl = _blocks(enc)
    d = np.asarray(direction, float)
    cost = np.r_[-d, np.zeros(q)]
    A_eq = np.hstack([Ex, El])
    A_ub = np.hstack([Px, Pl])
    res = solve_lp(cost, A_ub, enc.p0 + enc.p1, A_eq if enc.e.size else None,
                   enc.e if enc.e.size else None, lb=-np.inf, ub=np.inf, where="support LP")
    if not res.optimal:
        raise SolverError(f"support LP: {res.status} (empty or unbounded set?)", status=res.status)
    assert res.x is not None  # an optimal LP has a solution
    return res.x[:n]


def interval_hull(enc: LinearEncoding) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) of the set by 2n support LPs."""
    n = enc.n
    eye = np.eye(n)
    hi = np.array([support_point(enc, eye[i])[i] for i in range(n)])
    lo = np.array([support_point(enc, -eye[i])[i] for i in range(n)])
    return lo, hi


#: A lifting variable lam_i whose column of El is at most this fraction of the largest entry of
#: every row it meets (a generator of norm 1e-12 beside unit ones) is fixed to 0 by
#: ``exact_inscribed_radius``: below the LP's feasibility tolerance, it only degrades the solve.
NEGLIGIBLE_LIFTING = 1e-9


def _bound_rows(Px: np.ndarray, Pl: np.ndarray, rhs: np.ndarray):
    """Split Px x + Pl lam <= rhs into bounds lb <= lam <= ub (rows on one lam_i alone, such as
    a zonotope's |lam_i| <= 1) and the remaining rows (a mask). As bounds, the simplex method
    holds them exactly; as rows, HiGHS's scaling of a column with tiny entries lets lam_i pass
    its bound by more than the LP's feasibility tolerance."""
    q = Pl.shape[1]
    lb, ub = np.full(q, -np.inf), np.full(q, np.inf)
    single = (np.count_nonzero(Pl, axis=1) == 1) & ~Px.any(axis=1)
    for r in np.flatnonzero(single):
        i = int(np.flatnonzero(Pl[r])[0])
        limit = rhs[r] / Pl[r, i]
        if Pl[r, i] > 0:
            ub[i] = min(ub[i], limit)
        else:
            lb[i] = max(lb[i], limit)
    return lb, ub, ~single


def _negligible_lifting(El: np.ndarray, Pl_rows: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
    """Mask of the lifting variables that may be fixed to 0 at a negligible loss: each entry of
    its column of El at most ``NEGLIGIBLE_LIFTING`` times the largest |entry| of its row, 0
    within its bounds, and no other inequality row on it (``Pl_rows``: the rows left after
    ``_bound_rows``)."""
    A = np.abs(El)
    tiny = np.all(A <= NEGLIGIBLE_LIFTING * A.max(axis=1, keepdims=True), axis=0) if A.size else \
        np.ones(El.shape[1], bool)
    return tiny & (lb <= 0.0) & (ub >= 0.0) & ~Pl_rows.any(axis=0)


def exact_inscribed_radius(enc: LinearEncoding, x: np.ndarray, *, symmetric: bool = True) -> float:
    """The largest rho with x + rho [-1, 1]^n inside the set: one LP asking every vertex of the
    box to be a point of the set (2^(n-1) vertices suffice if the set is symmetric about x).

    Negligible lifting variables (``NEGLIGIBLE_LIFTING``: generators of norm 1e-12 next to
    unit ones, as sets imported from other tools carry) are fixed to 0. That is a subset of the
    set, so the result is then a certified lower bound, not the exact radius: the radius of the
    subset. For a zonotope c + G B_p it is within ||sum of |g_i| over the dropped g_i||_inf of
    the exact radius (x + rho B_n inside Z' + that box implies x + (rho - that) B_n inside Z',
    by cancellation of convex sets). With nothing negligible, the result is exact.
    """
    n, q, Ex, El, Px, Pl = _blocks(enc)
    x = np.asarray(x, float)
    lam_lb, lam_ub, rows = _bound_rows(Px, Pl, enc.p0 + enc.p1)
    if np.any(lam_lb > lam_ub):  # contradictory bounds: the set is empty
        return 0.0
    Px, Pl, p = Px[rows], Pl[rows], (enc.p0 + enc.p1)[rows]
    keep = ~_negligible_lifting(El, Pl, lam_lb, lam_ub)
    El, Pl, lam_lb, lam_ub = El[:, keep], Pl[:, keep], lam_lb[keep], lam_ub[keep]
    q = El.shape[1]
    signs = np.array(list(product((-1.0, 1.0), repeat=n)))
    if symmetric:
        signs = signs[signs[:, 0] > 0]
    V = len(signs)

    def block_rows(X: np.ndarray, L: np.ndarray):
        """[X sigma_j, 0 .. L .. 0] for every vertex j: block diagonal, so sparse (a CZ with
        hundreds of factors would make the dense matrix hundreds of MB)."""
        return sparse.hstack([sparse.csc_matrix((signs @ X.T).reshape(-1, 1)),
                              sparse.block_diag([sparse.csc_matrix(L)] * V)], format="csc")

    A_eq = block_rows(Ex, El) if enc.e.size else None
    b_eq = np.tile(enc.e - Ex @ x, V) if enc.e.size else None
    A_ub = block_rows(Px, Pl) if p.size else None
    b_ub = np.tile(p - Px @ x, V) if p.size else None
    cost = np.zeros(1 + V * q)
    cost[0] = -1.0
    res = solve_lp(cost, A_ub, b_ub, A_eq, b_eq, lb=np.r_[0.0, np.tile(lam_lb, V)],
                   ub=np.r_[np.inf, np.tile(lam_ub, V)], where="inscribed box LP")
    if res.status == "infeasible":
        return 0.0
    if not res.optimal:
        raise SolverError(f"inscribed box LP: {res.status}", status=res.status)
    assert res.x is not None  # an optimal LP has a solution
    return float(res.x[0])


def zonotope_polygon(center: np.ndarray, G: np.ndarray) -> np.ndarray:
    """Vertices, counter-clockwise, of the planar zonotope center + G [-1, 1]^p (G: 2 x p)."""
    G = np.asarray(G, float)
    G = G[:, np.abs(G).sum(axis=0) > 0]
    if G.shape[1] == 0:
        return np.asarray(center, float)[None, :]
    flip = (G[1] < 0) | ((G[1] == 0) & (G[0] < 0))
    G = np.where(flip, -G, G)
    G = G[:, np.argsort(np.arctan2(G[1], G[0]))]
    start = np.asarray(center, float) - G.sum(axis=1)
    steps = np.concatenate([2 * G, -2 * G], axis=1).T
    return start + np.vstack([np.zeros(2), np.cumsum(steps, axis=0)[:-1]])


def polygon_of_points(points: np.ndarray) -> np.ndarray:
    """Convex hull of planar points, counter-clockwise (degenerate inputs are returned as is)."""
    pts = np.asarray(points, float)
    try:
        hull = ConvexHull(pts)
    except (QhullError, ValueError):
        return pts
    return pts[hull.vertices]


def polygon_area(vertices: np.ndarray) -> float:
    """Shoelace area of a simple polygon given by its vertices in order."""
    v = np.asarray(vertices, float)
    if len(v) < 3:
        return 0.0
    x, y = v[:, 0], v[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
