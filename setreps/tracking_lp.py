"""The controller LP of eq. (15) for polyhedral targets, as a persistent HiGHS model.

For one k, with next state x+ = y + M u (y = f0(x), M = f1(x) in the affine-in-control
relaxation; y = A_k x + c_k, M = B_k in the linearized form of eq. 15) and a target in the
``LinearEncoding`` form, the variables are (u, x+, lam, t, s):

    x+ - M u = y                              (n rows: only these change with x)
    Ex x+ + El lam = e,  Px x+ + Pl lam - p1 s <= p0,  0 <= s <= 1
    u in the input box,  objective rows for t.

Objectives: "inf" min ||u||_inf (the paper's), "tracking" min ||u - u~_k||_inf, "interior"
min s (the gauge: keeps x+ away from the target's boundary). Per call only the n*m entries of
M (when they change) and the n right-hand sides are updated; HiGHS re-solves from the last
basis.
"""

from __future__ import annotations

import numpy as np

from .backend import LinearEncoding, StepSolution
from .boxes import Box
from .errors import SolverError, StudyFileError
from .lp import FEASIBILITY_TOL, HighsModel

OBJECTIVES = ("inf", "tracking", "interior")


class LinearStepSolver:
    """``StepSolver`` for a polyhedral target (see module docstring)."""

    def __init__(self, enc: LinearEncoding, input_box: Box, objective: str, u_nominal: np.ndarray) -> None:
        if objective not in OBJECTIVES:
            raise StudyFileError(f"controller objective {objective!r}: expected one of {OBJECTIVES}")
        self.enc = enc
        n, q, m = enc.n, enc.q, input_box.dim
        ne, npr = enc.e.size, enc.p0.size
        self.n, self.m, self.q = n, m, q
        nv = m + n + q + 2
        self.iu = np.arange(m)
        self.ix = m + np.arange(n)
        self.il = m + n + np.arange(q)
        self.it, self.is_ = m + n + q, m + n + q + 1
        t_rows = 2 * m if objective != "interior" else 0
        A = np.zeros((n + ne + npr + t_rows, nv))
        lo = np.empty(A.shape[0])
        hi = np.empty(A.shape[0])
        # dynamics rows x+ - M u = y (M filled at the first solve)
        A[:n, self.ix] = np.eye(n)
        lo[:n] = hi[:n] = 0.0
        r = n
        if ne:
            A[r:r + ne, self.ix] = enc.Ex
            A[r:r + ne, self.il] = enc.El
            lo[r:r + ne] = hi[r:r + ne] = enc.e
            r += ne
        if npr:
            A[r:r + npr, self.ix] = enc.Px
            A[r:r + npr, self.il] = enc.Pl
            A[r:r + npr, self.is_] = -enc.p1
            lo[r:r + npr] = -np.inf
            hi[r:r + npr] = enc.p0
            r += npr
        if t_rows:
            ref = np.zeros(m) if objective == "inf" else np.asarray(u_nominal, float)
            for i in range(m):
                A[r, self.iu[i]], A[r, self.it] = 1.0, -1.0
                lo[r], hi[r] = -np.inf, ref[i]
                A[r + 1, self.iu[i]], A[r + 1, self.it] = -1.0, -1.0
                lo[r + 1], hi[r + 1] = -np.inf, -ref[i]
                r += 2
        cost = np.zeros(nv)
        cost[self.is_ if objective == "interior" else self.it] = 1.0
        self.cost = cost
        lb = np.full(nv, -np.inf)
        ub = np.full(nv, np.inf)
        lb[self.iu], ub[self.iu] = input_box.lo, input_box.hi
        lb[self.it], lb[self.is_], ub[self.is_] = 0.0, 0.0, 1.0
        self.lb, self.ub = lb, ub
        self.model = HighsModel(cost, A, lo, hi, lb, ub, where="controller LP")
        self._M: np.ndarray | None = None
        self._rows_M = np.repeat(np.arange(n), m)
        self._cols_M = np.tile(self.iu, n)
        self._dyn_rows = np.arange(n)

    def _load(self, y: np.ndarray, M: np.ndarray) -> None:
        if self._M is None or not np.array_equal(M, self._M):
            self.model.set_coefficients(self._rows_M, self._cols_M, -np.asarray(M, float).ravel())
            self._M = np.array(M, dtype=float)
        self.model.set_row_bounds(self._dyn_rows, y, y)

    def _check(self, v: np.ndarray, y: np.ndarray) -> None:
        u, xn = v[self.iu], v[self.ix]
        dyn = np.abs(xn - y - self._M @ u).max()
        out_u = max(float(np.max(self.lb[self.iu] - u)), float(np.max(u - self.ub[self.iu])))
        viol = max(dyn / (1 + np.abs(y).max()), out_u)
        enc = self.enc
        lam, s = v[self.il], v[self.is_]
        if enc.e.size:
            viol = max(viol, float(np.abs(enc.Ex @ xn + enc.El @ lam - enc.e).max()))
        if enc.p0.size:
            viol = max(viol, float(np.max(enc.Px @ xn + enc.Pl @ lam - enc.p1 * s - enc.p0)))
        if viol > FEASIBILITY_TOL:
            raise SolverError(f"controller LP: solution violates its constraints by {viol:.3g}",
                              status="residual")

    def solve(self, y: np.ndarray, M: np.ndarray) -> StepSolution | None:
        self._load(y, M)
        res = self.model.solve()
        if res.status == "infeasible":
            return None
        if not res.optimal:
            raise SolverError(f"controller LP: {res.status}", status=res.status)
        self._check(res.x, y)
        return StepSolution(res.x[self.iu].copy(), float(res.x[self.is_]))

    def gauge(self, y: np.ndarray, M: np.ndarray) -> float:
        """min s with s unbounded above: > 1 means no input reaches the target."""
        self._load(y, M)
        idx = np.array([self.is_])
        gauge_cost = np.zeros_like(self.cost)
        gauge_cost[self.is_] = 1.0
        self.model.set_cost(gauge_cost)
        self.model.set_col_bounds(idx, np.array([0.0]), np.array([np.inf]))
        try:
            res = self.model.solve()
        finally:
            self.model.set_cost(self.cost)
            self.model.set_col_bounds(idx, np.array([0.0]), np.array([1.0]))
        if res.status == "infeasible":
            return np.inf
        if not res.optimal:
            raise SolverError(f"controller gauge LP: {res.status}", status=res.status)
        return float(res.x[self.is_])

    def solve_scaled(self, y: np.ndarray, M: np.ndarray, s_max: float) -> StepSolution | None:
        """As ``solve`` with the target scaled by s_max about its centre (tolerance handling)."""
        idx = np.array([self.is_])
        self.model.set_col_bounds(idx, np.array([0.0]), np.array([s_max]))
        self.ub[self.is_] = s_max
        try:
            return self.solve(y, M)
        finally:
            self.model.set_col_bounds(idx, np.array([0.0]), np.array([1.0]))
            self.ub[self.is_] = 1.0
