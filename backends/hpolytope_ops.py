"""H-polytope operations beyond eq. (13): redundancy removal, the inner complexity cap, and
the exact chain used to measure how much an inner backend gives away.

- ``remove_redundancy``: drop the rows that are not facets, certified (exact).
- ``cap_polytope``: an INNER replacement of a polytope whose vertex or facet count exceeds a
  budget (docs/operators.md#hpolytope-cap). Vertex cap (vertex pruning): the convex hull of
  the corners of the exact inscribed box about the centre and of a subset of the vertices
  taken in +- pairs (the sets are centrally symmetric, docs/operators.md#symmetry); points of
  P span a subset of P, and the box corners keep the size of Algorithm 1. Facet cap (a
  homothetic template): cutting planes from P's own facets around its interval hull, shrunk
  into P.
- ``exact_chain``: the exact polytope chain Lambda_N .. Lambda_0 of eq. (14) along given
  boxes (e.g. the ones Algorithm 1 chose for another backend), and ``fraction_of_exact``:
  per k, an inner backend's inscribed radius and volume divided by the exact ones.
"""

from __future__ import annotations

from itertools import product
from typing import Any, Callable, Sequence

import numpy as np
from scipy.spatial import cKDTree

from setreps.backend import SetBackend
from setreps.errors import ContractError, EmptyBackwardSetError, StudyFileError
from setreps.geometry import exact_inscribed_radius, support_point
from setreps.problem import TrackingProblem
from setreps.recursion import StepRecord, one_step

from .hpolytope import kernels
from .hpolytope import (HPolytope, HPolytopeBackend, IncrementalVertices, PolytopeComputationError, VRep, certify,
                        hull_of_points, pull_factor, qhull_vertices, scaled_rows)

#: Redundancy removal is kept only if its certificate needs no shrink beyond this (scaled):
#: it is meant to be exact, and near-duplicate rows can make vertices ill-conditioned.
PRUNE_EXCESS = 1e-12
#: The cap takes no vertex closer than this (scaled) to a point already taken.
CAP_SPACING = 1e-3
#: Two vertices are a +- pair about the centre when the mirror of one is this close (scaled).
PAIR_TOL = 1e-7


def remove_redundancy(P: HPolytope) -> HPolytope:
    """P without its redundant rows (exact). The pruned set must be certified to have the
    same vertices up to PRUNE_EXCESS; otherwise P is returned unpruned (still exact)."""
    vr = P.vrep
    if vr.keep.all():
        return P
    pruned = HPolytope(P.H[vr.keep], P.h[vr.keep], P.c, P.hull_radius())
    try:
        out = certify(pruned, vr.vertices)
    except PolytopeComputationError:
        return P
    return out if out._cache.get("excess", 0.0) <= PRUNE_EXCESS else P


def _pairs_farthest_first(V: np.ndarray, c: np.ndarray, d: np.ndarray, seeds: np.ndarray,
                          budget: int) -> list[list[int]]:
    """Vertex indices in +- groups, farthest first (scaled coordinates) from the seeds and
    from the groups already taken (an even cover of the boundary), stopping at vertices
    closer than CAP_SPACING to a point already taken (they would only add slivers) or once
    the groups hold more than ``budget`` vertices (a group never changes those before it);
    the loop is ``kernels.farthest_first``."""
    Z = (V - c) / d
    dist_m, mirror = cKDTree(Z).query(-Z)
    mind = cKDTree((seeds - c) / d).query(Z)[0]
    order, ends = kernels.farthest_first(np.ascontiguousarray(Z), np.ascontiguousarray(mind, dtype=float),
                                         mirror.astype(np.int64), dist_m <= PAIR_TOL, CAP_SPACING, budget)
    return [order[a:b].tolist() for a, b in zip(np.r_[0, ends[:-1]], ends)]


