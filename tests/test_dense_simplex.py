"""The compiled dual simplex (setreps.lp.dense_simplex): on random LPs it agrees with HiGHS
whenever it answers, and it answers nothing it cannot certify."""

from __future__ import annotations

import numpy as np
import pytest

from setreps.lp import dense_simplex as ds
from setreps.lp.model import DenseBasis, HighsModel


def _random_lp(rng: np.random.Generator, rows: int, cols: int):
    """A feasible, bounded LP of the controller's form: rows normalized, some equality rows,
    free and bounded columns, a point x0 inside."""
    A = rng.normal(size=(rows, cols))
    A /= np.abs(A).max(axis=1, keepdims=True)
    x0 = rng.uniform(-0.5, 0.5, cols)
    act = A @ x0
    rl = act - rng.uniform(0.1, 1.0, rows)
    ru = act + rng.uniform(0.1, 1.0, rows)
    eq = rng.random(rows) < 0.3
    rl[eq] = ru[eq] = act[eq]
    rl[rng.random(rows) < 0.3] = -np.inf
    lb, ub = np.full(cols, -1.0), np.full(cols, 1.0)
    free = rng.random(cols) < 0.2
    lb[free], ub[free] = -np.inf, np.inf
    # keep it bounded: every free column is also boxed by a pair of rows
    extra = np.flatnonzero(free)
    E = np.zeros((extra.size, cols))
    E[np.arange(extra.size), extra] = 1.0
    A = np.vstack([A, E])
    rl, ru = np.r_[rl, np.full(extra.size, -2.0)], np.r_[ru, np.full(extra.size, 2.0)]
    return rng.normal(size=cols), A, rl, ru, lb, ub


def _lagrangian_bound(c, A, rl, ru, lb, ub, y) -> float:
    """min over the bounds of c^T x - y^T (A x - w), w in [rl, ru]: a lower bound of the LP
    for any y (-inf where a reduced cost or a dual points at an infinite bound)."""
    d = c - A.T @ y
    d[np.abs(d) <= 1e-9] = 0.0
    yy = np.where(np.abs(y) <= 1e-9, 0.0, y)
    with np.errstate(invalid="ignore"):
        cols = np.where(d > 0, d * lb, np.where(d < 0, d * ub, 0.0))
        rows = np.where(yy > 0, yy * rl, np.where(yy < 0, yy * ru, 0.0))
    return float(cols.sum() + rows.sum())


def _feasibility(A, rl, ru, lb, ub, x) -> float:
    act = A @ x
    return float(max(np.max(rl - act), np.max(act - ru), np.max(lb - x), np.max(x - ub)))


@pytest.mark.parametrize("seed", range(40))
def test_from_a_nearby_optimal_basis_it_matches_highs(seed):
    """Solve an LP with HiGHS, move its row bounds (the controller's change of state), and
    re-solve from the old basis: when the kernel says optimal, its point is feasible and its
    objective is HiGHS's cold optimum; otherwise it gives a code, never a point."""
    rng = np.random.default_rng(seed)
    c, A, rl, ru, lb, ub = _random_lp(rng, int(rng.integers(3, 12)), int(rng.integers(4, 25)))
    m = HighsModel(c, A, rl, ru, lb, ub, where="test LP")
    first = m.solve_warm(None, want_basis=True)
    assert first.optimal
    start = m.basis_status()  # (a tall model keeps HiGHS's own basis objects in first.basis)
    # the optimal basis of the same LP: optimal with no pivot, the same point
    out = ds.dual_simplex(m.dense_lp(), start, 200, 1e-9)
    assert out.optimal and out.pivots == 0
    assert abs(c @ out.x - first.objective) <= 1e-8 * (1 + abs(first.objective))
    shift = rng.normal(scale=0.2 if seed % 2 else 1.0, size=A.shape[0])  # near, and far
    rows = np.arange(A.shape[0])
    m.set_row_bounds(rows, rl + shift, ru + shift)
    out = ds.dual_simplex(m.dense_lp(), start, 200, 1e-9)
    code, x, status, y = out.code, out.x, out.status, out.row_dual
    cold = HighsModel(c, A, rl + shift, ru + shift, lb, ub, where="test LP").solve()
    if code == ds.OPTIMAL:
        assert cold.optimal
        assert _feasibility(A, rl + shift, ru + shift, lb, ub, x) <= 1e-9
        assert abs(c @ x - cold.objective) <= 1e-7 * (1 + abs(cold.objective))
        assert np.count_nonzero(status == ds.STATUS_BASIC) == A.shape[0]
        # the row duals certify the optimum: the Lagrangian bound at y equals c^T x
        bound = _lagrangian_bound(c, A, rl + shift, ru + shift, lb, ub, y)
        assert abs(bound - c @ x) <= 1e-7 * (1 + abs(cold.objective))
    else:
        assert code in (ds.NO_ENTERING, ds.NOT_DUAL_FEASIBLE, ds.ITERATION_LIMIT, ds.SINGULAR)
        if code == ds.NO_ENTERING:  # the dual ray: HiGHS finds no feasible point either
            assert cold.status == "infeasible"
    # through the model, the answer is HiGHS's either way
    res = m.solve_warm(first.basis)
    assert res.status == cold.status
    if res.optimal:
        assert abs(res.objective - cold.objective) <= 1e-7 * (1 + abs(cold.objective))


