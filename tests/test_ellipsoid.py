"""Ellipsoid backend: soundness of every inner operator against its defining property with an
independent oracle (the test's own generating factor G of E = q + G B2, BVLS and cvxpy for
decompositions and the controller), exactness of the exact operations both ways, near-
degenerate cases, and the recursion + controller end to end on the external Dubins data."""

from __future__ import annotations

from math import pi

import cvxpy as cp
import numpy as np
import pytest
from scipy.optimize import lsq_linear

from setreps_backends import ellipsoid_ops as ops
from setreps_backends.ellipsoid import Ellipsoid, EllipsoidBackend, Parallelotope
from setreps.backend import check_contract
from setreps.boxes import Box
from setreps.controller import TrackingController
from setreps.errors import ContractError, InputError, NonFiniteError, ShapeError, StudyFileError
from setreps.recursion import BackwardOptions, backward_recursion
from setreps.registry import get_backend
from setreps.simulate import rollouts
from tests.oracles import box_vertices

CASES = 200
#: Membership slack of the oracle (relative, on the gauge).
TOL = 1e-9
KINDS = ["random", "thin", "very_thin", "tiny"]


def random_factor(rng: np.random.Generator, n: int, kind: str) -> np.ndarray:
    """An invertible G; E = q + G B2. 'thin': one axis 1e-3 of the others, 'very_thin': 1e-6
    along a rotated axis, 'tiny': everything 1e-6."""
    G = rng.normal(size=(n, n)) + 0.5 * np.eye(n)
    U, _, Vt = np.linalg.svd(G)
    sig = rng.uniform(0.3, 2.0, size=n)
    if kind == "thin":
        sig[-1] *= 1e-3
    elif kind == "very_thin":
        sig[-1] *= 1e-6
    elif kind == "tiny":
        sig *= 1e-6
    return (U * sig) @ Vt


def cases(seed: int, count: int = CASES, dims=(2, 3)):
    rng = np.random.default_rng(seed)
    for i in range(count):
        n = dims[i % len(dims)]
        G = random_factor(rng, n, KINDS[i % len(KINDS)])
        q = rng.normal(size=n)
        yield rng, q, G, Ellipsoid.from_factor(q, G)


def oracle_gauge(q: np.ndarray, G: np.ndarray, x: np.ndarray) -> np.ndarray:
    """||G^{-1}(x - q)|| with the test's own factor (independent of the backend's L)."""
    return np.linalg.norm(np.linalg.solve(G, (np.atleast_2d(x) - q).T), axis=0)


