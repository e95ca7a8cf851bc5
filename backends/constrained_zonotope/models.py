"""The HiGHS models of the CZ backend: their options, the matrix cleaning HiGHS would do, and
the persistent factor LP ``FactorLP`` (support queries with a certified bound by LP duality,
docs/operators.md#cz-representation)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from setreps.errors import SolverError
from setreps.lp.highs import DUAL_SIMPLEX, PRIMAL_SIMPLEX, LPResult, OptionValue
from setreps.lp.model import HighsModel
from setreps.tolerances import FEASIBILITY_TOL

if TYPE_CHECKING:
    from .value import ConstrainedZonotope

#: Relative slack added to the certified upper bounds of the interval hull (rounding of the
#: dual certificate's arithmetic).
HULL_SLACK = 1e-12
#: HiGHS drops matrix entries below its ``small_matrix_value`` (1e-9) with a warning; the
#: matrices handed to it are cleaned the same way beforehand. Every decision that matters
#: (hull bounds, which box faces are redundant) is certified by LP duality with the exact
#: arrays, so the dropped entries cannot make a result wrong.
HIGHS_SMALL = 1e-9


#: HiGHS options of this module's models: HiGHS's own defaults (dual simplex, which re-solves
#: fastest after the bound changes these models see; scaling, since their rows are not
#: normalized). ``setreps.lp.HighsModel`` defaults to primal simplex without scaling, tuned
#: for the core's row-normalized controller LP.
MODEL_OPTIONS: dict[str, OptionValue] = {"simplex_strategy": DUAL_SIMPLEX, "simplex_scale_strategy": 2,
                                         "primal_feasibility_tolerance": FEASIBILITY_TOL,
                                         "dual_feasibility_tolerance": FEASIBILITY_TOL}


def new_model(cost, A, row_lower, row_upper, lb, ub, *, where: str) -> HighsModel:
    """A ``HighsModel`` with MODEL_OPTIONS, its matrix cleaned as HiGHS would (``for_highs``)."""
    return HighsModel(cost, for_highs(A), row_lower, row_upper, lb, ub, where=where, options=MODEL_OPTIONS)


def solve_model(model: HighsModel, start=None, *, want_basis: bool = False, compiled: bool = True) -> LPResult:
    """``model.solve_warm(start, want_basis=..., compiled=...)``: by HiGHS with the retries of
    ``setreps.lp.highs.RETRIES``. Where a result matters it is certified by duality separately."""
    return model.solve_warm(start, want_basis=want_basis, compiled=compiled)


def for_highs(M: np.ndarray) -> np.ndarray:
    """M with the entries HiGHS would drop (|m| < HIGHS_SMALL) set to zero."""
    M = np.asarray(M, float)
    small = np.abs(M) < HIGHS_SMALL
    return np.where(small, 0.0, M) if small.any() else M


class FactorLP:
    """max g^T xi s.t. A xi = b, -1 <= xi <= 1 on one persistent HiGHS model: only the cost
    changes between calls, so every solve starts from the previous optimal basis."""

    def __init__(self, cz: "ConstrainedZonotope") -> None:
        p = cz.num_generators
        self.A, self.b = cz.A, cz.b
        self.model = new_model(np.zeros(p), cz.A, cz.b, cz.b, -np.ones(p), np.ones(p),
                               where="constrained zonotope support LP")
        # only the cost changes: the last optimal basis stays primal feasible
        self.model.h.setOptionValue("simplex_strategy", PRIMAL_SIMPLEX)

    def _solve(self, g: np.ndarray, allow_infeasible: bool = False) -> tuple[np.ndarray, float] | None:
        """Solve max g^T xi with the cost scaled to unit max-norm (HiGHS's tolerances are
        absolute: a 1e-5 small set would otherwise look dual feasible from the start).
        Returns the optimal xi and the scale; None if infeasible and ``allow_infeasible``."""
        g = np.asarray(g, float)
        scale = float(np.abs(g).max()) if g.size else 0.0
        scale = scale if scale > 0 else 1.0
        self.model.set_cost(-g / scale)
        res = solve_model(self.model)
        if res.status == "infeasible" and allow_infeasible:
            return None
        if not res.optimal:
            raise SolverError(f"constrained zonotope support LP: {res.status} (empty set?)", status=res.status)
        assert res.x is not None  # an optimal LP has a solution
        return res.x, scale

    def maximize(self, g: np.ndarray, allow_infeasible: bool = False) -> np.ndarray | None:
        """The optimal factors xi (a vertex of the factor polytope)."""
        out = self._solve(g, allow_infeasible)
        return None if out is None else np.clip(out[0], -1.0, 1.0)

    def certified_max(self, g: np.ndarray) -> float:
        """An upper bound on max g^T xi that holds exactly: with the row duals y of the solve,
        g^T xi = (g - A^T y)^T xi + y^T b <= ||g - A^T y||_1 + y^T b for every feasible xi."""
        g = np.asarray(g, float)
        out = self._solve(g)
        assert out is not None  # without allow_infeasible an infeasible LP raises
        x, scale = out
        y = -np.asarray(self.model.h.getSolution().row_dual, float) * scale
        bound = float(np.abs(g - self.A.T @ y).sum() + y @ self.b)
        primal = float(g @ x)
        # HiGHS' sign convention gives the tight certificate; any y gives a valid bound
        best = max(bound, primal)
        return best + HULL_SLACK * (abs(best) + float(np.abs(g).sum()))
