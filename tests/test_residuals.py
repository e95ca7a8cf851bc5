"""Certain residuals (setreps.lp.residuals) and the controller checks that use them.

The chain family at n = 6 with constrained zonotopes builds, by its expansive A_k^{-1}, a
Lambda_k whose zonotope part is about 1e9 times the set: the double-precision value of
G lam - M u - (y - c) is then wrong by up to the acceptance tolerance itself, and every
candidate point of the controller LP at the first rollout's step 38 was rejected on it,
although the exact residual of one of them is below FEASIBILITY_TOL.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from numba import njit

from setreps.lp.dense_simplex import OPTIMAL, RESIDUAL, _certified
from setreps.lp.residuals import REFINE_ABOVE, certain_residual, equality_violation, inequality_violation


def _exact(A: np.ndarray, x: np.ndarray, b: np.ndarray) -> list[Fraction]:
    return [sum((Fraction(a) * Fraction(v) for a, v in zip(row, x)), Fraction(0)) - Fraction(bi)
            for row, bi in zip(A, b)]


def _cancelling_rows(rng: np.random.Generator, rows: int, cols: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows with entries up to 1e9 whose products cancel to O(1e-7): the regime of the chain's CZ."""
    A = rng.standard_normal((rows, cols)) * 10.0 ** rng.uniform(0, 9, size=cols)
    x = rng.uniform(-1, 1, cols)
    b = A @ x + rng.standard_normal(rows) * 1e-7
    return A, x, b


@pytest.mark.parametrize("seed", range(20))
def test_the_bound_holds_for_the_exact_residual(seed: int) -> None:
    rng = np.random.default_rng(seed)
    A, x, b = _cancelling_rows(rng, 4, 60)
    r, err = certain_residual(A, x, b)
    for ri, ei, ex in zip(r, err, _exact(A, x, b)):
        assert abs(Fraction(ri) - ex) <= Fraction(ei)
    # the refined rows are as accurate as twice the working precision: far below the tolerances
    assert float(np.max(err)) < 1e-12


def test_well_scaled_rows_keep_the_double_value() -> None:
    rng = np.random.default_rng(0)
    A = rng.standard_normal((5, 8))
    x = rng.uniform(-1, 1, 8)
    b = rng.standard_normal(5)
    r, err = certain_residual(A, x, b)
    np.testing.assert_array_equal(r, A @ x - b)
    assert float(np.max(err)) <= REFINE_ABOVE
    for ri, ei, ex in zip(r, err, _exact(A, x, b)):
        assert abs(Fraction(ri) - ex) <= Fraction(ei)


def test_double_precision_misjudges_where_the_certain_value_does_not() -> None:
    """Some row among these cancelling ones has its double value off by more than 1e-8, the
    order of FEASIBILITY_TOL: the check cannot be made on it."""
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(20):
        A, x, b = _cancelling_rows(rng, 4, 60)
        exact = np.array([float(e) for e in _exact(A, x, b)])
        worst = max(worst, float(np.max(np.abs((A @ x - b) - exact))))
        assert abs(equality_violation(A, x, b) - float(np.max(np.abs(exact)))) < 1e-12
        assert inequality_violation(A, x, b) >= float(np.max(exact))
    assert worst > 1e-8


def test_no_rows() -> None:
    assert equality_violation(np.zeros((0, 3)), np.ones(3), np.zeros(0)) == 0.0
    assert inequality_violation(np.zeros((0, 3)), np.ones(3), np.zeros(0)) == -np.inf


@njit
def _activity(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    return A @ v


def test_the_compiled_simplex_certifies_on_the_exact_residual() -> None:
    """A point whose rows the double activity meets exactly (rl = ru = fl(A v)) but the exact
    one misses by more than the tolerance: not certified (the caller re-solves and checks it);
    a well-scaled row is."""
    rng = np.random.default_rng(5)
    for _ in range(50):
        A, v, _ = _cancelling_rows(rng, 1, 30)
        act = _activity(A, v)  # A @ v as the compiled check evaluates it
        miss = abs(float(_exact(A, v, act)[0]))
        if miss > 1e-8:
            break
    assert miss > 1e-8  # the double activity is off by far more than tol
    nv = v.size
    free = np.full(nv, np.inf)
    status = np.ones(nv + 1, dtype=np.int8)
    code = _certified(A, act, act, -free, free, np.r_[v, 0.0], nv, status, 0, 1e-9, np.zeros(1))[0]
    assert code == RESIDUAL
    A_small = rng.standard_normal((1, nv))
    act = _activity(A_small, v)
    code = _certified(A_small, act, act, -free, free, np.r_[v, 0.0], nv, status, 0, 1e-9, np.zeros(1))[0]
    assert code == OPTIMAL


@pytest.fixture(scope="module")
def chain6_cz():
    from setreps.bench_scaling import chain_problem
    from setreps.controller import TrackingController
    from setreps.recursion import backward_recursion
    from setreps.run import backward_options, make_backend

    study, problem = chain_problem(6, 200)
    # without reconditioning (docs/operators.md#cz-conditioning): the ill-conditioned regime
    backend = make_backend(study, "constrained_zonotope", recondition="none")
    res = backward_recursion(problem, backend, backward_options(study, False))
    ctl = study.controller
    return TrackingController(res, ctl["relaxation"], ctl["objective"], ctl["input_set"])


def test_chain6_cz_zero_disturbance_rollout(chain6_cz) -> None:
    """The rollout without disturbance reaches Xt; its step-38 LP was the first refused."""
    from setreps.simulate import rollouts

    G = chain6_cz.result.sets[38].G
    hull = chain6_cz.backend.interval_hull(chain6_cz.result.sets[38])
    assert float(np.abs(G).sum(axis=1).max()) > 1e6 * float(np.max(hull.hi - hull.lo))  # the regime
    s = rollouts(chain6_cz, 1).summary()
    assert (s["unsafe"], s["missed_target"], s["infeasible"]) == (0, 0, 0)


@pytest.mark.slow
def test_chain6_cz_rollouts_200(chain6_cz) -> None:
    from setreps.simulate import rollouts

    report = rollouts(chain6_cz, 200)
    s = report.summary()
    assert (s["unsafe"], s["missed_target"], s["infeasible"]) == (0, 0, 0), report.failures[:3]
