"""The vertex bookkeeping of an H-polytope: ``VRep`` (vertices and their incidence), the
qhull / pycddlib conversions in scaled coordinates z = (x - c) / d and ``enumerate_vertices``,
whose vertices satisfy the rows (pulled inside along the ray to the centre)."""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any, Callable, Iterator, TypeVar

import cdd
import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError, cKDTree

from setreps.errors import ComputationError
from setreps.interruptible import in_child

from . import kernels
from .tolerances import INCIDENCE_TOL, REFINED, REFINE_TOL, ROW_MERGE, THIN_REL, VERTEX_MERGE, VERTEX_TOL, ZERO_ROW

if TYPE_CHECKING:
    from .value import HPolytope


class PolytopeComputationError(ComputationError):
    """A pycddlib conversion failed or did not pass its certificate (never turned into a set)."""


T = TypeVar("T")

#: From this dimension up, the qhull and pycddlib conversions of a whole set run in a child
#: process (``setreps.interruptible``), where ``[backward] time_limit`` can stop them: one
#: qhull call on the capped points of a 12-state set runs for more than 20 minutes.
ISOLATED_DIM = 7


def isolated(method: Callable[..., T], Z: np.ndarray, *args: Any) -> T:
    """``method(Z, *args)``, in a child process if Z (points or rows in scaled coordinates)
    has ISOLATED_DIM or more columns: the same call on the same input, so the same answer. A
    failure in the child is a PolytopeComputationError naming it; the time limit's
    ``TimeLimitError`` passes as it is."""
    if Z.shape[1] < ISOLATED_DIM:
        return method(Z, *args)
    return in_child(method, Z, *args, error=PolytopeComputationError)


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


def scaled_rows(P: HPolytope) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(c, d, A, b) with P = {c + d * z : A z <= b}, rows of A of unit norm."""
    c = P.center()
    d = P.scale_hint()
    A = P.H * d
    b = P.slack(c)
    norms = np.linalg.norm(A, axis=1)
    return c, d, A / norms[:, None], b / norms


def _unique_points(Z: np.ndarray, tol: float) -> np.ndarray:
    """Indices of the points of Z that are not within tol (max norm) of an earlier one that
    is kept (``kernels.unique_points``)."""
    if len(Z) == 0:
        return np.arange(0)
    return kernels.unique_points(np.ascontiguousarray(Z, dtype=float), float(tol))


def shared_vertices(incidence: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(i, j, count): every ordered pair of distinct rows that share a vertex, with the
    number of vertices they share (integers, exact); pairs sharing none are left out.

    Counted from the vertex lists: each vertex adds one to every pair of the rows it lies on
    (about n rows per vertex, so a few thousand increments, sorted: ``kernels``), without the
    F x F table of all pairs: a polytope with many rows (a Minkowski sum before its redundancy
    removal) would need gigabytes for it, and its multithreaded float product is 15 times
    slower on a loaded 2-core machine than this count."""
    return kernels.shared_vertex_pairs(np.ascontiguousarray(incidence, dtype=np.bool_))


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
    # pycddlib's stubs ask for nested sequences; it reads a 2-D array as well
    mat = cdd.matrix_from_array(np.column_stack([b, -A]), rep_type=cdd.RepType.INEQUALITY)  # type: ignore[arg-type]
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


@contextmanager
def _qhull_failures(what: str = "qhull halfspace intersection") -> Iterator[None]:
    """qhull's errors (QhullError, ValueError) inside the block, as PolytopeComputationError."""
    try:
        yield
    except (QhullError, ValueError) as exc:
        raise PolytopeComputationError(f"{what} failed: {exc}") from exc


def _intersection(A: np.ndarray, b: np.ndarray, what: str = "qhull halfspace intersection",
                  **options: object) -> HalfspaceIntersection:
    """qhull's halfspace intersection of {z : A z <= b}, 0 in the interior (errors named ``what``)."""
    with _qhull_failures(what):
        return HalfspaceIntersection(np.column_stack([A, -b]), np.zeros(A.shape[1]), **options)


