"""The H-polytope backend's fused candidate of eq. (13): the outer size bound, the early
rejection of candidates Algorithm 1 rejects anyway (an inner set, below the best size), the
exact size without the Minkowski sum (``candidate_size``), and Algorithm 1's choices, which
neither may change."""

from __future__ import annotations

import numpy as np
import pytest

from setreps.backend import CallableDifference, SetBackend
from setreps.boxes import Box
from setreps_backends.hpolytope import VERIFY_TOL, HPolytopeBackend
from setreps_backends.hpolytope.step import PolytopeStepDifference, outer_size
from tests.test_hpolytope import _generators, inside, recursion_shaped


def _step(rng: np.random.Generator, n: int):
    """A minuend, w_bar, A_k^{-1}, t, input generators and a box about the image's centre."""
    S = recursion_shaped(rng, n)
    w = 0.2 * S.inscribed_radius(S.center()) * rng.uniform(0.2, 1.0, size=n)
    A_inv = np.eye(n) + 0.3 * rng.normal(size=(n, n))
    t = rng.normal(size=n)
    G = 0.3 * rng.normal(size=(n, 2))
    c = A_inv @ S.center() + t
    box = Box.from_center_radius(c, rng.uniform(0.3, 1.2, size=n) * S.hull_radius())
    return S, w, A_inv, t, G, box


def _composition(be: HPolytopeBackend, S, w, A_inv, t, G, box):
    return SetBackend.candidate(be, CallableDifference(be.difference(S)), w, A_inv, t, G, box)


@pytest.mark.parametrize("seed", range(12))
def test_outer_size_bounds_the_size_of_the_exact_step(seed):
    """size(R_k) <= outer_size for R_k = (image + <0, G>) intersect box (the composition,
    exact), and the exact inscribed box about R_k's centre (the oracle: the largest rho with
    every corner of c + rho [-1, 1]^n in R_k) is no larger either."""
    rng = np.random.default_rng(seed)
    n = 2 + seed % 2
    be = HPolytopeBackend()
    S, w, A_inv, t, G, box = _step(rng, n)
    rset, phi = _composition(be, S, w, A_inv, t, G, box)
    assert rset is not None
    c = rset.center()
    bound = outer_size(be.affine_map(phi, A_inv, t), G, box, c)
    assert be.size(rset) <= bound * (1 + 1e-12)
    corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * n)).reshape(n, -1).T
    beyond = bound * (1 + 1e-6)
    assert not inside(rset, c + beyond * corners, tol=0.0).all(), "a box beyond the bound fits in R_k"


@pytest.mark.parametrize("seed", range(12))
def test_candidate_is_the_composition_until_a_rejection_and_then_inner_below_the_best(seed):
    """With best = -inf the fused candidate returns the composition's R_k (same rows); with a
    best size above the bound it returns a subset of R_k (sampled points and vertices in the
    composition's H-polytope) whose size is below the best, and Phi is the difference's."""
    rng = np.random.default_rng(100 + seed)
    n = 2 + seed % 2
    be = HPolytopeBackend()
    S, w, A_inv, t, G, box = _step(rng, n)
    exact, phi_c = _composition(be, S, w, A_inv, t, G, box)
    difference = be.difference(S)
    assert isinstance(difference, PolytopeStepDifference)
    full, phi = be.candidate(difference, w, A_inv, t, G, box)
    np.testing.assert_array_equal(full.H, exact.H)
    np.testing.assert_allclose(full.h, exact.h, rtol=0, atol=1e-12)
    assert difference.best == be.size(full)
    bound = outer_size(be.affine_map(phi, A_inv, t), G, box, full.center())
    difference.best = 2.0 * bound
    inner, phi2 = be.candidate(difference, w, A_inv, t, G, box)
    np.testing.assert_array_equal(phi2.h, phi_c.h)
    assert be.size(inner) < difference.best
    assert inside(exact, inner.vertices).all()
    assert inside(exact, be.sample(inner, rng, 200)).all()
    assert difference.best == 2.0 * bound, "a rejected candidate does not raise the best size"


def test_candidate_with_another_step_difference_is_the_composition():
    rng = np.random.default_rng(7)
    be = HPolytopeBackend()
    S, w, A_inv, t, G, box = _step(rng, 3)
    fused, _ = be.candidate(CallableDifference(be.difference(S)), w, A_inv, t, G, box)
    exact, _ = _composition(be, S, w, A_inv, t, G, box)
    np.testing.assert_array_equal(fused.H, exact.H)
    np.testing.assert_array_equal(fused.h, exact.h)


GENERATOR_KINDS = ("random", "facet_parallel", "near_parallel_pair", "zero", "single")