def vertex_cap(P: HPolytope, max_vertices: int) -> HPolytope:
    """The hull of the 2^n corners of c + rho [-1, 1]^n (rho the exact inscribed radius,
    pulled inside P against rounding: they keep the size of Algorithm 1) and of vertex pairs
    of P taken farthest first, at most ``max_vertices`` points. Every point is in P, so the
    hull is. If the hull is degenerate (qhull fails, or its rows have more vertices than
    there are points), the number of pairs is halved; with none left, the box itself."""
    n = P.dim
    if max_vertices < 2 ** n:
        raise StudyFileError(f"hpolytope max_vertices must be at least 2^n = {2 ** n} (the inscribed box)")
    c = P.center()
    V = P.vertices
    corners = c + P.inscribed_radius(c) * np.array(list(product((-1.0, 1.0), repeat=n)))
    corners = c + (corners - c) * pull_factor(P, corners)[:, None]
    groups = _pairs_farthest_first(V, c, P.hull_radius(), corners, max_vertices - 2 ** n)
    sizes = np.cumsum([len(g) for g in groups])
    count = int(np.searchsorted(sizes, max_vertices - 2 ** n, side="right"))
    while count > 0:
        points = np.vstack([corners, V[[i for g in groups[:count] for i in g]]])
        try:
            Q = hull_of_points(points, c)
            if len(Q.vertices) <= len(points):
                return Q
        except PolytopeComputationError:
            pass
        count //= 2
    hi, lo = corners.max(axis=0), corners.min(axis=0)
    return HPolytope(np.vstack([np.eye(n), -np.eye(n)]), np.r_[hi, -lo], c, (hi - lo) / 2)


class _RoughVertices:
    """The vertices of {z : A z <= b} (the scaled rows of the polytope ``Q()``) as rows are
    added, as qhull's incremental halfspace intersection gives them (neither checked nor
    polished, possibly repeated); if qhull fails, each later call recomputes them, by qhull
    from all rows or by the full enumeration of Q()."""

    def __init__(self, A: np.ndarray, b: np.ndarray, Q: Callable[[], HPolytope]) -> None:
        self.rows, self.Q = [(A, b)], Q
        self.incremental: IncrementalVertices | None = None
        try:
            self.incremental = IncrementalVertices(A, b)
        except PolytopeComputationError:
            pass

    def add(self, A: np.ndarray, b: np.ndarray) -> None:
        self.rows.append((A, b))
        if self.incremental is not None:
            try:
                self.incremental.add(A, b)
            except PolytopeComputationError:
                self.incremental = None

    def vertices(self) -> np.ndarray:
        if self.incremental is not None:
            return self.incremental.vertices
        try:
            return qhull_vertices(np.vstack([A for A, _ in self.rows]), np.concatenate([b for _, b in self.rows]))
        except PolytopeComputationError:
            q = self.Q()
            c, d, _, _ = scaled_rows(q)
            return (q.vertices - c) / d