def support(q: np.ndarray, G: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    return dirs @ q + np.linalg.norm(dirs @ G, axis=1)


def directions(rng: np.random.Generator, n: int, count: int = 400) -> np.ndarray:
    d = rng.normal(size=(count, n))
    return np.vstack([d / np.linalg.norm(d, axis=1, keepdims=True), np.eye(n), -np.eye(n)])


def subtrahend(rng: np.random.Generator, E: Ellipsoid) -> np.ndarray:
    """A box radius w: random shape, scaled to a random fraction of the largest cube that fits
    (tiny boxes included)."""
    w = rng.uniform(0.05, 1.0, size=E.dim)
    fit = 1.0 / np.sqrt(((E.Linv * w) @ ops.orthant_signs(E.dim).T) ** 2).sum(axis=0).max()
    w = w * fit * rng.choice([1e-9, 0.3, 0.9, 0.999, 1.2])
    if rng.uniform() < 0.3:  # one-ulp radii standing for exact zeros (as the core produces)
        w[rng.integers(E.dim)] = rng.choice([5e-324, 1e-300, 0.0])
    return w


@pytest.fixture(scope="module")
def be():
    return EllipsoidBackend()


# ---------------------------------------------------------------------------------------------
# exact operations
# ---------------------------------------------------------------------------------------------


def test_contract_registry_and_options():
    b = get_backend("ellipsoid")
    assert isinstance(b, EllipsoidBackend) and check_contract(b) is b
    assert b.refines_final
    with pytest.raises(StudyFileError, match="solver"):
        EllipsoidBackend(solver="ECOS")
    with pytest.raises(StudyFileError, match="unknown option"):
        EllipsoidBackend(order=3)


def test_conformance_kit():
    from setreps.testing import check_backend

    report = check_backend(EllipsoidBackend(), dims=(2, 3, 6), cases=8)
    assert report.checks["difference"] == 24


def test_construction_and_bad_input():
    Q = np.array([[4.0, 1.0], [1.0, 2.0]])
    E = Ellipsoid([1.0, 2.0], Q)
    np.testing.assert_allclose(E.L @ E.L.T, Q, rtol=1e-14)
    assert np.allclose(np.triu(E.L, 1), 0) and np.all(np.diag(E.L) > 0)
    F = Ellipsoid.from_factor([1.0, 2.0], E.L @ np.array([[0.0, 1.0], [-1.0, 0.0]]))  # any root
    np.testing.assert_allclose(F.L, E.L, rtol=1e-13, atol=1e-15)
    with pytest.raises(InputError, match="symmetric"):
        Ellipsoid(np.zeros(2), np.array([[1.0, 0.5], [0.0, 1.0]]))
    with pytest.raises(InputError, match="positive definite"):
        Ellipsoid(np.zeros(2), np.diag([1.0, -1.0]))
    with pytest.raises(InputError, match="rank deficient"):
        Ellipsoid.from_factor(np.zeros(2), np.array([[1.0, 2.0], [2.0, 4.0]]))
    with pytest.raises(InputError, match="rank deficient"):
        Parallelotope(np.zeros(2), np.array([[1.0, 1.0], [1.0, 1.0]]))
    with pytest.raises(ShapeError):
        Ellipsoid(np.zeros(3), np.eye(2))
    with pytest.raises(NonFiniteError):
        Ellipsoid(np.array([0.0, np.nan]), np.eye(2))
    with pytest.raises(ShapeError, match="need"):
        EllipsoidBackend().from_arrays({"c": np.zeros(2)})
    with pytest.raises(InputError, match="full-dimensional"):
        EllipsoidBackend().from_box(Box([0, 0], [1, 0]))
    with pytest.raises(ContractError, match="co-centred"):
        EllipsoidBackend().intersect_box(E, Box([10, 10], [11, 11]))


def test_affine_map_support_membership_hull_are_exact(be):
    for rng, q, G, E in cases(1, 60):
        n = E.dim
        M = rng.normal(size=(n, n)) + 2 * np.eye(n)
        t = rng.normal(size=n)
        img = be.affine_map(E, M, t)
        x = q + (rng.normal(size=(50, n)) * rng.uniform(0.2, 2.0, size=(50, 1))) @ G.T
        # both ways: gauge of M x + t in the image equals gauge of x in E (inside and outside)
        np.testing.assert_allclose(img.gauge(x @ M.T + t), oracle_gauge(q, G, x), rtol=1e-7)
        dirs = directions(rng, n)
        h = E.support(dirs)
        np.testing.assert_allclose(h, support(q, G, dirs), rtol=1e-12, atol=1e-12 * np.abs(q).max())
        np.testing.assert_allclose([be.support(E, d) for d in dirs[:5]], h[:5], rtol=1e-12, atol=1e-15)
        P = Parallelotope(q, G)
        verts = q + box_vertices(np.ones(n)) @ G.T
        np.testing.assert_allclose([be.support(P, d) for d in dirs[:5]], (verts @ dirs[:5].T).max(axis=0),
                                   rtol=1e-12)
        pts = be.sample(E, rng, 100)
        assert np.all(oracle_gauge(q, G, pts) <= 1 + TOL)
        np.testing.assert_allclose(oracle_gauge(q, G, pts[:50]), 1.0, rtol=1e-7)  # boundary half
        assert np.all(pts @ dirs.T <= h + 1e-9 * (1 + np.abs(h)))
        # the support is attained: argmax point q + Q l / sqrt(l^T Q l) lies in E
        Ql = dirs @ (G @ G.T)
        arg = q + Ql / np.sqrt((Ql * dirs).sum(axis=1))[:, None]
        assert np.all(oracle_gauge(q, G, arg) <= 1 + 1e-7)
        hull = be.interval_hull(E)
        np.testing.assert_allclose(hull.hi, support(q, G, np.eye(n)), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(hull.lo, -support(q, G, -np.eye(n)), rtol=1e-12, atol=1e-15)
        inside = oracle_gauge(q, G, x) <= 1
        got = np.array([be.contains(E, p, tol=0) for p in x])
        assert (got == inside).mean() >= 0.98  # points at gauge 1 +- 1e-16 may differ


def test_volume_projection_roundtrip(be, rng):
    E = Ellipsoid.from_factor([1.0, -1.0], np.array([[2.0, 0.3], [0.1, 0.5]]))
    np.testing.assert_allclose(be.volume(E), pi * abs(np.linalg.det(E.L)), rtol=1e-13)
    E3 = Ellipsoid.from_factor([0.0, 1.0, 2.0], random_factor(rng, 3, "random"))
    np.testing.assert_allclose(be.volume(E3), 4 / 3 * pi * abs(np.linalg.det(E3.L)), rtol=1e-13)
    poly = be.project(E3, (0, 2))
    P = E3.Q[np.ix_([0, 2], [0, 2])]
    # exact projection: every vertex is on the boundary of E(q_P, P Q P^T) ...
    d = poly - E3.q[[0, 2]]
    np.testing.assert_allclose(np.einsum("ij,ij->i", d, np.linalg.solve(P, d.T).T), 1.0, rtol=1e-10)
    # ... and is the projection of a point of E3 (the lift x = q + Q P^T P^{-1} d)
    lift = E3.q + d @ np.linalg.solve(P, E3.Q[[0, 2]]).copy()
    assert np.all(E3.gauge(lift) <= 1 + 1e-10)
    np.testing.assert_allclose(lift[:, [0, 2]], poly, atol=1e-12)
    # projected samples are inside the projected ellipse (the polygon is inscribed)
    s = be.sample(E3, rng, 200)[:, [0, 2]] - E3.q[[0, 2]]
    assert np.all(np.einsum("ij,ij->i", s, np.linalg.solve(P, s.T).T) <= 1 + 1e-9)
    for s_ in (E3, be.from_box(Box([0, 0, 0], [1, 2, 3]))):
        back = be.from_arrays(be.to_arrays(s_))
        np.testing.assert_array_equal(be.center(back), be.center(s_))
        assert be.complexity(back) == be.complexity(s_)
    np.testing.assert_allclose(be.from_arrays({"q": E3.q, "Q": E3.Q}).L, E3.L, rtol=1e-12)
    assert be.complexity(E3) == {"parameters": 3 + 6}
    assert be.reduce(E3) is E3


def test_inscribed_radius_is_exact(be):
    for rng, q, G, E in cases(2, 80):
        n = E.dim
        for x in (q, q + 0.3 * G @ rng.uniform(-1, 1, size=n) / np.sqrt(n)):
            rho = be.inscribed_radius(E, x)
            verts = x + rho * box_vertices(np.ones(n))
            g = oracle_gauge(q, G, verts)
            assert g.max() <= 1 + 1e-7
            assert g.max() >= 1 - 1e-6  # a vertex touches: no larger box fits
        np.testing.assert_allclose(be.size(E), be.inscribed_radius(E, q))
    assert be.inscribed_radius(E, q + 10 * G[:, 0]) == 0.0


def test_from_box_is_exact_and_its_geometry(be, rng):
    box = Box([0.0, 1.0, -1.0], [2.0, 1.5, 1.0])
    P = be.from_box(box)
    hull = be.interval_hull(P)
    np.testing.assert_array_equal(hull.lo, box.lo)
    np.testing.assert_array_equal(hull.hi, box.hi)
    assert be.contains(P, box.vertices()[3]) and not be.contains(P, box.hi + 1e-6)
    np.testing.assert_allclose(be.size(P), 0.25)
    np.testing.assert_allclose(be.volume(P), np.prod(box.hi - box.lo))
    assert box.contains(be.sample(P, rng, 50), tol=1e-12).all()
    assert len(be.project(P, (0, 1))) == 4
    # Lemma 6 on a box is the exact difference: radius r - w
    w = np.array([0.1, 0.05, 0.2])
    D = be.difference(P)(w)
    np.testing.assert_allclose(np.diag(D.G), box.radius - w, rtol=1e-11)
    assert be.difference(P)(np.array([1.0, 0.1, 0.1])) is None


# ---------------------------------------------------------------------------------------------
# the containment certificate
# ---------------------------------------------------------------------------------------------


def test_ball_image_radius_is_a_tight_upper_bound():
    rng = np.random.default_rng(3)
    theta = np.linspace(0, 2 * pi, 8001)
    circle = np.vstack([np.cos(theta), np.sin(theta)])
    for i in range(120):
        K = rng.normal(size=(2, 2)) * rng.uniform(0.01, 2)
        if i % 4 == 1:
            K[:, 1] = 0.0  # rank deficient
        A = rng.normal(size=(2, 3)) * rng.uniform(0, 2)
        if i % 4 == 2:  # hard case: a orthogonal to the top left singular vector
            U = np.linalg.svd(K)[0]
            A = U[:, 1:2] * rng.normal(size=(1, 3))
        if i % 4 == 3:
            A[:, 0] = 0.0
        bound = ops.ball_image_radius(A, K)
        sampled = np.linalg.norm(A[:, :, None] + (K @ circle)[:, None, :], axis=0).max(axis=1)
        assert np.all(bound >= sampled * (1 - 1e-12))
        assert np.all(bound <= sampled * (1 + 1e-6) + 1e-12)  # circle sampled at 8001 points


# ---------------------------------------------------------------------------------------------
# inner operators
# ---------------------------------------------------------------------------------------------


def check_difference(be, rng, q, G, E, w, final) -> bool:
    out = be.difference(E)(w, final=final)
    verts = box_vertices(w)
    if np.any(oracle_gauge(q, G, q + verts) >= 1):  # a box vertex outside E: no centred set fits
        assert out is None
        return False
    if out is None:  # allowed only at the homothetic limit, or below the resolution
        s = ops.homothetic_scales(E.Linv, w[None, :])[0]
        thinnest = s * np.linalg.svd(G, compute_uv=False)[-1]
        assert s <= 1e-8 or thinnest < 1.01 * ops.RESOLUTION * (1 + np.abs(q).max())
        return False
    np.testing.assert_allclose(out.q, q)
    pts = be.sample(out, rng, 40)
    for v in verts:  # the defining property: z + v in E for every vertex v of the box
        assert np.all(oracle_gauge(q, G, pts + v) <= 1 + TOL)
    dirs = directions(rng, E.dim, 200)  # and the support functions add up
    lhs = out.support(dirs) + np.abs(dirs) @ w
    assert np.all(lhs <= support(q, G, dirs) + TOL * np.linalg.norm(dirs @ G, axis=1) + 1e-15)
    return True


def test_batched_empty_test_agrees_with_the_difference(be):
    """The contract's optional ``empty(w_bars)``: True exactly where the call returns None."""
    for rng, q, G, E in cases(12, 40):
        for s_ in (E, Parallelotope(q, G)):
            d = be.difference(s_)
            W = np.array([subtrahend(rng, E) * rng.choice([0.5, 1.0, 1.5]) for _ in range(12)])
            np.testing.assert_array_equal(d.empty(W), [d(w) is None for w in W])


@pytest.mark.parametrize("final", [False, True])
def test_difference_is_inner(be, final):
    checked = 0
    for rng, q, G, E in cases(4, CASES if not final else CASES // 2):
        checked += check_difference(be, rng, q, G, E, subtrahend(rng, E), final)
    assert checked > (CASES if not final else CASES // 2) // 2


def test_difference_sdp_is_the_maximum_volume_set():
    be = EllipsoidBackend(sdp=True)
    # a ball minus a cube: by symmetry the MVIE is the homothet, radius 1 - w sqrt(n)
    E = Ellipsoid(np.zeros(3), np.eye(3))
    out = be.difference(E)(np.full(3, 0.1), final=True)
    np.testing.assert_allclose(np.linalg.eigvalsh(out.Q), (1 - 0.1 * np.sqrt(3)) ** 2, rtol=1e-5)
    # a flat ellipse minus a square: the homothet must shrink the long axis as much as the
    # short one. By the reflection symmetries the MVIE is axis-aligned, diag(a, b) B2; a brute
    # force search over a (for each a the largest b whose ellipse fits, checked on 2000
    # boundary points) must not beat the SDP's area
    E = Ellipsoid(np.zeros(2), np.diag([1.0, 0.01]))
    w = np.array([0.05, 0.05])
    closed = be.difference(E)(w)
    refined = be.difference(E)(w, final=True)
    theta = np.linspace(0, 2 * pi, 1000)
    circle = np.column_stack([np.cos(theta), np.sin(theta)])

    def fits(a, b):
        pts = circle * [a, b]
        return all(np.all(oracle_gauge(np.zeros(2), np.diag([1.0, 0.1]), pts + v) <= 1) for v in box_vertices(w))

    best = 0.0
    for a in np.linspace(0.5, 0.95, 46):  # the optimum has a ~ 0.71
        lo, hi = 0.0, 0.1
        for _ in range(22):
            lo, hi = ((lo + hi) / 2, hi) if fits(a, (lo + hi) / 2) else (lo, (lo + hi) / 2)
        best = max(best, a * lo)
    area = np.exp(refined.log_det_factor)
    assert best * (1 - 1e-3) <= area <= best * 1.01
    assert refined.log_det_factor > closed.log_det_factor + np.log(1.3)
    # refined is never smaller than the closed form, on random cases
    for rng, _, _, E in cases(5, 40):
        w = subtrahend(rng, E)
        a, b = be.difference(E)(w), be.difference(E)(w, final=True)
        if a is not None:
            assert b.log_det_factor >= a.log_det_factor - 1e-12


def test_difference_family_is_near_the_maximum_volume_set():
    """The Cauchy-Schwarz family (the default refinement): the homothet where that is the
    MVIE (a ball minus a cube), within 2% of the brute-force MVIE area of a flat ellipse
    minus a square, and never below the closed form."""
    be = EllipsoidBackend()
    E = Ellipsoid(np.zeros(3), np.eye(3))
    out = be.difference(E)(np.full(3, 0.1), final=True)
    np.testing.assert_allclose(np.linalg.eigvalsh(out.Q), (1 - 0.1 * np.sqrt(3)) ** 2, rtol=1e-5)
    E = Ellipsoid(np.zeros(2), np.diag([1.0, 0.01]))
    w = np.array([0.05, 0.05])
    refined = be.difference(E)(w, final=True)
    sdp = EllipsoidBackend(sdp=True).difference(E)(w, final=True)
    assert sdp.log_det_factor + np.log(0.98) <= refined.log_det_factor <= sdp.log_det_factor + 1e-6
    assert be.stats["difference_family_used"] >= 1
    for rng, _, _, E in cases(5, 40):
        w = subtrahend(rng, E)
        a, b = be.difference(E)(w), be.difference(E)(w, final=True)
        if a is not None:
            assert b.log_det_factor >= a.log_det_factor - 1e-12


def test_difference_family_answers_are_checked(monkeypatch):
    """A family answer that violates containment (here inflated on purpose) is shrunk until
    the check passes; no member found falls back to the closed form."""
    from setreps_backends import ellipsoid as ell

    be = EllipsoidBackend()
    E = Ellipsoid(np.zeros(2), np.diag([1.0, 0.04]))
    w = np.array([0.1, 0.05])
    honest = ops.cauchy_schwarz_difference
    monkeypatch.setattr(ell, "cauchy_schwarz_difference",
                        lambda G: honest(G)._replace(factor=1.05 * honest(G).factor))
    out = be.difference(E)(w, final=True)
    assert be.stats["difference_family_shrunk"] >= 1
    rng = np.random.default_rng(0)
    for v in box_vertices(w):
        assert np.all(oracle_gauge(np.zeros(2), np.diag([1.0, 0.2]), be.sample(out, rng, 200) + v) <= 1 + TOL)
    monkeypatch.setattr(ell, "cauchy_schwarz_difference", lambda G: None)
    np.testing.assert_array_equal(be.difference(E)(w, final=True).L, be.difference(E)(w).L)
    assert be.stats["difference_family_failed"] >= 1


def test_difference_sdp_answers_are_checked(monkeypatch):
    """An SDP answer that violates containment is shrunk until it passes; a failed solve
    falls back to the closed form. Neither is ever returned unchecked."""
    be = EllipsoidBackend(sdp=True)
    E = Ellipsoid(np.zeros(2), np.diag([1.0, 0.04]))
    w = np.array([0.1, 0.05])
    honest = ops.DifferenceSDP.solve

    def inflated(self, A):
        C, status = honest(self, A)
        return 1.05 * C, status

    monkeypatch.setattr(ops.DifferenceSDP, "solve", inflated)
    out = be.difference(E)(w, final=True)
    assert be.stats["difference_sdp_shrunk"] >= 1
    rng = np.random.default_rng(0)
    G = np.diag([1.0, 0.2])
    for v in box_vertices(w):
        assert np.all(oracle_gauge(np.zeros(2), G, be.sample(out, rng, 200) + v) <= 1 + TOL)
    monkeypatch.setattr(ops.DifferenceSDP, "solve", lambda self, A: (None, "solver_error"))
    out = be.difference(E)(w, final=True)
    closed = be.difference(E)(w)
    np.testing.assert_array_equal(out.L, closed.L)
    assert be.stats["difference_sdp_failed"] >= 1


def in_sum_oracle(q: np.ndarray, G: np.ndarray, c: np.ndarray, Gz: np.ndarray, p: np.ndarray) -> float:
    """min over lambda in [-1, 1]^m of ||G^{-1}(p - q - c - Gz lambda)||: <= 1 iff p is in
    (q + G B2) + <c, Gz> (BVLS, an exact active-set method)."""
    A = np.linalg.solve(G, Gz)
    b = np.linalg.solve(G, p - q - c)
    res = lsq_linear(A, b, bounds=(-1, 1), method="bvls", tol=1e-14)
    return float(np.linalg.norm(A @ res.x - b))


def check_sum(be, rng, q, G, E, m) -> None:
    n = E.dim
    scale = np.linalg.norm(G, 2) * rng.choice([1e-6, 0.1, 1.0, 10.0])
    Gz = rng.normal(size=(n, m)) * scale
    if m > 1 and rng.uniform() < 0.3:
        Gz[:, 1] = Gz[:, 0] * (1 + 1e-6)  # near-parallel generators
    c = rng.normal(size=n)
    base = E if rng.uniform() < 0.8 else Parallelotope(q, G)  # a parallelotope enters via c + G B2
    out = be.minkowski_sum(base, c, Gz)
    dirs = directions(rng, n, 300)
    bound = support(q, G, dirs) + dirs @ c + np.abs(dirs @ Gz).sum(axis=1)
    assert np.all(out.support(dirs) <= bound + 1e-9 * (1 + np.abs(bound)))
    for p in be.sample(out, rng, 12):
        assert in_sum_oracle(q, G, c, Gz, p) <= 1 + TOL
    # at least the volume of the closed form (docs/operators.md#ellipsoid-sum):
    # vol(E) prod(1 + sigma_i(G^{-1} Gz))
    sig = np.linalg.svd(np.linalg.solve(G, Gz), compute_uv=False)
    want = np.log(abs(np.linalg.det(G))) + np.log1p(sig).sum()
    assert out.log_det_factor >= want - 1e-9


def test_minkowski_sum_is_inner(be):
    for i, (rng, q, G, E) in enumerate(cases(6)):
        check_sum(be, rng, q, G, E, m=(2, 2, 1, 3)[i % 4])


def test_minkowski_sum_of_concentric_balls_is_exact(be):
    # B(0, 1) + B(0, 2) = B(0, 3): the closed form (docs/operators.md#ellipsoid-sum) is exact
    # for homothetic ellipsoids
    out = ops.inner_sum_factor(np.eye(3), np.eye(3), 2 * np.eye(3))
    np.testing.assert_allclose(out[0], 3 * np.eye(3), atol=1e-14)
    np.testing.assert_allclose(out[1], np.eye(3) / 3, atol=1e-14)  # its inverse
    # one generator: the closed form without an SVD, and its inverse
    G1 = np.array([[2.0, 0.0], [0.5, 1.0]])
    F, Finv, gain = ops.inner_sum_factor(G1, np.linalg.inv(G1), np.array([[0.3], [-0.2]]))
    np.testing.assert_allclose(F @ Finv, np.eye(2), atol=1e-14)
    assert gain == pytest.approx(np.log1p(np.linalg.norm(np.linalg.solve(G1, [0.3, -0.2]))))
    # a disc plus a unit square's inscribed disc
    E = Ellipsoid(np.zeros(2), np.eye(2))
    np.testing.assert_allclose(be.minkowski_sum(E, np.zeros(2), np.eye(2)).Q, 4 * np.eye(2), rtol=1e-10)


def check_intersection(be, rng, q, G, E, final) -> None:
    n = E.dim
    r = E.hull_radius() * rng.choice([1e-3, 0.3, 0.8, 1.5]) * rng.uniform(0.3, 1.5, size=n)
    box = Box(q - r, q + r)
    out = be.intersect_box(E, box, final=final)
    pts = be.sample(out, rng, 60)
    assert np.all(oracle_gauge(q, G, pts) <= 1 + TOL)
    assert box.contains(pts, tol=TOL * r.min()).all()
    # exact containment, by support functions: along +-e_i and in E
    assert np.all(out.hull_radius() <= np.minimum(box.hi - q, q - box.lo) * (1 + TOL))
    assert np.linalg.norm(np.linalg.solve(G, out.L), 2) <= 1 + TOL
    if np.all(E.hull_radius() <= r):
        assert out is E  # exact when E fits


@pytest.mark.parametrize("final", [False, True])
def test_intersection_is_inner(be, final):
    for rng, q, G, E in cases(7, CASES if not final else CASES // 2):
        check_intersection(be, rng, q, G, E, final)


def test_intersection_sdp_is_the_maximum_volume_set():
    be = EllipsoidBackend(sdp=True)
    # unit ball and the cube of radius 0.4: the MVIE is the cube's inscribed ball
    E = Ellipsoid(np.zeros(3), np.eye(3))
    box = Box(np.full(3, -0.4), np.full(3, 0.4))
    for final in (False, True):
        np.testing.assert_allclose(be.intersect_box(E, box, final=final).Q, 0.16 * np.eye(3), rtol=1e-6)
    for rng, q, _, E in cases(8, 40):
        r = E.hull_radius() * rng.uniform(0.2, 1.0, size=E.dim)
        box = Box(q - r, q + r)
        a, b = be.intersect_box(E, box), be.intersect_box(E, box, final=True)
        assert b.log_det_factor >= a.log_det_factor - 1e-12
    assert be.stats["intersection_sdp_used"] > 0


def test_intersection_mvie_matches_the_sdp():
    """The barrier method of ``intersection_mvie`` (the default refinement in n >= 4) reaches
    the SDP's log-volume to 1e-4, and its answer passes the exact containment check."""
    be, ref = EllipsoidBackend(), EllipsoidBackend(sdp=True)
    for rng, q, G, E in cases(9, 12, dims=(6,)):
        r = E.hull_radius() * rng.uniform(0.2, 0.9, size=6)
        box = Box(q - r, q + r)
        a, b = be.intersect_box(E, box, final=True), ref.intersect_box(E, box, final=True)
        assert a.log_det_factor >= b.log_det_factor - 1e-4
        assert np.all(a.hull_radius() <= r * (1 + TOL))
        assert np.linalg.norm(np.linalg.solve(G, a.L), 2) <= 1 + TOL
    assert be.stats["intersection_mvie_used"] > 0


def test_intersection_of_a_parallelotope_and_empty_cases(be):
    P = Parallelotope(np.zeros(2), np.array([[1.0, 0.5], [0.0, 1.0]]))
    out = be.intersect_box(P, Box([-0.5, -0.5], [0.5, 0.5]), final=True)
    pts = be.sample(out, np.random.default_rng(1), 100)
    assert np.all(P.gauge(pts) <= 1 + TOL) and np.all(np.abs(pts) <= 0.5 + 1e-12)
    # the box about the centre shrinks by the centre offset (Lemma 2); none left: empty
    E = Ellipsoid(np.zeros(2), np.eye(2))
    assert be.intersect_box(E, Box([-1e-10, -1], [0, 1])) is None
    # a result thinner than the floating-point resolution of its points counts as empty
    assert be.intersect_box(E, Box([-1, -1e-13], [1, 1e-13])) is None
    assert be.intersect_box(E, Box([-1, -1e-11], [1, 1e-11])) is not None
    thin = Ellipsoid(np.zeros(2), np.diag([1.0, 4e-24]))  # semi-axes 1 and 2e-12
    assert be.difference(thin)(np.array([0.0, 1.2e-12])) is None
    assert be.difference(thin)(np.array([0.0, 0.2e-12])) is not None
    # a negligible box leaves the minuend (up to the rounding shrink)
    np.testing.assert_allclose(be.difference(E)(np.zeros(2), final=True).Q, np.eye(2), rtol=1e-11)


# ---------------------------------------------------------------------------------------------
# the controller problem
# ---------------------------------------------------------------------------------------------


def socp_oracle(q, L, lo, hi, y, M, objective, u_nom):
    """cvxpy + Clarabel: (optimal objective, min gauge) of the controller SOCP (None if
    infeasible)."""
    m = lo.size
    u = cp.Variable(m)
    res = np.linalg.solve(L, y - q) + np.linalg.solve(L, M) @ u
    g = cp.Problem(cp.Minimize(cp.norm(res)), [u >= lo, u <= hi])
    g.solve(solver="CLARABEL")
    gauge = g.value
    if gauge > 1:
        return None, gauge
    ref = u_nom if objective == "tracking" else np.zeros(m)
    obj = cp.norm(res) if objective == "interior" else cp.norm(u - ref, "inf")
    p = cp.Problem(cp.Minimize(obj), [u >= lo, u <= hi, cp.norm(res) <= 1])
    p.solve(solver="CLARABEL")
    return p.value, gauge


@pytest.mark.parametrize("objective", ["inf", "tracking", "interior"])
def test_step_solver_matches_an_socp_oracle(be, objective):
    rng = np.random.default_rng(9)
    checked = 0
    for i in range(45):
        n, m = (3, 2) if i % 3 else (int(rng.integers(2, 5)), int(rng.choice([1, 3])))
        G = random_factor(rng, n, ("random", "thin")[i % 2])
        E = Ellipsoid.from_factor(rng.normal(size=n), G)
        lo = rng.uniform(-2, 0.5, size=m)
        hi = lo + rng.uniform(0, 3, size=m) * (rng.uniform(size=m) > 0.1)  # some lo == hi
        M = rng.normal(size=(n, m))
        if i % 7 == 0:
            M[:, 0] = 0.0  # an input with no effect
        u_nom = rng.uniform(lo, hi)
        y = E.q - M @ rng.uniform(lo, hi) + G @ rng.normal(size=n) * rng.uniform(0, 0.8)
        solver = be.step_solver(E, Box(lo, hi), objective, u_nom)
        want, gauge = socp_oracle(E.q, E.L, lo, hi, y, M, objective, u_nom)
        np.testing.assert_allclose(solver.gauge(y, M), gauge, rtol=1e-5, atol=1e-7)
        sol = solver.solve(y, M)
        if abs(gauge - 1) < 1e-5:
            continue  # the two solvers' tolerances differ at the boundary
        if want is None:
            assert sol is None
            continue
        assert sol is not None and np.all(sol.u >= lo) and np.all(sol.u <= hi)
        assert E.gauge(y + M @ sol.u) <= 1 + 1e-9 and np.isclose(sol.gauge, E.gauge(y + M @ sol.u))
        ref = u_nom if objective == "tracking" else np.zeros(m)
        got = sol.gauge if objective == "interior" else np.abs(sol.u - ref).max()
        assert got <= want + 1e-6 * (1 + abs(want))
        checked += 1
        scaled = solver.solve_scaled(y, M, 2.0)
        assert scaled is not None and E.gauge(y + M @ scaled.u) <= 2 * (1 + 1e-9)
    assert checked > 18


def test_step_solver_for_a_box_target_is_the_lp(be):
    P = be.from_box(Box([0.0, 0.0], [1.0, 1.0]))
    solver = be.step_solver(P, Box([-1, -1], [1, 1]), "inf", np.zeros(2))
    y = np.array([1.5, 0.5])
    sol = solver.solve(y, np.eye(2))
    np.testing.assert_allclose(np.abs(sol.u).max(), 0.5, atol=1e-9)  # min ||u||_inf
    assert be.contains(P, y + sol.u)


# ---------------------------------------------------------------------------------------------
# end to end: Theorem 8 and the controller on someone else's Dubins trajectory
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def ell_result(ext_problem):
    return backward_recursion(ext_problem, EllipsoidBackend(),
                              BackwardOptions(1000, [1, 1, 0.4, 0.4, 1], progress=False))


def test_chain_is_sound_and_contains_x0(ell_result, ext_problem):
    be = ell_result.backend
    assert be.contains(ell_result.sets[0], ext_problem.traj.x[0])
    assert isinstance(ell_result.sets[-1], Parallelotope)  # Lambda_N = T_x,N exactly
    for k, s in enumerate(ell_result.sets):
        np.testing.assert_allclose(be.center(s), ext_problem.traj.x[k], atol=1e-12)
        assert ell_result.state_box(k).contains_box(be.interval_hull(s), tol=1e-12)
    assert all(isinstance(s, Ellipsoid) for s in ell_result.sets[:-1])


def test_controller_keeps_every_disturbance_inside(ell_result, ext_problem):
    """Lemma 1 + Lemma 5: from points of Lambda_k (boundary points included) the eq. (15)
    and the affine-relaxation controllers take f(x, u) + w into Lambda_{k+1} for every vertex w."""
    rng = np.random.default_rng(10)
    system, w = ext_problem.system, ext_problem.spec.w
    for relaxation in ("eq15", "affine"):
        ctl = TrackingController(ell_result, relaxation, "inf")
        for k in range(0, ext_problem.N, 5):
            nxt = ell_result.sets[k + 1]
            for x in ell_result.backend.sample(ell_result.sets[k], rng, 8):
                u = ctl(x, k)
                assert ell_result.input_box(k).contains(u, tol=1e-12)
                assert np.all(nxt.gauge(system.f(x, u) + box_vertices(w)) <= 1 + 1e-9)


def test_rollouts_from_the_boundary_of_lambda0(ell_result):
    ctl = TrackingController(ell_result, "affine", "inf")
    rep = rollouts(ctl, 12, seed=3, modes=("vertex", "uniform"), initial="lambda0")
    s = rep.summary()
    assert s["unsafe"] == 0 and s["missed_target"] == 0 and s["infeasible"] == 0


# ---------------------------------------------------------------------------------------------
# long runs
# ---------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_long_soundness_run():
    """>= 1000 random cases per inner operator (both loop and final variants), dims 2, 3, 6."""
    be = EllipsoidBackend()
    for i, (rng, q, G, E) in enumerate(cases(21, 1200, dims=(2, 3, 3, 6))):
        check_difference(be, rng, q, G, E, subtrahend(rng, E), final=False)
        check_difference(be, rng, q, G, E, subtrahend(rng, E), final=True)
        check_sum(be, rng, q, G, E, m=(2, 2, 1, 3)[i % 4])
        check_intersection(be, rng, q, G, E, final=False)
        check_intersection(be, rng, q, G, E, final=True)