@pytest.mark.parametrize("seed", range(20))
def test_candidate_size_is_the_size_of_the_composition(seed):
    """candidate_size, from Phi's vertices alone, is size(R_k) of the composition, for
    1-D, 2-D and 3-D steps, boxes that cut the sum or not, and generators parallel to a facet,
    nearly parallel to each other, zero or single: never below it (beyond rounding), and above
    it by at most the certificate's inward move of the sum's rows (VERIFY_TOL, scaled by the
    hull radius; about 1e-9 relative for nearly parallel generators, 1e-12 otherwise)."""
    rng = np.random.default_rng(300 + seed)
    n = 1 if seed == 19 else 2 + seed % 2
    be = HPolytopeBackend()
    S, w, A_inv, t, _, box = _step(rng, n)
    image = be.affine_map(S, A_inv, t)
    G = _generators(rng, image, GENERATOR_KINDS[(seed // 2) % len(GENERATOR_KINDS)])
    box = Box.from_center_radius(box.center, box.radius * (3.0 if seed % 4 == 3 else 1.0))  # some boxes do not cut
    rset, _ = _composition(be, S, w, A_inv, t, G, box)
    got = be.candidate_size(be.difference(S), w, A_inv, t, G, box)
    assert rset is not None and got is not None
    size = be.size(rset)
    assert size <= got * (1 + 1e-12)
    assert got - size <= 2 * VERIFY_TOL * rset.hull_radius().max()


def test_candidate_size_is_zero_for_an_empty_difference_and_unknown_where_it_cannot_tell():
    """0.0 where Phi is empty; None (Algorithm 1 builds the candidate) in 4-D, where partial
    sums are capped (three generators with a cap: the set is inner, smaller than the exact
    size) and with another StepDifference."""
    rng = np.random.default_rng(11)
    be = HPolytopeBackend()
    S, w, A_inv, t, G, box = _step(rng, 3)
    wide = 10.0 * S.hull_radius()
    assert be.candidate_size(be.difference(S), wide, A_inv, t, G, box) == 0.0
    assert be.candidate_size(CallableDifference(be.difference(S)), w, A_inv, t, G, box) is None
    capped = HPolytopeBackend(max_vertices=200, max_facets=100)
    assert capped.candidate_size(capped.difference(S), w, A_inv, t, G, box) is not None  # two generators: exact
    G3 = np.column_stack([G, 0.1 * rng.normal(size=3)])
    assert capped.candidate_size(capped.difference(S), w, A_inv, t, G3, box) is None
    S4, w4, A4, t4, G4, box4 = _step(rng, 4)
    assert be.candidate_size(be.difference(S4), w4, A4, t4, G4, box4) is None


def test_algorithm_1_chooses_the_same_candidates_with_the_early_rejection(dubins_study):
    """The first steps of the Dubins recursion: Algorithm 1 (``optimized_boxes``) with the
    fused candidate and ``candidate_size`` (only the chosen candidate is built) chooses the
    same box with the same set as with the composition for every candidate (a backend whose
    difference is a plain StepDifference)."""
    from setreps.recursion import CandidateErrorBoxes, optimized_boxes
    from setreps.run import backward_options, build_problem

    class Composed(HPolytopeBackend):
        def difference(self, minuend):
            return CallableDifference(super().difference(minuend))

    class Counted(HPolytopeBackend):
        built = 0

        def candidate(self, *args, **kwargs):
            Counted.built += 1
            return super().candidate(*args, **kwargs)

    prob = build_problem(dubins_study)
    factors = backward_options(dubins_study, progress=False).factors(prob.system.n + prob.system.m)
    fused_be, composed_be = Counted(), Composed()
    lam = fused_be.from_box(prob.tubes.state_box(prob.N))
    for k in range(prob.N - 1, prob.N - 5, -1):
        got = optimized_boxes(fused_be, prob, k, lam, factors, CandidateErrorBoxes(prob, factors, steps=1))
        want = optimized_boxes(composed_be, prob, k, lam, factors, CandidateErrorBoxes(prob, factors, steps=1))
        assert got[0] == want[0] and got[5] == want[5] and got[6] == want[6]
        np.testing.assert_array_equal(got[1].H, want[1].H)
        np.testing.assert_array_equal(got[1].h, want[1].h)
        lam = fused_be.reduce(got[1])
    assert Counted.built == 4, "with candidate_size only the chosen candidate of each step is built"


@pytest.mark.parametrize("seed", range(6))
def test_tight_pairs_hold_every_pair_of_facets_that_share_an_edge(seed):
    """``exact_size`` needs, in 3-D, every pair of facets meeting at an edge among qhull's
    tight pairs (else a facet normal of the sum is missed and the size is too large): checked
    against the edges of the checked enumeration (two facets sharing two vertices), on
    Lambda_k-like sets and on an octahedron cut at x = +-r only: four facets at each remaining
    vertex of the octahedron, three at each vertex of the cut (qhull's dual facets of two
    sizes)."""
    from itertools import product

    from setreps_backends.hpolytope import HPolytope, scaled_rows
    from setreps_backends.hpolytope.vertices import qhull_vertices_and_pairs

    rng = np.random.default_rng(seed)
    if seed % 2:
        H = np.array(list(product((-1.0, 1.0), repeat=3)))
        H = np.vstack([H, np.eye(3), -np.eye(3)])
        r = rng.uniform(0.5, 0.9)
        P = HPolytope(H, np.r_[np.ones(8), r, 1.5, 1.5, r, 1.5, 1.5], np.zeros(3), np.ones(3))
    else:
        P = recursion_shaped(rng, 3)
    _, _, A, b = scaled_rows(P)
    Z, pairs = qhull_vertices_and_pairs(A, b)
    assert len(Z) and np.all(pairs[:, 0] < pairs[:, 1])
    listed = {tuple(p) for p in pairs.tolist()}
    vr = P.vrep
    facets = np.flatnonzero(vr.keep)
    shared = vr.incidence[facets].astype(int) @ vr.incidence[facets].T.astype(int)
    edges = [(int(facets[i]), int(facets[j])) for i, j in zip(*np.nonzero(np.triu(shared, 1) >= 2))]
    assert edges and all(e in listed for e in edges)


@pytest.mark.parametrize("seed", range(10))
def test_support_bases_give_the_exact_support_or_nothing(seed):
    """A basis kept from one offset vector gives, for perturbed offsets, either None or the
    support an LP computes (weak duality with a primal-feasible vertex): small perturbations
    keep the vertex, large ones move it (None, or the new vertex's support if it holds)."""
    from scipy.optimize import linprog

    from setreps_backends.hpolytope.step import SupportBases

    rng = np.random.default_rng(500 + seed)
    n = 3
    R = rng.normal(size=(40, n))
    R /= np.linalg.norm(R, axis=1)[:, None]
    r0 = rng.uniform(0.5, 1.0, size=len(R))
    d = rng.normal(size=n)

    def support(r):
        res = linprog(-d, A_ub=R, b_ub=r, bounds=[(None, None)] * n, method="highs")
        assert res.status == 0
        return -res.fun, res.x

    bases = SupportBases()
    H = R
    R = bases.image_rows(H, np.eye(n))  # the image of rows H under the identity: H
    assert bases.lookup(r0, d, 1.0) is None  # nothing kept yet
    h0, v0 = support(r0)
    bases.record(r0, d, v0, 1.0)
    assert bases.lookup(r0, d, 1.0) == pytest.approx(h0, abs=1e-9)
    hits = 0
    for size in (1e-6, 1e-3, 0.1, 0.3):
        r = r0 + size * rng.uniform(-1.0, 1.0, size=len(R))
        got = bases.lookup(r, d, 1.0)
        if got is not None:
            hits += 1
            assert got == pytest.approx(support(r)[0], abs=1e-9)
    assert hits >= 1, "the smallest perturbation keeps the vertex"
    assert bases.image_rows(H, np.eye(n)) is R, "the same rows: computed once"
    bases.image_rows(R[::-1].copy(), np.eye(n))  # other rows
    assert bases.lookup(r0, d, 1.0) is None, "other rows: the kept bases are dropped"


@pytest.mark.parametrize("all_pairs", [True, False])
def test_candidate_size_over_a_step_is_the_size_of_the_composition(all_pairs, monkeypatch):
    """Many candidates of one step (growing w_bar and input boxes) share the step's support
    bases: each candidate_size is still the composition's size, with every row pair or with
    qhull's tight pairs (ALL_PAIRS_MAX_ROWS = 0)."""
    import setreps_backends.hpolytope.step as step

    if not all_pairs:
        monkeypatch.setattr(step, "ALL_PAIRS_MAX_ROWS", 0)
    rng = np.random.default_rng(42)
    be = HPolytopeBackend()
    S, w, A_inv, t, G, box = _step(rng, 3)
    difference = be.difference(S)
    for scale in np.linspace(0.2, 1.0, 9):
        rset, _ = _composition(be, S, scale * w, A_inv, t, scale * G, box)
        got = be.candidate_size(difference, scale * w, A_inv, t, scale * G, box)
        assert rset is not None and got is not None
        size = be.size(rset)
        assert size <= got * (1 + 1e-12)
        assert got - size <= 2 * VERIFY_TOL * rset.hull_radius().max()
    assert difference.supports.bases, "the step kept a vertex basis"