def facet_cap(P: HPolytope, max_facets: int) -> HPolytope:
    """At most ``max_facets`` rows: cutting planes from P's own facets, then a homothety into P.

    Q0 starts as the interval hull of P (2n rows, exact bounds). Repeatedly, at the vertex of
    Q0 with the largest gauge in P, the facet of P attaining it is added with its mirror
    (the sets are symmetric about c). Every row is valid for P, so Q0 contains P; with g the
    largest gauge in P of a vertex of Q0, Q = c + (Q0 - c) / g lies in P (P is convex and
    contains c). The size of Algorithm 1 shrinks by the factor 1 / g at most.

    The choice of the next facet needs only Q0's vertices (qhull's raw intersections,
    ``_RoughVertices``, on Q0's scaled rows: the box rows and the chosen rows of P, each
    scaled once); g, on which the guarantee rests, is taken from the full, checked
    enumeration of the final Q0."""
    n = P.dim
    if max_facets < 2 * n:
        raise StudyFileError(f"hpolytope max_facets must be at least 2n = {2 * n} (the interval hull)")
    c = P.center()
    V = P.vertices
    lo, hi = V.min(axis=0), V.max(axis=0)
    rows = np.flatnonzero(P.vrep.keep)
    H, slack = P.H[rows], P.slack(c)[rows]
    mirror = cKDTree(H).query(-H)[1]
    d = (hi - lo) / 2
    box = HPolytope(np.vstack([np.eye(n), -np.eye(n)]), np.r_[hi, -lo], c, d)
    _, d, A_box, b_box = scaled_rows(box)  # d: the scale every Q0 below uses
    Hd = H * d
    norms = np.linalg.norm(Hd, axis=1)
    # P's rows in Q0's scaled coordinates, with the offsets as Q0 = cut() states them
    A_P, b_P = Hd / norms[:, None], ((H @ c + slack) - H @ c) / norms
    chosen: list[int] = []

    def cut() -> HPolytope:
        """Q0: the interval hull cut by the chosen rows of P."""
        return HPolytope(np.vstack([np.eye(n), -np.eye(n), H[chosen]]),
                         np.r_[hi, -lo, H[chosen] @ c + slack[chosen]], c, (hi - lo) / 2)

    rough = _RoughVertices(A_box, b_box, cut)
    to_gauges = (Hd / slack[:, None]).T  # Z -> the gauges in P of the vertices c + Z d of Q0
    while True:
        Z = rough.vertices()
        gauges = Z @ to_gauges
        j = np.unravel_index(np.argmax(gauges), gauges.shape)
        # sorted: the same rows in the same order whichever of a +- pair of vertices is first
        new = sorted({int(j[1]), int(mirror[j[1]])}.difference(chosen))
        if gauges[j] <= 1.0 or not new or 2 * n + len(chosen) + len(new) > max_facets:
            break
        chosen += new
        rough.add(A_P[new], b_P[new])
    Q0 = cut()
    # every row of P, a row the enumeration took as redundant too (P may hold such rows)
    g = float((((Q0.vertices - c) @ P.H.T) / P.slack(c)).max())
    theta = 1.0 / max(g, 1.0)
    Q = Q0.with_offsets(Q0.H @ c + theta * Q0.slack(c), c, Q0.scale)
    vr = Q0.vrep
    Q._cache["vrep"] = VRep(c + theta * (vr.vertices - c), vr.incidence, vr.keep)
    return Q


def cap_polytope(P: HPolytope, max_vertices: int | None, max_facets: int | None) -> tuple[HPolytope, dict[str, float]]:
    """An inner polytope of P within the budgets, and a record of what the cap cost.

    The vertex cap (``vertex_cap``) applies if P has more than ``max_vertices`` vertices; then
    the facet cap (``facet_cap``) if the result has more than ``max_facets`` facets (its
    vertex count is then whatever its rows have). Both are inner, so the result is in P.
    """
    Q = P
    if max_vertices is not None and len(Q.vertices) > max_vertices:
        Q = vertex_cap(Q, max_vertices)
    if max_facets is not None and Q.vrep.facets > max_facets:
        Q = facet_cap(Q, max_facets)
    vr, c = P.vrep, P.center()
    record = {"facets_before": vr.facets, "vertices_before": len(vr.vertices),
              "facets_after": Q.vrep.facets, "vertices_after": len(Q.vertices),
              "radius_before": P.inscribed_radius(c), "radius_after": Q.inscribed_radius(c)}
    return Q, record


# ---------------------------------------------------------------------------------------------
# The exact chain along given boxes, and how much an inner backend gives away
# ---------------------------------------------------------------------------------------------


