"""Constrained-zonotope backend: exactness of the exact operations (both ways) and soundness of
every inner operator (the difference, the intersection, each reduction) against an independent
oracle: brute-force vertex enumeration of the factor polytope {A xi = b, |xi| <= 1}, mapped by
c + G xi, and its convex hull (n = 2, 3)."""

from __future__ import annotations

from itertools import combinations, product

import numpy as np
import pytest
from scipy.optimize import linprog
from scipy.spatial import ConvexHull

from setreps_backends.constrained_zonotope import difference as cz_difference
from setreps_backends import cz_reduction as czr
from setreps_backends.constrained_zonotope import ConstrainedZonotope, ConstrainedZonotopeBackend
from setreps_backends.constrained_zonotope.hull_lp import KIND_COMPILED
from setreps_backends.constrained_zonotope.options import METHODS
from setreps.boxes import Box
from setreps.errors import ContractError, NonFiniteError, ShapeError, StudyFileError
from tests.conftest import external_study, needs_external

CASES = 200
SLOW_CASES = 1000
TOL = 1e-7


# ---------------------------------------------------------------------------------------------
# Oracle (independent of the code under test)
# ---------------------------------------------------------------------------------------------


def factor_vertices(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """All vertices of {xi : A xi = b, -1 <= xi <= 1}: p - nc coordinates at +-1, the other nc
    solving the equalities (every vertex arises so, with a non-singular square block)."""
    nc, p = A.shape
    if nc:  # independent rows only (the same affine subspace, assumed consistent)
        U, sv, _ = np.linalg.svd(A, full_matrices=False)
        r = int(np.sum(sv > 1e-10 * sv[0]))
        A, b = U[:, :r].T @ A, U[:, :r].T @ b
        nc = r
    if nc == 0:
        return np.array(list(product((-1.0, 1.0), repeat=p)))
    out = []
    signs = np.array(list(product((-1.0, 1.0), repeat=p - nc))) if p > nc else np.zeros((1, 0))
    for S in combinations(range(p), nc):
        S = list(S)
        rest = [j for j in range(p) if j not in S]
        A_S = A[:, S]
        if np.linalg.cond(A_S) > 1e12:
            continue
        sol = np.linalg.solve(A_S, (b[:, None] - A[:, rest] @ signs.T)).T
        ok = np.all(np.abs(sol) <= 1 + 1e-9, axis=1)
        for s_rest, s_S in zip(signs[ok], sol[ok]):
            xi = np.empty(p)
            xi[rest], xi[S] = s_rest, np.clip(s_S, -1, 1)
            out.append(xi)
    return np.array(out).reshape(-1, p)


def cz_points(cz: ConstrainedZonotope) -> np.ndarray:
    """The vertices (and possibly some boundary points) of the CZ: c + G (factor vertices)."""
    return cz.c + factor_vertices(np.asarray(cz.A), np.asarray(cz.b)) @ np.asarray(cz.G).T


class HRep:
    """{x : H x <= h} of conv(points) (full-dimensional), for membership and support."""

    def __init__(self, points: np.ndarray) -> None:
        hull = ConvexHull(points)
        self.H, self.h = hull.equations[:, :-1], -hull.equations[:, -1]
        self.points = points[hull.vertices]
        self.scale = 1.0 + np.abs(points).max()

    def contains(self, x: np.ndarray, tol: float = TOL) -> np.ndarray:
        return np.all(np.atleast_2d(x) @ self.H.T <= self.h + tol * self.scale, axis=1)

    def support(self, l: np.ndarray) -> float:
        return float((self.points @ l).max())


def box_support(hrep: HRep, box: Box, l: np.ndarray) -> float:
    """max l^T x over conv(points) intersected with the box (a plain LP, scipy)."""
    res = linprog(-l, A_ub=hrep.H, b_ub=hrep.h, bounds=list(zip(box.lo, box.hi)), method="highs")
    assert res.status == 0
    return -res.fun


# ---------------------------------------------------------------------------------------------
# Random cases
# ---------------------------------------------------------------------------------------------

KINDS = ("random", "thin", "parallel", "tiny")


def random_cz(rng: np.random.Generator, n: int, kind: str = "random", centered: bool = True,
              nc: int | None = None) -> ConstrainedZonotope:
    """A full-dimensional CZ with nc random constraints; b = 0 (centred) or b = A xi0."""
    nc = int(rng.integers(0, 3)) if nc is None else nc
    p = n + nc + int(rng.integers(1, 4))
    c = rng.normal(size=n)
    G = rng.normal(size=(n, p))
    if kind == "thin":
        G[0] *= 1e-3
    elif kind == "parallel":
        G[:, 1:] = G[:, :1] + 1e-4 * rng.normal(size=(n, p - 1))
        G[:, -n:] += rng.normal(size=(n, n))
    elif kind == "tiny":
        G *= 1e-5
    A = rng.normal(size=(nc, p))
    b = np.zeros(nc) if centered else A @ rng.uniform(-0.5, 0.5, size=p)
    return ConstrainedZonotope(c, G, A, b)


def random_recursion_cz(rng: np.random.Generator, n: int, kind: str = "random") -> ConstrainedZonotope:
    """A centred CZ shaped like the recursion's sets: a zonotope intersected with co-centred
    slabs, mapped and summed with new generators, twice (every row has a private slack)."""
    cz = random_cz(rng, n, kind, centered=True, nc=0)
    for _ in range(2):
        reach = np.abs(cz.G).sum(axis=1)
        rows = np.flatnonzero(rng.uniform(size=n) < 0.6)
        cz = cz.intersect_coordinates(rows, reach[rows] * rng.uniform(0.3, 0.9, rows.size))
        M = np.eye(n) + 0.3 * rng.normal(size=(n, n))
        cz = cz.affine_map(M, np.zeros(n)).minkowski_sum(np.zeros(n), 0.2 * reach.mean() * rng.normal(size=(n, 1)))
    return cz


def cases(seed: int, count: int = CASES, centered: bool | None = None):
    rng = np.random.default_rng(seed)
    for i in range(count):
        n = 2 + i % 2
        cen = bool(i % 3) if centered is None else centered
        yield rng, random_cz(rng, n, KINDS[i % len(KINDS)], cen)


def directions(rng: np.random.Generator, n: int, count: int = 12) -> np.ndarray:
    d = rng.normal(size=(count, n))
    return np.vstack([np.eye(n), -np.eye(n), d / np.linalg.norm(d, axis=1, keepdims=True)])


def assert_same_set(cz: ConstrainedZonotope, hrep_points: np.ndarray, rng, rtol: float = 1e-6) -> None:
    """Exactness both ways: the support functions agree in many directions."""
    oracle = HRep(hrep_points)
    scale = 1.0 + np.abs(hrep_points).max()
    for l in directions(rng, cz.dim):
        assert abs(cz.support(l) - oracle.support(l)) <= rtol * scale


def assert_inside(points: np.ndarray, outer: HRep, what: str) -> None:
    inside = outer.contains(points)
    assert inside.all(), f"{what}: {int((~inside).sum())} of {len(points)} points outside"


# ---------------------------------------------------------------------------------------------
# The set class: validation and exact operations
# ---------------------------------------------------------------------------------------------


def test_validation_names_the_array():
    with pytest.raises(ShapeError, match="generators G"):
        ConstrainedZonotope([0, 0], np.ones((3, 2)))
    with pytest.raises(ShapeError, match="constraints A"):
        ConstrainedZonotope([0, 0], np.ones((2, 3)), np.ones((1, 2)), [0])
    with pytest.raises(ShapeError, match="right-hand side"):
        ConstrainedZonotope([0, 0], np.ones((2, 3)), np.ones((1, 3)), [0, 1])
    with pytest.raises(NonFiniteError, match="center"):
        ConstrainedZonotope([0, np.nan], np.ones((2, 3)))
    cz = ConstrainedZonotope([0, 0], np.eye(2))
    with pytest.raises(AttributeError):
        cz.c = np.ones(2)
    with pytest.raises(ValueError):
        cz.G[0, 0] = 3.0  # read-only arrays


def test_affine_map_and_sum_are_exact(rng):
    for _, cz in cases(2, 60):
        n = cz.dim
        M = rng.normal(size=(n, n)) + 2 * np.eye(n)
        t = rng.normal(size=n)
        Gz = rng.normal(size=(n, 2))
        mapped = cz.affine_map(M, t)
        summed = cz.minkowski_sum(t, Gz)
        other = random_cz(rng, n, centered=False, nc=1)
        both = cz.minkowski_sum_cz(other)
        for l in directions(rng, n, 6):
            assert np.isclose(both.support(l), cz.support(l) + other.support(l), rtol=1e-7, atol=1e-9)
            assert np.isclose(mapped.support(l), cz.support(M.T @ l) + l @ t, rtol=1e-7, atol=1e-9)
            assert np.isclose(summed.support(l), cz.support(l) + l @ t + np.abs(Gz.T @ l).sum(),
                              rtol=1e-7, atol=1e-9)


def test_generalized_intersection_and_box_intersection_are_exact(rng):
    checked = 0
    for rng_i, cz in cases(3, 50):
        pts = cz_points(cz)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        box = Box(lo + rng_i.uniform(0, 0.4, cz.dim) * (hi - lo), hi - rng_i.uniform(0, 0.4, cz.dim) * (hi - lo))
        out = cz.intersect_box(box)
        oracle = HRep(pts)
        scale = 1.0 + np.abs(pts).max()
        for l in directions(rng_i, cz.dim, 6):
            assert abs(out.support(l) - box_support(oracle, box, l)) <= 1e-6 * scale
        # the generalized intersection with a zonotope Y under a map R (eq. (13)): points check
        Y = ConstrainedZonotope(box.center, np.diag(box.radius))
        gen = cz.intersection(Y)
        sample = gen.support_point(rng_i.normal(size=cz.dim))
        assert box.contains(sample, tol=1e-7) and oracle.contains(sample)
        checked += 1
    assert checked == 50


def test_interval_hull_is_tight_and_certified(rng):
    for _, cz in cases(4, 80):
        pts = cz_points(cz)
        hull = cz.interval_hull()
        scale = 1.0 + np.abs(pts).max()
        assert np.all(hull.lo <= pts.min(axis=0) + 1e-12 * scale)
        assert np.all(hull.hi >= pts.max(axis=0) - 1e-12 * scale)
        np.testing.assert_allclose(hull.lo, pts.min(axis=0), atol=1e-7 * scale)
        np.testing.assert_allclose(hull.hi, pts.max(axis=0), atol=1e-7 * scale)


def test_membership_and_emptiness(rng):
    for rng_i, cz in cases(5, 60):
        oracle = HRep(cz_points(cz))
        for v in oracle.points:
            assert cz.contains(v, tol=1e-7)
        # just outside a facet
        i = rng_i.integers(len(oracle.H))
        inner = oracle.points.mean(axis=0)
        hn = oracle.H[i]
        t = (oracle.h[i] - hn @ inner) / (hn @ hn)
        out_pt = inner + (t + 1e-3 * oracle.scale) * hn
        assert not cz.contains(out_pt)
        assert not cz.is_empty()
    empty = ConstrainedZonotope([0, 0], np.eye(2), [[1.0, 1.0]], [3.0])
    assert empty.is_empty()
    assert not ConstrainedZonotope([0, 0], np.eye(2), [[1.0, 1.0]], [1.5]).is_empty()


def test_sample_points_are_in_the_set(rng):
    be = ConstrainedZonotopeBackend()
    for rng_i, cz in cases(6, 60):
        oracle = HRep(cz_points(cz))
        pts = be.sample(cz, rng_i, 40)
        assert pts.shape == (40, cz.dim)
        assert_inside(pts, oracle, "sample")


@pytest.mark.parametrize("tol", [None, 1e-10])
def test_projection_is_inner_and_close(monkeypatch, tol):
    """Inside the true projection, and within PROJECTION_TOL of it: the area deficit is at most
    perimeter * tol * size; with a tiny tolerance the vertex enumeration is exact."""
    import setreps_backends.constrained_zonotope.projection as czmod

    if tol is not None:
        monkeypatch.setattr(czmod, "PROJECTION_TOL", tol)
    tol = czmod.PROJECTION_TOL
    be = ConstrainedZonotopeBackend()
    for _, cz in cases(7, 40):
        pts = cz_points(cz)[:, :2]
        hull = ConvexHull(pts)
        poly = be.project(cz, (0, 1))
        area = ConvexHull(poly).volume
        size = np.abs(poly - cz.c[:2]).max()
        assert area <= hull.volume * (1 + 1e-9)
        assert hull.volume - area <= hull.area * tol * size * 1.01 + 1e-9 * hull.volume
        assert_inside(poly, HRep(pts), "projection vertex")


def test_serialization_round_trip(rng):
    be = ConstrainedZonotopeBackend()
    cz = random_cz(rng, 3, centered=False, nc=2)
    back = be.from_arrays({k: np.array(v) for k, v in be.to_arrays(cz).items()})
    for name in "cGAb":
        np.testing.assert_array_equal(getattr(back, name), getattr(cz, name))
    with pytest.raises(ShapeError, match="missing"):
        be.from_arrays({"c": cz.c, "G": cz.G})


def test_inscribed_radius_is_certified(rng):
    for rng_i, cz in cases(8, 60, centered=True):
        rho = cz.inscribed_radius()
        assert rho > 0
        oracle = HRep(cz_points(cz))
        corners = cz.c + rho * np.array(list(product((-1.0, 1.0), repeat=cz.dim)))
        assert_inside(corners, oracle, "inscribed box corner")
        x = cz.c + 0.3 * rho * rng_i.uniform(-1, 1, cz.dim)
        rho_x = cz.inscribed_radius(x)
        assert_inside(x + rho_x * np.array(list(product((-1.0, 1.0), repeat=cz.dim))), oracle, "box about x")


# ---------------------------------------------------------------------------------------------
# Inner operators: soundness
# ---------------------------------------------------------------------------------------------


def check_difference(rng, cz: ConstrainedZonotope, gamma: str = "pinv") -> bool:
    """The Vinod/Yang difference: every vertex of the result plus every vertex of the box is
    in the minuend (a complete check: both sets are convex). Returns False if it was empty."""
    be = ConstrainedZonotopeBackend(gamma=gamma)
    rho = cz.inscribed_radius() if cz.is_centered else 0.3 * np.abs(cz.G).sum(axis=1).min()
    w = rng.uniform(0.05, 1.0, cz.dim) * rho * rng.choice([0.3, 0.9, 1.5])
    out = be.difference(cz)(w)
    gamma0 = cz.lifted_pinv_rows()
    if gamma == "pinv" and (gamma0 is None or (1 - np.abs(gamma0) @ w).min() <= 0):
        assert out is None
        return False
    if out is None:
        return False
    assert out is not None and out.num_generators <= cz.num_generators
    assert out.num_constraints == cz.num_constraints
    np.testing.assert_array_equal(out.c, cz.c)
    minuend = HRep(cz_points(cz))
    verts = cz_points(out)
    if len(verts) == 0:
        return False
    shifts = np.array(list(product(*[(-a, a) for a in w])))
    assert_inside((verts[:, None, :] + shifts[None]).reshape(-1, cz.dim), minuend, "difference + box")
    return True


@pytest.mark.parametrize("gamma", ["pinv", "lp"])
def test_difference_is_inner(gamma):
    done = sum(check_difference(rng, cz, gamma) for rng, cz in cases(10, CASES if gamma == "pinv" else CASES // 2))
    assert done >= CASES // 6


def test_lp_gamma_is_never_worse_in_the_worst_factor(rng):
    """The LP-optimized Gamma has the smallest largest row sum, so whenever the closed form gives
    a non-empty difference, so does it, and its certified inscribed box is no smaller."""
    from setreps_backends.constrained_zonotope import optimized_gamma

    for _, cz in cases(13, 40, centered=True):
        g0 = cz.lifted_pinv_rows()
        g = optimized_gamma(cz, g0)
        M = np.vstack([cz.G, cz.A])
        E = np.vstack([np.eye(cz.dim), np.zeros((cz.num_constraints, cz.dim))])
        # exact up to the rounding of the product itself
        assert np.all(np.abs(M @ g - E) <= 1e-12 * (1 + np.abs(M) @ np.abs(g)))
        assert np.abs(g).sum(axis=1).max() <= np.abs(g0).sum(axis=1).max() * (1 + 1e-12)


def test_batched_emptiness_matches_the_difference(rng):
    be = ConstrainedZonotopeBackend()
    for rng_i, cz in cases(14, 40):
        diff = be.difference(cz)
        W = rng_i.uniform(0, 2, size=(20, cz.dim)) * cz.inscribed_radius()
        np.testing.assert_array_equal(diff.empty(W), [diff(w) is None for w in W])


def test_difference_contains_exact_translates_oracle(rng):
    """Against the exact difference (Althoff's Theorem 1: Y minus [-g, g] = (Y + g) cap (Y - g)),
    built with the generalized intersection: the inner result's support is at most the exact one."""
    be = ConstrainedZonotopeBackend()
    for rng_i, cz in cases(11, 40, centered=True):
        w = rng_i.uniform(0.1, 0.5, cz.dim) * cz.inscribed_radius()
        out = be.difference(cz)(w)
        assert out is not None
        exact = cz
        for i in range(cz.dim):
            g = np.zeros(cz.dim)
            g[i] = w[i]
            exact = exact.affine_map(np.eye(cz.dim), g).intersection(exact.affine_map(np.eye(cz.dim), -g))
        for l in directions(rng_i, cz.dim, 6):
            assert out.support(l) <= exact.support(l) + 1e-8 * (1 + abs(exact.support(l)))


def check_intersection(rng, cz: ConstrainedZonotope, be: ConstrainedZonotopeBackend) -> None:
    """intersect_box: exact both ways against conv(vertices) cap box, for a box co-centred with
    the set up to a 1e-15 offset (the box is shrunk by it, Lemma 2)."""
    pts = cz_points(cz)
    reach = np.maximum(pts.max(axis=0) - cz.c, cz.c - pts.min(axis=0))
    r = reach * rng.uniform(0.3, 1.3, cz.dim)
    center = cz.c + rng.choice([0.0, 1e-15], cz.dim)
    box = Box(center - r, center + r)
    out = be.intersect_box(cz, box)
    assert out is not None
    np.testing.assert_array_equal(out.c, cz.c)
    assert out.is_centered
    oracle = HRep(pts)
    scale = 1.0 + np.abs(pts).max()
    res_pts = cz_points(out)
    assert_inside(res_pts, oracle, "intersection in the set")
    assert box.contains(res_pts, tol=1e-9 * scale).all()
    for l in directions(rng, cz.dim, 5):
        assert abs(out.support(l) - box_support(oracle, box, l)) <= 1e-6 * scale


@pytest.mark.parametrize("size", ["hull_product", "inscribed"])
def test_intersection_is_exact(size):
    be = ConstrainedZonotopeBackend(size=size)
    for rng, cz in cases(12, CASES // 4, centered=True):
        check_intersection(rng, cz, be)


def test_intersection_refuses_offset_boxes():
    be = ConstrainedZonotopeBackend()
    cz = ConstrainedZonotope([0, 0], np.eye(2))
    with pytest.raises(ContractError, match="centred"):
        be.intersect_box(cz, Box([0.5, -1], [1.5, 1]))


def check_reduction(rng, cz: ConstrainedZonotope, method: str) -> None:
    """A reduction's result lies in the original set (all its vertices)."""
    oracle = HRep(cz_points(cz))
    if method == "eliminate":
        out = czr.eliminate_constraints(cz, int(rng.integers(1, cz.num_constraints + 1)))
        assert out.num_constraints < cz.num_constraints
    elif method == "eliminate_private":
        out = czr.eliminate_private(cz, int(rng.integers(1, cz.num_constraints + 1)),
                                    keep_radius=float(rng.choice([0.5, 0.995])))
        assert out.num_constraints <= cz.num_constraints and out.is_centered
    else:
        limit = cz.dim + cz.num_constraints + int(rng.integers(0, 2))
        out = czr.merge_generators(cz, limit, method)
        assert out.num_generators <= max(limit, 0) or out.num_generators == cz.num_generators
    pts = cz_points(out)
    if len(pts):
        assert_inside(pts, oracle, f"reduction {method!r}")


def reduction_case(rng: np.random.Generator, i: int, method: str) -> ConstrainedZonotope:
    n = 2 + i % 2
    if method == "eliminate_private" or i % 3 == 0:
        while True:
            cz = random_recursion_cz(rng, n, KINDS[i % len(KINDS)])
            if cz.num_constraints:
                return cz
    return random_cz(rng, n, KINDS[i % len(KINDS)], centered=bool(i % 2), nc=1 + i % 3)


@pytest.mark.parametrize("method", METHODS)
def test_reductions_are_inner(method):
    rng = np.random.default_rng(20)
    for i in range(CASES // 2):
        check_reduction(rng, reduction_case(rng, i, method), method)


def test_private_slacks_survive_the_recursion_operators(rng):
    cz = random_recursion_cz(rng, 3)
    slacks = czr.private_slacks(cz)
    assert cz.num_constraints > 0 and np.all(slacks >= 0)
    phi = ConstrainedZonotopeBackend().difference(cz)(1e-3 * np.ones(3))
    assert np.all(czr.private_slacks(phi) >= 0)


def test_redundancy_removal_is_exact(rng):
    for rng_i, cz in cases(21, 60):
        n, p = cz.dim, cz.num_generators
        # add redundancy: a zero column, a duplicated (scaled) row, and a factor whose bound is
        # implied by its row (a_new = 1, other entries summing to < 1 - |b|)
        G = np.hstack([cz.G, np.zeros((n, 1)), 0.1 * rng.normal(size=(n, 1))])
        A = np.hstack([cz.A, np.zeros((cz.num_constraints, 2))])
        b = cz.b
        if cz.num_constraints:
            A = np.vstack([A, -2.5 * A[:1]])
            b = np.r_[b, -2.5 * b[:1]]
        row = np.zeros(p + 2)
        row[-1] = 1.0
        row[:p] = rng.uniform(-1, 1, p)
        row[:p] *= 0.5 / np.abs(row[:p]).sum()
        big = ConstrainedZonotope(cz.c, G, np.vstack([A, row]), np.r_[b, 0.0])
        out = czr.remove_redundancy(big)
        assert out is not None
        assert out.num_generators <= p and out.num_constraints <= cz.num_constraints
        assert_same_set(out, cz_points(big), rng_i)


def test_reduce_keeps_budgets_and_full_rank(rng):
    be = ConstrainedZonotopeBackend(max_generators=6, max_constraints=1)
    for rng_i, cz in cases(22, 40, centered=True):
        G = np.hstack([cz.G, rng_i.normal(size=(cz.dim, 3))])
        A = np.hstack([cz.A, np.zeros((cz.num_constraints, 3))])
        big = ConstrainedZonotope(cz.c, G, np.vstack([A, rng_i.normal(size=(1, G.shape[1]))]),
                                  np.zeros(cz.num_constraints + 1))
        out = be.reduce(big)
        assert out.num_constraints <= 1 and out.num_generators <= max(6, cz.dim + out.num_constraints)
        assert out.lifted_pinv_rows() is not None
        assert_inside(cz_points(out), HRep(cz_points(big)), "reduce")


# ---------------------------------------------------------------------------------------------
# Backend-level behaviour
# ---------------------------------------------------------------------------------------------


def test_options_are_validated():
    with pytest.raises(StudyFileError, match="size"):
        ConstrainedZonotopeBackend(size="volume")
    with pytest.raises(StudyFileError, match="reduction"):
        ConstrainedZonotopeBackend(reduction="girard")
    with pytest.raises(StudyFileError, match="max_generators"):
        ConstrainedZonotopeBackend(max_generators=-1)
    with pytest.raises(StudyFileError, match="unknown option"):
        ConstrainedZonotopeBackend(order=30)


def test_fused_candidate_matches_the_composition(rng, monkeypatch):
    """eq. (13) by the fused ``candidate`` (the step's warm-started hull models, built once and
    shared by the candidates) gives the same set and hull as the composition (difference,
    affine map, sum, then intersect_box with a model built for each candidate set), on
    candidates shrinking as Algorithm 1's do; and no set of the step keeps per-step state. A
    candidate that Algorithm 1 would reject (size below the step's running maximum) may have
    its LPs skipped: then its size is an upper bound still below the maximum, and its set the
    same set (the same hull)."""
    built = []
    monkeypatch.setattr(cz_difference, "_HullModels", _counting(cz_difference._HullModels, built))
    be = ConstrainedZonotopeBackend(size_offsets=[0, 0, 3])
    steps = 0
    for rng_i, cz in cases(30, 30, centered=True):
        if cz.dim != 3:
            continue
        diff = be.difference(cz)
        M = np.eye(3) + 0.05 * rng_i.normal(size=(3, 3))
        t = -M @ cz.c + rng_i.normal(size=3)
        x = M @ cz.c + t
        Gu = rng_i.normal(size=(3, 2)) * 0.1
        shared_before = len(built)
        best = -np.inf
        for scale in (1.0, 0.7, 0.49):
            w = 0.2 * scale * cz.inscribed_radius() * np.ones(3)
            pre = be.minkowski_sum(be.affine_map(diff(w), M, t), np.zeros(3), Gu * scale)
            hull = ConstrainedZonotope(pre.c, pre.G, pre.A, pre.b).interval_hull()
            box = Box(x - 0.8 * hull.radius, x + 0.8 * hull.radius)
            fast, phi = be.candidate(diff, w, M, t, Gu * scale, box)
            slow = be.intersect_box(pre, box)
            np.testing.assert_allclose(fast.interval_hull().radius, slow.interval_hull().radius, rtol=1e-6)
            if be.size(slow) < best * (1 - 1e-6):  # rejected by Algorithm 1: LPs may be skipped
                assert be.size(slow) * (1 - 1e-9) <= be.size(fast) < best
                continue
            best = max(best, be.size(slow))
            assert fast.num_constraints == slow.num_constraints
            np.testing.assert_allclose(fast.A, slow.A)
            assert np.isclose(be.size(fast), be.size(slow), rtol=1e-6)
            np.testing.assert_array_equal(phi.G, diff(w).G)  # Phi is the difference's set
            for out in (fast, phi):
                assert set(out._cache) <= {"hull", "gamma0", "hull_estimate"}
        # the composition built a model per candidate, the fused operator one for the step
        assert len(built) - shared_before == 3 + 1
        steps += 1
    assert steps > 5


def _shrinking_candidates(be, cz, rng, scales, fixed_box: bool = False):
    """(w_bar, M, t, G_u, box) of candidates of one step of eq. (13) on cz, shrinking as
    Algorithm 1's do (w_bar, input generators and, unless ``fixed_box``, the box scaled by
    ``scales``)."""
    n = cz.dim
    M = np.eye(n) + 0.05 * rng.normal(size=(n, n))
    t = -M @ cz.c + rng.normal(size=n)
    x = M @ cz.c + t
    Gu = rng.normal(size=(n, 2)) * 0.1
    diff = be.difference(cz)
    for scale in scales:
        w = 0.2 * scale * cz.inscribed_radius() * np.ones(n)
        pre = be.minkowski_sum(be.affine_map(diff(w), M, t), np.zeros(n), Gu * scale)
        hull = ConstrainedZonotope(pre.c, pre.G, pre.A, pre.b).interval_hull()
        shrink = 0.6 + 0.4 * (scales[0] if fixed_box else scale)
        yield w, M, t, Gu * scale, Box(x - shrink * hull.radius, x + shrink * hull.radius)


def _points_inside_exact(be, fast, pre, box, rng) -> None:
    """Sample points of the fused candidate's set lie in the exact candidate set pre
    intersected with the box (membership LPs on the generalized intersection, Scott et al.
    2016, eq. (13), on every coordinate), and its hull matches the exact set's."""
    exact = pre.intersection(be.from_box(box))
    for p in be.sample(fast, rng, 40):
        assert exact.contains(p, 1e-7)
    np.testing.assert_allclose(fast.interval_hull().radius, exact.interval_hull().radius, rtol=1e-6, atol=1e-12)


def test_candidate_skipping_lps_keeps_the_exact_set(rng):
    """The candidates after the first of a step, run in Algorithm 1's order, on sets whose later
    candidates are rejected: the rejected ones (LPs skipped or not) keep the exact set
    (sampled points in it, the same hull), with a size below the running maximum; the
    accepted ones have the LP size."""
    be = ConstrainedZonotopeBackend(size_offsets=[0, 0, 3])
    skipped = 0
    for rng_i, cz in cases(31, 24, centered=True):
        if cz.dim != 3:
            continue
        diff = be.difference(cz)
        best = -np.inf
        for w, M, t, Gu, box in _shrinking_candidates(be, cz, rng_i, (1.0, 0.6, 0.3, 0.1)):
            fast, _ = be.candidate(diff, w, M, t, Gu, box)
            pre = be.minkowski_sum(be.affine_map(diff(w), M, t), np.zeros(3), Gu)
            slow = be.intersect_box(pre, box)
            _points_inside_exact(be, fast, pre, box, rng)
            if be.size(slow) < best * (1 - 1e-6):
                assert be.size(fast) < best
                skipped += fast.num_constraints > slow.num_constraints or be.size(fast) > be.size(slow) * (1 + 1e-9)
                break  # Algorithm 1 stops at the first rejected candidate
            assert np.isclose(be.size(fast), be.size(slow), rtol=1e-6)
            best = be.size(fast)
    assert skipped  # the skip was exercised


def test_candidate_on_a_set_with_more_rows_than_the_dense_limit(rng):
    """Hull models with more than DENSE_MAX_ROWS rows (HiGHS for each model's first LP, the
    compiled path for the warm re-solves): the same sets and sizes as the composition, and
    sampled points inside the exact candidate set."""
    from setreps.lp.model import DENSE_MAX_ROWS

    be = ConstrainedZonotopeBackend(size_offsets=[0, 0, 3])
    n, nc = 3, DENSE_MAX_ROWS
    p = n + nc + 60
    G = rng.normal(size=(n, p)) / np.sqrt(p)
    A = rng.normal(size=(nc, p)) / np.sqrt(p)
    cz = ConstrainedZonotope(np.zeros(n), G, A, np.zeros(nc))
    diff = be.difference(cz)
    assert diff.ctx is not None
    for w, M, t, Gu, box in _shrinking_candidates(be, cz, rng, (1.0, 0.9, 0.8), fixed_box=True):
        fast, _ = be.candidate(diff, w, M, t, Gu, box)
        pre = be.minkowski_sum(be.affine_map(diff(w), M, t), np.zeros(n), Gu)
        slow = be.intersect_box(pre, box)
        if fast.num_constraints == slow.num_constraints:
            np.testing.assert_allclose(fast.A, slow.A)
        _points_inside_exact(be, fast, pre, box, rng)
    hull = diff.ctx._hull
    assert hull is not None and hull.big
    # HiGHS answered each objective's first LP (on one model), the compiled path (with its
    # B^{-1}) a later one
    assert (hull.lp.kinds == KIND_COMPILED).any() and hull.lp._model is not None


def test_the_next_steps_first_hull_lp_starts_from_the_basis_that_built_the_set(rng):
    """Lambda_k's factors and rows extend Lambda_{k+1}'s: a candidate set whose next hull
    models are too big for the compiled path's cold start keeps its factors' and rows'
    statuses in the basis that built it, and the next step's first HiGHS LP starts from them
    (one basic variable per row); that step's sets are still the exact candidate sets."""
    from setreps.lp.dense_simplex import STATUS_BASIC
    from setreps.lp.model import DENSE_MAX_ROWS
    from setreps_backends.constrained_zonotope.difference import FACTOR_BASIS

    be = ConstrainedZonotopeBackend(size_offsets=[0, 0, 3])
    n, nc = 3, DENSE_MAX_ROWS
    p = n + nc + 60
    cz = ConstrainedZonotope(np.zeros(n), rng.normal(size=(n, p)) / np.sqrt(p), rng.normal(size=(nc, p)) / np.sqrt(p),
                             np.zeros(nc))
    w, M, t, Gu, box = next(_shrinking_candidates(be, cz, rng, (1.0,), fixed_box=True))
    first, _ = be.candidate(be.difference(cz), w, M, t, Gu, box)
    assert FACTOR_BASIS in first._cache
    diff = be.difference(first)
    for w, M, t, Gu, box in _shrinking_candidates(be, first, rng, (1.0, 0.9), fixed_box=True):
        fast, _ = be.candidate(diff, w, M, t, Gu, box)
        pre = be.minkowski_sum(be.affine_map(diff(w), M, t), np.zeros(n), Gu)
        _points_inside_exact(be, fast, pre, box, rng)
    lp = diff.ctx._hull.lp
    assert lp.big and lp.seed is not None
    assert np.count_nonzero(lp.seed == STATUS_BASIC) == lp.K.shape[0]


def _counting(cls, built: list):
    """``cls`` with each construction recorded in ``built``."""
    class Counted(cls):
        def __init__(self, *args, **kwargs):
            built.append(self)
            super().__init__(*args, **kwargs)

    return Counted


@pytest.mark.parametrize("objective", ["inf", "tracking", "interior"])
def test_controller_lp_reaches_cz_targets(rng, objective):
    be = ConstrainedZonotopeBackend()
    for rng_i, cz in cases(31, 30):
        n = cz.dim
        box = Box(-np.ones(2), np.ones(2))
        solver = be.step_solver(cz, box, objective, np.zeros(2))
        oracle = HRep(cz_points(cz))
        for i, target in enumerate(be.sample(cz, rng_i, 5)):
            M = rng_i.normal(size=(n, 2))
            u0 = rng_i.uniform(-1, 1, 2)
            y = target - M @ u0
            sol = solver.solve(y, M)
            if i == 0 and objective != "interior":  # the compiled path, from the slack basis
                assert solver.dense_counts == {"optimal": 1}
            assert sol is not None and sol.gauge <= 1 + 1e-7
            assert box.contains(sol.u, tol=1e-9)
            assert oracle.contains(y + M @ sol.u)
            if objective != "interior":
                assert np.abs(sol.u).max() <= np.abs(u0).max() + 1e-7  # min ||u - 0||_inf
        # a state from which the target is out of reach: no input, and a gauge above 1
        far = cz.c + 10 * (1 + np.abs(cz_points(cz) - cz.c).max()) * np.ones(n)
        assert solver.solve(far, np.zeros((n, 2))) is None
        assert solver.gauge(far, np.zeros((n, 2))) > 1


# ---------------------------------------------------------------------------------------------
# End to end on someone else's trajectory (the authors' group's Dubins data)
# ---------------------------------------------------------------------------------------------


@needs_external
@pytest.mark.parametrize("options", [{"max_generators": "none", "max_constraints": "none"},
                                     {"max_generators": 100, "max_constraints": 30}])
def test_dubins_external_end_to_end(options):
    from setreps.controller import TrackingController
    from setreps.recursion import BackwardOptions, backward_recursion
    from setreps.run import build_problem
    from setreps.simulate import rollouts

    study = external_study("dubins_xu_61")
    problem = build_problem(study)
    be = ConstrainedZonotopeBackend(size_offsets=[0, 0, 3], **options)
    res = backward_recursion(problem, be, BackwardOptions(int(study.backward["nsc_max"]),
                                                          study.backward["delta_sc"], progress=False))
    assert be.contains(res.sets[0], problem.traj.x[0])
    for k in (0, problem.N // 2):
        s = res.sets[k]
        assert s.is_centered and np.allclose(s.c, problem.traj.x[k], atol=1e-12)
        # the certified hull is an outer bound (LP duality plus a 1e-12 relative slack)
        assert res.state_box(k).contains_box(be.interval_hull(s), tol=1e-9)
    if options["max_generators"] != "none":
        assert all(st.complexity["generators"] <= 100 and st.complexity["constraints"] <= 30
                   for st in res.steps)
    report = rollouts(TrackingController(res, "affine", "inf"), 12, seed=3, initial="lambda0")
    summary = report.summary()
    assert summary["unsafe"] == 0 and summary["missed_target"] == 0 and summary["infeasible"] == 0


# ---------------------------------------------------------------------------------------------
# Long runs
# ---------------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("gamma", ["pinv", "lp"])
def test_difference_is_inner_long(gamma):
    assert sum(check_difference(rng, cz, gamma) for rng, cz in cases(100, SLOW_CASES)) >= SLOW_CASES // 3


@pytest.mark.slow
def test_intersection_is_exact_long():
    be = ConstrainedZonotopeBackend()
    for rng, cz in cases(101, SLOW_CASES, centered=True):
        check_intersection(rng, cz, be)


@pytest.mark.slow
@pytest.mark.parametrize("method", METHODS)
def test_reductions_are_inner_long(method):
    rng = np.random.default_rng(102)
    for i in range(SLOW_CASES):
        check_reduction(rng, reduction_case(rng, i, method), method)


def test_controller_lp_repairs_a_point_that_misses_by_rounding(rng, monkeypatch):
    """HiGHS's point misses the constraints by just over FEASIBILITY_TOL and its polish fails
    (thin targets far down a chain): the controller solves again instead of giving up, and the
    input it returns reaches the target."""
    from setreps.lp import FEASIBILITY_TOL

    be = ConstrainedZonotopeBackend()
    _, cz = next(iter(cases(32, 1)))
    n = cz.dim
    box = Box(-np.ones(2), np.ones(2))
    solver = be.step_solver(cz, box, "inf", np.zeros(2))
    oracle = HRep(cz_points(cz))
    real = solver._lp.solve

    def missing(y, M):  # the optimal point, moved off its rows by 1.01 FEASIBILITY_TOL
        res = real(y, M)
        x = res.x.copy()
        x[solver.il] += 1.01 * FEASIBILITY_TOL * np.abs(solver.d).max() / (np.abs(cz.G).sum() + 1.0)
        x[solver.iu] += 1.01 * FEASIBILITY_TOL * 10
        return res._replace(x=x, certified=False)

    monkeypatch.setattr(solver._lp, "solve", missing)
    monkeypatch.setattr(solver.model, "polish", lambda: None)
    for target in be.sample(cz, rng, 5):
        M = rng.normal(size=(n, 2))
        y = target - M @ rng.uniform(-0.5, 0.5, 2)
        assert solver._violation(missing(y, M).x, y, M) > FEASIBILITY_TOL
        sol = solver.solve(y, M)
        assert sol is not None and box.contains(sol.u, tol=1e-9)
        assert oracle.contains(y + M @ sol.u)


def test_default_reduction_bounds_the_complexity(rng, monkeypatch):
    """The default budgets are "auto" (bounded by the dimension); "none" is the unreduced
    variant, asked for explicitly. A recursion-shaped CZ past the budgets comes back within
    them by default (that the reductions are inner: ``test_reductions_are_inner``)."""
    import setreps_backends.constrained_zonotope.options as czm

    for name, value in (("AUTO_GENERATORS", 8), ("AUTO_GENERATORS_PER_DIM", 2),
                        ("AUTO_CONSTRAINTS", 2), ("AUTO_CONSTRAINTS_PER_DIM", 1)):
        monkeypatch.setattr(czm, name, value)
    cz = random_recursion_cz(rng, 3)
    for _ in range(3):  # grow it past the patched budgets
        reach = np.abs(cz.G).sum(axis=1)
        cz = cz.intersect_coordinates(np.arange(3), 0.7 * reach)
        cz = cz.minkowski_sum(np.zeros(3), 0.1 * rng.normal(size=(3, 2)))
    default = ConstrainedZonotopeBackend()
    gens, cons = czm.auto_budgets(3)
    assert default.budgets(3) == (gens, cons) == (8, 3)
    assert cz.num_constraints > cons
    out = default.reduce(cz)
    assert out.num_generators <= max(gens, 3 + out.num_constraints) and out.num_constraints <= cons
    unreduced = ConstrainedZonotopeBackend(max_generators="none", max_constraints="none")
    assert unreduced.budgets(3) == (None, None)
    assert unreduced.reduce(cz).num_constraints > cons
    with pytest.raises(StudyFileError,
                       match=r"max_generators = 'few': expected an integer >= 0 or one of \['auto', 'none', None\]"):
        ConstrainedZonotopeBackend(max_generators="few")


def test_elimination_keeps_a_row_whose_slack_the_lp_cannot_hold():
    """A private slack whose coefficient is below what HiGHS keeps (1e-12) makes the activity LP
    unbounded: the row stays (no certificate), instead of a SolverError stopping the chain (the
    7- and 12-state library studies)."""
    G = np.array([[1.0, 0.0, 0.5, 0.0], [0.0, 1.0, 0.5, 0.0]])
    cz = ConstrainedZonotope(np.zeros(2), G, np.array([[1.0, -1.0, 0.3, 1e-12]]), np.zeros(1))
    assert czr.private_slacks(cz).tolist() == [3]
    out = czr.eliminate_private(cz, 1)
    assert out.num_constraints == 1
    assert_inside(cz_points(out), HRep(cz_points(cz)), "elimination with an unheld slack")


def test_a_ranking_certificate_decides_only_without_the_rows_freed_since():
    """``eliminate_private`` reuses a ranking-pass certificate max |xi_s| <= coef^T u only if
    coef vanishes on every slack freed since (the certificate uses neither their rows nor
    their bounds) and coef^T u is within the cap at the current bounds u."""
    coef = np.array([0.3, 0.0, 0.4, 0.2])
    u = np.ones(4)
    assert czr._still_implied(coef, np.array([1]), u, 0.95)
    assert not czr._still_implied(coef, np.array([2]), u, 0.95)  # uses the freed slack's row
    assert not czr._still_implied(coef, np.array([1]), u, 0.85)  # above the cap
    assert czr._still_implied(coef, np.array([1]), np.array([1.0, 1.0, 0.5, 1.0]), 0.85)  # shrunk bounds
    assert not czr._still_implied(None, np.array([], int), u, 10.0)  # no certificate
