"""H-polytope backend: the exact yardstick of Section IV-C-1.

The backward reachable sets of eq. (9) "can be evaluated exactly using polytopes" ([P]
Section IV-C-1), at a cost that grows with every step. With the same candidate boxes, the
exact R_k of eq. (13) contains every other backend's inner R_k, so this backend measures how
much each representation gives away. Operators (docs/operators.md#hpolytope):

- ``difference``: P(H, h) minus [[-w_bar, w_bar]] = P(H, h - |H| w_bar), exact
  (Kolmanovsky and Gilbert 1998, Theorem 2.3); |H| is computed once per step.
- ``affine_map``: the preimage form {y : H M^{-1} (y - t) <= h}, exact.
- ``minkowski_sum`` with <center, G>: one segment [-g, g] at a time by Fourier-Motzkin
  elimination of its factor, exact: the shifted rows h_i + |H_i g| and, for every ridge of P
  whose two facets see g with opposite signs, the combined row (-b_j) H_i + b_i H_j with
  b = H g. Ridges come from the vertex-facet incidence of a pycddlib vertex enumeration.
- ``intersect_box``: stacked rows, rows implied by the box dropped, exact.
- ``reduce``: redundancy removal (exact) and an optional INNER complexity cap (the convex
  hull of a subset of the vertices, ``setreps_backends.hpolytope_ops.cap_polytope``).
- ``size`` (Algorithm 1): the exact inscribed max-norm ball about x~_k,
  min_i (h_i - H_i x~_k) / ||H_i||_1 (docs/operators.md#hpolytope).

Floating-point safety. pycddlib-standalone computes in floating point, so no conversion is
trusted unchecked: enumerated vertices must satisfy the rows (and are pulled inside along the
ray to the centre); every H-representation produced from points (a Minkowski sum, a capped
hull, a pruned set) is certified by enumerating its vertices and checking that each lies
within ``VERIFY_TOL`` of the points it must be the hull of, after which its rows are moved
inward by the measured excess. A failed check raises ``PolytopeComputationError``; a wrong
set is never returned. Enumeration works in coordinates centred at the set's centre and
scaled by its hull radius, where the set has unit size and the tolerances below are relative.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Mapping

import cdd
import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError, cKDTree

from setreps.arrays import finite_array
from setreps.backend import CallableDifference, LinearEncoding, SetBackend, StepDifference, Tag
from setreps.boxes import Box
from setreps.errors import ComputationError, InputError, ShapeError, SolverError, StudyFileError
from setreps.geometry import polygon_of_points
from setreps.lp import solve_lp

#: Rows of H with a Euclidean norm below this (relative to the largest row) are 0 <= h_i.
ZERO_ROW = 1e-12
#: A row whose norm is within this of 1 is left as it is (serialization round trips exactly).
UNIT_ROW = 8 * np.finfo(float).eps
#: A vertex from cdd may violate a row by at most this (scaled units) before the vertex
#: enumeration is declared broken (cdd's own zero tolerance is 1e-7); smaller violations
#: are removed by pulling the vertex inward.
VERTEX_TOL = 1e-6
#: A vertex lies on a row (incidence, used for ridges and facets) when its scaled slack is
#: at most this. Loose on purpose: a spurious ridge only adds a valid (redundant)
#: Fourier-Motzkin row and a spurious facet keeps a redundant row; a missed one would be
#: caught by the certificate.
INCIDENCE_TOL = 1e-6
#: Certificate: each vertex of a computed hull lies within this scaled distance of the hull
#: of the points it must be the hull of (otherwise cdd missed a facet and nothing is
#: returned). cdd's floating point merges vertices closer than about 1e-7, so this is looser.
VERIFY_TOL = 1e-5
#: A vertex this close (scaled) to one of the points is bounded by that distance; farther
#: ones get an LP (a vertex of an ill-conditioned corner is accurate to about this).
MATCH_TOL = 1e-8
#: Up to this dimension the certificate measures far vertices by their gauge in qhull's hull
#: of the points; beyond it (where that hull is costly) by LPs.
GAUGE_DIM = 4
#: The certificate LP for a vertex uses this many of its nearest points (first).
HULL_NEIGHBOURS = 64
#: A set whose scaled inscribed distance about its centre is below this fraction of its
#: largest is flat: treated as empty (inner) since floating-point cdd cannot resolve it.
THIN_REL = 1e-9
#: Rows (unit normal and offset, scaled) closer than this are merged: the triangles qhull
#: reports for one facet, near-duplicates from a Minkowski sum. Nearly coincident rows make
#: vertices ill-conditioned and every later step slow.
ROW_MERGE = 1e-7
#: Facet equations closer than this are the same plane (the triangles of one qhull facet).
DUPLICATE_ROW = 1e-12
#: Vertices are re-solved from the rows within this scaled slack (cdd and qhull vertices are
#: accurate to about 1e-12 in well-conditioned cases, cdd's much worse in degenerate ones).
REFINE_TOL = 1e-7
#: A vertex whose slacks on its rows are all below this is accurate already (not re-solved).
REFINED = 1e-12
#: Vertices closer than this (scaled max norm) are one (duplicates, cdd and qhull agreeing).
VERTEX_MERGE = 1e-10
#: Generators shorter than this (scaled) are skipped in the Minkowski sum (a subset, inner).
TINY_GENERATOR = 1e-12
#: Co-centredness of a box and a set, relative to the size of their coordinates.
CENTER_TOL = 1e-9
#: ``volume`` runs qhull on the vertices only up to this dimension and vertex count.
MAX_VOLUME_DIM = 6
MAX_VOLUME_VERTICES = 20_000


class PolytopeComputationError(ComputationError):
    """A pycddlib conversion failed or did not pass its certificate (never turned into a set)."""


# ---------------------------------------------------------------------------------------------
# The set
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class VRep:
    """Vertices of an HPolytope with their incidence (rows of H, in order).

    ``incidence[i, j]`` (a dense boolean array: tens to hundreds of rows and vertices): vertex
    j lies on row i (scaled slack <= INCIDENCE_TOL); ``keep``: the rows that are facets
    (redundant rows are False); ``facets``: the number of distinct facets (near-identical rows
    count once).
    """

    vertices: np.ndarray
    incidence: np.ndarray
    keep: np.ndarray

    @cached_property
    def facets(self) -> int:
        return len({row.tobytes() for row in np.packbits(self.incidence[self.keep], axis=1)})


@dataclass(frozen=True, eq=False)
class HPolytope:
    """P(H, h) = {x : H x <= h} (rows stored with unit Euclidean norm).

    ``c``: the centre, a point of the interior about which P is centrally symmetric (every set
    of the recursion is symmetric about x~_k, docs/operators.md#symmetry); None if unknown (a
    Chebyshev centre is then used where an interior point is needed). ``scale``: an optional
    estimate of the hull radius, used only to condition the vertex enumeration.
    """

    H: np.ndarray
    h: np.ndarray
    c: np.ndarray | None = None
    scale: np.ndarray | None = None
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        H = finite_array(self.H, "H-polytope H", (None, None))
        h = finite_array(self.h, "H-polytope h", (H.shape[0],))
        norms = np.linalg.norm(H, axis=1)
        zero = norms <= ZERO_ROW * (norms.max() if norms.size else 0.0)
        if np.any(h[zero] < 0):
            raise InputError("H-polytope: a zero row with a negative offset (0 <= h_i < 0): the set is empty")
        H, h, norms = H[~zero], h[~zero], norms[~zero]
        norms[np.abs(norms - 1.0) <= UNIT_ROW] = 1.0  # already normalized: keep bit for bit
        if H.shape[0] == 0:
            raise InputError("H-polytope: no constraints (the set is all of R^n, not a polytope)")
        H = H / norms[:, None]
        h = h / norms
        H.setflags(write=False)
        h.setflags(write=False)
        object.__setattr__(self, "H", H)
        object.__setattr__(self, "h", h)
        n = H.shape[1]
        if self.c is not None:
            c = finite_array(self.c, "H-polytope centre c", (n,))
            viol = float(np.max(H @ c - h))
            if viol > CENTER_TOL * (1.0 + float(np.abs(h).max())):
                raise InputError(f"H-polytope: the centre violates a row by {viol:.3g}")
            object.__setattr__(self, "c", c)
        if self.scale is not None:
            s = finite_array(self.scale, "H-polytope scale", (n,))
            if np.any(s <= 0):
                raise InputError(f"H-polytope: scale must be positive, got {s}")
            object.__setattr__(self, "scale", s)

    def with_offsets(self, h: np.ndarray, c: np.ndarray | None, scale: np.ndarray | None) -> "HPolytope":
        """{x : H x <= h} with this polytope's rows (already validated: unit, finite, nonzero)
        and new offsets, without the checks of the constructor: for the operators whose
        offsets are finite by construction (a translation by a finite vector, the
        Kolmanovsky-Gilbert difference, a homothety about an interior point) and whose centre
        is interior by construction."""
        out = object.__new__(HPolytope)
        h = np.asarray(h, float)
        h.setflags(write=False)
        for name, value in (("H", self.H), ("h", h), ("c", c), ("scale", scale), ("_cache", {})):
            object.__setattr__(out, name, value)
        return out

    @property
    def dim(self) -> int:
        return self.H.shape[1]

    @property
    def rows(self) -> int:
        return self.H.shape[0]

    def centre(self) -> np.ndarray:
        """``c``, or the Chebyshev centre (Boyd and Vandenberghe section 8.5.1) if c is None."""
        if self.c is not None:
            return self.c
        if "chebyshev" not in self._cache:
            self._cache["chebyshev"] = chebyshev_centre(self.H, self.h)
        return self._cache["chebyshev"]

    @property
    def vrep(self) -> VRep:
        """Vertices and incidence (one enumeration with ``FAST``, or ``ROBUST`` if that fails;
        cached)."""
        if "vrep" not in self._cache:
            try:
                self._cache["vrep"] = enumerate_vertices(self, FAST)
            except PolytopeComputationError:
                self._cache["vrep"] = enumerate_vertices(self, ROBUST)
        return self._cache["vrep"]

    def enumerate_again(self, methods: tuple) -> VRep:
        """Replace the cached vertices by an enumeration with ``methods`` (e.g. ``ROBUST``)."""
        self._cache["vrep"] = enumerate_vertices(self, methods)
        return self._cache["vrep"]

    @property
    def vertices(self) -> np.ndarray:
        return self.vrep.vertices

    def has_vertices(self) -> bool:
        return "vrep" in self._cache

    def hull_radius(self) -> np.ndarray:
        """Per coordinate, max |x_i - c_i| over the set (from the vertices)."""
        return np.abs(self.vertices - self.centre()).max(axis=0)

    def scale_hint(self) -> np.ndarray:
        """Per-coordinate scaling for the enumeration: the hull radius when the vertices are
        known, else ``scale``, else the interval hull by 2n LPs."""
        if self.has_vertices():
            d = self.hull_radius()
        elif self.scale is not None:
            d = self.scale
        else:
            if "lp_scale" not in self._cache:
                self._cache["lp_scale"] = _lp_hull_radius(self)
            d = self._cache["lp_scale"]
        top = float(d.max())
        if not top > 0:
            raise PolytopeComputationError("H-polytope: the set is a single point (zero hull radius)")
        return np.maximum(d, THIN_REL * top)

    def slack(self, x: np.ndarray) -> np.ndarray:
        return self.h - self.H @ x

    def inscribed_radius(self, x: np.ndarray) -> float:
        """The largest rho with x + rho [-1, 1]^n inside P: min_i (h_i - H_i x)/||H_i||_1
        (docs/operators.md#hpolytope; exact, redundant rows never bind below the true value)."""
        return max(0.0, float(np.min(self.slack(x) / np.abs(self.H).sum(axis=1))))

    def gauge(self, x: np.ndarray) -> float:
        """min s with x in c + s (P - c) (inf if x is not in any scaling)."""
        c = self.centre()
        denom = self.slack(c)
        num = self.H @ (np.asarray(x, float) - c)
        return float(np.max(num / denom))

    def translate(self, t: np.ndarray) -> "HPolytope":
        t = finite_array(t, "translation t", (self.dim,))
        out = self.with_offsets(self.h + self.H @ t, None if self.c is None else self.c + t, self.scale)
        if self.has_vertices():
            vr = self.vrep
            out._cache["vrep"] = VRep(vr.vertices + t, vr.incidence, vr.keep)
        return out

    def affine_map(self, M: np.ndarray, t: np.ndarray) -> "HPolytope":
        """{M x + t : x in P} = {y : H M^{-1} (y - t) <= h} for invertible M (exact)."""
        n = self.dim
        M = finite_array(M, "affine map M", (n, n))
        t = finite_array(t, "affine map t", (n,))
        try:
            if np.linalg.cond(M) > 1e12:
                raise np.linalg.LinAlgError
            HM = np.linalg.solve(M.T, self.H.T).T
        except np.linalg.LinAlgError:
            raise InputError("H-polytope affine_map needs an invertible M (the preimage form)") from None
        base = self.hull_radius() if self.has_vertices() else self.scale
        scale = None if base is None else np.abs(M) @ base
        out = HPolytope(HM, self.h + HM @ t, None if self.c is None else M @ self.c + t, scale)
        if self.has_vertices():
            vr = self.vrep
            out._cache["vrep"] = VRep(vr.vertices @ M.T + t, vr.incidence, vr.keep)
        return out


def chebyshev_centre(H: np.ndarray, h: np.ndarray) -> np.ndarray:
    """argmax r s.t. H x + r ||H_i||_2 <= h (an LP; raises if P is empty or unbounded)."""
    F, n = H.shape
    norms = np.linalg.norm(H, axis=1)
    res = solve_lp(np.r_[np.zeros(n), -1.0], np.hstack([H, norms[:, None]]), h,
                   lb=np.r_[np.full(n, -np.inf), 0.0], ub=np.inf, where="Chebyshev centre LP")
    if res.status == "infeasible":
        raise InputError("H-polytope: the set is empty (Chebyshev centre LP infeasible)")
    if not res.optimal:
        raise SolverError(f"Chebyshev centre LP: {res.status} (is the set bounded?)", status=res.status)
    if res.x[-1] <= 0:
        raise InputError("H-polytope: the set has no interior (Chebyshev radius 0)")
    return res.x[:n]


def _lp_hull_radius(P: HPolytope) -> np.ndarray:
    """max |x_i - c_i| over P by 2n LPs."""
    c = P.centre()
    n = P.dim
    out = np.empty(n)
    for i in range(n):
        best = 0.0
        for sign in (1.0, -1.0):
            cost = np.zeros(n)
            cost[i] = -sign
            res = solve_lp(cost, P.H, P.h, lb=-np.inf, ub=np.inf, where="H-polytope hull LP")
            if not res.optimal:
                raise SolverError(f"H-polytope hull LP: {res.status} (is the set bounded?)", status=res.status)
            best = max(best, sign * (res.x[i] - c[i]))
        out[i] = best
    return out


# ---------------------------------------------------------------------------------------------
# Conversions (qhull and pycddlib), in scaled coordinates z = (x - c) / d
# ---------------------------------------------------------------------------------------------


def scaled_rows(P: HPolytope) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(c, d, A, b) with P = {c + d * z : A z <= b}, rows of A of unit norm."""
    c = P.centre()
    d = P.scale_hint()
    A = P.H * d
    b = P.slack(c)
    norms = np.linalg.norm(A, axis=1)
    return c, d, A / norms[:, None], b / norms


def _unique_points(Z: np.ndarray, tol: float) -> np.ndarray:
    """Indices of the points of Z that are not within tol (max norm) of an earlier one."""
    drop = np.zeros(len(Z), bool)
    for i, j in sorted(cKDTree(Z).query_pairs(tol, p=np.inf)):
        if not drop[i]:
            drop[j] = True
    return np.flatnonzero(~drop)


def _shared_vertices(incidence: np.ndarray) -> np.ndarray:
    """[i, j]: the number of vertices rows i and j share, as a BLAS product in float32
    (exact for counts below 2^24)."""
    X = incidence.astype(np.float32)
    return X @ X.T


def merge_rows(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Indices of the rows to keep when near-identical rows (unit normals and offsets within
    ROW_MERGE, scaled) are merged: the tightest row of each cluster. Dropping a looser
    near-duplicate can enlarge the set by about ROW_MERGE; every caller certifies the result."""
    M = np.column_stack([A, b])
    pairs = cKDTree(M).query_pairs(ROW_MERGE, p=np.inf, output_type="ndarray")
    if pairs.size == 0:
        return np.arange(len(b))
    graph = sparse.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(b),) * 2)
    _, label = connected_components(graph, directed=False)
    order = np.lexsort((b, label))  # by cluster, tightest first
    first = np.r_[True, label[order][1:] != label[order][:-1]]
    return np.sort(order[first])


