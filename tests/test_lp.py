"""The HiGHS layer: pooled instances, models that share rows, and the one retry policy."""

from __future__ import annotations

import gc

import numpy as np
import pytest

from setreps.errors import SolverError
from setreps.lp import highs
from setreps.lp.dense_simplex import dual_simplex
from setreps.lp.model import HighsModel, WarmStartLP
from setreps.next_state_lp import BasisMemory


def _model(cost=(-1.0, -1.0)):
    # max x + y s.t. x + 2y <= 4, 3x + y <= 6, 0 <= x, y <= 10
    return HighsModel(np.array(cost), np.array([[1.0, 2.0], [3.0, 1.0]]), np.full(2, -np.inf),
                      np.array([4.0, 6.0]), np.zeros(2), np.full(2, 10.0), where="test LP")


def test_a_freed_model_gives_its_instance_back_reset():
    gc.collect()
    highs._POOL.clear()
    m = _model()
    h = m.h
    h.setOptionValue("primal_feasibility_tolerance", 1e-3)
    h.setOptionValue("simplex_strategy", 1)
    del m
    gc.collect()
    assert highs._POOL and highs._POOL[-1] is h
    again = highs.new_highs()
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
    assert dual_simplex(m.dense_lp(), start, 50, 1e-9).pivots > 0
    # ... and none from the recalled basis of the nearest key
    start = memory.recall(np.array([0.1]))
    out = dual_simplex(m.dense_lp(), start, 50, 1e-9)
    assert out.optimal and out.pivots == 0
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


def test_the_collector_is_kept_off_the_objects_that_outlive_a_recursion():
    """``long_lived_frozen`` (the recursion's loop runs inside it): inside, the objects tracked
    before it are frozen (the cyclic collector does not traverse them) and a cycle made inside
    is still collected; after it nothing is frozen."""
    import gc

    from setreps.memory import long_lived_frozen

    before = len(gc.get_objects())
    with long_lived_frozen():
        assert gc.get_freeze_count() >= before // 2
        cycle: list = []
        cycle.append(cycle)
        del cycle
        assert gc.collect() >= 1
    assert gc.get_freeze_count() == 0


def test_a_large_one_shot_lp_is_not_left_loaded():
    """After a one-shot LP above LARGE_LP_NONZEROS, the reused HiGHS instance holds no model
    (an unreduced CZ's exact inscribed-box LP would otherwise keep 40 MB); a small one stays."""
    from scipy import sparse

    n = 400
    A = sparse.random(n, n, density=0.7, random_state=1, format="csc") + sparse.eye(n, format="csc")
    assert A.nnz > highs.LARGE_LP_NONZEROS
    res = highs.solve_lp(-np.ones(n), A, np.full(n, 10.0), lb=0.0, ub=1.0, where="large test LP")
    assert res.optimal
    assert highs._one_shot_highs().getNumCol() == 0
    highs.solve_lp(-np.ones(2), np.eye(2), np.ones(2), lb=0.0, ub=1.0, where="small test LP")
    assert highs._one_shot_highs().getNumCol() == 2


def _troubled(monkeypatch, failures: int) -> list[tuple[highs.Attempt, object, dict[str, object]]]:
    """HiGHS ending its first ``failures`` runs with "Unknown" (numerical trouble): the list
    fills with (attempt, instance, options that attempt ran with) per run, in order."""
    real_try, real_run, calls, current = highs._try, highs.run, [], []

    def try_(lp, attempt):
        current[:] = [attempt]
        return real_try(lp, attempt)

    def run(h, where, ncols):
        keys = (*highs.TOLERANCES, "simplex_strategy", "presolve")
        calls.append((current[0], h, {key: highs.option(h, key) for key in keys}))
        if len(calls) <= failures:
            raise SolverError(f"{where}: HiGHS returned Unknown", status="Unknown")
        return real_run(h, where, ncols)

    monkeypatch.setattr(highs, "_try", try_)
    monkeypatch.setattr(highs, "run", run)
    return calls


def test_the_retry_policy_makes_its_attempts_in_order(monkeypatch):
    """Every run failing: the five attempts of RETRIES, in their order, each with the options
    it documents (the model's own restored after each), then the last SolverError."""
    m = _model()
    assert m.solve().optimal
    own = {key: highs.option(m.h, key) for key in (*highs.TOLERANCES, "simplex_strategy")}
    calls = _troubled(monkeypatch, failures=len(highs.RETRIES))
    with pytest.raises(SolverError, match="Unknown"):
        m.solve()
    assert [attempt.name for attempt, _, _ in calls] == ["warm", "default tolerances", "fresh", "cleared",
                                                         "other simplex"]
    (_, h1, o1), (_, h2, o2), (_, h3, o3), (_, h4, o4), (_, h5, o5) = calls
    assert h1 is h2 is h4 is h5 is m.h and h3 is not m.h
    key = "primal_feasibility_tolerance"
    assert o1[key] == o4[key] == own[key]
    assert own["primal_feasibility_tolerance"] == 1e-9  # the model's (MODEL_TOL), tighter than DEFAULT_TOL
    assert o2["primal_feasibility_tolerance"] == o2["dual_feasibility_tolerance"] == highs.DEFAULT_TOL
    assert o3["presolve"] == "on" and o3["simplex_strategy"] == 1 and o1["presolve"] == "off"
    assert o1["simplex_strategy"] == highs.PRIMAL_SIMPLEX and o5["simplex_strategy"] == highs.DUAL_SIMPLEX
    assert o5["dual_feasibility_tolerance"] == highs.DEFAULT_TOL
    assert {key: highs.option(m.h, key) for key in own} == own  # the model's options are back


@pytest.mark.parametrize("failures", range(len(highs.RETRIES)))
def test_the_first_attempt_that_answers_is_the_answer(monkeypatch, failures):
    """After ``failures`` failed runs the next attempt answers, with the LP's optimum, and the
    result names it; no further attempt runs."""
    m = _model()
    calls = _troubled(monkeypatch, failures)
    res = m.solve()
    assert res.optimal and res.attempt is highs.RETRIES[failures] and len(calls) == failures + 1
    np.testing.assert_allclose(res.x, [1.6, 1.2], atol=1e-9)


def test_a_rejected_point_counts_as_a_failed_attempt():
    """A caller's check that rejects the first optimal point: the next attempt answers."""
    m = _model()
    seen = []

    def check(res):
        seen.append(res)
        return None if len(seen) == 1 else res._replace(objective=-3.0)

    res = m.solve(check)
    assert len(seen) == 2 and res.attempt.name == "default tolerances" and res.objective == -3.0


def test_warm_start_lp_retries_numerical_trouble(monkeypatch):
    """HiGHS ending a warm-started solve with "Unknown" (numerical trouble) is retried by the
    policy instead of stopping the recursion; an answer from a fresh instance leaves no basis
    behind (HiGHS's own instance does not hold it)."""
    model = WarmStartLP("test LP")
    start, index, value = highs.dense_to_csc(np.array([[1.0, 1.0]]))
    args = (np.array([-1.0, -1.0]), np.zeros(2), np.ones(2), np.array([-np.inf]), np.array([1.5]),
            start, index, value)
    assert model.solve(*args).objective == pytest.approx(-1.5)
    assert model.basis_status((2, 1)) is not None
    calls = _troubled(monkeypatch, failures=2)
    res = model.solve(*args)
    assert res.optimal and res.objective == pytest.approx(-1.5) and len(calls) == 3
    assert res.elsewhere and calls[2][1] is not model.h  # the third attempt ran in a fresh instance
    assert model.basis_status((2, 1)) is None
