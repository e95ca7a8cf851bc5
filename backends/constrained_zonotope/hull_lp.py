"""The hull LPs of a step's candidate sets (``difference._HullModels``) on the compiled dual
simplex of ``setreps.lp.dense_simplex``: one compiled call (``solve_objectives``) runs the LPs
of all hull coordinates of a candidate, each from its objective's last optimal basis (with its
B^{-1}), and certifies their values by LP duality; HiGHS (``HullLP.solve_by_highs``, one
``HighsModel`` for all objectives) answers only the LPs the compiled path does not.

The solves are those of ``HighsModel.solve_warm`` on a model per objective (the same matrix,
cleaned as HiGHS would, the same starts, tolerances and pivot limit), without a model object
per objective and candidate.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

from setreps.errors import SolverError
from setreps.lp.dense_simplex import OPTIMAL, STATUS_BASIC, STATUS_LOWER, STATUS_UPPER, dual_simplex_kernel
from setreps.lp.highs import PRIMAL_SIMPLEX
from setreps.lp.model import DENSE_MAX_ITER, DENSE_MAX_ROWS, MODEL_TOL, HighsModel

from .models import HULL_SLACK, new_model, solve_model

#: A basis as ``HighsModel.solve_warm`` takes and returns it: a status array
#: (``dense_simplex.STATUS_*``) or, for an LP the compiled path does not take, HiGHS's own.
Basis = Any
#: What an objective's stored basis is (``HullLP.kinds``): none yet, the compiled path's (with
#: its B^{-1}, ``HullLP.inverses``), or HiGHS's status array (no inverse).
KIND_NONE, KIND_COMPILED, KIND_STATUS = 0, 1, 2
#: Outcomes of ``solve_objectives``: every coordinate done, the remaining LPs skipped (the
#: candidate is hopeless), or objective ``o`` needs HiGHS.
DONE, SKIPPED, NEED_HIGHS = 0, 1, 2
#: A box face counts as reached (and is intersected with) when the hull radius of the
#: intersected set is within this relative distance of it. A face that the set stays away from
#: by more is redundant (the centre lies in the set, so by convexity the set would reach the
#: face if it crossed it), and dropping it is exact.
ACTIVE_TOL = 1e-7


class HullLP:
    """The LPs min cost_o^T y s.t. rl <= K y <= ru, lb <= y <= ub of one step, objective o for
    hull coordinate o // nsign: the matrix K (cleaned as HiGHS would: ``models.new_model``),
    the bounds, of which the caller changes the column bounds and the rows ``bound_rows``
    between calls, and each objective's last optimal basis (``kinds``, ``statuses``,
    ``inverses``, ``ages``). ``dense``: the compiled path takes the LPs (at most DENSE_MAX_ROWS
    rows, or ``big`` ones whose warm starts it takes all the same; never more rows than
    columns).

    The LPs it leaves to HiGHS (``solve_by_highs``) share one ``HighsModel`` (made on first
    use): the objectives differ only in the cost, so an objective started from the basis of
    the one HiGHS solved last (what ``start`` gives on its first solve) goes on from HiGHS's
    own basis and factorization, primal feasible after the cost change, and the primal
    simplex takes it from there."""

    def __init__(self, arrays: tuple, bound_rows: slice, *, big: bool, where: str) -> None:
        (self.K, self.rl, self.ru, self.lb, self.ub, self.costs, self.slack, self.statuses, self.slack_inverse,
         self.kinds, self.ages) = arrays
        nr, nv = self.K.shape
        self.bound_rows = bound_rows
        self.big = big
        self.dense = nr <= nv and (big or nr <= DENSE_MAX_ROWS)
        self.inverses = np.empty((self.costs.shape[0], nr, nr) if self.dense else (self.costs.shape[0], 0, 0))
        self.where = where
        #: a start for HiGHS's first LP of a ``big`` model (``_HullModels.seed``), else None
        self.seed: np.ndarray | None = None
        self._model: HighsModel | None = None
        self._holds = -1  # the objective whose optimal basis HiGHS's instance holds (-1: none)
        self._bases: dict[int, Basis] = {}  # not ``dense``: each objective's last optimal basis (HiGHS's)

    def start(self, o: int, first: int) -> Basis:
        """The basis HiGHS starts objective o from, as ``HighsModel.solve_warm`` would: its own
        last one; on its first solve the slack basis (not ``big``) or else the last one of the
        objective HiGHS solved last (the basis its instance holds, so none is passed), else of
        the objective ``first`` solved first in this call, else the ``seed`` (None: HiGHS's
        cold start)."""
        if not self.dense:
            own = self._bases.get(o)
            return own if own is not None or first < 0 else self._bases.get(first)
        if self.kinds[o] != KIND_NONE:
            return self.statuses[o]
        if not self.big:
            return self.slack[o]
        if self._holds >= 0:
            return self.statuses[self._holds]
        return self.statuses[first] if first >= 0 else self.seed

    def solve_by_highs(self, o: int, start: Basis) -> tuple[float, np.ndarray] | None:
        """(objective value, row duals) of objective o's LP by HiGHS from ``start`` (``HighsModel.
        solve_warm(start, want_basis=True, compiled=False)``; a start that is the basis HiGHS
        holds is not passed again), its optimal basis stored with the LP; None if infeasible;
        SolverError for another status."""
        model = self._highs_model(o)
        if start is not None and self._holds >= 0 and self._held(start):
            start = None  # HiGHS's current basis
        res = solve_model(model, start, want_basis=True, compiled=False)
        self._holds = o if res.optimal else -1
        if res.status == "infeasible":
            return None
        if not res.optimal:
            raise SolverError(f"{self.where}: {res.status}", status=res.status)
        assert res.objective is not None  # an optimal LP has an objective value
        if self.dense:
            self.statuses[o], self.kinds[o] = res.basis, KIND_STATUS
        else:
            self._bases[o] = res.basis
        return res.objective, model.row_dual(res)

    def _held(self, start: Basis) -> bool:
        """``start`` is the basis HiGHS holds (that of objective ``_holds``)."""
        if self.dense:
            return bool(np.array_equal(start, self.statuses[self._holds]))
        return start is self._bases.get(self._holds)

    def _highs_model(self, o: int) -> HighsModel:
        """The shared model with objective o's cost and the current bounds."""
        if self._model is None:
            self._model = new_model(self.costs[o], self.K, self.rl, self.ru, self.lb, self.ub, where=self.where)
            if self.big:
                self._model.compile_warm_starts()
            return self._model
        model = self._model
        if self._holds >= 0:
            # from here on every solve changes the cost from a basis HiGHS holds or is given
            model.set_option("simplex_strategy", PRIMAL_SIMPLEX)
        model.set_cost(self.costs[o])
        rows = self.bound_rows
        model.set_col_bounds(slice(None), self.lb, self.ub)
        model.set_row_bounds(rows, self.rl[rows], self.ru[rows])
        return model


