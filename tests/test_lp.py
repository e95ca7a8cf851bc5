"""The HiGHS layer: pooled instances and models that share rows."""

from __future__ import annotations

import gc

import numpy as np
import pytest

from setreps import lp
from setreps.dense_simplex import NO_COLUMNS, NO_INVERSE, OPTIMAL, dual_simplex
from setreps.next_state_lp import BasisMemory
from setreps.lp import HighsModel, new_highs

NO_START = (NO_INVERSE, 0, NO_COLUMNS)  # no stored inverse, no changed columns


def _model(cost=(-1.0, -1.0)):
    # max x + y s.t. x + 2y <= 4, 3x + y <= 6, 0 <= x, y <= 10
    return HighsModel(np.array(cost), np.array([[1.0, 2.0], [3.0, 1.0]]), np.full(2, -np.inf),
                      np.array([4.0, 6.0]), np.zeros(2), np.full(2, 10.0), where="test LP")


def test_a_freed_model_gives_its_instance_back_reset():
    gc.collect()
    lp._POOL.clear()
    m = _model()
    h = m.h
    h.setOptionValue("primal_feasibility_tolerance", 1e-3)
    h.setOptionValue("simplex_strategy", 1)
    del m
    gc.collect()
    assert lp._POOL and lp._POOL[-1] is h
    again = new_highs()
    assert again is h
    assert again.getOptionValue("primal_feasibility_tolerance")[1] == 1e-7  # HiGHS's default again
    assert again.getOptionValue("threads")[1] == 1 and again.getOptionValue("output_flag")[1] is False
    assert again.getNumCol() == 0  # the old model is gone


def test_with_cost_shares_rows_and_solves_its_own_objective():
    m = _model()
    other = m.with_cost(np.array([-1.0, 0.0]))
    assert other.h is not m.h
    r1, r2 = m.solve(), other.solve()
    np.testing.assert_allclose(r1.x, [1.6, 1.2], atol=1e-9)
    np.testing.assert_allclose(r2.x[0], 2.0, atol=1e-9)
    other.set_row_bounds(np.array([1]), np.array([-np.inf]), np.array([3.0]))
    assert m.ru[1] == 6.0  # bounds are the copy's own
    np.testing.assert_allclose(other.solve().x[0], 1.0, atol=1e-9)
    np.testing.assert_allclose(m.solve().x, [1.6, 1.2], atol=1e-9)


def test_basis_memory_recalls_the_nearest_key_and_keeps_the_latest():
    """Warm starts from the nearest stored state: the solve starts from that LP's optimal
    basis (no pivot needed when it is still optimal), gives the same optimum as a cold solve,
    and the memory holds the most recent ``capacity`` bases."""
    m = _model()
    rows = np.array([0, 1])
    memory = BasisMemory(capacity=2)
    optimum = {}
    for key, rhs in ((0.0, (4.0, 6.0)), (1.0, (4.0, 30.0))):  # two LPs with different optimal bases
        m.set_row_bounds(rows, np.full(2, -np.inf), np.array(rhs))
        res = m.solve_warm(None, want_basis=True)
        optimum[key] = res.objective
        memory.store(np.array([key]), res.basis)
    assert not np.array_equal(memory.recall(np.array([0.1])), memory.recall(np.array([0.9])))
    # back to the first LP from the basis of the second one: a pivot is needed ...
    m.set_row_bounds(rows, np.full(2, -np.inf), np.array((4.0, 6.0)))
    start = memory.recall(np.array([0.9]))
    assert dual_simplex(m._cost, m.A, m.rl, m.ru, m.lb, m.ub, start, 50, 1e-9, *NO_START)[3] > 0
    # ... and none from the recalled basis of the nearest key
    start = memory.recall(np.array([0.1]))
    code, x, _, pivots, *_ = dual_simplex(m._cost, m.A, m.rl, m.ru, m.lb, m.ub, start, 50, 1e-9, *NO_START)
    assert code == OPTIMAL and pivots == 0
    res = m.solve_warm(start)
    assert abs(res.objective - optimum[0.0]) <= 1e-12
    assert m.dense_counts["optimal"] == 1  # the compiled path answered
    cold = _model().solve()
    assert abs(cold.objective - res.objective) <= 1e-12
    # capacity 2: a third key replaces the oldest (key 0)
    memory.store(np.array([5.0]), res.basis)
    assert sorted(memory._keys[:, 0].tolist()) == [1.0, 5.0]


def test_freed_memory_is_returned_where_the_c_library_can():
    """``malloc_trim`` is asked on glibc (the Linux machines this runs on), and nowhere else."""
    import platform

    from setreps.memory import release_free_memory

    assert release_free_memory() is (platform.libc_ver()[0] == "glibc")


def test_a_large_one_shot_lp_is_not_left_loaded():
    """After a one-shot LP above LARGE_LP_NONZEROS, the reused HiGHS instance holds no model
    (an unreduced CZ's exact inscribed-box LP would otherwise keep 40 MB); a small one stays."""
    from scipy import sparse

    n = 400
    A = sparse.random(n, n, density=0.7, random_state=1, format="csc") + sparse.eye(n, format="csc")
    assert A.nnz > lp.LARGE_LP_NONZEROS
    res = lp.solve_lp(-np.ones(n), A, np.full(n, 10.0), lb=0.0, ub=1.0, where="large test LP")
    assert res.optimal
    assert lp._one_shot_highs().getNumCol() == 0
    lp.solve_lp(-np.ones(2), np.eye(2), np.ones(2), lb=0.0, ub=1.0, where="small test LP")
    assert lp._one_shot_highs().getNumCol() == 2


def test_warm_start_lp_retries_numerical_trouble_cold(monkeypatch):
    """HiGHS ending a warm-started solve with "Unknown" (numerical trouble) is retried once, cold
    at HiGHS's defaults, instead of stopping the recursion."""
    import setreps.lp as lp

    model = lp.WarmStartLP("test LP")
    start, index, value = lp.dense_to_csc(np.array([[1.0, 1.0]]))
    args = (np.array([-1.0, -1.0]), np.zeros(2), np.ones(2), np.array([-np.inf]), np.array([1.5]),
            start, index, value)
    assert model.solve(*args).objective == pytest.approx(-1.5)
    real, calls = lp._run, []

    def troubled(h, where, ncols):
        calls.append(h)
        if len(calls) == 1:
            raise lp.SolverError(f"{where}: HiGHS returned Unknown", status="Unknown")
        return real(h, where, ncols)

    monkeypatch.setattr(lp, "_run", troubled)
    res = model.solve(*args)
    assert res.optimal and res.objective == pytest.approx(-1.5) and len(calls) == 2
    assert calls[1] is not model.h  # the retry ran in a fresh instance
