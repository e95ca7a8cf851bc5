"""The compiled hull LPs of the CZ backend (``hull_lp``, ``difference._HullModels``), the
duplicate-row screen of the exact redundancy removal and the LAPACK route of [G; A]^+, against
independent LPs (scipy's ``linprog``) and brute force."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from scipy.optimize import linprog

from setreps.lp.model import DENSE_MAX_ROWS
from setreps_backends import cz_reduction as czr
from setreps_backends.constrained_zonotope import difference as cz_difference
from setreps_backends.constrained_zonotope import value as cz_value
from setreps_backends.constrained_zonotope import pinv as cz_pinv
from setreps_backends.constrained_zonotope.hull_lp import KIND_COMPILED, KIND_STATUS, certificate


def _hull_lp_case(rng, n: int, nc: int, q: int, centered: bool = True):
    """C (n, q), A_eq (nc, q), b with y = 0 (or a random point inside) feasible."""
    C = rng.normal(size=(n, q))
    A_eq = rng.normal(size=(nc, q)) / np.sqrt(q)
    y0 = np.zeros(q) if centered else rng.uniform(-0.3, 0.3, q)
    return C, A_eq, A_eq @ y0, y0


def _lp_max(g, C, A_eq, b, ub, r) -> float:
    """max g^T y s.t. A_eq y = b, |C y| <= r, |y| <= ub (HiGHS through linprog)."""
    res = linprog(-g, A_ub=np.vstack([C, -C]), b_ub=np.r_[r, r], A_eq=A_eq if A_eq.size else None,
                  b_eq=b if A_eq.size else None, bounds=np.column_stack([-ub, ub]), method="highs")
    assert res.status == 0
    return -res.fun


def _feasible_points(rng, C, A_eq, b, ub, r, count: int) -> np.ndarray:
    """Vertices of {A_eq y = b, |C y| <= r, |y| <= ub} in random directions, and their mean."""
    pts = []
    for _ in range(count):
        g = rng.normal(size=C.shape[1])
        res = linprog(-g, A_ub=np.vstack([C, -C]), b_ub=np.r_[r, r], A_eq=A_eq if A_eq.size else None,
                      b_eq=b if A_eq.size else None, bounds=np.column_stack([-ub, ub]), method="highs")
        pts.append(res.x)
    pts.append(np.mean(pts, axis=0))
    return np.array(pts)


@pytest.mark.parametrize("n, nc, q, centered", [(3, 4, 20, True), (3, 5, 18, False), (2, 0, 6, True),
                                                (3, DENSE_MAX_ROWS, DENSE_MAX_ROWS + 40, True)])
def test_radii_are_the_lp_values_and_certified(rng, n, nc, q, centered):
    """lo, hi are the LP values of min/max (C y)_i (to the LP tolerances), and reach_i bounds
    |C y|_i from above at every sampled feasible point, over a series of bound changes (the
    objectives re-solved from their last bases, as a step's candidates do); big LPs: HiGHS for
    each objective's first LP, the compiled path afterwards."""
    C, A_eq, b, _ = _hull_lp_case(rng, n, nc, q, centered)
    models = cz_difference._HullModels(C, A_eq, b, symmetric=centered)
    width = np.abs(C).sum(axis=1)
    for scale in (1.0, 0.8, 0.6):
        ub = scale * rng.uniform(0.5, 1.0, q)
        r = 0.5 * scale * width * rng.uniform(0.2, 0.5, n)
        out = models.radii(ub, r)
        assert out is not None
        lo, hi, reach = out
        pts = _feasible_points(rng, C, A_eq, b, ub, r, 12) @ C.T
        for i in range(n):
            assert np.isclose(hi[i], _lp_max(C[i], C, A_eq, b, ub, r), rtol=1e-6, atol=1e-9)
            assert np.isclose(lo[i], -_lp_max(-C[i], C, A_eq, b, ub, r), rtol=1e-6, atol=1e-9)
            assert np.abs(pts[:, i]).max() <= reach[i] * (1 + 1e-12) + 1e-12
            assert reach[i] <= r[i]
    assert (models.lp.kinds == KIND_COMPILED).any()
    if models.big:
        assert (models.lp.kinds != 0).all() and models.lp._model is not None  # HiGHS solved the first LPs


def test_radii_of_an_lp_the_compiled_path_does_not_take(rng):
    """More rows than columns (a set with fewer factors than n + constraints): HiGHS for
    every LP (one model), the same values as linprog, and a basis kept per objective."""
    C, A_eq, b, _ = _hull_lp_case(rng, 3, 2, 4)
    models = cz_difference._HullModels(C, A_eq, b, symmetric=True)
    assert not models.lp.dense
    ub, r = np.ones(4), 0.3 * np.abs(C).sum(axis=1)
    for _ in range(2):
        lo, hi, reach = models.radii(ub, r)
        for i in range(3):
            assert np.isclose(hi[i], _lp_max(C[i], C, A_eq, b, ub, r), rtol=1e-6, atol=1e-9)
    assert sorted(models.lp._bases) == list(range(3))  # each objective's HiGHS basis
    assert not (models.lp.kinds == KIND_STATUS).any()


def test_radii_of_an_empty_set_is_none():
    """A_eq y = b with |y| <= ub infeasible: None (HiGHS decides; no set from a failed LP)."""
    C = np.eye(2, 4)
    A_eq = np.array([[1.0, 1.0, 1.0, 1.0]])
    models = cz_difference._HullModels(C, A_eq, np.array([10.0]), symmetric=False)
    assert models.radii(np.ones(4), np.ones(2)) is None


def test_radii_skip_keeps_upper_bounds(rng):
    """``skip`` with an unreachable best size: no LP after the first check, hi = -lo = the
    a-priori bounds, which are at least the LP values, and reach = r (every face kept)."""
    C, A_eq, b, _ = _hull_lp_case(rng, 3, 4, 20)
    models = cz_difference._HullModels(C, A_eq, b, symmetric=True)
    ub, r = np.ones(20), 0.2 * np.abs(C).sum(axis=1)
    lo, hi, reach = models.radii(ub, r, True, (np.zeros(3), np.inf))
    assert (models.lp.kinds == 0).all()
    np.testing.assert_array_equal(reach, r)
    for i in range(3):
        assert hi[i] >= _lp_max(C[i], C, A_eq, b, ub, r) and lo[i] == -hi[i]


def test_radii_without_hull_uses_the_outer_bound(rng):
    """Without ``need_hull`` a coordinate inside the box by |C| ub gets that bound and no LP."""
    C, A_eq, b, _ = _hull_lp_case(rng, 3, 4, 20)
    models = cz_difference._HullModels(C, A_eq, b, symmetric=True)
    ub = np.ones(20)
    r = np.abs(C) @ ub * np.array([2.0, 0.3, 2.0])
    lo, hi, reach = models.radii(ub, r, need_hull=False)
    assert np.isnan(hi[[0, 2]]).all() and np.isfinite(hi[1])
    np.testing.assert_array_equal(reach[[0, 2]], (np.abs(C) @ ub)[[0, 2]])


def test_certificate_bounds_the_lp_with_any_multipliers(rng):
    """``certificate`` is an upper bound of max g^T y over the LP's set for any row
    multipliers (random ones, and zero), at least the LP value, and tight for the LP's duals."""
    C, A_eq, b, _ = _hull_lp_case(rng, 3, 4, 15, centered=False)
    ub, r = np.ones(15), 0.5 * np.abs(C).sum(axis=1)
    rows_t = np.ascontiguousarray(np.vstack([A_eq, C]).T)
    g = C[0]
    best = _lp_max(g, C, A_eq, b, ub, r)
    pts = _feasible_points(rng, C, A_eq, b, ub, r, 10)
    for dual in [np.zeros(7), rng.normal(size=7), 10 * rng.normal(size=7)]:
        bound = certificate(rows_t, b, g, dual, 1.0, ub, r)
        assert bound >= best - 1e-9
        assert (pts @ g <= bound + 1e-9).all()
    models = cz_difference._HullModels(C, A_eq, b, symmetric=False)
    reach = models.radii(ub, 0.3 * r)[2]
    assert reach[0] <= 0.3 * r[0] and reach[0] >= _lp_max(g, C, A_eq, b, ub, 0.3 * r) - 1e-9


def _close_pair(N: np.ndarray, tol: float) -> bool:
    """Some two rows u, v of N with |u_j - v_j| <= tol (1 + |u_j|) for all j (brute force)."""
    for i in range(len(N)):
        for j in range(len(N)):
            if i != j and (np.abs(N[i] - N[j]) <= tol * (1 + np.abs(N[i]))).all():
                return True
    return False


def test_rows_apart_is_a_sound_screen(rng):
    """``_rows_apart`` True only when no two rows agree to the tolerance (brute force), on
    random rows, exact copies, copies off by a few ulps and by more than the tolerance."""
    tol = czr.DUPLICATE_ULPS * np.finfo(float).eps
    seen = {True: 0, False: 0}
    for trial in range(60):
        N = rng.normal(size=(rng.integers(2, 12), rng.integers(1, 8)))
        kind = trial % 4
        if kind:
            i, j = rng.choice(len(N), 2, replace=False)
            off = (0.0, 2 * np.finfo(float).eps, 1e-10)[kind - 1]
            N[j] = N[i] * (1 + off)
        apart = czr._rows_apart(N, tol)
        if apart:
            assert not _close_pair(N, tol)
        seen[apart] += 1
        if kind in (1, 2):
            assert not apart
    assert seen[True] and seen[False]


def test_duplicate_rows_are_still_dropped(rng):
    """A constraint row repeated (scaled) is dropped by the exact redundancy removal; the set
    is unchanged (support values)."""
    G = rng.normal(size=(3, 8))
    A = rng.normal(size=(2, 8))
    A = np.vstack([A, -2.0 * A[0]])
    s = cz_value.ConstrainedZonotope(np.zeros(3), G, A, np.zeros(3))
    out = czr._drop_duplicates(s)
    assert out is not None and out.num_constraints == 2
    for d in rng.normal(size=(10, 3)):
        assert np.isclose(out.support(d), s.support(d), rtol=1e-9)


def test_pinv_cholesky_is_scipy_cho_solve(rng):
    """Above COMPILED_MAX_ROWS the LAPACK route of ``pinv_cholesky`` gives bitwise what scipy's
    cho_factor/cho_solve give (the same potrf/potrs calls); below, the compiled route gives the
    same to rounding; both satisfy [G; A] Gamma0 = [I; 0] and refuse a singular Gram matrix."""
    for rows in (7, cz_pinv.COMPILED_MAX_ROWS + 5):
        M = rng.normal(size=(rows, 3 * rows + 4))
        E = np.zeros((rows, 3))
        E[np.arange(3), np.arange(3)] = 1.0
        X = cz_pinv.pinv_cholesky(M, E)
        factor = scipy.linalg.cho_factor(M @ M.T, lower=True, check_finite=False)
        Y = M.T @ scipy.linalg.cho_solve(factor, E, check_finite=False)
        Y += M.T @ scipy.linalg.cho_solve(factor, E - M @ Y, check_finite=False)
        assert X is not None
        if rows > cz_pinv.COMPILED_MAX_ROWS:
            np.testing.assert_array_equal(X, Y)
        else:
            np.testing.assert_allclose(X, Y, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(M @ X, E, atol=1e-12)
        assert cz_pinv.pinv_cholesky(np.vstack([M, M[:1]]), np.vstack([E, E[:1]])) is None  # singular Gram


def test_nothing_to_remove_only_when_the_exact_tests_change_nothing(rng):
    """``_nothing_to_remove`` True only where ``_drop_zero``, ``_drop_duplicates`` and
    ``_implied_bound_row`` leave the set as it is; False on sets with a zero column, a zero row,
    a duplicated row and a row that implies its pivot's bound."""
    tol = czr.DUPLICATE_ULPS * np.finfo(float).eps

    def check(s) -> bool:
        quick = czr._nothing_to_remove(s.G, s.A, s.b, tol, czr.IMPLIED_MARGIN)
        if quick:
            assert czr._drop_zero(s) is s and czr._drop_duplicates(s) is s
            assert czr._implied_bound_row(s) is None
        return quick

    base = [cz_value.ConstrainedZonotope(np.zeros(3), rng.normal(size=(3, 9)), rng.normal(size=(3, 9)), np.zeros(3))
            for _ in range(10)]
    assert all(check(s) for s in base)
    s = base[0]
    zero_col = cz_value.ConstrainedZonotope(s.c, np.hstack([s.G, np.zeros((3, 1))]),
                                            np.hstack([s.A, np.zeros((3, 1))]), s.b)
    zero_row = cz_value.ConstrainedZonotope(s.c, s.G, np.vstack([s.A, np.zeros(9)]), np.zeros(4))
    twin = cz_value.ConstrainedZonotope(s.c, s.G, np.vstack([s.A, 3.0 * s.A[1]]), np.zeros(4))
    implied = s.A.copy()
    implied[0] = 0.01 * implied[0]
    implied[0, 0] = 1.0
    pivot = cz_value.ConstrainedZonotope(s.c, s.G, implied, s.b)
    for t in (zero_col, zero_row, twin, pivot):
        assert not check(t)
    assert czr._implied_bound_row(pivot) is not None
    zonotope = cz_value.ConstrainedZonotope(np.zeros(2), rng.normal(size=(2, 4)))
    assert check(zonotope)


@pytest.mark.parametrize("symmetric", [True, False])
def test_a_flipped_start_is_dual_feasible_and_reaches_the_lp_value(rng, symmetric):
    """``hull_lp._flipped``: the optimal basis of one objective, with the nonbasic variables
    whose reduced costs have the wrong sign for the next objective moved to their other bound,
    keeps its basic set, is dual feasible for that objective (the compiled dual simplex starts
    from it without a phase 1) and ends at the LP's value (linprog)."""
    from setreps.lp.dense_simplex import OPTIMAL, STATUS_BASIC, _dual_feasible, dual_simplex
    from setreps.lp.model import DENSE_MAX_ITER, MODEL_TOL
    from setreps_backends.constrained_zonotope.hull_lp import _flipped

    for _ in range(10):
        n, nc, q = 3, int(rng.integers(1, 8)), int(rng.integers(12, 30))
        C, A_eq, b, _ = _hull_lp_case(rng, n, nc, q, centered=symmetric)
        models = cz_difference._HullModels(C, A_eq, b, symmetric=symmetric)
        lp, ub = models.lp, rng.uniform(0.5, 1.0, q)
        r = 0.5 * np.abs(C) @ ub * rng.uniform(0.3, 0.9, n)
        lp.lb[:], lp.ub[:] = -ub, ub
        lp.rl[nc:], lp.ru[nc:] = -r, r
        step = models.nsign
        prev = dual_simplex((lp.costs[0], lp.K, lp.rl, lp.ru, lp.lb, lp.ub), lp.slack[0], DENSE_MAX_ITER,
                            MODEL_TOL, lp.slack_inverse, 0)
        assert prev.optimal
        for o in range(step, lp.costs.shape[0], step):
            data = (lp.costs[o], lp.K, lp.rl, lp.ru, lp.lb, lp.ub)
            start = _flipped(*data, prev.status, prev.inverse)
            assert np.array_equal(start == STATUS_BASIC, prev.status == STATUS_BASIC)
            # reduced costs of the start: d = c - K^T y with B^T y = c_B, K = [A, -I]
            nr = lp.K.shape[0]
            K = np.hstack([lp.K, -np.eye(nr)])
            cost = np.r_[lp.costs[o], np.zeros(nr)]
            basic = np.flatnonzero(start == STATUS_BASIC)
            d = cost - K.T @ np.linalg.solve(K[:, basic].T, cost[basic])
            lo, hi = np.r_[lp.lb, lp.rl], np.r_[lp.ub, lp.ru]
            assert _dual_feasible(start, lo, hi, d, 1e-9)
            out = dual_simplex(data, start, DENSE_MAX_ITER, MODEL_TOL, prev.inverse, prev.age)
            assert out.code == OPTIMAL
            i, sign = divmod(o, step)
            g = C[i] if sign == 0 else -C[i]
            assert np.isclose(-out.x @ lp.costs[o] * models.cost_scale[i], _lp_max(g, C, A_eq, b, ub, r),
                              rtol=1e-7, atol=1e-9)
            prev = out
