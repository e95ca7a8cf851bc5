"""H-polytope backend: every operator against independent oracles (brute-force vertex
enumeration, support functions by scipy's LP on the H-representation, the defining
properties), the certificate, the inner cap, and the exact chain as the yardstick that every
other backend's sets must lie in (Dubins, Section IV-C-1)."""

from __future__ import annotations

from itertools import combinations, product

import numpy as np
import pytest
from scipy.optimize import linprog

from setreps_backends.hpolytope import (ROBUST, VERIFY_TOL, HPolytope, HPolytopeBackend, PolytopeComputationError, VRep,
                                add_segment, certify, enumerate_vertices, from_points, intersect_box,
                                minkowski_sum)
from setreps_backends.hpolytope_ops import (cap_polytope, exact_chain, facet_cap, fraction_of_exact, remove_redundancy,
                                    vertex_cap)
from setreps.boxes import Box
from setreps.errors import (ComputationError, ContractError, InputError, NonFiniteError, ShapeError,
                            StudyFileError)
from setreps.geometry import exact_inscribed_radius, gauge
from tests.conftest import external_study, needs_external
from tests.oracles import box_vertices, zonotope_hrep

CASES = 150
KINDS = ["random", "thin", "near_duplicate", "redundant"]


# ---------------------------------------------------------------------------------------------
# Oracles (independent of the code under test)
# ---------------------------------------------------------------------------------------------


