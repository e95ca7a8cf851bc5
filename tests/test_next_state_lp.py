"""The dynamics rows of the controller LPs and their warm start (setreps.next_state_lp): a
sequence of states, each with its own input block M and right-hand side, gives what HiGHS
gives cold on the same data, whether the compiled path or HiGHS answers; HiGHS's own instance
stays in step with what the compiled path wrote."""

from __future__ import annotations

import numpy as np
import pytest

from setreps import next_state_lp
from setreps.controller_rows import TargetFrame
from setreps.lp.model import HighsModel
from setreps.next_state_lp import NextStateLP


def _family(rng: np.random.Generator, n: int, m: int, rows: int, cols: int):
    """Data of a controller-shaped LP: the first n rows are the dynamics rows (equalities,
    the first m columns the input block), the others loose inequalities; every column boxed."""
    A = rng.normal(size=(rows, cols))
    A /= np.abs(A).max(axis=1, keepdims=True)
    rl, ru = np.full(rows, -np.inf), np.abs(A).sum(axis=1) * rng.uniform(0.3, 0.9, rows)
    return rng.normal(size=cols), A, rl, ru, -np.ones(cols), np.ones(cols)


def _state(rng, A, ru, n, m, center, scale, M):
    """(y, A, key): a next state y reachable from a point of the box that meets the inequality
    rows (upper bounds ``ru``), the matrix with its input block for M, the scaled state."""
    A = A.copy()
    A[:n, :m] = -M / scale[:, None]
    for _ in range(100):
        v = rng.uniform(-0.6, 0.6, A.shape[1])
        if np.all(A[n:] @ v <= ru[n:]):
            break
    key = A[:n] @ v
    return center + scale * key, A, key


def _check_against_cold(res, cost, A, rl, ru, lb, ub) -> None:
    cold = HighsModel(cost, A, rl, ru, lb, ub, where="cold").solve()
    assert res.optimal and cold.optimal
    assert abs(res.objective - cold.objective) <= 1e-7 * (1 + abs(cold.objective))
    act = A @ res.x
    assert max(np.max(rl - act), np.max(act - ru), np.max(lb - res.x), np.max(res.x - ub)) <= 1e-7


@pytest.mark.parametrize("seed", range(20))
def test_a_sequence_of_states_matches_highs_cold(seed):
    """Eight states per LP, the input block changed in some and kept in others: every answer is
    HiGHS's cold optimum on the same data, the first from the slack basis and the later ones
    from stored bases; a HiGHS solve of the model between them sees the current rows."""
    rng = np.random.default_rng(300 + seed)
    n, m = 3, 2
    rows = int(rng.integers(n + 2, 12))
    cost, A0, rl, ru, lb, ub = _family(rng, n, m, rows, int(rng.integers(2 * rows, 30)))
    center, scale = rng.normal(size=n), rng.uniform(0.5, 2.0, n)
    model = HighsModel(cost, A0, rl, ru, lb, ub, where="test LP")
    lp = NextStateLP(model, n, m, TargetFrame.of(center, scale))
    M0 = rng.normal(size=(n, m))
    M = M0
    for step in range(8):
        if step % 3 != 2:  # the input block changes with the state (a little), except every third step
            M = M0 + 0.05 * rng.normal(size=(n, m))
        y, A, key = _state(rng, A0, ru, n, m, center, scale, M)
        rows_lo, rows_hi = rl.copy(), ru.copy()
        rows_lo[:n] = rows_hi[:n] = key
        res = lp.solve(y, M)
        _check_against_cold(res, cost, A, rows_lo, rows_hi, lb, ub)
        np.testing.assert_allclose(model.A, A, atol=1e-15)
        if step == 4:  # HiGHS's instance is built now, from the rows as they are ...
            _check_against_cold(model.solve(), cost, A, rows_lo, rows_hi, lb, ub)
    # ... and it is brought up to date with what the compiled path wrote since
    _check_against_cold(model.solve(), cost, A, rows_lo, rows_hi, lb, ub)
    assert model.dense_counts["optimal"] >= 6, model.dense_counts  # the compiled path answered most


