"""The controller LP of eq. (15) for polyhedral targets, as a persistent HiGHS model.

For one k, with next state x+ = y + M u (y = f0(x), M = f1(x) in the affine-in-control
relaxation; y = A_k x + c_k, M = B_k in the linearized form of eq. 15) and a target in the
``LinearEncoding`` form, the LP is written in the target's own coordinates
x+ = c + diag(d) z (c its centre, d its interval-hull radius), with every row scaled to unit
max-norm. The sets of a long horizon can be 1e-6 thin in some coordinate; in these
coordinates HiGHS's absolute feasibility tolerance (1e-7) is relative to the set's size, not to
1. The variables are (u, z, lam, t, s):

    z - diag(d)^{-1} M u = diag(d)^{-1} (y - c)      (n rows: only these change with x)
    Ex diag(d) z + El lam = e - Ex c,   Px diag(d) z + Pl lam - p1 s <= p0 - Px c,
    0 <= s <= 1,  u in the input box,  objective rows for t.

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
#: Hull radii below this (relative to the largest) are floored, so the scaling stays finite.
MIN_SCALE = 1e-12


def _normalize_rows(M: np.ndarray, rhs: np.ndarray, extra: np.ndarray | None = None):
    """Divide each row of [M | extra] and its right-hand side by the row's max-norm."""
    width = np.abs(M).max(axis=1) if M.size else np.zeros(len(rhs))
    if extra is not None:
        width = np.maximum(width, np.abs(extra))
    width = np.where(width > 0, width, 1.0)
    return M / width[:, None], rhs / width, (None if extra is None else extra / width)