def lp_support(H: np.ndarray, h: np.ndarray, d: np.ndarray) -> float:
    """max d^T x s.t. H x <= h, by scipy's HiGHS (not the backend's vertices), at tolerances
    tight enough for thin polytopes (at the default 1e-7 the maximizer of a thin set moves by
    1e-6 along its long axis)."""
    res = linprog(-d, A_ub=H, b_ub=h, bounds=(None, None), method="highs-ds",
                  options={"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10})
    assert res.status == 0, res.message
    return float(-res.fun)


def brute_vertices(H: np.ndarray, h: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """All feasible intersections of n rows (small polytopes only)."""
    n = H.shape[1]
    out = []
    for rows in combinations(range(len(h)), n):
        A = H[list(rows)]
        if abs(np.linalg.det(A)) < 1e-12:
            continue
        x = np.linalg.solve(A, h[list(rows)])
        if np.all(H @ x <= h + tol * (1 + np.abs(h))):
            out.append(x)
    V = np.array(out)
    keep = [i for i in range(len(V)) if not any(np.abs(V[i] - V[j]).max() < 1e-9 for j in range(i))]
    return V[keep]


def inside(P: HPolytope, X: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    X = np.atleast_2d(X)
    return np.all(X @ P.H.T <= P.h + tol * (1.0 + np.abs(P.h)), axis=1)


def directions(rng: np.random.Generator, n: int, count: int = 30) -> np.ndarray:
    d = rng.normal(size=(count, n))
    return np.vstack([np.eye(n), -np.eye(n), d / np.linalg.norm(d, axis=1, keepdims=True)])


def assert_subset_of_polytope(backend, s, P: HPolytope, rng: np.random.Generator, *,
                              samples: int = 200, tol: float = 1e-8) -> None:
    """The reusable oracle: a set ``s`` of any backend lies in the H-polytope P.

    Zonotope-shaped sets (arrays c, G): exact, max_i (H_i c + ||H_i G||_1 - h_i) <= tol.
    Other backends: their exact support function in every facet normal of P (h_s(H_i) <= h_i
    is equivalent to s inside P), and their sampled points (extreme and interior) in P."""
    arrays = backend.to_arrays(s)
    scale = tol * (1.0 + np.abs(P.h))
    if set(arrays) == {"c", "G"}:
        excess = P.H @ arrays["c"] + np.abs(P.H @ arrays["G"]).sum(axis=1) - P.h
        assert excess.max() <= scale.max(), f"zonotope leaves the polytope by {excess.max():.3g}"
    else:
        sup = np.array([backend.support(s, d) for d in P.H])
        assert np.all(sup <= P.h + scale), f"support exceeds the facet by {np.max(sup - P.h):.3g}"
    pts = backend.sample(s, rng, samples)
    assert inside(P, pts, tol).all(), "a sampled point of the inner set lies outside the exact set"


# ---------------------------------------------------------------------------------------------
# Random inputs
# ---------------------------------------------------------------------------------------------


def random_polytope(rng: np.random.Generator, n: int, kind: str = "random") -> HPolytope:
    """A polytope centrally symmetric about a random centre (as in the recursion)."""
    c = rng.normal(size=n)
    m = int(rng.integers(n, 3 * n + 2))
    N = np.vstack([np.eye(n), rng.normal(size=(m, n))])
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    off = rng.uniform(0.5, 1.5, size=len(N))
    if kind == "thin":
        N[:, 0] *= 1e3  # the set is 1e-3 thin along x1
    elif kind == "near_duplicate":
        j = int(rng.integers(len(N)))
        N = np.vstack([N, N[j] + 1e-9 * rng.normal(size=n)])
        off = np.r_[off, off[j] * (1 + 1e-9)]
    elif kind == "redundant":
        N = np.vstack([N, rng.normal(size=(3, n))])
        off = np.r_[off, 10 * np.abs(N[-3:]).sum(axis=1)]
    H = np.vstack([N, -N])
    return HPolytope(H, np.r_[off, off] + H @ c, c)


def recursion_shaped(rng: np.random.Generator, n: int, rounds: int = 2) -> HPolytope:
    """A box, mapped, plus two generators, intersected with a co-centred box: Lambda_k-like."""
    P = HPolytopeBackend().from_box(Box.from_center_radius(rng.normal(size=n), rng.uniform(0.3, 1.5, n)))
    for _ in range(rounds):
        M = np.eye(n) + 0.3 * rng.normal(size=(n, n))
        P = P.affine_map(M, rng.normal(size=n))
        P = minkowski_sum(P, np.zeros(n), 0.4 * rng.normal(size=(n, 2)))
        r = P.hull_radius() * rng.uniform(0.6, 1.0, size=n)
        P = intersect_box(P, Box.from_center_radius(P.c, r))
    return P


def cases(seed: int, count: int = CASES, dims=(2, 3)):
    rng = np.random.default_rng(seed)
    for i in range(count):
        yield rng, dims[i % len(dims)], KINDS[(i // len(dims)) % len(KINDS)]


# ---------------------------------------------------------------------------------------------
# The value class
# ---------------------------------------------------------------------------------------------


def test_constructor_normalises_rows_and_names_bad_input():
    P = HPolytope([[2.0, 0.0], [0.0, 3.0], [-1.0, 0.0], [0.0, -1.0]], [2.0, 3.0, 1.0, 1.0], [0.0, 0.0])
    np.testing.assert_allclose(np.linalg.norm(P.H, axis=1), 1.0)
    np.testing.assert_allclose(P.h, [1.0, 1.0, 1.0, 1.0])
    with pytest.raises(NonFiniteError):
        HPolytope([[np.nan, 0.0]], [1.0])
    with pytest.raises(ShapeError):
        HPolytope([[1.0, 0.0]], [1.0, 2.0])
    with pytest.raises(InputError, match="empty"):
        HPolytope([[0.0, 0.0], [1.0, 0.0]], [-1.0, 1.0])
    with pytest.raises(InputError, match="centre"):
        HPolytope(np.vstack([np.eye(2), -np.eye(2)]), np.ones(4), [2.0, 0.0])
    with pytest.raises(InputError, match="no constraints"):
        HPolytope(np.zeros((1, 2)), [1.0])


def test_vertex_enumeration_matches_brute_force():
    for rng, n, kind in cases(1):
        P = random_polytope(rng, n, kind)
        ref = brute_vertices(P.H, P.h)
        for vr in (P.vrep, enumerate_vertices(P, ROBUST)):
            V = vr.vertices
            assert inside(P, V, 1e-12).all(), "an enumerated vertex lies outside the set"
            d_ref = np.abs(ref[:, None, :] - V[None]).max(axis=2)
            # a sliver between rows 1e-9 apart is resolved to about 1e-6 (qhull merges it)
            scale = (1e-6 if kind == "near_duplicate" else 1e-8) * (1 + np.abs(ref).max())
            assert d_ref.min(axis=1).max() <= scale, f"{kind}: a vertex was missed"
            if not (vr is not P.vrep and kind == "near_duplicate"):  # joggled qhull on a sliver
                assert d_ref.min(axis=0).max() <= scale, f"{kind}: a spurious vertex"
        # redundant rows are flagged, facets kept: the pruned set is the same set
        Q = remove_redundancy(P)
        assert Q.rows <= P.rows
        for d in directions(rng, n, 8):
            assert abs(lp_support(Q.H, Q.h, d) - lp_support(P.H, P.h, d)) <= 1e-7 * (1 + abs(lp_support(P.H, P.h, d)))


def test_unbounded_and_flat_sets_raise_typed_errors():
    P = HPolytope([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0]], [1.0, 1.0, 1.0], [0.0, 0.0])
    with pytest.raises(ComputationError):
        _ = P.vertices
    thin = HPolytope(np.vstack([np.eye(2), -np.eye(2)]), [1.0, 1e-13, 1.0, 1e-13], [0.0, 0.0])
    np.testing.assert_allclose(np.sort(thin.vertices[:, 1]), [-1e-13, -1e-13, 1e-13, 1e-13])  # scaled
    N = np.array([[1.0, 1.0], [-1.0, -1.0], [1.0, -1.0], [-1.0, 1.0]])
    flat = HPolytope(N, [1e-13, 1e-13, 1.0, 1.0], [0.0, 0.0])  # thin across a diagonal
    with pytest.raises(PolytopeComputationError, match="flat"):
        _ = flat.vertices
    assert HPolytopeBackend().difference(HPolytope(N, [1e-3, 1e-3, 1.0, 1.0], [0.0, 0.0]))(np.full(2, 1e-3)) is None
    be = HPolytopeBackend()
    with pytest.raises(StudyFileError):
        HPolytopeBackend(max_vertices=-3)
    with pytest.raises(StudyFileError):
        vertex_cap(be.from_box(Box([0, 0, 0], [1, 1, 1])), 4)  # fewer than 2^n
    with pytest.raises(StudyFileError):
        facet_cap(be.from_box(Box([0, 0, 0], [1, 1, 1])), 5)  # fewer than 2n
    with pytest.raises(InputError, match="invertible"):
        be.affine_map(be.from_box(Box([0, 0], [1, 1])), np.array([[1.0, 1.0], [1.0, 1.0]]), np.zeros(2))


# ---------------------------------------------------------------------------------------------
# The operators of eq. (13), each exact: checked both ways
# ---------------------------------------------------------------------------------------------


def test_difference_is_exact_both_ways():
    """z in P minus B(w) iff z + v in P for every vertex v of the box (the definition)."""
    be = HPolytopeBackend()
    for rng, n, kind in cases(2):
        P = random_polytope(rng, n, kind)
        rho = P.inscribed_radius(P.c)
        w = rng.uniform(0.0, 1.0, size=n) * rho * rng.choice([0.3, 0.9, 1.2])
        diff = be.difference(P)
        D = diff(w)
        exact_nonempty = bool(np.all(P.slack(P.c) - np.abs(P.H) @ w > 0))
        assert (D is not None) == exact_nonempty
        assert bool(diff.empty(w[None])[0]) == (D is None)
        if D is None:
            continue
        V = box_vertices(w)
        lo, hi = D.c - 2 * P.hull_radius(), D.c + 2 * P.hull_radius()
        Z = rng.uniform(lo, hi, size=(300, n))
        Z = np.vstack([Z, D.vertices, be.sample(D, rng, 50)])
        g = np.array([D.gauge(z) for z in Z])
        clear = np.abs(g - 1.0) > 1e-6  # away from the boundary (rounding)
        in_def = np.array([inside(P, z + V, 1e-9).all() for z in Z])
        assert np.all(in_def[clear] == (g[clear] <= 1.0)), f"{kind}: difference is not exact"
        assert inside(P, (D.vertices[:, None, :] + V[None]).reshape(-1, n), 1e-9).all()


def test_affine_map_is_exact():
    for rng, n, kind in cases(3, 60):
        P = random_polytope(rng, n, kind)
        _ = P.vertices  # the image carries the mapped vertices
        M = np.eye(n) + 0.5 * rng.normal(size=(n, n))
        t = rng.normal(size=n)
        R = P.affine_map(M, t)
        X = P.c + rng.uniform(-2, 2, size=(200, n)) * P.hull_radius()
        g = np.array([P.gauge(x) for x in X])
        clear = np.abs(g - 1.0) > 1e-6
        assert np.all(inside(R, X @ M.T + t)[clear] == (g[clear] <= 1))
        np.testing.assert_allclose(R.c, M @ P.c + t)
        ref = brute_vertices(R.H, R.h)
        assert np.abs(ref[:, None] - R.vertices[None]).max(axis=2).min(axis=1).max() < 1e-7 * (1 + np.abs(ref).max())


GENERATOR_KINDS = ["random", "tiny", "facet_parallel", "near_parallel_pair", "zero", "single"]


def _generators(rng: np.random.Generator, P: HPolytope, kind: str) -> np.ndarray:
    n = P.dim
    G = 0.5 * rng.normal(size=(n, 2)) * P.hull_radius()[:, None]
    if kind == "tiny":
        G[:, 1] *= 1e-7
    elif kind == "facet_parallel":  # orthogonal to a facet normal: a prism facet
        a = P.H[int(rng.integers(P.rows))]
        G[:, 0] -= (a @ G[:, 0]) * a
    elif kind == "near_parallel_pair":
        G[:, 1] = G[:, 0] * 0.7 + 1e-6 * rng.normal(size=n)
    elif kind == "zero":
        G[:, 1] = 0.0
    elif kind == "single":
        G = G[:, :1]
    return G


def assert_support_exact(got: float, exact: float, what: str) -> None:
    """Exact as certify() makes it: never outside the exact set (up to the LP's tolerance that
    measures ``got``), and inside by at most its certified inward homothety (a scaled excess up
    to VERIFY_TOL)."""
    assert got <= exact + 1e-7 * (1 + abs(exact)), f"{what}: support {got} above the exact {exact}"
    assert got >= exact - VERIFY_TOL * (1 + abs(exact)), f"{what}: support {got} far below the exact {exact}"


def test_minkowski_sum_is_exact_against_brute_force_point_sums():
    """h_R(d) = max over (vertex of P) + (vertex of the zonotope) of d^T p, with h_R by an LP
    on R's own H-representation (both directions: R inside the exact sum and containing it)."""
    for rng, n, kind in cases(4, 96, dims=(2, 3, 4)):
        P = random_polytope(rng, n, kind) if n < 4 else recursion_shaped(rng, n, 1)
        gkind = GENERATOR_KINDS[int(rng.integers(len(GENERATOR_KINDS)))]
        G = _generators(rng, P, gkind)
        c0 = 0.1 * rng.normal(size=n)
        R = minkowski_sum(P, c0, G)
        signs = np.array(list(product((-1.0, 1.0), repeat=G.shape[1])))
        ref = brute_vertices(P.H, P.h) if n < 4 else P.vertices
        pts = (ref[:, None, :] + (signs @ G.T)[None] + c0).reshape(-1, n)
        for d in directions(rng, n, 8):
            exact = float(np.max(pts @ d))
            assert_support_exact(lp_support(R.H, R.h, d), exact, f"{kind}/{gkind}")
        assert inside(R, pts, VERIFY_TOL).all()


def test_intersect_box_is_exact():
    for rng, n, kind in cases(5, 80):
        P = random_polytope(rng, n, kind)
        co = rng.random() < 0.5
        centre = P.c if co else P.c + 0.2 * rng.normal(size=n) * P.hull_radius()
        box = Box.from_center_radius(centre, P.hull_radius() * rng.uniform(0.3, 1.2, size=n))
        R = intersect_box(P, box)
        X = P.c + rng.uniform(-1.5, 1.5, size=(300, n)) * P.hull_radius()
        both = inside(P, X, 0) & box.contains(X)
        g_p = np.array([P.gauge(x) for x in X])
        margin = (np.abs(g_p - 1) > 1e-6) & np.all(np.abs(np.abs(X - box.center) - box.radius) > 1e-6, axis=1)
        if R is None:
            assert not both[margin].any()
            continue
        assert np.all(inside(R, X, 0)[margin] == both[margin])
        assert inside(P, R.vertices, 1e-9).all() and box.contains(R.vertices, tol=1e-9).all()
    P = random_polytope(np.random.default_rng(0), 2)
    far = Box.from_center_radius(P.c + 10 * P.hull_radius(), 0.1 * P.hull_radius())
    assert intersect_box(P, far) is None



def test_intersect_box_keeps_the_box_centre_when_the_centres_drifted_apart_by_rounding():
    """Centres 1e-8 apart (x~_k's drift under A_k^{-1}): the result is the exact intersection
    and carries the box centre, an interior point, as c (no Chebyshev LP)."""
    rng = np.random.default_rng(51)
    for n in (2, 3, 4):
        P = random_polytope(rng, n)
        box = Box.from_center_radius(P.c + 1e-8 * P.hull_radius(), 0.5 * P.hull_radius())
        R = intersect_box(P, box)
        assert R is not None and np.array_equal(R.c, box.center)
        assert R.slack(R.c).min() > 0 and "chebyshev" not in R._cache
        X = P.c + rng.uniform(-1.0, 1.0, size=(400, n)) * P.hull_radius()
        both = inside(P, X, 0) & box.contains(X)
        margin = np.all(np.abs(np.abs(X - box.center) - box.radius) > 1e-6, axis=1)
        assert np.all(inside(R, X, 0)[margin] == both[margin])


def test_shared_vertices_counts_the_pairs_of_the_incidence_product():
    """(i, j, count) for i != j is the off-diagonal support of X X^T, ascending in (i, j)
    (small and empty incidences, and one with over a thousand rows)."""
    from setreps_backends.hpolytope.vertices import shared_vertices

    rng = np.random.default_rng(52)
    for F, V, p in [(1, 1, 1.0), (7, 0, 0.1), (30, 40, 0.5), (200, 250, 0.015), (1050, 300, 0.01)]:
        X = rng.random((F, V)) < p
        full = X.astype(np.int64) @ X.T.astype(np.int64)
        np.fill_diagonal(full, 0)
        i, j, count = shared_vertices(X)
        got = np.zeros_like(full)
        got[i, j] = count
        assert np.array_equal(got, full) and np.all(count > 0)
        assert np.all(np.diff(i * F + j) > 0)


def test_capped_sum_of_many_generators_is_inner_and_its_partial_sums_bounded():
    """With a cap, every partial sum beyond PARTIAL_CAP times the budget is capped before its
    next segment: the result lies in the exact sum (its vertices, and z + w for the box
    vertices w of the difference it came from), its partial sums stay bounded, and the
    operator is tagged inner."""
    from setreps_backends.hpolytope.backend import PARTIAL_CAP

    rng = np.random.default_rng(53)
    for n in (3, 4):
        capped = HPolytopeBackend(max_vertices=2 ** n, max_facets=4 * n)
        assert capped.tags["minkowski_sum"] == "inner" and HPolytopeBackend().tags["minkowski_sum"] == "exact"
        S = recursion_shaped(rng, n, 1)
        w = 0.05 * S.hull_radius()
        phi = capped.difference(S)(w)
        assert phi is not None
        W = box_vertices(w)
        assert all(inside(S, z + W, 1e-9).all() for z in phi.vertices)  # z + w in S: inner
        G = 0.3 * rng.normal(size=(n, 6)) * S.hull_radius()[:, None]
        sizes: list[tuple[int, int]] = []
        partial = capped._cap_partial

        def recording(s: HPolytope, partial=partial, sizes=sizes) -> HPolytope:
            out = partial(s)
            sizes.append((len(out.vertices), out.vrep.facets))
            return out

        capped._cap_partial = recording  # type: ignore[method-assign]
        R = capped.minkowski_sum(phi, np.zeros(n), G)
        exact = minkowski_sum(phi, np.zeros(n), G)
        assert len(capped.cap_log) >= 1  # the partial sums outgrew 4x the budget
        assert all((v <= PARTIAL_CAP * 2 ** n and f <= PARTIAL_CAP * 4 * n) or f <= 4 * n for v, f in sizes)
        assert inside(exact, R.vertices, 1e-9).all()
        assert inside(exact, capped.sample(R, rng, 100), 1e-9).all()


def test_size_is_the_exact_inscribed_box():
    be = HPolytopeBackend()
    for rng, n, kind in cases(6, 60):
        P = random_polytope(rng, n, kind)
        rho = be.size(P)
        lp = exact_inscribed_radius(be.linear_encoding(P), P.c)
        assert abs(rho - lp) <= 1e-9 * (1 + lp)
        corners = P.c + np.array(list(product((-1.0, 1.0), repeat=n)))
        assert inside(P, P.c + rho * (corners - P.c), 1e-12).all()
        assert not inside(P, P.c + 1.001 * rho * (corners - P.c), 0).all()
        x = P.c + 0.3 * rho * rng.uniform(-1, 1, size=n)
        off = exact_inscribed_radius(be.linear_encoding(P), x, symmetric=False)
        assert abs(be.inscribed_radius(P, x) - off) <= 1e-9 * (1 + off)


def test_certificate_catches_a_missing_facet_and_the_sum_recovers():
    rng = np.random.default_rng(7)
    pts = rng.normal(size=(40, 3))
    Q = from_points(pts, centre=pts.mean(axis=0))
    outer = HPolytope(Q.H[1:], Q.h[1:], Q.c)  # one facet fewer: a superset of conv(points)
    with pytest.raises(PolytopeComputationError, match="certificate"):
        certify(outer, pts)
    # a vertex enumeration that lost every ridge: the Minkowski sum must redo it, not go outer
    P = recursion_shaped(rng, 3, 1)
    vr = P.vrep
    P._cache["vrep"] = VRep(vr.vertices, np.zeros(vr.incidence.shape, bool), vr.keep)
    g = 0.3 * P.hull_radius() * rng.normal(size=3)
    R = add_segment(P, g)
    ref = brute_vertices(P.H, P.h)
    pts = np.vstack([ref + g, ref - g])
    for d in directions(rng, 3, 10):
        assert abs(lp_support(R.H, R.h, d) - np.max(pts @ d)) <= 1e-7 * (1 + abs(np.max(pts @ d)))


# ---------------------------------------------------------------------------------------------
# reduce: exact redundancy removal and the inner cap
# ---------------------------------------------------------------------------------------------


def _check_cap(rng: np.random.Generator, n: int) -> None:
    be = HPolytopeBackend()
    P = recursion_shaped(rng, n, int(rng.integers(1, 4)))
    vr = P.vrep
    mv = int(rng.choice([2 ** n, 2 ** n + 6, 2 ** n + 30]))
    mf = [None, 2 * n, 4 * n + 10][int(rng.integers(3))]
    Q, rec = cap_polytope(P, mv, mf)
    if mf is None:
        assert len(Q.vertices) <= mv
    else:
        assert Q.vrep.facets <= mf
    # inner: every vertex and sample of Q lies in P, support never exceeds P's
    assert inside(P, Q.vertices, 1e-9).all()
    assert inside(P, be.sample(Q, rng, 50), 1e-9).all()
    for d in directions(rng, n, 6):
        assert lp_support(Q.H, Q.h, d) <= lp_support(P.H, P.h, d) + 1e-9 * (1 + abs(lp_support(P.H, P.h, d)))
    # the size of Algorithm 1 survives the vertex cap (the facet cap may shrink it)
    if mf is None:
        assert Q.inscribed_radius(P.c) >= (1 - 1e-9) * P.inscribed_radius(P.c)
        assert rec["radius_after"] >= (1 - 1e-9) * rec["radius_before"]
    assert 0 < rec["radius_after"] <= rec["radius_before"] * (1 + 1e-9)
    assert rec["vertices_before"] == len(vr.vertices)


def test_cap_is_inner_within_budget_and_keeps_the_inscribed_box():
    rng = np.random.default_rng(8)
    for i in range(40):
        _check_cap(rng, 2 + i % 2)


@pytest.mark.slow
def test_minkowski_sum_is_exact_long():
    for rng, n, kind in cases(40, 1000, dims=(2, 3, 4)):
        P = random_polytope(rng, n, kind) if n < 4 else recursion_shaped(rng, n, 1)
        G = _generators(rng, P, GENERATOR_KINDS[int(rng.integers(len(GENERATOR_KINDS)))])
        R = minkowski_sum(P, np.zeros(n), G)
        signs = np.array(list(product((-1.0, 1.0), repeat=G.shape[1])))
        pts = (P.vertices[:, None, :] + (signs @ G.T)[None]).reshape(-1, n)
        for d in directions(rng, n, 4):
            exact = float(np.max(pts @ d))
            assert_support_exact(lp_support(R.H, R.h, d), exact, kind)


@pytest.mark.slow
def test_cap_is_inner_long():
    rng = np.random.default_rng(9)
    for i in range(1000):
        _check_cap(rng, 2 + i % 3)


def test_reduce_without_cap_is_exact_and_with_cap_records_the_loss():
    rng = np.random.default_rng(10)
    P = recursion_shaped(rng, 3, 3)
    exact = HPolytopeBackend().reduce(P)
    for d in directions(rng, 3, 10):
        inner = lp_support(P.H, P.h, d)
        assert abs(lp_support(exact.H, exact.h, d) - inner) <= 1e-7 * (1 + abs(inner))
    be = HPolytopeBackend(max_vertices=12)
    capped = be.reduce(P)
    assert len(capped.vertices) <= 12 and len(be.cap_log) == 1
    assert set(be.cap_log[0]) >= {"radius_before", "radius_after", "facets_before", "vertices_after"}
    small = HPolytopeBackend(max_vertices=10_000).reduce(P)  # under budget: no cap
    assert be.complexity(small) == be.complexity(exact)


# ---------------------------------------------------------------------------------------------
# Geometry, serialization, controller encoding
# ---------------------------------------------------------------------------------------------


def test_geometry_serialization_and_encoding():
    be = HPolytopeBackend()
    box = Box([0.0, -1.0, 2.0], [1.0, 2.0, 2.5])
    B = be.from_box(box)
    assert be.complexity(B) == {"facets": 6, "vertices": 8}
    assert abs(be.volume(B) - np.prod(box.hi - box.lo)) < 1e-12
    rng = np.random.default_rng(11)
    for _, n, kind in cases(12, 20):
        P = random_polytope(rng, n, kind)
        hull = be.interval_hull(P)
        for i in range(n):
            e = np.eye(n)[i]
            assert abs(hull.hi[i] - lp_support(P.H, P.h, e)) < 1e-7 * (1 + abs(hull.hi[i]))
            assert abs(hull.lo[i] + lp_support(P.H, P.h, -e)) < 1e-7 * (1 + abs(hull.lo[i]))
        for d in directions(rng, n, 5):
            assert abs(be.support(P, d) - lp_support(P.H, P.h, d)) < 1e-7 * (1 + abs(be.support(P, d)))
        X = P.c + rng.uniform(-1.5, 1.5, size=(50, n)) * P.hull_radius()
        enc = be.linear_encoding(P)
        for x in X[:10]:
            assert abs(gauge(enc, x) - max(P.gauge(x), 0.0)) < 1e-7
            assert be.contains(P, x) == bool(inside(P, x, 1e-9)[0])
        assert inside(P, be.sample(P, rng, 40), 1e-9).all()
        poly = be.project(P, (0, 1))
        proj = P.vertices[:, :2]
        assert len(poly) >= 3 and np.abs(proj[:, None] - poly[None]).max(axis=2).min(axis=0).max() < 1e-12
        back = be.from_arrays(be.to_arrays(P))
        np.testing.assert_array_equal(back.H, P.H)
        np.testing.assert_array_equal(back.h, P.h)
        np.testing.assert_array_equal(back.c, P.c)
    with pytest.raises(ShapeError):
        be.from_arrays({"H": np.eye(2)})


# ---------------------------------------------------------------------------------------------
# The yardstick on Dubins (someone else's trajectory): every inner set lies in the exact one
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def zonotope_run(ext_problem):
    from setreps_backends.zonotope import ZonotopeBackend
    from setreps.recursion import BackwardOptions, backward_recursion

    return backward_recursion(ext_problem, ZonotopeBackend(epsilon=0.1, order=30),
                              BackwardOptions(1000, [1, 1, 0.4, 0.4, 1], progress=False))


@needs_external
def test_oracle_zonotope_step_inside_exact_step_for_random_candidate_boxes(ext_problem, zonotope_run):
    """One step of eq. (13) from the same minuend: R_k by the zonotope backend (Lemma 6,
    eq. (12)) lies inside R_k by the polytope backend (exact), for random candidate boxes."""
    from setreps_backends.zonotope import REDUCTIONS, Zonotope
    from setreps.recursion import one_step

    zb, hb = zonotope_run.backend, HPolytopeBackend()
    rng = np.random.default_rng(13)
    prob = ext_problem
    checked = 0
    for _ in range(16):
        k = int(rng.integers(0, prob.N))
        Z = zonotope_run.sets[k + 1]
        Z = Zonotope(Z.c, REDUCTIONS["sum"](Z.G, 6))  # an inner, small minuend for both
        H, h = zonotope_hrep(Z.c, Z.G)
        S = HPolytope(H, h, Z.c)
        f = rng.uniform(0.5, 1.2, size=5)  # about the boxes Algorithm 1 chose there
        rec = zonotope_run.steps[k]
        rx, ru = np.minimum(f[:3] * rec.rx, prob.tubes.x_radius[k]), np.minimum(f[3:] * rec.ru, prob.tubes.u_radius[k])
        w_bar = prob.lin.disturbance_radius(k, rx[None], ru[None])[0]
        Rz, _ = one_step(zb, prob, k, zb.difference(Z), rx, ru, w_bar)
        Rp, _ = one_step(hb, prob, k, hb.difference(S), rx, ru, w_bar)
        if Rz is None:
            continue
        assert Rp is not None, "the exact step is empty where an inner one is not"
        assert_subset_of_polytope(zb, Rz, Rp, rng)
        checked += 1
    assert checked >= 8


@needs_external
def test_exact_chain_contains_the_zonotope_chain(zonotope_run):
    rows = fraction_of_exact(zonotope_run, volumes=False)
    for row in rows:
        assert row["containment_excess"] <= 1e-8, row
        assert row["size_fraction"] <= 1 + 1e-9 and row["box_fraction"] <= 1 + 1e-7, row
    assert abs(rows[-1]["size_fraction"] - 1.0) < 1e-9  # Lambda_N = T_x,N for both


def _loadable(names):
    from setreps.registry import describe_all

    ok = {e["name"] for e in describe_all() if "error" not in e}
    return [pytest.param(n, marks=() if n == "box" else pytest.mark.slow) for n in names if n in ok]


def inner_and_exact_tail(backend, problem, steps: int):
    """The last ``steps`` steps of Theorem 8 on ``backend`` (its own Algorithm 1 choices) and
    the exact polytope chain along the same boxes: [(k, Lambda_k inner, Lambda_k exact)]."""
    from setreps.errors import EmptyBackwardSetError
    from setreps.recursion import BackwardOptions, one_step, optimized_boxes

    hb = HPolytopeBackend()
    factors = BackwardOptions(1000, [1, 1, 0.4, 0.4, 1]).factors(5)
    N = problem.N
    inner, exact = backend.from_box(problem.tubes.state_box(N)), hb.from_box(problem.tubes.state_box(N))
    out = [(N, inner, exact)]
    for k in range(N - 1, N - 1 - steps, -1):
        try:
            _, rset, _, wb, radii, *_ = optimized_boxes(backend, problem, k, inner, factors)
        except EmptyBackwardSetError:
            break
        inner = backend.reduce(rset)
        n = problem.system.n
        rexact, _ = one_step(hb, problem, k, hb.difference(exact), radii[:n], radii[n:], wb)
        exact = hb.reduce(rexact)
        out.append((k, inner, exact))
    return out


@needs_external
@pytest.mark.parametrize("name", _loadable(["box", "constrained_zonotope", "ellipsoid"]))
def test_every_landed_backend_lies_inside_the_exact_chain(name, ext_problem):
    """Each backend's own chain (its own Algorithm 1 choices) against the exact chain along
    the same boxes: Lambda_k(inner) inside Lambda_k(exact) for every k."""
    from setreps.registry import get_backend

    be = get_backend(name)
    rng = np.random.default_rng(14)
    tail = inner_and_exact_tail(be, ext_problem, 12)
    assert len(tail) >= 4
    for _, s, P in tail:
        assert_subset_of_polytope(be, s, P, rng, samples=100)


def test_exact_chain_refuses_a_capped_backend():
    with pytest.raises(ContractError):
        exact_chain(None, [], HPolytopeBackend(max_vertices=100))


@needs_external
def test_end_to_end_external_dubins_is_safe(tmp_path):
    from setreps.run import run_study

    run = run_study(external_study("dubins_xu_61"), "hpolytope", rollouts_count=20, out=tmp_path, figure=False)
    s = run.summary
    assert s["ok"] and s["lambda0_contains_x0"] and s["unsafe"] == 0 and s["missed_target"] == 0
    assert {"facets", "vertices", "facets_unreduced", "vertices_unreduced"} <= set(run.steps.columns)


@pytest.mark.slow
@needs_external
@pytest.mark.parametrize("name", ["dubins_xu_61", "dubins_xu_67_111_ll", "dubins_xu_73_222_lu"])
def test_end_to_end_external_dubins_1000_rollouts(name, tmp_path):
    from setreps.run import run_study

    s = run_study(external_study(name), "hpolytope", rollouts_count=1000, out=tmp_path, figure=False).summary
    assert s["ok"] and s["unsafe"] == 0 and s["missed_target"] == 0 and s["infeasible"] == 0


# ---------------------------------------------------------------------------------------------
# The 6-D planar quadrotor (eq. (17)): a short hover nominal for the complexity measurement
# ---------------------------------------------------------------------------------------------


def quadrotor_hover_problem(steps: int = 30, state=(2.5, 2.5, 0.0, 0.0, 0.0, 0.0)):
    """The quadrotor of eq. (17) (last row updates x6), Section V-B's Xo, Xu, Xt, U and W = 0,
    hovering at ``state`` (inside Xt) with u = (m g / 2, m g / 2) for ``steps`` steps; Xi is
    that state. A measurement problem, not the paper's nominal."""
    from setreps.problem import prepare_problem
    from setreps.spec import ReachAvoidSpec
    from setreps.studyfile import load_study
    from setreps.trajectory import NominalTrajectory
    from tests.conftest import STUDIES

    study = load_study(STUDIES / "quadrotor.toml")
    x0 = np.asarray(state, float)
    u = np.full((steps, 2), 0.486 * 9.81 / 2)
    x = [x0]
    for k in range(steps):
        x.append(study.system.f(x[-1][None], u[k][None])[0])
    sp = study.spec
    spec = ReachAvoidSpec(sp.operating, sp.unsafe, sp.target, Box(x0, x0), sp.inputs, sp.disturbance)
    return prepare_problem(study.system, spec, NominalTrajectory(np.array(x), u), 0.99), study


@pytest.mark.slow
def test_quadrotor_capped_steps_stay_inner_and_within_budget():
    """Four 6-D steps under a tight cap (24 facets: a looser one, 400 facets / 200 vertices,
    took this test past 23 GB; README, "H-polytopes"). The facet cap is a ceiling; the vertex
    cap applies first, and the facet cap's cuts have the vertices their rows have. Under an
    address-space cap, so that a blow-up fails here as a MemoryError, not the machine."""
    from setreps.recursion import BackwardOptions, optimized_boxes
    from setreps.study import address_space_cap

    prob, study = quadrotor_hover_problem(4)
    be = HPolytopeBackend(max_vertices=200, max_facets=24)
    factors = BackwardOptions(3000, study.backward["delta_sc"]).factors(8)
    S = be.from_box(prob.tubes.state_box(prob.N))
    with address_space_cap(6 * 2**30):
        for k in range(prob.N - 1, -1, -1):
            _, R, *_ = optimized_boxes(be, prob, k, S, factors)
            S = be.reduce(R)
            assert S.vrep.facets <= 24
            assert inside(R, S.vertices, 1e-9).all()
    assert len(be.cap_log) >= 1  # the cap was exercised
    assert be.contains(S, prob.traj.x[0])
