"""The LP layer: HiGHS and a compiled dual simplex, one job per module.

- ``setreps.lp.highs``: pooled HiGHS instances, one-shot LPs (``solve_lp``, and the
  ``lp_engine`` switch to scipy's linprog), and the one retry policy (``RETRIES``,
  ``solve_with_retries``);
- ``setreps.lp.model``: persistent LPs re-solved warm (``HighsModel``, ``WarmStartLP``);
- ``setreps.lp.dense_simplex``: the compiled bounded dual simplex (``dual_simplex``), the fast
  path of ``HighsModel.solve_warm`` for small dense LPs.

The names other modules use are re-exported here.
"""

from .highs import (DEFAULT_TOL, FEASIBILITY_TOL, INF, LARGE_LP_NONZEROS, RETRIES, Attempt, LPResult,
                    current_engine, dense_to_csc, lp_engine, new_highs, recycle_on_release, solve_lp,
                    solve_with_retries)
from .model import DENSE_MAX_ITER, DENSE_MAX_ROWS, MODEL_TOL, DenseBasis, HighsModel, WarmStartLP

__all__ = ["DEFAULT_TOL", "DENSE_MAX_ITER", "DENSE_MAX_ROWS", "FEASIBILITY_TOL", "INF", "LARGE_LP_NONZEROS",
           "MODEL_TOL", "RETRIES", "Attempt", "DenseBasis", "HighsModel", "LPResult", "WarmStartLP",
           "current_engine", "dense_to_csc", "lp_engine", "new_highs", "recycle_on_release", "solve_lp",
           "solve_with_retries"]