def test_where_the_compiled_path_stops_highs_answers_and_its_basis_is_kept(monkeypatch):
    """With no pivots allowed the compiled path gives up on a state that needs some; HiGHS
    then solves from the recalled basis, and its optimal basis (a status without inverse) is
    stored: the same state again needs no pivot."""
    rng = np.random.default_rng(7)
    n, m = 3, 2
    cost, A0, rl, ru, lb, ub = _family(rng, n, m, 9, 24)
    center, scale = np.zeros(n), np.ones(n)
    model = HighsModel(cost, A0, rl, ru, lb, ub, where="test LP")
    lp = NextStateLP(model, n, m, TargetFrame.of(center, scale))
    monkeypatch.setattr(next_state_lp, "DENSE_MAX_ITER", 0)
    M = rng.normal(size=(n, m))
    y, A, key = _state(rng, A0, ru, n, m, center, scale, M)
    res = lp.solve(y, M)
    rows_lo, rows_hi = rl.copy(), ru.copy()
    rows_lo[:n] = rows_hi[:n] = key
    _check_against_cold(res, cost, A, rows_lo, rows_hi, lb, ub)
    assert model.dense_counts["iteration limit"] == 1 and not res.certified  # HiGHS answered
    assert lp._age[0] == -1  # stored without an inverse
    again = lp.solve(y, M)  # from HiGHS's optimal basis: optimal at once, no pivot needed
    assert model.dense_counts["optimal"] == 1 and again.certified
    assert abs(again.objective - res.objective) <= 1e-9 * (1 + abs(res.objective))


def test_without_a_slack_start_the_first_state_goes_to_highs():
    """A column whose cost pulls it to an infinite bound: no dual feasible slack basis, so the
    first LP is HiGHS's ("no start"), and the next one starts from its basis."""
    rng = np.random.default_rng(11)
    n, m = 2, 1
    cost, A0, rl, ru, lb, ub = _family(rng, n, m, 6, 14)
    lb[-1], cost[-1] = -np.inf, 1.0  # the last column: free below, pulled down by its cost ...
    A0 = np.vstack([A0, np.eye(14)[-1]])  # ... and bounded below by a row
    rl, ru = np.r_[rl, -5.0], np.r_[ru, np.inf]
    model = HighsModel(cost, A0, rl, ru, lb, ub, where="test LP")
    assert model.slack_basis() is None
    lp = NextStateLP(model, n, m, TargetFrame.of(np.zeros(n), np.ones(n)))
    M = rng.normal(size=(n, m))
    y, A, key = _state(rng, A0, ru, n, m, np.zeros(n), np.ones(n), M)
    rows_lo, rows_hi = rl.copy(), ru.copy()
    rows_lo[:n] = rows_hi[:n] = key
    _check_against_cold(lp.solve(y, M), cost, A, rows_lo, rows_hi, lb, ub)
    assert model.dense_counts == {"no start": 1}
    _check_against_cold(lp.solve(y, M), cost, A, rows_lo, rows_hi, lb, ub)
    assert model.dense_counts["optimal"] == 1


def test_the_stored_bases_are_the_latest_ones(monkeypatch):
    """With room for two bases, a third state replaces the oldest; the recall is from the
    nearest of those kept."""
    monkeypatch.setattr(next_state_lp, "BASIS_MEMORY", 2)
    rng = np.random.default_rng(5)
    n, m = 2, 1
    cost, A0, rl, ru, lb, ub = _family(rng, n, m, 6, 16)
    model = HighsModel(cost, A0, rl, ru, lb, ub, where="test LP")
    lp = NextStateLP(model, n, m, TargetFrame.of(np.zeros(n), np.ones(n)))
    assert lp.capacity == 2
    M = rng.normal(size=(n, m))
    keys = []
    for _ in range(3):
        y, A, key = _state(rng, A0, ru, n, m, np.zeros(n), np.ones(n), M)
        assert lp.solve(y, M).optimal
        keys.append(key)
    assert model.dense_counts["optimal"] == 3
    kept = sorted(map(tuple, lp._keys[:lp._count].tolist()))
    assert kept == sorted(map(tuple, (keys[1], keys[2])))
