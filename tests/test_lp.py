"""The HiGHS layer: pooled instances and models that share rows."""

from __future__ import annotations

import gc

import numpy as np

from setreps import lp
from setreps.lp import HighsModel, new_highs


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
