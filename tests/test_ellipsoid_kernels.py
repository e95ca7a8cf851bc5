"""The compiled kernels of the ellipsoid backend (``setreps_backends.ellipsoid_kernels``): the
small factorizations against NumPy, and each iteration's answer against its defining
property, checked on sampled points (the ellipsoid inside the ball and the slabs; the family
member plus the box inside the unit ball), independently of the kernel."""

from __future__ import annotations

import numpy as np
import pytest

from setreps_backends import ellipsoid_kernels as kern
from setreps_backends import ellipsoid_ops as ops
from tests.oracles import box_vertices


def spd(rng: np.random.Generator, n: int) -> np.ndarray:
    M = rng.normal(size=(n, n))
    return M @ M.T + 0.1 * np.eye(n)


def ball_points(rng: np.random.Generator, n: int, count: int) -> np.ndarray:
    """(n, count): points of the unit ball, half of them on its boundary."""
    d = rng.normal(size=(n, count))
    d /= np.linalg.norm(d, axis=0)
    return d * np.r_[np.ones(count // 2), rng.uniform(size=count - count // 2) ** (1.0 / n)]


@pytest.mark.parametrize("n", [1, 3, 6, 36])
def test_small_factorizations_match_numpy(n):
    rng = np.random.default_rng(n)
    A, b = spd(rng, n), rng.normal(size=n)
    R = np.empty((n, n))
    assert kern.cholesky_into(A, R)
    np.testing.assert_allclose(R, np.linalg.cholesky(A), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(kern.cholesky_solve(R, b), np.linalg.solve(A, b), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(kern.spd_inverse(R), np.linalg.inv(A), rtol=1e-9, atol=1e-12)
    G = rng.normal(size=(n, n))
    x, ok = kern.lu_solve(G, b)
    assert ok
    np.testing.assert_allclose(G @ x, b, rtol=1e-8, atol=1e-10)
    assert not kern.cholesky_into(-A, R)
    assert not kern.lu_solve(np.zeros((n, n)), b)[1]


def test_mvie_barrier_is_feasible_and_near_the_optimum():
    """Every returned X is strictly feasible (X^{1/2} B2 inside the ball and every slab, on
    sampled points); its log det is within the barrier's gap bound of the SDP's."""
    rng = np.random.default_rng(7)
    reference = ops.IntersectionSDP(4, "CLARABEL")
    for _ in range(8):
        n = 4
        F = rng.normal(size=(n, n)) * rng.uniform(0.1, 2.0, size=n)
        r = np.sqrt((F**2).sum(axis=1)) * rng.uniform(0.2, 0.9, size=n)
        P = F / r[:, None]
        X0 = 0.25 * np.eye(n) / max(1.0, float(np.max((P**2).sum(axis=1))))
        X, ok = kern.mvie_barrier(P, X0, ops.BARRIER_GROWTH, ops.BARRIER_GAP, ops.BARRIER_NEWTON_STEPS,
                                  ops.BARRIER_NEWTON_TOL)
        assert ok
        vals, vecs = np.linalg.eigh(X)
        assert vals.min() > 0 and vals.max() < 1
        Z = (vecs * np.sqrt(vals)) @ ball_points(rng, n, 400)
        assert np.all(np.linalg.norm(Z, axis=0) <= 1.0)
        assert np.all(np.abs(P @ Z) <= 1.0)
        C, status = reference.solve(P)
        assert status in ops.SDP_USABLE
        assert np.linalg.slogdet(X)[1] >= 2.0 * np.linalg.slogdet(C)[1] - 1e-3


def test_mvie_barrier_rejects_an_infeasible_start():
    P = np.eye(3) * 2.0
    _, ok = kern.mvie_barrier(P, 0.5 * np.eye(3), ops.BARRIER_GROWTH, ops.BARRIER_GAP,
                              ops.BARRIER_NEWTON_STEPS, ops.BARRIER_NEWTON_TOL)
    assert not ok


def test_family_newton_member_plus_the_box_is_inside_the_ball():
    """C = sqrt(theta_0) R: C B2 + G B_inf inside B2 (sampled points of C B2 plus every vertex
    of the box), and the volume is at least the start's."""
    rng = np.random.default_rng(11)
    for n in (2, 3, 6):
        for _ in range(10):
            G = rng.normal(size=(n, n)) * rng.uniform(0.005, 0.08)
            norms = np.sqrt((G**2).sum(axis=0))
            mu = float(np.linalg.eigvalsh((G / norms) @ G.T)[-1])
            theta = np.sqrt(mu / norms.sum()) * norms
            R, found, th0, ok = kern.family_newton(G, theta, ops.FAMILY_NEWTON_STEPS, ops.FAMILY_DECREMENT)
            assert ok and 0.0 < th0 < 1.0 and found.min() > 0.0 and abs(th0 + found.sum() - 1.0) <= 1e-15
            C = np.sqrt(th0) * R
            member = ops.cauchy_schwarz_difference(G)
            np.testing.assert_allclose(C, member.factor)
            np.testing.assert_array_equal(found, member.theta)
            # the weights returned are those of the factor: R R^T = S(theta)
            np.testing.assert_allclose(R @ R.T, np.eye(n) - (G / found) @ G.T, atol=1e-12)
            Z = C @ ball_points(rng, n, 300)
            for v in box_vertices(np.ones(n)):
                assert np.all(np.linalg.norm(Z + (G @ v)[:, None], axis=0) <= 1.0 + 1e-12)
            S0 = np.eye(n) - (G / theta) @ G.T
            assert np.linalg.slogdet(C)[1] >= 0.5 * (n * np.log(1.0 - theta.sum()) + np.linalg.slogdet(S0)[1]) - 1e-12


def test_family_newton_rejects_a_start_outside_the_domain():
    G = np.eye(2) * 0.9
    _, _, _, ok = kern.family_newton(G, np.array([0.6, 0.6]), ops.FAMILY_NEWTON_STEPS, ops.FAMILY_DECREMENT)
    assert not ok


def test_dual_bisection_bound_is_valid_at_every_step_count():
    """The bound of ``ball_image_radius`` from the kernel's bracket is an upper bound of the
    sampled maximum of ||a + K u|| whatever the number of halvings."""
    rng = np.random.default_rng(5)
    theta = np.linspace(0.0, 2.0 * np.pi, 4001)
    circle = np.vstack([np.cos(theta), np.sin(theta)])
    for _ in range(30):
        K, A = rng.normal(size=(2, 2)), rng.normal(size=(2, 3))
        U, sig, _ = np.linalg.svd(K)
        s2 = sig**2
        w = s2[:, None] * (U.T @ A) ** 2
        S = w.sum(axis=0)
        sampled = np.linalg.norm(A[:, :, None] + (K @ circle)[:, None, :], axis=0).max(axis=1)
        for steps in (0, 3, 40):
            hi, terms = kern.dual_bisection(s2, w, np.full(3, s2[0]), s2[0] + np.sqrt(S), steps)
            bound = np.sqrt(hi + (A**2).sum(axis=0) + terms)
            assert np.all(bound >= sampled * (1 - 1e-12))


def test_zonotope_sum_is_inside_the_sum_by_support_functions():
    """F B2 inside G1 B2 + Gz B_inf: h(l) = ||F^T l|| <= ||G1^T l|| + ||Gz^T l||_1 on sampled
    directions (containment of convex sets is the support-function inequality), and F^{-1}
    is the inverse."""
    rng = np.random.default_rng(13)
    for n in (2, 3, 6):
        for p in (0, 1, 2, 3):
            G1 = rng.normal(size=(n, n))
            Gz = rng.normal(size=(n, p)) * rng.uniform(0.01, 1.0)
            if p > 1:
                Gz[:, 1] = 0.0
            F, Finv = kern.zonotope_sum(G1, np.linalg.inv(G1), Gz)
            dirs = rng.normal(size=(500, n))
            lhs = np.linalg.norm(dirs @ F, axis=1)
            rhs = np.linalg.norm(dirs @ G1, axis=1) + np.abs(dirs @ Gz).sum(axis=1)
            assert np.all(lhs <= rhs * (1 + 1e-12))
            np.testing.assert_allclose(Finv @ F, np.eye(n), atol=1e-9)


def test_closed_forms_are_inside_the_ellipsoid_and_the_box():
    rng = np.random.default_rng(17)
    for n in (2, 3, 6):
        for _ in range(20):
            F = rng.normal(size=(n, n))
            r = np.sqrt((F**2).sum(axis=1)) * rng.uniform(0.1, 1.2, size=n)
            Finv = np.linalg.inv(F)
            G = kern.closed_forms(F, Finv, r)
            assert np.all(np.sqrt((G**2).sum(axis=1)) <= r * (1 + 1e-12))
            assert np.linalg.norm(Finv @ G, 2) <= 1 + 1e-12
            np.testing.assert_array_equal(G, ops.intersection_closed_forms(F, Finv, r))


def test_lower_factor_and_checked_array():
    from setreps.errors import NonFiniteError, ShapeError
    from setreps_backends.ellipsoid_sets import checked_array

    rng = np.random.default_rng(19)
    for shape in ((3, 3), (3, 5), (1, 1)):
        G = rng.normal(size=shape)
        L = ops.lower_factor(G)
        assert L is not None and not np.triu(L, 1).any() and np.all(np.diag(L) > 0)
        np.testing.assert_allclose(L @ L.T, G @ G.T, atol=1e-12)
    assert ops.lower_factor(np.array([[1.0, 2.0], [2.0, 4.0]])) is None
    assert ops.lower_factor(np.array([[np.nan, 0.0], [0.0, 1.0]])) is None
    a = np.ones((2, 2))
    out = checked_array(a, "a", (2, 2))
    assert not out.flags.writeable and out is not a
    np.testing.assert_array_equal(out, a)
    np.testing.assert_array_equal(checked_array([[1, 2]], "b", (1, 2)), [[1.0, 2.0]])
    with pytest.raises(NonFiniteError):
        checked_array(np.array([np.nan]), "c")
    with pytest.raises(ShapeError):
        checked_array(np.ones(3), "d", (3, 1))


def test_box_cut_outcomes_and_radius():
    """r = min(hi - q, q - lo) is the radius of a box about q inside [lo, hi]; the outcomes:
    E inside the box (every half-width within r), cut, empty, and not co-centred."""
    q = np.array([0.5, -1.0])
    lo, hi = np.array([0.0, -2.0]), np.array([1.0, 0.0])
    small = 0.1 * np.eye(2)
    outcome, r = kern.box_cut(q, lo, hi, small, 1e-9, 1e-12)
    assert outcome == kern.INSIDE
    np.testing.assert_array_equal(r, [0.5, 1.0])
    assert np.all(q - r >= lo) and np.all(q + r <= hi)
    assert kern.box_cut(q, lo, hi, np.array([[0.6, 0.0], [0.0, 0.1]]), 1e-9, 1e-12)[0] == kern.CUT
    assert kern.box_cut(q, lo, np.array([0.5, 0.0]), small, 1.0, 1e-12)[0] == kern.EMPTY_CUT
    assert kern.box_cut(q + 0.01, lo, hi, small, 1e-9, 1e-12)[0] == kern.NOT_COCENTRED


def test_box_radius_is_the_largest_box_inside():
    """x + rho [-1, 1]^n inside E for rho = box_radius (every vertex has gauge <= 1), and a
    vertex of the box 1 + 1e-9 times larger is outside."""
    rng = np.random.default_rng(23)
    for n in (2, 3, 5):
        G = rng.normal(size=(n, n))
        L = ops.lower_factor(G)
        Linv = np.linalg.inv(L)
        x = 0.3 * (L @ rng.normal(size=n)) / np.sqrt(n)
        a = Linv @ x
        rho = kern.box_radius(Linv, a, ops.orthant_signs(n, half=False))
        gauges = np.linalg.norm((x + rho * box_vertices(np.ones(n))) @ Linv.T, axis=1)
        assert gauges.max() <= 1.0 + 1e-12
        assert np.linalg.norm((x + rho * (1 + 1e-9) * box_vertices(np.ones(n))) @ Linv.T, axis=1).max() > 1.0


def _bvls(K: np.ndarray, a: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """min over the box of ||a + K u||^2 by scipy's BVLS (fixed coordinates eliminated)."""
    from scipy.optimize import lsq_linear

    free = hi > lo
    u = lo.copy()
    if free.any():
        sol = lsq_linear(K[:, free], -(a + K[:, ~free] @ lo[~free]), bounds=(lo[free], hi[free]), method="bvls")
        u[free] = np.clip(sol.x, lo[free], hi[free])
    return float(np.sum((a + K @ u) ** 2))


def test_box_least_squares_on_the_faces_is_the_minimum(monkeypatch):
    """The controller's box least squares on the faces of the box (``box_qp_faces``, m <= 5)
    against BVLS: inside the box, optimal by its KKT check, and of BVLS's value, on random
    problems with columns of scales 1e-3 to 1e3, rank-deficient K and fixed coordinates. With
    every face but the vertices refused (a pivot threshold of 1), the KKT check fails and BVLS
    answers."""
    rng = np.random.default_rng(4)
    for trial in range(400):
        m, n = int(rng.integers(1, ops.FACE_MAX_INPUTS + 1)), int(rng.integers(1, 13))
        K = rng.normal(size=(n, m)) * 10.0 ** rng.uniform(-3, 3, size=m)
        if trial % 5 == 0 and m > 1:
            K[:, 0] = K[:, 1]
        a = rng.normal(size=n) * 10.0 ** rng.uniform(-2, 2)
        lo, hi = -rng.uniform(0, 2, size=m), rng.uniform(0, 2, size=m)
        if trial % 7 == 0:
            hi[0] = lo[0]
        u, optimal = kern.box_qp_faces(K.T @ K, K.T @ a, lo, hi, ops.FACE_PIVOT, ops.FACE_KKT)
        assert np.all(u >= lo) and np.all(u <= hi)
        value = float(np.sum((a + K @ u) ** 2))
        ref = _bvls(K, a, lo, hi)
        scale = max(ref, 1e-12 * float(a @ a))
        if optimal:
            assert value <= ref + 1e-8 * scale
        assert ops.box_least_squares(K, a, lo, hi)[1] <= ref + 1e-8 * scale
    K = rng.normal(size=(5, 3))
    a = -K @ np.array([0.1, -0.2, 0.3])  # the minimiser: inside the box, all three coordinates free
    lo, hi = -np.ones(3), np.ones(3)
    assert not kern.box_qp_faces(K.T @ K, K.T @ a, lo, hi, 1.0, ops.FACE_KKT)[1]
    monkeypatch.setattr(ops, "FACE_PIVOT", 1.0)
    u, value = ops.box_least_squares(K, a, lo, hi)
    np.testing.assert_allclose(u, [0.1, -0.2, 0.3], atol=1e-9)
    assert value <= 1e-18


def test_faces_bisection_is_the_minimum_norm_input():
    """``faces_bisection`` (the controller's bisection on t = ||v||_inf in one compiled call)
    against an SOCP oracle (min t s.t. |v| <= t, v in the box, ||a + K v|| <= 1, CLARABEL): the
    same verdict, a feasible v whose t is the optimum to the solvers' tolerance (problems whose
    smallest gauge is within 1e-6 of 1 left out: there the tolerances decide); a KKT failure
    (pivot threshold 1) hands the problem back (status 2)."""
    import cvxpy as cp

    rng = np.random.default_rng(5)
    seen = {0: 0, 1: 0}
    for trial in range(200):
        m, n = int(rng.choice([1, 3, 4, 5])), int(rng.integers(5, 10))
        K = rng.normal(size=(n, m))
        a = rng.normal(size=n) * rng.uniform(0.2, 3.0)
        lo, hi = -rng.uniform(0, 1.5, size=m), rng.uniform(0, 1.5, size=m)
        if trial % 4 == 0:
            lo = lo + 0.5  # the box need not hold 0
        hi = np.maximum(hi, lo)
        v, status = kern.faces_bisection(K, a, lo, hi, 1.0, ops.T_TOL, ops.FACE_PIVOT, ops.FACE_KKT)
        assert status in (0, 1)
        u = cp.Variable(m)
        gauge = cp.Problem(cp.Minimize(cp.norm(a + K @ u)), [u >= lo, u <= hi])
        gauge.solve(solver="CLARABEL")
        if abs(gauge.value - 1.0) < 1e-6:
            continue
        assert (status == 1) == (gauge.value > 1.0)
        seen[status] += 1
        if status == 0:
            assert np.all(v >= lo) and np.all(v <= hi) and float(np.sum((a + K @ v) ** 2)) <= 1.0
            t = cp.Variable()
            p = cp.Problem(cp.Minimize(t), [u >= lo, u <= hi, cp.abs(u) <= t, cp.norm(a + K @ u) <= 1])
            p.solve(solver="CLARABEL")
            assert abs(np.abs(v).max() - p.value) <= 1e-6 * (1 + p.value)
    assert min(seen.values()) > 20
    K = rng.normal(size=(6, 3))
    assert kern.faces_bisection(K, -K @ np.array([0.1, -0.2, 0.3]), -np.ones(3), np.ones(3), 1.0,
                                ops.T_TOL, 1.0, ops.FACE_KKT)[1] == 2


def test_bvls_gets_the_iterations_it_needs():
    """Above FACE_MAX_INPUTS inputs the box least squares is BVLS. Among these 6-9-input
    problems are some on which scipy's BVLS with its default iteration limit (the number of
    variables) stops before the optimum; ``box_least_squares`` gives it BVLS_ITERATIONS per
    input and reaches the SOCP oracle's value on every problem."""
    import cvxpy as cp
    from scipy.optimize import lsq_linear

    rng = np.random.default_rng(1)
    stopped = 0
    for _ in range(40):
        m, n = int(rng.integers(6, 10)), int(rng.integers(6, 14))
        K, a = rng.normal(size=(n, m)), rng.normal(size=n) * rng.uniform(0.2, 3.0)
        t = rng.uniform(0.05, 1.0)
        lo, hi = -t * np.ones(m), t * np.ones(m)
        stopped += not lsq_linear(K, -a, bounds=(lo, hi), method="bvls").success
        u, value = ops.box_least_squares(K, a, lo, hi)
        v = cp.Variable(m)
        oracle = cp.Problem(cp.Minimize(cp.sum_squares(a + K @ v)), [v >= lo, v <= hi])
        oracle.solve(solver="CLARABEL")
        assert np.all(u >= lo) and np.all(u <= hi) and value <= oracle.value + 1e-7 * (1 + oracle.value)
    assert stopped >= 1 and ops.FACE_MAX_INPUTS < 6
