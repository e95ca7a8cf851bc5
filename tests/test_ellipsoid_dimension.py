"""Ellipsoid backend above VERTEX_MAX_DIM (docs/operators.md#ellipsoid-dimension): the certified
O(n^3) bounds that replace the 2^(n-1) vertex sign patterns are inner, checked against every
vertex of the box with the test's own factor (n = 13..15, 2^n vertices), are below the exact
maxima computed here by enumeration, and leave n <= VERTEX_MAX_DIM exactly as the enumeration
has it."""

from __future__ import annotations

import numpy as np
import pytest

from setreps_backends import ellipsoid as ell
from setreps_backends import ellipsoid_kernels as kern
from setreps_backends import ellipsoid_ops as ops
from setreps_backends import ellipsoid_sets as sets
from setreps_backends.ellipsoid import Ellipsoid, EllipsoidBackend
from setreps.testing import check_backend
from tests.oracles import box_vertices
from tests.test_ellipsoid import directions, random_factor, support

DIMS = (13, 14, 15)
#: Membership slack of the oracle (on the gauge).
TOL = 1e-9


def vertex_gauges(q: np.ndarray, G: np.ndarray, points: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(points, 2^n): ||G^{-1}(z + v - q)|| for every point z and every vertex v of [-w, w],
    with the test's own factor G (||a + b||^2 = ||a||^2 + 2 a.b + ||b||^2, all pairs at once)."""
    A = np.linalg.solve(G, (points - q).T).T
    B = np.linalg.solve(G, box_vertices(w).T).T
    sq = (A**2).sum(axis=1)[:, None] + 2.0 * A @ B.T + (B**2).sum(axis=1)[None, :]
    return np.sqrt(np.maximum(sq, 0.0))


def exact_scale(E: Ellipsoid, w: np.ndarray) -> float:
    """1 - max over the box's vertices of ||L^{-1} v||, by enumeration."""
    return float(ops.vertex_scales(E.Linv, w[None, :], ops.orthant_signs(E.dim).T)[0])


def cases(seed: int, count: int, dims: tuple[int, ...] = DIMS, fractions: tuple[float, ...] = (0.05, 0.2, 0.4)):
    """(rng, q, G, E, w): E = q + G B2 (kinds 'random' and 'thin') and a box [-w, w] of random
    shape scaled to a fraction (drawn from ``fractions``) of the largest one of that shape that
    fits: the exact homothetic scale is 1 - fraction."""
    rng = np.random.default_rng(seed)
    for i in range(count):
        n = dims[i % len(dims)]
        G = random_factor(rng, n, ("random", "thin")[i % 2])
        q = rng.normal(size=n)
        E = Ellipsoid.from_factor(q, G)
        w = rng.uniform(0.05, 1.0, size=n)
        w *= rng.choice(fractions) / (1.0 - exact_scale(E, w))
        yield rng, q, G, E, w


# ---------------------------------------------------------------------------------------------
# the bound
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [2, 5, 8])
def test_vertex_bound_is_above_the_maximum(n):
    """vertex_bound >= max_sigma sigma^T diag(w) P diag(w) sigma (brute force), zeros in w
    included; exact for a diagonal P with equal weights (both bounds meet there)."""
    rng = np.random.default_rng(n)
    signs = box_vertices(np.ones(n))
    for i in range(40):
        F = rng.normal(size=(n, n)) * rng.uniform(0.1, 3.0, size=n)
        P = F.T @ F if i % 4 else np.diag(rng.uniform(0.1, 2.0, size=n))
        W = rng.uniform(0.0, 2.0, size=(3, n))
        W[1, rng.integers(n)] = 0.0
        W[2, : n // 2] = 0.0
        exact = np.einsum("vi,kij,vj->kv", signs, W[:, :, None] * P * W[:, None, :], signs).max(axis=1)
        assert np.all(ops.vertex_bound(P, W) >= exact)
    D = np.diag(rng.uniform(0.1, 2.0, size=n))
    W = np.ones((1, n))
    np.testing.assert_allclose(ops.vertex_bound(D, W), np.trace(D), rtol=1e-12)


def test_bound_scale_is_below_the_exact_one_and_positive():
    """Above VERTEX_MAX_DIM homothetic_scales is at most the exact scale (so its homothet is
    inside the exact one), and positive wherever the exact shrink leaves at least 0.75: the
    entrywise bound is at most (sum_i |w_i| ||L^{-1} e_i||)^2 <= n trace M <= n max_v ||L^{-1} v||^2,
    so 1 - s grows by at most a factor sqrt(n) < 4."""
    positive = 0
    for _, _, _, E, w in cases(1, 18):
        s = ops.homothetic_scales(E.Linv, w[None, :])[0]
        exact = exact_scale(E, w)
        assert s <= exact
        assert 1.0 - s <= np.sqrt(E.dim) * (1.0 - exact) * (1.0 + 1e-9)
        if exact >= 0.75:
            assert 0.0 < s
            positive += 1
    assert positive >= 6
    # a ball minus a box: sum_ij |M_ij| = sum w_i^2 is the exact maximum
    n = 14
    E = Ellipsoid(np.zeros(n), np.eye(n))
    w = np.linspace(0.01, 0.1, n)
    s = ops.homothetic_scales(E.Linv, w[None, :])[0]
    assert exact_scale(E, w) - 1e-12 <= s <= exact_scale(E, w)


# ---------------------------------------------------------------------------------------------
# the operators, against every vertex
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("final", [False, True])
def test_difference_above_the_dimension_is_inner(final):
    """z + v in E for sampled points z of the backend's E minus the box and every vertex v of
    the box, the support functions add up, and the batched empty test agrees. With ``final``
    the refinement is the certified family, with or without ``sdp``."""
    be = EllipsoidBackend()
    found = 0
    for rng, q, G, E, w in cases(2 + final, 9):
        d = be.difference(E)
        out = d(w, final=final)
        assert d.empty(w[None, :])[0] == (out is None)
        if out is None:
            continue
        found += 1
        np.testing.assert_allclose(out.q, q)
        assert vertex_gauges(q, G, be.sample(out, rng, 40), w).max() <= 1.0 + TOL
        dirs = directions(rng, E.dim, 200)
        lhs = out.support(dirs) + np.abs(dirs) @ w
        assert np.all(lhs <= support(q, G, dirs) + TOL * np.linalg.norm(dirs @ G, axis=1))
        if final:  # the refinement: the certified family, never below the homothet, also with sdp
            assert out.log_det_factor >= d(w).log_det_factor
            np.testing.assert_array_equal(EllipsoidBackend(sdp=True).difference(E)(w, final=True).L, out.L)
    assert found >= 6
    if final:
        assert be.stats["difference_family_certificate_used"] >= 1
        assert not any(k.startswith("difference_family_") and "certificate" not in k for k in be.stats)


def test_certified_family_catches_an_outer_member(monkeypatch):
    """A family member inflated on purpose fails the certificate at t = 1 and is shrunk until it
    passes; the result is inner on every vertex. Any factor is shrunk into the ball (K = 2 L^{-1} L:
    E' = q + 2 t L B2); nothing passes when the box alone does not fit (t = 0)."""
    be = EllipsoidBackend()
    honest = ops.cauchy_schwarz_difference
    monkeypatch.setattr(ell, "cauchy_schwarz_difference",
                        lambda G: honest(G)._replace(factor=1.05 * honest(G).factor))
    rng, q, G, E, w = next(cases(4, 1, fractions=(0.2,)))
    out = be.difference(E)(w, final=True)
    assert be.stats["difference_family_certificate_shrunk"] >= 1
    assert vertex_gauges(q, G, be.sample(out, rng, 40), w).max() <= 1.0 + TOL
    generators = E.Linv * w
    member = honest(generators)
    limit = 1.0 - ops.CONTAINMENT_MARGIN
    assert 1.0 - 1e-6 < ops.certified_family_scale(member.factor, generators, member, limit) < 1.0
    t = ops.certified_family_scale(2.0 * np.eye(E.dim), generators, member, limit)
    assert 0.0 < t < 0.5
    points = q + 2.0 * t * be.sample(Ellipsoid(np.zeros(E.dim), np.eye(E.dim)), rng, 40) @ E.L.T
    assert vertex_gauges(q, G, points, w).max() <= limit + TOL
    reach = 1.0 - exact_scale(E, w)  # the box alone reaches this gauge
    assert ops.certified_family_scale(member.factor, generators, member, 0.9 * reach) == 0.0


def test_inscribed_radius_above_the_dimension_is_a_lower_bound():
    """The 2^n vertices of x + rho [-1, 1]^n are in E (about the centre and off it), rho is at
    most the exact radius (enumeration) and at least the triangle-inequality bound
    (1 - ||a||) / B with B = sqrt(vertex_bound), itself within sqrt(n) of the exact
    max_sigma ||L^{-1} sigma||; exact_inscribed_radius is None (the base class's answer for a
    backend without an exact one in n > 4)."""
    be = EllipsoidBackend()
    for rng, q, G, E, _ in cases(5, 6):
        n = E.dim
        B_exact = np.sqrt(((E.Linv @ box_vertices(np.ones(n)).T) ** 2).sum(axis=0)).max()
        B = np.sqrt(ops.vertex_bound(E.Linv.T @ E.Linv, np.ones((1, n)))[0])
        assert B_exact <= B <= np.sqrt(n) * B_exact * (1.0 + 1e-9)
        for x in (q, q + 0.3 * G @ rng.uniform(-1, 1, size=n) / np.sqrt(n)):
            rho = be.inscribed_radius(E, x)
            a = E.Linv @ (x - q)
            exact = kern.box_radius(E.Linv, a, ops.orthant_signs(n, half=False))
            assert 0.0 < (1.0 - np.linalg.norm(a)) / B * (1 - 1e-11) <= rho <= exact
            assert vertex_gauges(q, G, x[None, :], np.full(n, rho)).max() <= 1.0 + TOL
        assert be.size(E) == be.inscribed_radius(E, q)
        assert be.exact_inscribed_radius(E, q) is None
    assert be.inscribed_radius(E, q + 10 * G[:, 0]) == 0.0


# ---------------------------------------------------------------------------------------------
# n <= VERTEX_MAX_DIM: the enumeration, as it is
# ---------------------------------------------------------------------------------------------


def test_up_to_the_dimension_the_enumeration_is_unchanged(monkeypatch):
    """At n = VERTEX_MAX_DIM the operators give bit-identical results to the sign-pattern
    functions called on the explicit patterns, and no bound is ever called."""
    def refuse(*args, **kwargs):
        raise AssertionError("a bound was used at n <= VERTEX_MAX_DIM")

    monkeypatch.setattr(ops, "vertex_bound", refuse)
    monkeypatch.setattr(ell, "certified_family_scale", refuse)
    monkeypatch.setattr(sets, "inscribed_radius_bound", refuse)
    n = ops.VERTEX_MAX_DIM
    be = EllipsoidBackend()
    for rng, q, G, E, w in cases(6, 4, dims=(n,)):
        W = w[None, :] * rng.uniform(0.5, 1.5, size=(5, 1))
        np.testing.assert_array_equal(ops.homothetic_scales(E.Linv, W),
                                      ops.vertex_scales(E.Linv, W, ops.orthant_signs(n).T))
        for x in (q, q + 0.3 * G @ rng.uniform(-1, 1, size=n) / np.sqrt(n)):
            a = E.Linv @ (x - q)
            want = kern.box_radius(E.Linv, a, ops.orthant_signs(n, half=not np.any(a)))
            assert be.inscribed_radius(E, x) == want == be.exact_inscribed_radius(E, x)
        out = be.difference(E)(w, final=True)
        assert out is not None
    assert be.stats["difference_family_used"] >= 1
    assert not any("certificate" in k for k in be.stats)


def test_conformance_kit_above_the_dimension():
    """The public conformance kit on the ellipsoid backend at n = 13 (its difference checks
    enumerate the 2^13 vertices)."""
    report = check_backend(EllipsoidBackend(), dims=(ops.VERTEX_MAX_DIM + 1,), cases=4)
    assert report.checks["difference"] == 4 and report.checks["size"] == 4