class LinearStepSolver:
    """``StepSolver`` for a polyhedral target (see module docstring). ``center`` and ``scale``
    (the target's centre and interval-hull radius) set the LP's coordinates; without them
    they are computed from the encoding (2n LPs)."""

    def __init__(self, enc: LinearEncoding, input_box: Box, objective: str, u_nominal: np.ndarray,
                 *, center: np.ndarray | None = None, scale: np.ndarray | None = None) -> None:
        if objective not in OBJECTIVES:
            raise StudyFileError(f"controller objective {objective!r}: expected one of {OBJECTIVES}")
        if center is None or scale is None:
            from .geometry import interval_hull

            lo, hi = interval_hull(enc)
            center, scale = (lo + hi) / 2, (hi - lo) / 2
        n, q, m = enc.n, enc.q, input_box.dim
        d = np.maximum(np.asarray(scale, float), MIN_SCALE * max(float(np.max(scale)), MIN_SCALE))
        self.c, self.d = np.asarray(center, float), d
        ne, npr = enc.e.size, enc.p0.size
        Ex, El = enc.Ex.reshape(ne, n), enc.El.reshape(ne, q)
        Px, Pl = enc.Px.reshape(npr, n), enc.Pl.reshape(npr, q)
        eq, e, _ = _normalize_rows(np.hstack([Ex * d, El]), enc.e - Ex @ self.c)
        pr, p0, p1 = _normalize_rows(np.hstack([Px * d, Pl]), enc.p0 - Px @ self.c, enc.p1)
        self.eq, self.e, self.pr, self.p0, self.p1 = eq, e, pr, p0, p1
        self.n, self.m, self.q = n, m, q
        nv = m + n + q + 2
        self.iu = np.arange(m)
        self.iz = m + np.arange(n)
        self.il = m + n + np.arange(q)
        self.it, self.is_ = m + n + q, m + n + q + 1
        zl = np.r_[self.iz, self.il]
        t_rows = 2 * m if objective != "interior" else 0
        A = np.zeros((n + ne + npr + t_rows, nv))
        lo = np.empty(A.shape[0])
        hi = np.empty(A.shape[0])
        A[:n, self.iz] = np.eye(n)  # z - diag(d)^-1 M u = diag(d)^-1 (y - c); M at the first solve
        lo[:n] = hi[:n] = 0.0
        r = n
        A[r:r + ne, zl] = eq
        lo[r:r + ne] = hi[r:r + ne] = e
        r += ne
        A[r:r + npr, zl] = pr
        A[r:r + npr, self.is_] = -p1
        lo[r:r + npr] = -np.inf
        hi[r:r + npr] = p0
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
        self._Ms: np.ndarray | None = None
        self._rows_M = np.repeat(np.arange(n), m)
        self._cols_M = np.tile(self.iu, n)
        self._dyn_rows = np.arange(n)

    def _load(self, y: np.ndarray, M: np.ndarray) -> np.ndarray:
        if self._M is None or not np.array_equal(M, self._M):
            self._M = np.array(M, dtype=float)
            self._Ms = self._M / self.d[:, None]
            self.model.set_coefficients(self._rows_M, self._cols_M, -self._Ms.ravel())
        rhs = (np.asarray(y, float) - self.c) / self.d
        self.model.set_row_bounds(self._dyn_rows, rhs, rhs)
        return rhs

    def _check(self, v: np.ndarray, rhs: np.ndarray) -> None:
        u, z, lam, s = v[self.iu], v[self.iz], v[self.il], v[self.is_]
        viol = float(np.abs(z - self._Ms @ u - rhs).max()) / (1.0 + float(np.abs(rhs).max()))
        viol = max(viol, float(np.max(self.lb[self.iu] - u)), float(np.max(u - self.ub[self.iu])))
        zl = np.r_[z, lam]
        if self.e.size:
            viol = max(viol, float(np.abs(self.eq @ zl - self.e).max()))
        if self.p0.size:
            viol = max(viol, float(np.max(self.pr @ zl - self.p1 * s - self.p0)))
        if viol > FEASIBILITY_TOL:
            raise SolverError(f"controller LP: solution violates its (scaled) constraints by {viol:.3g}",
                              status="residual")

    def lp_data(self, y: np.ndarray, M: np.ndarray) -> dict[str, np.ndarray]:
        """The LP for next state y + M u as dense arrays (cost, A, row and column bounds), e.g.
        for a baseline solver in the benchmarks."""
        self._load(y, M)
        m = self.model
        return {"cost": self.cost, "A": m.A.copy(), "row_lower": m.rl.copy(), "row_upper": m.ru.copy(),
                "lb": m.lb.copy(), "ub": m.ub.copy()}

    def solve(self, y: np.ndarray, M: np.ndarray) -> StepSolution | None:
        """The minimiser, or None if infeasible. Thin targets make the next state very
        sensitive to u; if HiGHS's point misses its constraints by more than FEASIBILITY_TOL, its
        optimal vertex is recomputed in double precision and checked again."""
        rhs = self._load(y, M)
        res = self.model.solve()
        if res.status == "infeasible":
            return None
        if not res.optimal:
            raise SolverError(f"controller LP: {res.status}", status=res.status)
        v = self._checked(res.x, rhs)
        return StepSolution(v[self.iu].copy(), float(v[self.is_]))

    def _checked(self, v: np.ndarray, rhs: np.ndarray) -> np.ndarray:
        """v if it satisfies the constraints, else HiGHS's basis polished in double precision
        (``HighsModel.polish``) if that does; else SolverError."""
        try:
            self._check(v, rhs)
            return v
        except SolverError:
            polished = self.model.polish()
            if polished is None:
                raise
            self._check(polished, rhs)
            return polished

    def gauge(self, y: np.ndarray, M: np.ndarray) -> float:
        """min s with s unbounded above: > 1 means no input reaches the target."""
        rhs = self._load(y, M)
        idx = np.array([self.is_])
        gauge_cost = np.zeros_like(self.cost)
        gauge_cost[self.is_] = 1.0
        self.model.set_cost(gauge_cost)
        self.model.set_col_bounds(idx, np.array([0.0]), np.array([np.inf]))
        self.ub[self.is_] = np.inf
        try:
            res = self.model.solve()
            if res.status == "infeasible":
                return np.inf
            if not res.optimal:
                raise SolverError(f"controller gauge LP: {res.status}", status=res.status)
            return float(self._checked(res.x, rhs)[self.is_])
        finally:
            self.ub[self.is_] = 1.0
            self.model.set_cost(self.cost)
            self.model.set_col_bounds(idx, np.array([0.0]), np.array([1.0]))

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