def test_a_basis_that_is_not_dual_feasible_is_refused():
    """max x + y from the slack basis (x, y at their lower bounds): improving directions exist,
    so the dual simplex may not start there."""
    A = np.array([[1.0, 2.0], [3.0, 1.0]])
    status = np.array([0, 0, 1, 1], np.int8)
    lp = (np.array([-1.0, -1.0]), A, np.full(2, -np.inf), np.array([4.0, 6.0]), np.zeros(2), np.full(2, 10.0))
    code = ds.dual_simplex(lp, status, 50, 1e-9).code
    assert code == ds.NOT_DUAL_FEASIBLE


def test_an_infeasible_lp_gets_no_point():
    """x + y >= 3 with x, y in [0, 1], min x + y from x, y at their lower bounds: the row
    has no entering column (a dual ray), and the kernel says so instead of answering."""
    A = np.array([[1.0, 1.0]])
    status = np.array([0, 0, 1], np.int8)
    lp = (np.ones(2), A, np.array([3.0]), np.array([np.inf]), np.zeros(2), np.ones(2))
    code = ds.dual_simplex(lp, status, 50, 1e-9).code
    assert code == ds.NO_ENTERING
    m = HighsModel(np.ones(2), A, np.array([3.0]), np.array([np.inf]), np.zeros(2), np.ones(2), where="test LP")
    assert m.solve_warm(status).status == "infeasible"  # HiGHS decides


@pytest.mark.parametrize("status", [np.array([1, 1, 1], np.int8), np.array([0, 0], np.int8),
                                    np.array([3, 0, 1], np.int8), np.array([4, 0, 1], np.int8)])
def test_malformed_bases_are_reported(status):
    """Too many basics, a wrong length, a bounded column marked free, HiGHS's 'nonbasic'."""
    lp = (np.ones(2), np.array([[1.0, 1.0]]), np.array([0.5]), np.array([np.inf]), np.zeros(2), np.ones(2))
    code = ds.dual_simplex(lp, status, 50, 1e-9).code
    assert code == ds.BAD_BASIS


def test_a_singular_basis_is_reported():
    """Two basic columns that are parallel."""
    A = np.array([[1.0, 2.0], [2.0, 4.0]])
    status = np.array([1, 1, 0, 0], np.int8)
    code = ds.dual_simplex((np.zeros(2), A, np.zeros(2), np.ones(2), -np.ones(2), np.ones(2)), status, 50, 1e-9).code
    assert code == ds.SINGULAR


def test_polish_uses_the_basis_of_the_last_answer():
    """After the compiled path answered, ``polish`` recomputes that answer's vertex, not the
    one of HiGHS's older basis."""
    A = np.array([[1.0, 2.0], [3.0, 1.0]])
    m = HighsModel(np.array([-1.0, -1.0]), A, np.full(2, -np.inf), np.array([4.0, 6.0]), np.zeros(2),
                   np.full(2, 10.0), where="test LP")
    start = m.solve_warm(None, want_basis=True).basis
    m.set_row_bounds(np.array([0, 1]), np.full(2, -np.inf), np.array([4.0, 30.0]))
    res = m.solve_warm(start)
    assert m.dense_counts["optimal"] == 1
    np.testing.assert_allclose(m.polish(), res.x, atol=1e-12)
    np.testing.assert_allclose(res.x, [4.0, 0.0], atol=1e-12)  # x + 2y <= 4 binds alone


