"""The controller LP of eq. (15) for polyhedral targets, as a persistent HiGHS model.

For one k, with next state x+ = y + M u (y = f0(x), M = f1(x) in the affine-in-control
relaxation; y = A_k x + c_k, M = B_k in the linearized form of eq. (15)) and a target in the
``LinearEncoding`` form, the LP is written in the target's own coordinates
x+ = c + diag(d) z (c its centre, d its interval-hull radius), with every row scaled to unit
max-norm (``setreps.controller_rows``: thin sets stay well scaled). The variables are
(u, z, lam, t, s):

    z - diag(d)^{-1} M u = diag(d)^{-1} (y - c)      (n rows: only these change with x)
    Ex diag(d) z + El lam = e - Ex c,   Px diag(d) z + Pl lam - p1 s <= p0 - Px c,
    0 <= s <= 1,  u in the input box,  -t <= u - ref <= t for "inf" and "tracking"
    (``controller_rows.inf_norm_rows``).

Objectives: "inf" min ||u||_inf (the paper's), "tracking" min ||u - u~_k||_inf, "interior"
min s (the gauge: keeps x+ away from the target's boundary).

The "interior" LP keeps every P row (a zonotope target of q generators: 2q rows), too many for
the compiled dual simplex. It is first solved in perspective form (``_Perspective``): with
sigma = 1/s and v = sigma u, z' = sigma z, lam' = sigma lam it reads

    z' - diag(d)^{-1} M v - key sigma = 0,   Ex diag(d) z' + El lam' - e sigma = 0,
    Px diag(d) z' + Pl lam' - p0 sigma <= p1,   lb sigma <= v <= ub sigma,   1 <= sigma <= SIGMA_MAX,

max sigma, where the rows of a single factor with p0 = 0 (a zonotope's |lam_j| <= s) become the
bounds |lam'_j| <= 1: n + ne + 2m rows (16 for the quadrotor's zonotopes instead of 252). Its
answer gives u = v / sigma and s = 1 / sigma, with every original row met to MODEL_TOL / sigma;
so it minimises max(s, 1 / SIGMA_MAX). Where the compiled path does not answer it, the LP is
solved in its original form. Per call only the n*m entries of
M and the n right-hand sides change, and the LP is re-solved from the basis of the nearest
state solved before (``setreps.next_state_lp.NextStateLP``): in one compiled call when that
basis is dual feasible, else by HiGHS.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from .backend import LinearEncoding, StepSolution
from .boxes import Box
from .controller_rows import TargetFrame, inf_norm_rows, reference_input
from .errors import SolverError
from .lp.highs import FEASIBILITY_TOL, LPResult
from .lp.model import DENSE_MAX_ROWS, HighsModel
from .lp.residuals import equality_violation, inequality_violation
from .next_state_lp import NextStateLP
from .options import one_of

OBJECTIVES = ("inf", "tracking", "interior")
#: sigma = 1/s of the perspective form is at most SIGMA_MAX: the "interior" objective does not
#: tell apart next states of gauge below 1/SIGMA_MAX (the LP's entries grow with sigma).
SIGMA_MAX = 1e4


def _single_factor_bounds(pr: np.ndarray, n: int, rhs: np.ndarray, lb: np.ndarray, ub: np.ndarray,
                          columns: np.ndarray, eligible: np.ndarray | None = None) -> np.ndarray:
    """The rows of ``pr`` (over (z, lam)) that bound a single factor, a lam_j <= rhs (among the
    ``eligible`` ones), turned into bounds of the columns ``columns[j]`` (the tightest wins:
    ``lb``, ``ub`` are updated in place); returns which rows they were."""
    lam = pr[:, n:]
    single = (np.abs(pr[:, :n]).max(axis=1, initial=0.0) == 0) & ((lam != 0).sum(axis=1) == 1)
    if eligible is not None:
        single &= eligible
    rows = np.flatnonzero(single)
    if rows.size == 0:  # also when there are no factors (an H-polytope: Pl has no columns)
        return single
    j = np.argmax(lam[rows] != 0, axis=1)
    a = lam[rows, j]
    bound = rhs[rows] / a
    up = a > 0
    np.minimum.at(ub, columns[j[up]], bound[up])
    np.maximum.at(lb, columns[j[~up]], bound[~up])
    return single


class _Model:
    """One HiGHS model of the controller LP (see ``LinearStepSolver``), in one of two forms:
    ``gauge=False``: s fixed at 1 and every P row that bounds a single factor turned into a
    column bound (a zonotope's |lam_j| <= 1: a 10-row LP instead of a 190-row one);
    ``gauge=True``: every P row kept with the gauge variable s (interior objective, gauge
    queries, tolerance handling)."""

    def __init__(self, owner: "LinearStepSolver", gauge: bool) -> None:
        o = owner
        n, m, q = o.n, o.m, o.q
        nv = m + n + q + 2
        zl = np.r_[o.iz, o.il]
        pr, p0, p1 = o.pr, o.p0, o.p1
        lb = np.full(nv, -np.inf)
        ub = np.full(nv, np.inf)
        keep = np.ones(p0.size, bool)
        if not gauge:  # single-factor rows a lam_j <= p0 + p1 become bounds of lam_j
            single = _single_factor_bounds(pr, n, p0 + p1, lb, ub, o.il)
            keep = ~single
        pr, p0, p1 = pr[keep], p0[keep], p1[keep]
        ne, npr = o.e.size, p0.size
        t_rows = 0 if o.objective == "interior" else 2 * m
        A = np.zeros((n + ne + npr + t_rows, nv))
        lo = np.empty(A.shape[0])
        hi = np.empty(A.shape[0])
        A[:n, o.iz] = np.eye(n)  # z - diag(d)^-1 M u = diag(d)^-1 (y - c); M at the first solve
        lo[:n] = hi[:n] = 0.0
        r = n
        A[r:r + ne, zl] = o.eq
        lo[r:r + ne] = hi[r:r + ne] = o.e
        r += ne
        A[r:r + npr, zl] = pr
        A[r:r + npr, o.is_] = -p1
        lo[r:r + npr] = -np.inf
        hi[r:r + npr] = p0
        r += npr
        if t_rows:
            A[r:], lo[r:], hi[r:] = inf_norm_rows(o.ref, o.it, nv)
        lb[o.iu], ub[o.iu] = o.input_box.lo, o.input_box.hi
        lb[o.it] = 0.0
        lb[o.is_], ub[o.is_] = (0.0, 1.0) if gauge else (1.0, 1.0)
        self.pr, self.p0, self.p1 = pr, p0, p1
        self.lb, self.ub = lb, ub
        self.model = HighsModel(o.cost, A, lo, hi, lb, ub, where="controller LP")
        self.lp = NextStateLP(self.model, n, m, o.frame)  # the dynamics rows, warm starts of ``solve``


class _Perspective:
    """The "interior" LP in perspective form (module docstring), for the compiled path only:
    the columns (v, sigma, z', lam'); None from ``build`` if it does not fit that path."""

    def __init__(self, model: HighsModel, lp: NextStateLP) -> None:
        self.model, self.lp = model, lp

    @classmethod
    def build(cls, o: "LinearStepSolver") -> "_Perspective | None":
        n, m, q = o.n, o.m, o.q
        nv = m + 1 + n + q
        sigma, iz, il = m, m + 1 + np.arange(n), m + 1 + n + np.arange(q)
        zl = np.r_[iz, il]
        lb, ub = np.full(nv, -np.inf), np.full(nv, np.inf)
        lb[sigma], ub[sigma] = 1.0, SIGMA_MAX
        pr, p0, p1 = o.pr, o.p0, o.p1
        keep = ~_single_factor_bounds(pr, n, p1, lb, ub, il, p0 == 0)  # a lam'_j <= p1: a bound of lam'_j
        box = o.input_box
        ne, npr = o.e.size, int(keep.sum())
        rows = n + ne + npr + 2 * m
        if rows > min(DENSE_MAX_ROWS, nv) or not (np.isfinite(box.lo).all() and np.isfinite(box.hi).all()):
            return None
        A = np.zeros((rows, nv))
        lo, hi = np.zeros(rows), np.zeros(rows)
        A[:n, iz] = np.eye(n)  # z' - diag(d)^-1 M v - key sigma = 0; M and key at the first solve
        r = n
        A[r:r + ne, zl], A[r:r + ne, sigma] = o.eq, -o.e
        r += ne
        A[r:r + npr, zl], A[r:r + npr, sigma] = pr[keep], -p0[keep]
        lo[r:r + npr], hi[r:r + npr] = -np.inf, p1[keep]
        r += npr
        for i in range(m):  # lb_i sigma <= v_i <= ub_i sigma
            A[r, i], A[r, sigma], lo[r], hi[r] = 1.0, -box.hi[i], -np.inf, 0.0
            A[r + 1, i], A[r + 1, sigma], lo[r + 1], hi[r + 1] = 1.0, -box.lo[i], 0.0, np.inf
            r += 2
        cost = np.zeros(nv)
        cost[sigma] = -1.0
        model = HighsModel(cost, A, lo, hi, lb, ub, where="controller LP (perspective form)")
        if not model.dense:
            return None
        return cls(model, NextStateLP(model, n, m, o.frame, perspective=True))

    def solution(self, v: np.ndarray, m: int) -> StepSolution:
        """The input u = v / sigma and the gauge s = 1 / sigma of a solution of this form."""
        return StepSolution(v[:m] / v[m], 1.0 / float(v[m]))


class LinearStepSolver:
    """``StepSolver`` for a polyhedral target (see module docstring). ``center`` and ``scale``
    (the target's centre and interval-hull radius) set the LP's coordinates; without them
    they are computed from the encoding (2n LPs)."""

    def __init__(self, enc: LinearEncoding, input_box: Box, objective: str, u_nominal: np.ndarray,
                 *, center: np.ndarray | None = None, scale: np.ndarray | None = None) -> None:
        one_of("controller objective", objective, OBJECTIVES)
        if center is None or scale is None:
            from .geometry import interval_hull

            lo, hi = interval_hull(enc)
            center, scale = (lo + hi) / 2, (hi - lo) / 2
        n, q, m = enc.n, enc.q, input_box.dim
        self.frame = TargetFrame.of(center, scale)
        ne, npr = enc.e.size, enc.p0.size
        self.eq, self.e, _, _ = self.frame.rows(enc.Ex.reshape(ne, n), enc.El.reshape(ne, q), enc.e)
        self.pr, self.p0, p1, _ = self.frame.rows(enc.Px.reshape(npr, n), enc.Pl.reshape(npr, q), enc.p0, enc.p1)
        assert p1 is not None  # the rows' extra column, given as enc.p1
        self.p1: np.ndarray = p1
        self.n, self.m, self.q = n, m, q
        self.objective, self.input_box = objective, input_box
        self.ref = reference_input(objective, u_nominal, m)
        self.iu = np.arange(m)
        self.iz = m + np.arange(n)
        self.il = m + n + np.arange(q)
        self.it, self.is_ = m + n + q, m + n + q + 1
        self.cost = np.zeros(m + n + q + 2)
        self.cost[self.is_ if objective == "interior" else self.it] = 1.0
        self._models: dict[bool, _Model] = {}
        self._get(False)  # the model every solve uses is built with the solver (once per k)
        self._perspective = _Perspective.build(self) if objective == "interior" else None

    def _get(self, gauge: bool) -> _Model:
        gauge = gauge or self.objective == "interior"
        if gauge not in self._models:
            self._models[gauge] = _Model(self, gauge)
        return self._models[gauge]

    @property
    def model(self) -> HighsModel:
        """The model ``solve`` uses."""
        return self._get(False).model

    @property
    def dense_counts(self) -> Counter[str]:
        """Outcomes of the compiled dual simplex over this solver's LPs (``HighsModel.solve_warm``)."""
        models = [m.model for m in self._models.values()]
        if self._perspective is not None:
            models.append(self._perspective.model)
        return sum((m.dense_counts for m in models), Counter())

    def _check(self, mdl: _Model, v: np.ndarray, rhs: np.ndarray, Ms: np.ndarray) -> None:
        u, s = v[self.iu], v[self.is_]
        zl = v[self.m:self.m + self.n + self.q]  # (z, lam)
        # every residual with the rounding of its evaluation bounded (setreps.lp.residuals)
        viol = equality_violation(np.hstack([np.eye(self.n), -Ms]), np.r_[zl[:self.n], u], rhs,
                                  1.0 + float(np.abs(rhs).max()))
        viol = max(viol, float(np.maximum(mdl.lb - v, v - mdl.ub).max()))  # v is finite: no NaN
        viol = max(viol, equality_violation(self.eq, zl, self.e))
        viol = max(viol, inequality_violation(np.hstack([mdl.pr, -mdl.p1[:, None]]), np.r_[zl, s], mdl.p0))
        if viol > FEASIBILITY_TOL:
            raise SolverError(f"controller LP: solution violates its (scaled) constraints by {viol:.3g}",
                              status="residual")

    def _checked(self, mdl: _Model, v: np.ndarray, rhs: np.ndarray, Ms: np.ndarray) -> np.ndarray:
        """v if it satisfies the constraints, else HiGHS's basis polished in double precision
        (``HighsModel.polish``) if that does; else SolverError."""
        try:
            self._check(mdl, v, rhs, Ms)
            return v
        except SolverError:
            polished = mdl.model.polish()
            if polished is None:
                raise
            self._check(mdl, polished, rhs, Ms)
            return polished

    def lp_data(self, y: np.ndarray, M: np.ndarray) -> dict[str, np.ndarray]:
        """The LP for next state y + M u as dense arrays (cost, A, row and column bounds), e.g.
        for a baseline solver in the benchmarks."""
        mdl = self._get(False)
        mdl.lp.load(y, M)
        m = mdl.model
        return {"cost": self.cost, "A": m.A.copy(), "row_lower": m.rl.copy(), "row_upper": m.ru.copy(),
                "lb": m.lb.copy(), "ub": m.ub.copy()}

    def _result(self, mdl: _Model, res: LPResult, what: str) -> np.ndarray | None:
        """The checked minimiser of ``res`` (None if infeasible), on the dynamics rows as the
        model holds them (scaled state, scaled M)."""
        if res.status == "infeasible":
            return None
        if not res.optimal:
            raise SolverError(f"{what}: {res.status}", status=res.status)
        if res.certified:  # checked on this model's rows and bounds at MODEL_TOL already
            return res.x
        assert res.x is not None  # an optimal LP has a solution
        A, rl = mdl.model.A, mdl.model.rl
        return self._checked(mdl, res.x, rl[:self.n], -A[:self.n, :self.m])

    def _solve(self, mdl: _Model, y: np.ndarray, M: np.ndarray, what: str) -> np.ndarray | None:
        """The checked minimiser (None if infeasible), solved from the slack basis (the
        compiled path, then HiGHS) or, without one, by HiGHS from a cold start: the answer does
        not depend on the LPs solved before."""
        mdl.lp.load(y, M)
        mdl.lp.highs_used = True
        start = mdl.model.slack_basis()
        if start is None:
            mdl.model.h.clearSolver()
        return self._result(mdl, mdl.model.solve_warm(start), what)

    def solve(self, y: np.ndarray, M: np.ndarray) -> StepSolution | None:
        """The minimiser, or None if infeasible. Thin targets make the next state very
        sensitive to u; if HiGHS's point misses its constraints by more than FEASIBILITY_TOL, its
        optimal vertex is recomputed in double precision and checked again. The "interior"
        LP is tried in perspective form first (module docstring)."""
        if self._perspective is not None:
            res = self._perspective.lp.solve(y, M)
            if res.optimal:
                assert res.x is not None  # an optimal LP has a solution
                return self._perspective.solution(res.x, self.m)
        mdl = self._get(False)
        v = self._result(mdl, mdl.lp.solve(y, M), "controller LP")
        if v is None:
            return None
        return StepSolution(v[self.iu].copy(), float(v[self.is_]) if self.objective == "interior" else np.nan)

    def solve_batch(self, ys: np.ndarray, Ms: np.ndarray, U: np.ndarray, gauges: np.ndarray) -> int:
        """``solve`` for the states with next states ys[i] + Ms[i] u, in turn, in one compiled
        call (``NextStateLP.solve_run``): U[i] and gauges[i] receive each minimiser and its
        gauge (NaN unless the objective is "interior"). Returns how many states were answered
        before the first that needs ``solve`` itself (HiGHS, or an infeasible LP); the answers
        and the stored bases are those of ``solve`` called state by state."""
        R = len(ys)
        objectives = np.empty(R)
        if self._perspective is not None:
            V = np.empty((R, self._perspective.model.ncols))
            done = self._perspective.lp.solve_run(ys, Ms, V, objectives)
            sigma = V[:done, self.m]
            U[:done] = V[:done, :self.m] / sigma[:, None]
            gauges[:done] = 1.0 / sigma
            return done
        V = np.empty((R, self.cost.size))
        done = self._get(False).lp.solve_run(ys, Ms, V, objectives)
        U[:done] = V[:done, self.iu]
        gauges[:done] = V[:done, self.is_] if self.objective == "interior" else np.nan
        return done

    def forget(self) -> None:
        """Drop the stored bases of every model (``NextStateLP.forget``): the states solved next
        get the answers they would get from a new solver."""
        for mdl in self._models.values():
            mdl.lp.forget()
        if self._perspective is not None:
            self._perspective.lp.forget()

    def gauge(self, y: np.ndarray, M: np.ndarray) -> float:
        """min s with s unbounded above: > 1 means no input reaches the target."""
        mdl = self._get(True)
        idx = np.array([self.is_])
        gauge_cost = np.zeros_like(self.cost)
        gauge_cost[self.is_] = 1.0
        mdl.model.set_cost(gauge_cost)
        mdl.model.set_col_bounds(idx, np.array([0.0]), np.array([np.inf]))
        mdl.ub[self.is_] = np.inf
        try:
            v = self._solve(mdl, y, M, "controller gauge LP")
            return np.inf if v is None else float(v[self.is_])
        finally:
            mdl.ub[self.is_] = 1.0
            mdl.model.set_cost(self.cost)
            mdl.model.set_col_bounds(idx, np.array([0.0]), np.array([1.0]))

    def solve_scaled(self, y: np.ndarray, M: np.ndarray, s_max: float) -> StepSolution | None:
        """As ``solve`` with the target scaled by s_max about its centre (tolerance handling)."""
        mdl = self._get(True)
        idx = np.array([self.is_])
        mdl.model.set_col_bounds(idx, np.array([0.0]), np.array([s_max]))
        mdl.ub[self.is_] = s_max
        try:
            v = self._solve(mdl, y, M, "controller LP")
            return None if v is None else StepSolution(v[self.iu].copy(), float(v[self.is_]))
        finally:
            mdl.model.set_col_bounds(idx, np.array([0.0]), np.array([1.0]))
            mdl.ub[self.is_] = 1.0