@njit(cache=True)
def hull_arrays(C: np.ndarray, A_eq: np.ndarray, b: np.ndarray, nsign: int, small: float):
    """The arrays of a step's hull LPs (``difference._HullModels``) in one pass: the rows
    R = [A_eq, 0; C] (A_eq's columns first), K = R with the entries below ``small`` zeroed (as HiGHS
    would: ``models.for_highs``), the objectives' scales max_j |C_ij| (1 where C_i = 0), the
    costs -+C_i / scale_i (objective o for coordinate o // nsign, sign + then -), the row bounds
    [b; -inf] and [b; inf], and each objective's slack basis (``HighsModel.slack_basis`` for
    finite column bounds: rows basic, B = -I; each column at the bound its cost prefers, so
    dual feasible whatever the bounds). Returns (R^T, the scales, the arrays of ``HullLP``:
    K, row bounds, column bounds |y| <= 1, costs, slack bases, the objectives' bases (their
    slack bases for now), B^{-1} = -I of the slack bases, kinds, ages)."""
    n, q = C.shape
    nc, p = A_eq.shape
    nr = nc + n
    R = np.zeros((nr, q))
    R[:nc, :p] = A_eq
    R[nc:] = C
    K = R.copy()
    for i in range(nr):
        for j in range(q):
            if abs(K[i, j]) < small:
                K[i, j] = 0.0
    scale = np.ones(n)
    costs = np.empty((n * nsign, q))
    slack = np.full((n * nsign, q + nr), STATUS_BASIC, np.int8)
    for i in range(n):
        top = 0.0
        for j in range(q):
            top = max(top, abs(C[i, j]))
        if top > 0.0:
            scale[i] = top
        for k in range(nsign):
            o = i * nsign + k
            for j in range(q):
                cost = -C[i, j] / scale[i]
                costs[o, j] = cost if k == 0 else -cost
                slack[o, j] = STATUS_UPPER if costs[o, j] < 0.0 else STATUS_LOWER
    rl = np.full(nr, -np.inf)
    ru = np.full(nr, np.inf)
    rl[:nc] = b
    ru[:nc] = b
    lp = (K, rl, ru, -np.ones(q), np.ones(q), costs, slack, slack.copy(), -np.eye(nr),
          np.full(n * nsign, KIND_NONE, np.int8), np.zeros(n * nsign, np.int64))
    return np.ascontiguousarray(R.T), scale, lp