def exact_chain(problem: TrackingProblem, steps: Sequence[StepRecord],
                backend: HPolytopeBackend | None = None, *, last: int | None = None,
                seconds: list[float] | None = None) -> list[HPolytope | None]:
    """Lambda_N = T_x,N and Lambda_k = R_k(T_x,k, T_u,k, Lambda_{k+1}) of eq. (13), exactly,
    with the boxes (rx, ru, w_bar) of ``steps`` (StepRecords of any backend's run). Since
    R_k is monotone in its third argument and every inner backend's operators are subsets
    of the exact ones, each inner Lambda_k along the same boxes lies in this Lambda_k.

    ``last``: compute only Lambda_N .. Lambda_{N-last} (the rest is None): the exact sets
    grow with every step. ``seconds``, if given, receives the time of each step."""
    import time

    be = backend if backend is not None else HPolytopeBackend()
    if be.max_vertices is not None or be.max_facets is not None:
        raise ContractError("exact_chain needs an uncapped HPolytopeBackend")
    N = problem.N
    sets: list[HPolytope | None] = [None] * (N + 1)
    sets[N] = be.from_box(problem.tubes.state_box(N))
    for k in range(N - 1, -1 if last is None else max(-1, N - 1 - last), -1):
        t0 = time.perf_counter()
        rec = steps[k]
        minuend = sets[k + 1]
        assert minuend is not None  # sets[N] before the loop, then each iteration's sets[k]
        rset, _ = one_step(be, problem, k, be.difference(minuend), rec.rx, rec.ru, rec.w_bar)
        if rset is None:
            raise EmptyBackwardSetError(f"exact chain: R_{k} is empty along the given boxes", step=k)
        sets[k] = be.reduce(rset)
        if seconds is not None:
            seconds.append(time.perf_counter() - t0)
    return sets


def support_values(backend: SetBackend, s: Any, directions: np.ndarray) -> np.ndarray:
    """max over s of d^T x for each row d: closed form for zonotope-shaped sets (arrays c, G),
    else support LPs on the backend's linear encoding."""
    arrays = backend.to_arrays(s)
    if set(arrays) == {"c", "G"}:
        return directions @ arrays["c"] + np.abs(directions @ arrays["G"]).sum(axis=1)
    enc = backend.linear_encoding(s)
    return np.array([d @ support_point(enc, d) for d in directions])


def fraction_of_exact(result, chain: Sequence[HPolytope | None] | None = None, *,
                      volumes: bool = True) -> list[dict[str, float]]:
    """Per k, an inner backend's Lambda_k against the exact polytope along the same boxes
    (the k where ``chain`` is None are left out).

    Columns: ``inner_size`` (the backend's size~), ``inner_box`` (its exact inscribed box
    radius about x~_k, an LP on its linear encoding), ``exact_radius`` (the polytope's, closed
    form), the ratios ``size_fraction`` and ``box_fraction``, the volumes and
    ``volume_fraction`` when ``volumes``, the polytope's facets and vertices, and
    ``containment_excess`` = max_i (h_S(H_i) - h_i) (<= 0 up to rounding: inner is inside).
    """
    problem = result.problem
    be = result.backend
    if chain is None:
        chain = exact_chain(problem, result.steps)
    exact_be = HPolytopeBackend()
    rows = []
    for k, (s, P) in enumerate(zip(result.sets, chain)):
        if P is None:
            continue
        x = problem.traj.x[k]
        exact_r = P.inscribed_radius(x)
        inner_size = float(be.size(s))
        try:
            inner_box = exact_inscribed_radius(be.linear_encoding(s), x)
        except ContractError:
            inner_box = float(be.inscribed_radius(s, x))
        row = {"k": k, "inner_size": inner_size, "inner_box": inner_box, "exact_radius": exact_r,
               "size_fraction": inner_size / exact_r, "box_fraction": inner_box / exact_r,
               **exact_be.complexity(P),
               "containment_excess": float(np.max(support_values(be, s, P.H) - P.h))}
        if volumes:
            vi, ve = be.volume(s), exact_be.volume(P)
            row.update(inner_volume=np.nan if vi is None else vi, exact_volume=np.nan if ve is None else ve,
                       volume_fraction=np.nan if vi is None or ve is None else vi / ve)
        rows.append(row)
    return rows