@pytest.mark.parametrize("seed", range(20))
def test_a_stored_inverse_is_brought_up_to_date_in_changed_columns(seed):
    """The controller's pattern: re-solve from the optimal basis of the previous state after
    its input columns changed (``set_block``) and its rows moved. Starting from the returned
    ``DenseBasis`` (B^{-1} kept, the changed columns replaced) gives what a start from the bare
    status gives (the inverse recomputed) and what HiGHS gives cold; an inverse that does not
    belong to the basis is recomputed, not used."""
    rng = np.random.default_rng(100 + seed)
    rows = int(rng.integers(3, 10))
    c, A, rl, ru, lb, ub = _random_lp(rng, rows, int(rng.integers(2 * rows, 26)))
    m = HighsModel(c, A, rl, ru, lb, ub, where="test LP")
    assert m.dense  # no more rows than columns: the compiled path's model
    start = m.solve_warm(None, want_basis=True).basis
    again = m.solve_warm(start)  # the compiled path: its basis carries the inverse
    assert m.dense_counts["optimal"] == 1 and isinstance(again.basis, DenseBasis)
    basis = again.basis
    np.testing.assert_allclose(basis.inverse @ _basis_columns(m.A, basis.status), np.eye(A.shape[0]), atol=1e-9)
    block = A[:, :2] * (1 + 0.1 * rng.normal(size=(A.shape[0], 2)))
    m.set_block(slice(0, A.shape[0]), slice(0, 2), block)
    shift = rng.normal(scale=0.1, size=A.shape[0])
    m.set_row_bounds(np.arange(A.shape[0]), rl + shift, ru + shift)
    args = (m.dense_lp(), basis.status, 200, 1e-9)
    kept = ds.dual_simplex(*args, basis.inverse, basis.age, m.volatile)
    fresh = ds.dual_simplex(*args)
    wrong = ds.dual_simplex(*args, np.eye(A.shape[0]), 0, ds.NO_COLUMNS)
    A2 = A.copy()
    A2[:, :2] = block
    cold = HighsModel(c, A2, rl + shift, ru + shift, lb, ub, where="test LP").solve()
    if kept.optimal:  # the kept inverse was used: its age counts the two replacements
        replaced = np.count_nonzero(basis.status[:2] == ds.STATUS_BASIC)
        assert kept.age == basis.age + replaced + kept.pivots
    for code, x, status, _, _, inverse, _ in (kept, fresh, wrong):
        assert code == fresh.code
        if code == ds.OPTIMAL:
            assert _feasibility(A2, rl + shift, ru + shift, lb, ub, x) <= 1e-9
            assert abs(c @ x - cold.objective) <= 1e-7 * (1 + abs(cold.objective))
            np.testing.assert_allclose(inverse @ _basis_columns(A2, status), np.eye(A.shape[0]), atol=1e-8)


def _basis_columns(A: np.ndarray, status: np.ndarray) -> np.ndarray:
    """The basic columns of [A, -I], in the order of the statuses."""
    K = np.hstack([A, -np.eye(A.shape[0])])
    return K[:, status == ds.STATUS_BASIC]


@pytest.mark.parametrize("seed", range(20))
def test_the_slack_basis_is_a_cold_start_of_the_compiled_path(seed):
    """Boxed columns (the hull LPs of Algorithm 1's candidates): from the slack basis with
    every column at its cost's preferred bound, the kernel reaches HiGHS's optimum, and a
    model the compiled path answers never builds a HiGHS instance."""
    rng = np.random.default_rng(200 + seed)
    rows = int(rng.integers(2, 10))
    cols = int(rng.integers(2 * rows, 30))
    A = rng.normal(size=(rows, cols))
    A /= np.abs(A).max(axis=1, keepdims=True)
    x0 = rng.uniform(-0.5, 0.5, cols)
    rl, ru = A @ x0 - rng.uniform(0, 0.5, rows), A @ x0 + rng.uniform(0, 0.5, rows)
    eq = rng.random(rows) < 0.5
    rl[eq] = ru[eq] = (A @ x0)[eq]
    c = rng.normal(size=cols)
    c[rng.random(cols) < 0.2] = 0.0
    m = HighsModel(c, A, rl, ru, -np.ones(cols), np.ones(cols), where="test LP")
    start = m.slack_basis()
    assert start is not None and m._h is None
    res = m.solve_warm(start)
    cold = HighsModel(c, A, rl, ru, -np.ones(cols), np.ones(cols), where="test LP").solve()
    assert res.optimal and abs(res.objective - cold.objective) <= 1e-7 * (1 + abs(cold.objective))
    assert m.dense_counts["optimal"] == 1 and res.certified and m._h is None
    assert _feasibility(A, rl, ru, -np.ones(cols), np.ones(cols), res.x) <= 1e-9


def test_the_slack_basis_needs_finite_preferred_bounds():
    """A column whose cost pulls it to an infinite bound has no dual feasible slack start; a
    free column of zero cost sits at zero."""
    A = np.array([[1.0, 1.0, 1.0]])
    m = HighsModel(np.array([1.0, 0.0, -1.0]), A, np.array([0.0]), np.array([1.0]),
                   np.array([0.0, -np.inf, -np.inf]), np.array([1.0, np.inf, 2.0]), where="test LP")
    np.testing.assert_array_equal(m.slack_basis().status, [ds.STATUS_LOWER, ds.STATUS_ZERO, ds.STATUS_UPPER,
                                                           ds.STATUS_BASIC])
    m.set_cost(np.array([-1.0, 0.0, -1.0]))  # column 0 now prefers its upper bound 1: fine
    assert m.slack_basis() is not None
    m.set_cost(np.array([1.0, 1.0, -1.0]))  # column 1 would go to -inf
    assert m.slack_basis() is None