@njit(cache=True)
def certificate(rows_t: np.ndarray, b: np.ndarray, g: np.ndarray, row_dual: np.ndarray, scale: float,
                ub: np.ndarray, r: np.ndarray) -> float:
    """max g^T y over {A_eq y = b, |C y| <= r, |y| <= ub} is at most
    sum_j ub_j |g_j - (R^T y)_j| + y_eq^T b + sum_i |y_box,i| r_i for any multipliers y of the
    rows R = [A_eq; C] (``rows_t`` = R^T; y = the solver's row duals, sign-flipped and scaled
    back by the objective's ``scale``), plus HULL_SLACK for the rounding of this sum."""
    nc = b.size
    y = -row_dual * scale
    z = g - rows_t @ y
    bound = np.dot(ub, np.abs(z)) + np.dot(y[:nc], b) + np.dot(np.abs(y[nc:]), r)
    return bound + HULL_SLACK * (abs(bound) + np.dot(np.abs(g), ub))


@njit(cache=True)
def _hopeless(widths: np.ndarray, offsets: np.ndarray, best: float) -> bool:
    """The "hull_product" size with these widths, prod(widths + offsets), is below ``best``."""
    return np.prod(widths + offsets) < best


@njit(cache=True)
def _flipped(cost, K, rl, ru, lb, ub, status, inverse):
    """``status`` (a basis of the LP, B^{-1} = ``inverse``, rows in the order of the basic
    variables) made dual feasible for ``cost`` by moving each nonbasic variable whose reduced
    cost has the wrong sign to its other bound. Every variable of the hull LPs is boxed (or
    fixed) once ``_HullModels.radii`` has set the box rows, so the dual simplex then needs no
    phase 1 (a bound that is infinite makes ``dual_simplex_kernel`` refuse the start, and
    HiGHS answers)."""
    nr, nv = K.shape
    st = status.copy()
    cB = np.zeros(nr)
    k = 0
    for j in range(nv + nr):
        if st[j] == STATUS_BASIC:
            cB[k] = cost[j] if j < nv else 0.0
            k += 1
    y = cB @ inverse
    d_cols = cost - y @ K
    for j in range(nv + nr):
        if st[j] == STATUS_BASIC:
            continue
        d = d_cols[j] if j < nv else y[j - nv]
        lo, hi = (lb[j], ub[j]) if j < nv else (rl[j - nv], ru[j - nv])
        if lo == hi:
            continue
        if d < 0.0 and st[j] == STATUS_LOWER:
            st[j] = STATUS_UPPER
        elif d > 0.0 and st[j] == STATUS_UPPER:
            st[j] = STATUS_LOWER
    return st