def qhull_vertices(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Vertices of {z : A z <= b} (0 in the interior) by qhull's halfspace intersection."""
    return _intersection(A, b).intersections


def qhull_vertices_and_pairs(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """qhull's vertices of {z : A z <= b} (0 in the interior; raw: neither checked nor
    polished) and the pairs (i, j), i < j, of rows that are tight together at one of them
    (qhull's dual facets), shape (P, 2). Two facets that share an edge are tight together at
    its end points, so in 3-D every such pair is listed (and some pairs that only meet at a
    vertex)."""
    hs = _intersection(A, b)
    return hs.intersections, _tight_pairs(hs.dual_facets, len(A))


def _tight_pairs(faces: list[list[int]], rows: int) -> np.ndarray:
    """The distinct pairs (i, j), i < j, of rows in a common face (qhull's dual facets)."""
    by_size: dict[int, list[list[int]]] = {}
    for face in faces:
        by_size.setdefault(len(face), []).append(face)
    keys = [np.zeros(0, dtype=np.intp)]
    for size, group in by_size.items():
        F = np.sort(np.array(group, dtype=np.intp), axis=1)
        a, b = np.triu_indices(size, 1)
        keys.append((F[:, a] * rows + F[:, b]).ravel())
    key = np.unique(np.concatenate(keys))
    return np.column_stack([key // rows, key % rows])


class IncrementalVertices:
    """Vertices of {z : A z <= b} (0 in the interior) as rows are added: qhull's incremental
    halfspace intersection, for a loop that adds a few rows at a time and needs only rough
    vertices (neither checked nor polished). Failures raise PolytopeComputationError."""

    def __init__(self, A: np.ndarray, b: np.ndarray) -> None:
        self._hs = _intersection(A, b, incremental=True)

    def add(self, A: np.ndarray, b: np.ndarray) -> None:
        """Add the rows A z <= b."""
        with _qhull_failures():
            self._hs.add_halfspaces(np.column_stack([A, -b]))

    @property
    def vertices(self) -> np.ndarray:
        return self._hs.intersections


def joggled_vertices(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """As ``qhull_vertices`` with qhull's joggled input ('QJ'): every facet simplicial, so no
    precision error, at the price of vertices off by the joggle (checked and re-solved by
    the caller). The last resort for degenerate sets."""
    return _intersection(A, b, "qhull halfspace intersection (joggled)", qhull_options="QJ").intersections


def cdd_facets(Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A, b) with conv(Z) = {z : A z <= b} by pycddlib (to be certified by the caller)."""
    # pycddlib's stubs ask for nested sequences; it reads a 2-D array as well
    mat = cdd.matrix_from_array(np.column_stack([np.ones(len(Z)), Z]),  # type: ignore[arg-type]
                                rep_type=cdd.RepType.GENERATOR)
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
    with _qhull_failures("qhull convex hull"):
        eq = ConvexHull(Z).equations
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
    b = np.ascontiguousarray(b, dtype=float)
    for j in np.flatnonzero(kernels.needs_refining(AZ, b, REFINE_TOL, REFINED)):
        rows = np.flatnonzero(np.abs(b - AZ[:, j]) <= REFINE_TOL)
        if rows.size < n:
            continue
        z, _, rank, _ = np.linalg.lstsq(A[rows], b[rows], rcond=None)
        if rank == n and np.max(np.abs(z - Z[j])) <= REFINE_TOL:
            Z[j] = z
            AZ[:, j] = A @ z
    return kernels.pull_inside(Z, AZ, b)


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
            Z = isolated(method, A, b)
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
    i, j, common = shared_vertices(near)
    inside = (common == count[i]) & (count[j] > count[i]) & candidate[j]  # row i's vertices: a proper subset of j's
    keep = candidate.copy()
    keep[i[inside]] = False
    V = c + Z * d
    V.setflags(write=False)
    return VRep(V, near, keep)
