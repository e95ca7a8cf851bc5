"""``CZStepSolver``: the controller LP of eq. (15) on a CZ target, with the factor bounds as
column bounds."""

from __future__ import annotations

from collections import Counter

import numpy as np

from setreps.backend import StepSolution, StepSolver
from setreps.boxes import Box
from setreps.controller_rows import TargetFrame, inf_norm_rows, normalize_rows, reference_input
from setreps.errors import SolverError, StudyFileError
from setreps.lp.highs import FEASIBILITY_TOL, TOLERANCES, options
from setreps.lp.residuals import equality_violation
from setreps.next_state_lp import NextStateLP

from .models import new_model
from .value import ConstrainedZonotope

#: HiGHS's feasibility tolerances when the controller LP is solved again because its point
#: missed the constraints by more than FEASIBILITY_TOL (``CZStepSolver._repaired``).
REPAIR_TOL = 1e-10


class CZStepSolver:
    """``StepSolver`` for a CZ target <c, G, A, b> and the objectives "inf" / "tracking":

        min t  s.t.  (G lam - M u) / d = (y - c) / d     (n rows: x+ = y + M u = c + G lam)
                     A lam = b                          (rows scaled to unit max-norm)
                     -t <= u_i - ref_i <= t,  u in the input box,  -1 <= lam <= 1.

    The factor bounds are column bounds, so the LP has n + nc + 2m rows (the generic encoding
    needs 2q more rows for |lam| <= s). The dynamics rows are divided by the target's hull
    radius d (``setreps.controller_rows.TargetFrame``), so that HiGHS's absolute tolerance is
    relative to the set's size (thin sets); the objective rows are ``inf_norm_rows``.
    Every returned input is checked on the exact data, by the compiled path of
    ``HighsModel.solve_warm`` on these rows or here; a point that misses them is repaired
    (``_repaired``: HiGHS's basis polished in double precision, else HiGHS from scratch at
    REPAIR_TOL), else the generic LP answers (its own checks), else SolverError. ``gauge``
    (only needed when no input exists) goes to the generic LP of ``setreps.tracking_lp``, built
    on first use. The reported gauge is max |lam|, an upper bound of the target's gauge at x+."""

    def __init__(self, target: ConstrainedZonotope, input_box: Box, objective: str, u_nominal: np.ndarray,
                 hull: Box) -> None:
        if objective not in ("inf", "tracking"):
            raise StudyFileError(f"CZStepSolver handles the objectives 'inf' and 'tracking', not {objective!r}")
        self.target, self.input_box, self.objective = target, input_box, objective
        self.u_nominal = np.asarray(u_nominal, float)
        n, q, nc, m = target.dim, target.num_generators, target.num_constraints, input_box.dim
        self.n, self.q, self.nc, self.m = n, q, nc, m
        self.hull = hull
        frame = TargetFrame.of(target.c, hull.radius)
        self.d = frame.d
        constraints = normalize_rows(target.A, target.b)
        self.w = constraints.width
        self.iu, self.il, self.it = slice(0, m), slice(m, m + q), m + q  # u, lam, t
        nv = m + q + 1
        rows = n + nc + 2 * m
        A = np.zeros((rows, nv))
        A[:n, self.il] = frame.generators(target.G)
        A[n:n + nc, self.il] = constraints.matrix
        lo, hi = np.zeros(rows), np.zeros(rows)
        lo[n:n + nc] = hi[n:n + nc] = constraints.rhs
        A[n + nc:], lo[n + nc:], hi[n + nc:] = inf_norm_rows(reference_input(objective, self.u_nominal, m), self.it, nv)
        cost = np.zeros(nv)
        cost[self.it] = 1.0
        lb = np.r_[input_box.lo, -np.ones(q), 0.0]
        ub = np.r_[input_box.hi, np.ones(q), np.inf]
        self.model = new_model(cost, A, lo, hi, lb, ub, where="CZ controller LP")
        self._lp = NextStateLP(self.model, n, m, frame)
        self._generic: StepSolver | None = None
        self._s_max = 1.0

    @property
    def dense_counts(self) -> Counter[str]:
        """Outcomes of the compiled dual simplex over this solver's LPs (``HighsModel.solve_warm``)."""
        return self.model.dense_counts

    def _violation(self, v: np.ndarray, y: np.ndarray, M: np.ndarray) -> float:
        u, lam = v[self.iu], v[self.il]
        t = self.target
        # G lam - M u + c - y with the rounding of its evaluation bounded (setreps.lp.residuals)
        viol = equality_violation(np.hstack([t.G, -M, np.eye(self.n)]), np.r_[lam, u, t.c], y, self.d)
        viol = max(viol, equality_violation(t.A, lam, t.b, self.w))
        viol = max(viol, float(np.max(np.abs(lam))) - self._s_max if self.q else 0.0,
                   float(np.max(self.input_box.lo - u)), float(np.max(u - self.input_box.hi)))
        return viol

    def solve(self, y: np.ndarray, M: np.ndarray) -> StepSolution | None:
        y, M = np.asarray(y, float), np.asarray(M, float)
        res = self._lp.solve(y, M)
        if res.status == "infeasible":
            return None
        if not res.optimal:
            raise SolverError(f"CZ controller LP: {res.status}", status=res.status)
        v = res.x
        assert v is not None  # an optimal LP has a solution
        if not res.certified and self._violation(v, y, M) > FEASIBILITY_TOL:
            repaired = self._repaired(y, M)
            if repaired is None:
                return self._generic_solver().solve_scaled(y, M, self._s_max)
            v = repaired
        return StepSolution(v[self.iu].copy(), float(np.abs(v[self.il]).max()) if self.q else 0.0)

    def _repaired(self, y: np.ndarray, M: np.ndarray) -> np.ndarray | None:
        """A point within FEASIBILITY_TOL where HiGHS's missed it (thin targets make the next
        state very sensitive to u): HiGHS's basis polished in double precision, else HiGHS
        again from scratch at REPAIR_TOL; None if neither point passes."""
        polished = self.model.polish()
        if polished is not None and self._violation(polished, y, M) <= FEASIBILITY_TOL:
            return polished
        h = self.model.h
        h.clearSolver()
        try:
            with options(h, {key: REPAIR_TOL for key in TOLERANCES}):
                res = self.model.solve_warm(None, compiled=False)
        except SolverError:
            return None
        finally:
            h.clearSolver()
        if not res.optimal:
            return None
        assert res.x is not None  # an optimal LP has a solution
        if self._violation(res.x, y, M) > FEASIBILITY_TOL:
            return None
        return res.x

    def _generic_solver(self) -> StepSolver:
        """The generic LP of ``setreps.tracking_lp`` on the target's encoding (gauge queries,
        and the last resort of ``solve``: its own checks and polish), built on first use."""
        if self._generic is None:
            from setreps.tracking_lp import LinearStepSolver

            self._generic = LinearStepSolver(self.target.encoding(), self.input_box, self.objective,
                                             self.u_nominal, center=self.hull.center, scale=self.hull.radius)
        return self._generic

    def gauge(self, y: np.ndarray, M: np.ndarray) -> float:
        return self._generic_solver().gauge(y, M)

    def solve_scaled(self, y: np.ndarray, M: np.ndarray, s_max: float) -> StepSolution | None:
        """As ``solve`` with |lam| <= s_max (the target scaled by s_max about c when b = 0)."""
        self.model.set_col_bounds(self.il, np.full(self.q, -s_max), np.full(self.q, s_max))
        self._s_max = s_max
        try:
            return self.solve(y, M)
        finally:
            self.model.set_col_bounds(self.il, -np.ones(self.q), np.ones(self.q))
            self._s_max = 1.0