@njit(cache=True)
def solve_objectives(K, rl, ru, lb, ub, costs, kinds, statuses, inverses, ages, slack, slack_inverse, big, dense,
                     rows_t, b, C, cost_scale, nsign, r, need_hull, cheap, skip, bound, offsets, best,
                     vals, bnds, done, lo, hi, reach, widths, o, first):
    """The hull LPs of ``_HullModels.radii`` from objective ``o`` on (coordinate i = o // nsign,
    sign +1 then -1): each objective's LP by ``dual_simplex_kernel`` from its last optimal basis
    (with its B^{-1}), on its first solve from the optimal basis of the same sign on the
    previous coordinate made dual feasible by bound flips (``_flipped``; about a third fewer
    pivots than the slack basis on the 15-step chain of ``setreps.bench_zonoopt``), or else
    from its slack basis (not ``big``), its value in
    ``vals`` and, where it stays below r_i (1 - ACTIVE_TOL), its ``certificate`` in ``bnds``;
    a coordinate's lo, hi, reach (and ``widths``, with ``skip``) once its objectives are done.
    Objectives marked ``done`` were solved by the caller (by HiGHS). Before a coordinate's LPs:
    with ``skip`` and ``need_hull``, if ``_hopeless(widths)`` the remaining coordinates get
    hi = -lo = ``bound`` (SKIPPED); without ``need_hull``, a coordinate with cheap_i <= r_i gets
    reach_i = cheap_i and no LP. Returns (DONE | SKIPPED | NEED_HIGHS, o, first): NEED_HIGHS
    when objective o needs HiGHS (a first solve of a big LP, an LP the compiled path does not
    take, or a start it could not finish from); ``first`` is the objective solved first."""
    nobj = costs.shape[0]
    while o < nobj:
        i = o // nsign
        j = o - i * nsign
        if j == 0 and not done[o]:
            if skip and need_hull and _hopeless(widths, offsets, best):
                hi[i:] = bound[i:]
                lo[i:] = -bound[i:]
                return SKIPPED, o, first
            if not need_hull and cheap[i] <= r[i]:
                reach[i] = cheap[i]
                o += nsign
                continue
        if not done[o]:
            kind = kinds[o]
            if not dense or (kind == KIND_NONE and big):
                return NEED_HIGHS, o, first
            inverse, age = np.zeros((0, 0)), 0
            start = statuses[o]
            if kind == KIND_NONE:
                start, inverse = slack[o], slack_inverse
                prev = o - nsign  # the same sign on the previous coordinate
                if prev >= 0 and kinds[prev] == KIND_COMPILED:
                    start, inverse, age = _flipped(costs[o], K, rl, ru, lb, ub, statuses[prev], inverses[prev]), \
                        inverses[prev], ages[prev]
            elif kind == KIND_COMPILED:
                inverse, age = inverses[o], ages[o]
            out = dual_simplex_kernel((costs[o], K, rl, ru, lb, ub), (start, inverse, age, np.zeros(0, np.int64)),
                                      DENSE_MAX_ITER, MODEL_TOL)
            if out[0] != OPTIMAL:
                return NEED_HIGHS, o, first
            statuses[o] = out[2]
            inverses[o] = out[5]
            ages[o] = out[6]
            kinds[o] = KIND_COMPILED
            vals[o] = -np.dot(costs[o], out[1]) * cost_scale[i]
            bnds[o] = np.inf
            if vals[o] < r[i] * (1.0 - ACTIVE_TOL):
                sign = 1.0 if j == 0 else -1.0
                bnds[o] = certificate(rows_t, b, sign * C[i], out[4], cost_scale[i], ub, r)
            done[o] = True
        if first < 0:
            first = o
        if j == nsign - 1:
            hi[i] = vals[o - j]
            lo[i] = -vals[o - j] if nsign == 1 else -vals[o]
            reach[i] = min(r[i], np.max(bnds[o - j:o + 1]))
            if skip and need_hull:
                widths[i] = max(hi[i], 0.0) - min(lo[i], 0.0)
        o += 1
    return DONE, o, first