def cdd_vertices(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Vertices of the bounded polyhedron {z : A z <= b} by pycddlib (double description)."""
    mat = cdd.matrix_from_array(np.column_stack([b, -A]), rep_type=cdd.RepType.INEQUALITY)
    try:
        gen = cdd.copy_generators(cdd.polyhedron_from_matrix(mat))
    except Exception as exc:  # cddlib reports numerical failures as RuntimeError
        raise PolytopeComputationError(f"pycddlib vertex enumeration failed: {exc!r}") from exc
    arr = np.asarray(gen.array, dtype=float).reshape(-1, A.shape[1] + 1)
    if arr.shape[0] == 0:
        raise PolytopeComputationError("pycddlib vertex enumeration: no vertices (the set is empty)")
    if gen.lin_set or np.any(arr[:, 0] != 1.0):
        raise PolytopeComputationError("pycddlib vertex enumeration: the polyhedron is unbounded")
    return arr[:, 1:]


def qhull_vertices(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Vertices of {z : A z <= b} (0 in the interior) by qhull's halfspace intersection."""
    try:
        hs = HalfspaceIntersection(np.column_stack([A, -b]), np.zeros(A.shape[1]))
    except (QhullError, ValueError) as exc:
        raise PolytopeComputationError(f"qhull halfspace intersection failed: {exc}") from exc
    return hs.intersections


def joggled_vertices(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """As ``qhull_vertices`` with qhull's joggled input ('QJ'): every facet simplicial, so no
    precision error, at the price of vertices off by the joggle (checked and re-solved by
    the caller). The last resort for degenerate sets."""
    try:
        hs = HalfspaceIntersection(np.column_stack([A, -b]), np.zeros(A.shape[1]), qhull_options="QJ")
    except (QhullError, ValueError) as exc:
        raise PolytopeComputationError(f"qhull halfspace intersection (joggled) failed: {exc}") from exc
    return hs.intersections


def cdd_facets(Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A, b) with conv(Z) = {z : A z <= b} by pycddlib (to be certified by the caller)."""
    mat = cdd.matrix_from_array(np.column_stack([np.ones(len(Z)), Z]), rep_type=cdd.RepType.GENERATOR)
    try:
        ineq = cdd.copy_inequalities(cdd.polyhedron_from_matrix(mat))
    except Exception as exc:
        raise PolytopeComputationError(f"pycddlib facet enumeration failed: {exc!r}") from exc
    arr = np.asarray(ineq.array, dtype=float).reshape(-1, Z.shape[1] + 1)
    if ineq.lin_set:
        raise PolytopeComputationError("pycddlib facet enumeration: the points are not full-dimensional")
    A, b = -arr[:, 1:], arr[:, 0]
    nonzero = np.linalg.norm(A, axis=1) > ZERO_ROW
    return A[nonzero], b[nonzero]


def qhull_facets(Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A, b) with conv(Z) = {z : A z <= b} by qhull (triangulated facets, duplicates merged)."""
    try:
        eq = ConvexHull(Z).equations
    except (QhullError, ValueError) as exc:
        raise PolytopeComputationError(f"qhull convex hull failed: {exc}") from exc
    keep = merge_rows(eq[:, :-1], -eq[:, -1])  # the triangles of one facet: one row
    return eq[keep, :-1], -eq[keep, -1]


#: Vertex enumeration of every set: qhull. On the Dubins studies floating-point pycddlib
#: alone missed facets that the certificate caught (its output depends on the row order in
#: degenerate cases); qhull alone passed every certificate and is several times faster.
FAST = (qhull_vertices,)
#: After a failed certificate (or a failed FAST enumeration) the input is enumerated again
#: by each, and the checked union of their vertices is used (a vertex is missed only if all
#: miss it); qhull and cdd both fail on some 6-D sets that the joggled qhull resolves.
ROBUST = (qhull_vertices, cdd_vertices, joggled_vertices)
#: Facet enumeration (the cap's hulls), in the order tried.
FACETS = (qhull_facets, cdd_facets)


def _polish(Z: np.ndarray, A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertices re-solved from the rows they lie on, then pulled inside; returns (Z, slack).

    A vertex with slack above REFINED on some row within REFINE_TOL is re-solved by least
    squares on those rows (accepted if of full rank and a correction below REFINE_TOL); then
    every vertex is pulled onto the set along the ray from the centre 0 (z -> theta z)."""
    n = A.shape[1]
    AZ = A @ Z.T
    slack = b[:, None] - AZ
    on = np.abs(slack) <= REFINE_TOL
    residual = np.where(on, np.abs(slack), 0.0).max(axis=0)
    for j in np.flatnonzero(residual > REFINED):
        rows = np.flatnonzero(on[:, j])
        if rows.size < n:
            continue
        z, _, rank, _ = np.linalg.lstsq(A[rows], b[rows], rcond=None)
        if rank == n and np.max(np.abs(z - Z[j])) <= REFINE_TOL:
            Z[j] = z
            AZ[:, j] = A @ z
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(AZ > 0, b[:, None] / AZ, np.inf)
    theta = np.minimum(1.0, ratio.min(axis=0))
    return Z * theta[:, None], b[:, None] - AZ * theta


def enumerate_vertices(P: HPolytope, methods: tuple = FAST) -> VRep:
    """Vertices of P with their incidence.

    The vertices of ``methods`` (their union) are checked against the rows (a point outside
    by more than VERTEX_TOL means that enumeration is broken, and its output is discarded),
    re-solved from their rows and pulled inside, so they are never outside P (a joggled
    enumeration can add boundary points that are not vertices: harmless for the hull). A row is a
    facet iff at least n vertices lie on it and its vertex set is not a proper subset of
    another row's (the vertex set of a lower-dimensional face is).
    """
    c, d, A, b = scaled_rows(P)
    n = P.dim
    if b.min() <= THIN_REL * b.max():
        raise PolytopeComputationError(
            f"H-polytope is flat or its centre is on the boundary (scaled slack {b.min():.3g})")
    found, errors = [], []
    for method in methods:
        try:
            Z = method(A, b)
        except PolytopeComputationError as exc:
            errors.append(str(exc))
            continue
        worst = float(np.max(A @ Z.T - b[:, None])) if len(Z) else np.inf
        if worst <= VERTEX_TOL:
            found.append(Z)
        else:
            errors.append(f"{method.__name__}: a vertex lies outside the set by {worst:.3g} (scaled)")
    if not found:
        raise PolytopeComputationError("vertex enumeration failed: " + "; ".join(errors))
    Z = np.vstack(found)
    Z, slack = _polish(Z[_unique_points(Z, VERTEX_MERGE)], A, b)
    unique = _unique_points(Z, VERTEX_MERGE)
    Z, slack = Z[unique], slack[:, unique]
    near = slack <= INCIDENCE_TOL
    # loose incidence: keeping a redundant row or a spurious ridge is harmless, missing one not
    count = near.sum(axis=1)
    candidate = count >= n
    common = _shared_vertices(near)
    proper_subset = (common == count[:, None]) & (count[None, :] > count[:, None]) & candidate[None, :]
    keep = candidate & ~proper_subset.any(axis=1)
    V = c + Z * d
    V.setflags(write=False)
    return VRep(V, near, keep)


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
    c, d = P.centre(), P.scale_hint()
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
    c = P.centre()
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
            A, b = method((points - c) / d)
            P = HPolytope(A / d, b + (A / d) @ c, c if centre is not None else None, d)
            return certify(P, points)
        except PolytopeComputationError as exc:
            errors.append(str(exc))
    raise PolytopeComputationError("facet enumeration failed: " + "; ".join(errors))


def hull_of_points(points: np.ndarray, centre: np.ndarray) -> HPolytope:
    """conv(points) from qhull's convex hull, without a vertex enumeration.

    Rows: the distinct facet planes of qhull's triangulated hull, each offset raised to the
    largest value over the points (so every point satisfies every row); vertices: qhull's
    hull vertices. The rows describe conv(points) exactly when the facet list closes up,
    which is checked: every ridge of the triangulation has a simplex on both sides (qhull's
    neighbours are all present). Raises ``PolytopeComputationError`` otherwise."""
    points = finite_array(points, "points", (None, None))
    c = np.asarray(centre, float)
    d = np.abs(points - c).max(axis=0)
    if np.any(d <= THIN_REL * d.max()):
        raise PolytopeComputationError("hull_of_points: the points are not full-dimensional")
    Z = (points - c) / d
    try:
        hull = ConvexHull(Z)
    except (QhullError, ValueError) as exc:
        raise PolytopeComputationError(f"qhull convex hull failed: {exc}") from exc
    if np.any(hull.neighbors < 0):
        raise PolytopeComputationError("qhull convex hull: the facets do not close up")
    eq = hull.equations[_unique_points(hull.equations, DUPLICATE_ROW)]
    A = eq[:, :-1]
    b = np.max(Z @ A.T, axis=0)
    if b.min() <= 0:
        raise PolytopeComputationError("qhull convex hull: the centre is not interior")
    P = HPolytope(A / d, b + (A / d) @ c, c, d)
    V = points[hull.vertices]
    V = c + (V - c) * pull_factor(P, V)[:, None]
    slack = b[:, None] - A @ ((V - c) / d).T
    P._cache["vrep"] = VRep(V, slack <= INCIDENCE_TOL, np.ones(len(b), bool))
    return P


# ---------------------------------------------------------------------------------------------
# Operators
# ---------------------------------------------------------------------------------------------


def _fourier_motzkin(P: HPolytope, vr: VRep, g: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows of P + [-g, g] from the given rows of P: h_i + |b_i| for each, and
    (-b_j) H_i + b_i H_j for each pair sharing n - 1 vertices (a ridge) with b_i > 0 > b_j,
    b = H g."""
    H, h = P.H[rows], P.h[rows]
    b = H @ g
    b[np.abs(b) <= ZERO_ROW * np.linalg.norm(g)] = 0.0  # rounding of 0: tighter rows (inner)
    incidence = vr.incidence[rows]
    common = _shared_vertices(incidence)
    i, j = np.nonzero((common >= max(P.dim - 1, 1)) & (b[:, None] > 0) & (b[None, :] < 0))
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
    raise error


def minkowski_sum(P: HPolytope, center: np.ndarray, generators: np.ndarray) -> HPolytope:
    """P + <center, G> (exact): one segment per generator, then a translation. Exact up to the
    certificate of each segment (``certify``): the result never leaves the exact sum and is
    inside it by at most an inward homothety of scaled excess VERIFY_TOL."""
    G = finite_array(generators, "zonotope generators", (P.dim, None))
    out = P
    for g in G.T:
        if np.max(np.abs(g) / out.scale_hint()) <= TINY_GENERATOR:
            continue  # a subset: dropping a negligible generator is inner
        out = add_segment(out, g)
    return out.translate(finite_array(center, "zonotope centre", (P.dim,)))


def intersect_box(P: HPolytope, box: Box) -> HPolytope | None:
    """P intersected with a box (exact): the 2n box rows stacked, rows implied by the box
    alone dropped. None if the intersection is empty or flat."""
    lo, hi = box.lo, box.hi
    n = P.dim
    bc, br = box.center, box.radius
    implied = P.H @ bc + np.abs(P.H) @ br <= P.h
    H = np.vstack([P.H[~implied], np.eye(n), -np.eye(n)])
    h = np.r_[P.h[~implied], hi, -lo]
    d = np.minimum(P.hull_radius() if P.has_vertices() else P.scale_hint(), br)
    if P.c is not None and np.all(np.abs(P.c - bc) <= CENTER_TOL * (1.0 + np.abs(bc))):
        slack = np.r_[P.slack(P.c), br]
        if slack.min() <= THIN_REL * max(float(slack.max()), 0.0) or br.min() <= 0:
            return None
        return HPolytope(H, h, P.c, d)
    try:
        out = HPolytope(H, h, None, np.maximum(d, THIN_REL * max(float(d.max()), 1e-300)))
        out.centre()
    except InputError:
        return None
    return out


def pontryagin_box(H: np.ndarray, h: np.ndarray, absH: np.ndarray, w_bar: np.ndarray) -> np.ndarray:
    """Offsets of P(H, h) minus [[-w_bar, w_bar]]: h - |H| w_bar (Kolmanovsky and Gilbert 1998)."""
    return h - absH @ w_bar


# ---------------------------------------------------------------------------------------------
# The backend
# ---------------------------------------------------------------------------------------------


def _positive_int_or_none(value: Any, name: str) -> int | None:
    if value is None or value == 0:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise StudyFileError(f"hpolytope option {name} must be a positive integer or none (0), got {value!r}")
    return int(value)


class HPolytopeBackend(SetBackend[HPolytope]):
    """Exact H-polytopes (Section IV-C-1): the yardstick for the inner backends.

    Options: ``max_vertices``, ``max_facets`` (None or 0: exact, no cap). With a cap,
    ``reduce`` replaces a set that exceeds it by an inner polytope within the budget that
    contains the exact inscribed box (see ``hpolytope_ops.cap_polytope``), so its tag is inner;
    without one it only removes redundant rows, and an instance tags it exact. Each cap is
    recorded in ``cap_log`` (complexity and inscribed radius before and after).
    """

    name = "hpolytope"
    description = "H-polytopes {x : H x <= h}: exact eq. (13) via pycddlib, optional inner vertex cap"
    tags = {
        "from_box": Tag.EXACT,
        "pontryagin_difference": Tag.EXACT,
        "affine_map": Tag.EXACT,
        "minkowski_sum": Tag.EXACT,
        "intersect_box": Tag.EXACT,
        "reduce": Tag.INNER,  # exact on an instance without a cap (__init__)
    }
    options = {"max_vertices": None, "max_facets": None}

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        self.max_vertices = _positive_int_or_none(self.params["max_vertices"], "max_vertices")
        self.max_facets = _positive_int_or_none(self.params["max_facets"], "max_facets")
        if self.max_vertices is None and self.max_facets is None:
            self.tags = {**type(self).tags, "reduce": Tag.EXACT}  # type: ignore[misc]
        self.cap_log: list[dict[str, float]] = []

    # -- recursion operators -------------------------------------------------------------------
    def from_box(self, box: Box) -> HPolytope:
        n = box.dim
        P = HPolytope(np.vstack([np.eye(n), -np.eye(n)]), np.r_[box.hi, -box.lo], box.center,
                      np.where(box.radius > 0, box.radius, 1.0))
        return P

    def difference(self, minuend: HPolytope) -> StepDifference[HPolytope]:
        """P(H, h - |H| w_bar) (exact); |H| and the centre's slacks once per step. The result
        is empty iff the centre violates a row (the sets are symmetric about it); without a
        declared centre an LP decides. The batched ``empty`` is the same test."""
        H, h = minuend.H, minuend.h
        absH = np.abs(H)
        c = minuend.c
        scale = minuend.hull_radius() if minuend.has_vertices() else minuend.scale
        slack0 = minuend.slack(minuend.centre())

        def kolmanovsky_gilbert(w_bar: np.ndarray, final: bool = False) -> HPolytope | None:
            w = finite_array(w_bar, "w_bar", (minuend.dim,))
            h_new = pontryagin_box(H, h, absH, w)
            if c is not None:
                slack = slack0 - absH @ w
                if slack.min() <= THIN_REL * slack0.max():
                    return None
                return minuend.with_offsets(h_new, c, scale)
            try:
                out = HPolytope(H, h_new, None, scale)
                out.centre()
            except InputError:
                return None
            return out

        def empty(w_bars: np.ndarray) -> np.ndarray:
            """Batched: True where the difference is empty (or flat) for that w_bar."""
            if c is None:
                return np.array([kolmanovsky_gilbert(w) is None for w in w_bars])
            return (slack0[None, :] - w_bars @ absH.T).min(axis=1) <= THIN_REL * slack0.max()

        return CallableDifference(kolmanovsky_gilbert, empty)

    def affine_map(self, s: HPolytope, M: np.ndarray, t: np.ndarray) -> HPolytope:
        return s.affine_map(M, t)

    def minkowski_sum(self, s: HPolytope, center: np.ndarray, generators: np.ndarray) -> HPolytope:
        return minkowski_sum(s, center, generators)

    def intersect_box(self, s: HPolytope, box: Box, *, final: bool = False) -> HPolytope | None:
        return intersect_box(s, box)

    def reduce(self, s: HPolytope) -> HPolytope:
        """Redundancy removal (exact, certified), then the inner cap if one is set and exceeded."""
        from .hpolytope_ops import cap_polytope, remove_redundancy

        out = remove_redundancy(s)
        if self.max_vertices is None and self.max_facets is None:
            return out
        vr = out.vrep
        if ((self.max_vertices is None or len(vr.vertices) <= self.max_vertices)
                and (self.max_facets is None or vr.facets <= self.max_facets)):
            return out
        capped, record = cap_polytope(out, self.max_vertices, self.max_facets)
        self.cap_log.append(record)
        return capped

    def size(self, s: HPolytope) -> float:
        """The exact inscribed max-norm ball radius about the centre (docs/operators.md#hpolytope)."""
        return s.inscribed_radius(s.centre())

    # -- geometry ------------------------------------------------------------------------------
    def contains(self, s: HPolytope, x: np.ndarray, tol: float = 1e-9) -> bool:
        return s.gauge(x) <= 1.0 + tol

    def interval_hull(self, s: HPolytope) -> Box:
        V = s.vertices
        return Box(V.min(axis=0), V.max(axis=0))

    def inscribed_radius(self, s: HPolytope, x: np.ndarray) -> float:
        return s.inscribed_radius(np.asarray(x, float))

    def complexity(self, s: HPolytope) -> dict[str, int]:
        vr = s.vrep
        return {"facets": int(vr.facets), "vertices": int(len(vr.vertices))}

    def project(self, s: HPolytope, dims: tuple[int, int]) -> np.ndarray:
        return polygon_of_points(s.vertices[:, list(dims)])

    def sample(self, s: HPolytope, rng: np.random.Generator, count: int) -> np.ndarray:
        """Half vertices, half random convex combinations of n + 1 random vertices."""
        V = s.vertices
        k_ext = count // 2
        ext = V[rng.integers(0, len(V), size=k_ext)]
        idx = rng.integers(0, len(V), size=(count - k_ext, s.dim + 1))
        lam = rng.dirichlet(np.ones(s.dim + 1), size=count - k_ext)
        return np.vstack([ext, np.einsum("kj,kjn->kn", lam, V[idx])])

    def support(self, s: HPolytope, direction: np.ndarray) -> float:
        """max over the vertices of d^T v (exact: the vertices are certified)."""
        return float(np.max(s.vertices @ np.asarray(direction, float)))

    def volume(self, s: HPolytope) -> float | None:
        if s.dim > MAX_VOLUME_DIM or len(s.vertices) > MAX_VOLUME_VERTICES:
            return None
        try:
            return float(ConvexHull(s.vertices).volume)
        except QhullError:
            return None

    def center(self, s: HPolytope) -> np.ndarray:
        return s.centre()

    def to_arrays(self, s: HPolytope) -> dict[str, np.ndarray]:
        out = {"H": s.H, "h": s.h}
        if s.c is not None:
            out["c"] = s.c
        return out

    def from_arrays(self, arrays: Mapping[str, np.ndarray]) -> HPolytope:
        try:
            return HPolytope(arrays["H"], arrays["h"], arrays.get("c"))
        except KeyError as exc:
            raise ShapeError(f"H-polytope arrays need 'H' and 'h', missing {exc}") from None

    def linear_encoding(self, s: HPolytope) -> LinearEncoding:
        """Px = H, p0 = H c0, p1 = h - H c0 about the centre c0; no lam (LinearEncoding)."""
        c0 = s.centre()
        F, n = s.H.shape
        return LinearEncoding(Ex=np.zeros((0, n)), El=np.zeros((0, 0)), e=np.zeros(0), Px=s.H,
                              Pl=np.zeros((F, 0)), p0=s.H @ c0, p1=s.slack(c0))
