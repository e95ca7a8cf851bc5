"""Persistent LPs: ``HighsModel`` (rows changed in place, re-solved warm, with the compiled
dual simplex of ``setreps.lp.dense_simplex`` as its fast path) and ``WarmStartLP`` (a sequence
of LPs of one shape, each from the previous optimal basis).

Both solve by HiGHS with the retry policy of ``setreps.lp.highs`` (``RETRIES``).
"""

from __future__ import annotations

import collections
from dataclasses import dataclass

import highspy
import numpy as np

from .dense_simplex import NO_INVERSE, STATUS_BASIC, STATUS_LOWER, STATUS_UPPER, STATUS_ZERO, dual_simplex
from .highs import (PRIMAL_SIMPLEX, Check, LPResult, OptionValue, current_engine, dense_to_csc, new_highs,
                    pass_model, recycle_on_release, solve_lp, solve_with_retries)

#: HiGHS feasibility tolerances of persistent models (``HighsModel``), below FEASIBILITY_TOL.
MODEL_TOL = 1e-9
#: LPs with at most this many rows, and no more rows than columns, go to the compiled dual
#: simplex first (``solve_warm``). Its dense B^{-1} does not exploit a basis of mostly slack
#: columns, so on a tall LP HiGHS is faster (measured on the H-polytope controller, 100 rows
#: and 7 columns: 0.65 ms against HiGHS's 0.33 ms).
DENSE_MAX_ROWS = 128
#: Dual simplex iterations the compiled path may take before HiGHS is asked instead.
DENSE_MAX_ITER = 200
_BASIS_STATUS = [highspy.HighsBasisStatus(i) for i in range(5)]  # by code (dense_simplex.STATUS_*)


@dataclass(frozen=True, eq=False)
class DenseBasis:
    """An optimal basis of the compiled path (``HighsModel.solve_warm``): the status array
    (``dense_simplex.STATUS_*``, columns then rows), and B^{-1} with its age in product-form
    updates, valid for the model ``owner`` (another model's inverse is not used). Compared by
    identity (the arrays have no single truth value)."""

    status: np.ndarray
    inverse: np.ndarray
    age: int
    owner: object


class HighsModel:
    """A persistent HiGHS LP (rows l <= A x <= u, bounds lb <= x <= ub) for repeated solves with
    changed coefficients and bounds; each solve starts from the previous basis. A dense copy of
    the data is kept for ``polish``."""

    #: Options of persistent models: they feed certified inputs, so they solve well inside
    #: FEASIBILITY_TOL; their rows come normalized (``setreps.tracking_lp``), so HiGHS's own
    #: scaling is skipped, and from the previous basis the primal simplex re-solves fastest
    #: (measured on the controller LPs). Models with other data pass their own ``options``.
    DEFAULT_OPTIONS: dict[str, OptionValue] = {
        "primal_feasibility_tolerance": MODEL_TOL, "dual_feasibility_tolerance": MODEL_TOL,
        "simplex_scale_strategy": 0, "simplex_strategy": PRIMAL_SIMPLEX}

    def __init__(self, cost, A, row_lower, row_upper, lb, ub, *, where: str = "LP",
                 options: dict[str, OptionValue] | None = None) -> None:
        self.where = where
        self.options = {**self.DEFAULT_OPTIONS, **(options or {})}
        self.A = np.array(A, dtype=float)
        self.rl, self.ru = np.array(row_lower, float), np.array(row_upper, float)
        self.lb, self.ub = np.array(lb, float), np.array(ub, float)
        self._load(cost, None)

    def _load(self, cost, csc: tuple[np.ndarray, np.ndarray, np.ndarray] | None) -> None:
        self._h: highspy.Highs | None = None
        self._cost = np.array(cost, dtype=float)
        self._dense_lp = (self._cost, self.A, self.rl, self.ru, self.lb, self.ub)
        self.ncols = self._cost.size
        self._csc = csc  # the column form of the current A (None: not computed, or A changed)
        self._last_basis: np.ndarray | None = None
        self._dirty_A = np.zeros(self.A.shape, bool)
        self._dirty_rows = np.zeros(self.rl.size, bool)
        self._dirty_cols = np.zeros(self.ncols, bool)
        self._dirty_cost = False
        self.dense = self.A.shape[0] <= min(DENSE_MAX_ROWS, self.ncols)
        self._written: tuple[int, int] | None = None  # a block the compiled path wrote (``written``)
        self._is_volatile = np.zeros(self.ncols, bool)  # columns changed since built (``_changed``)
        self._volatile = np.zeros(0, np.int64)
        self._owner = object()  # marks the inverses of this model's DenseBasis results
        self.dense_counts: collections.Counter[str] = collections.Counter()

    @property
    def h(self) -> highspy.Highs:
        """The HiGHS instance, made on first use and loaded with the model as it is then (a
        model whose LPs the compiled path answers never needs one)."""
        if self._h is None:
            h = new_highs()
            recycle_on_release(self, h)
            for key, value in self.options.items():
                h.setOptionValue(key, value)
            self.load_into(h)
            self._dirty_A[:] = self._dirty_rows[:] = self._dirty_cols[:] = False
            self._dirty_cost, self._written = False, None
            self._h = h
        return self._h

    def set_option(self, key: str, value: OptionValue) -> None:
        """A HiGHS option of this model's solves from now on (its instance's, and any retry's)."""
        if self.options.get(key) != value:
            self.options = {**self.options, key: value}
            if self._h is not None:
                self._h.setOptionValue(key, value)

    def load_into(self, h: highspy.Highs) -> None:
        """Pass the model as it is now (its dense copy) to the HiGHS instance ``h``."""
        pass_model(h, self._cost, self.lb, self.ub, self.rl, self.ru, *self.csc())

    def csc(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The column form (start, index, value) of the current matrix, computed once per change."""
        if self._csc is None:
            self._csc = dense_to_csc(self.A)
        return self._csc

    def with_cost(self, cost) -> "HighsModel":
        """A new model with this one's rows, bounds and options and another objective (the
        column form of the matrix is shared if it was computed)."""
        other = object.__new__(type(self))
        other.where, other.options = self.where, self.options
        other.A = self.A.copy()
        other.rl, other.ru, other.lb, other.ub = self.rl.copy(), self.ru.copy(), self.lb.copy(), self.ub.copy()
        other._load(cost, self._csc)
        return other

    def set_coefficients(self, rows: np.ndarray, cols: np.ndarray, values: np.ndarray) -> None:
        self.A[rows, cols] = values
        self._dirty_A[rows, cols] = True
        self._changed(cols)

    def set_block(self, rows: slice, cols: slice, values: np.ndarray) -> None:
        """A[rows, cols] = values for a block of the matrix (slices: no index arrays)."""
        self.A[rows, cols] = values
        self._dirty_A[rows, cols] = True
        self._changed(cols)

    def dense_lp(self) -> tuple[np.ndarray, ...]:
        """(cost, A, row_lower, row_upper, lb, ub): the dense copy the compiled path reads (the
        ``lp`` of ``dense_simplex``), and may write in place (then ``written`` is called)."""
        return self._dense_lp

    @property
    def volatile(self) -> np.ndarray:
        """The columns changed since the model was built (see ``_changed``)."""
        return self._volatile

    def written(self, rows: int, cols: int, status: np.ndarray | None) -> None:
        """The compiled path changed A[:rows, :cols] and the bounds of the first ``rows`` rows
        in place (``setreps.next_state_lp``), and ended at the optimal basis ``status`` (None:
        it did not): HiGHS gets them at its next use; the columns are volatile from now on."""
        self._csc = None
        if self._written != (rows, cols):
            self._changed(slice(0, cols))
        self._written = (rows, cols)
        self._last_basis = status

    def _changed(self, cols) -> None:
        """Columns whose coefficients have changed since the model was built: a stored
        inverse (``DenseBasis``) is brought up to date in them before it is used."""
        self._csc = None
        if not self._is_volatile[cols].all():
            self._is_volatile[cols] = True
            self._volatile = np.flatnonzero(self._is_volatile)

    def set_row_bounds(self, rows: np.ndarray | slice, lower: np.ndarray, upper: np.ndarray) -> None:
        self.rl[rows], self.ru[rows] = lower, upper
        self._dirty_rows[rows] = True

    def set_col_bounds(self, cols: np.ndarray | slice, lower: np.ndarray, upper: np.ndarray) -> None:
        self.lb[cols], self.ub[cols] = lower, upper
        self._dirty_cols[cols] = True

    def set_cost(self, cost: np.ndarray) -> None:
        self._cost = np.array(cost, dtype=float)
        self._dense_lp = (self._cost, *self._dense_lp[1:])
        self._dirty_cost = True

    def sync(self) -> None:
        """Pass the changes made since the last HiGHS call to HiGHS. The setters change only
        the dense copy (the compiled path of ``solve_warm`` reads it); HiGHS gets them here,
        before it is used."""
        if self._h is None:  # made with the current data when first used
            return
        h = self._h
        if self._written is not None:
            nrows, ncols = self._written
            self._dirty_A[:nrows, :ncols] = True
            self._dirty_rows[:nrows] = True
            self._written = None
        if self._dirty_A.any():
            rows, cols = np.nonzero(self._dirty_A)
            for r, c, v in zip(rows.tolist(), cols.tolist(), self.A[rows, cols].tolist()):
                h.changeCoeff(r, c, v)
            self._dirty_A[:] = False
        if self._dirty_rows.any():
            rows = np.flatnonzero(self._dirty_rows).astype(np.int32)
            # highspy binds changeRowsBounds but its stubs omit it
            h.changeRowsBounds(rows.size, rows, self.rl[rows], self.ru[rows])  # type: ignore[attr-defined]
            self._dirty_rows[:] = False
        if self._dirty_cols.any():
            cols = np.flatnonzero(self._dirty_cols).astype(np.int32)
            h.changeColsBounds(cols.size, cols, self.lb[cols], self.ub[cols])
            self._dirty_cols[:] = False
        if self._dirty_cost:
            h.changeColsCost(self.ncols, np.arange(self.ncols, dtype=np.int32), self._cost)
            self._dirty_cost = False

    def solve(self, check: Check | None = None) -> LPResult:
        """Solve by HiGHS from the current basis, with the retries of ``RETRIES`` (e.g. at
        HiGHS's default tolerances, or cold in a fresh instance, when HiGHS gives up on a
        degenerate LP such as a state exactly at the target's centre); ``check`` as in
        ``solve_with_retries``."""
        self._last_basis = None
        self.sync()
        return solve_with_retries(self, check)

    def basis_status(self) -> np.ndarray:
        """HiGHS's current basis as one status per column, then per row (``dense_simplex``)."""
        self.sync()
        basis = self.h.getBasis()
        return np.array([int(v) for v in basis.col_status] + [int(v) for v in basis.row_status], np.int8)

    def set_basis_status(self, status: np.ndarray) -> None:
        """Start HiGHS's next solve from a basis given as by ``basis_status``."""
        basis = highspy.HighsBasis()
        kinds = [_BASIS_STATUS[v] for v in status.tolist()]
        basis.col_status, basis.row_status = kinds[:self.ncols], kinds[self.ncols:]
        basis.valid = True
        self.sync()
        self.h.setBasis(basis)

    def solve_warm(self, start, *, want_basis: bool = False, compiled: bool = True) -> LPResult:
        """Solve from the basis ``start`` (None: HiGHS's current basis), which is what an earlier
        ``solve_warm`` of this model returned as ``LPResult.basis``. A model with at most
        DENSE_MAX_ROWS rows (and no more rows than columns) is solved by the compiled dual
        simplex of ``setreps.lp.dense_simplex`` when the start is dual feasible and by HiGHS
        otherwise, and its bases are status arrays (``DenseBasis`` from the compiled path, which
        keeps B^{-1} for the next start from it); a larger one goes to HiGHS, and its bases
        are HiGHS's own objects (no conversion per solve). The result carries its optimal basis
        if the compiled path answered or ``want_basis`` (reading HiGHS's costs a conversion).
        ``dense_counts`` counts the compiled path's outcomes by code; ``compiled=False`` goes
        to HiGHS directly (the compiled path has already failed from this start)."""
        if start is not None and self.dense:
            first = start.status if isinstance(start, DenseBasis) else start
            if compiled:
                kept = start if isinstance(start, DenseBasis) and start.owner is self._owner else None
                out = dual_simplex(self.dense_lp(), first, DENSE_MAX_ITER, MODEL_TOL,
                                   NO_INVERSE if kept is None else kept.inverse, 0 if kept is None else kept.age,
                                   self._volatile)
                self.dense_counts[out.reason] += 1
                if out.optimal:
                    self._last_basis = out.status
                    basis = DenseBasis(out.status, out.inverse, out.age, self._owner)
                    return LPResult("optimal", out.x, float(self._cost @ out.x), basis=basis, certified=True,
                                    row_dual=out.row_dual)
            self.set_basis_status(first)
        elif start is not None:
            self.sync()
            self.h.setBasis(start)
        res = self.solve()
        if not (res.optimal and want_basis):
            return res
        return LPResult(res.status, res.x, res.objective,
                        basis=self.basis_status() if self.dense else self.h.getBasis())

    def compile_warm_starts(self) -> None:
        """Let the compiled path answer this model's warm starts whatever its row count (kept
        when it has no more rows than columns): for a model re-solved many times from nearby
        bases, where HiGHS's setup per solve costs more than a few dense pivots. Its bases are
        then status arrays and ``slack_basis`` gives a cold start; whether a cold start goes to
        the compiled path (at most DENSE_MAX_ITER pivots) is the caller's choice."""
        self.dense = self.A.shape[0] <= self.ncols

    def slack_basis(self) -> DenseBasis | None:
        """A cold start for the compiled path: every row's slack basic (B = -I, its own
        inverse) and every column at the bound its cost prefers (lower if c_j > 0, upper if
        c_j < 0; with c_j = 0 at a finite bound, or at zero if free), so every reduced cost has
        the sign of optimality: the basis is dual feasible, and the dual simplex needs no phase
        1. None if a column's preferred bound is infinite or the model is not the compiled
        path's."""
        if not self.dense:
            return None
        c, lb, ub = self._cost, self.lb, self.ub
        status = np.full(self.ncols + self.rl.size, STATUS_BASIC, np.int8)
        cols = status[:self.ncols]
        cols[:] = STATUS_LOWER
        cols[(c < 0) | ((c == 0) & (lb == -np.inf))] = STATUS_UPPER
        cols[(c == 0) & (lb == -np.inf) & (ub == np.inf)] = STATUS_ZERO
        at = np.where(cols == STATUS_UPPER, ub, lb)
        if np.isinf(at[cols != STATUS_ZERO]).any():
            return None
        return DenseBasis(status, -np.eye(self.rl.size), 0, self._owner)

    def row_dual(self, res: LPResult) -> np.ndarray:
        """The row duals of ``res``, the last optimal solve of this model (HiGHS's convention:
        the reduced costs are c - A^T y): the compiled path's, else those HiGHS holds."""
        if res.row_dual is not None:
            return res.row_dual
        return np.asarray(self.h.getSolution().row_dual, float)

    def polish(self) -> np.ndarray | None:
        """The vertex of the last optimal basis (HiGHS's, or the compiled path's), recomputed
        in double precision: nonbasic columns at their bounds, nonbasic rows at theirs, the
        basic columns from the square system of those rows (HiGHS's own point can miss
        ill-scaled rows by more than its tolerance). None if the basis does not give a square
        non-singular system."""
        status = self.basis_status() if self._last_basis is None else self._last_basis
        cs, rs = status[:self.ncols].astype(int), status[self.ncols:].astype(int)
        basic = cs == 1
        x = np.where(cs == 2, self.ub, np.where(cs == 0, self.lb, 0.0))
        x = np.where(np.isfinite(x), x, 0.0)
        tight = rs != 1
        act = np.where(rs == 2, self.ru, self.rl)[tight]
        B = self.A[np.ix_(tight, basic)]
        if B.shape[0] != B.shape[1] or not np.all(np.isfinite(act)):
            return None
        try:
            x[basic] = np.linalg.solve(B, act - self.A[np.ix_(tight, ~basic)] @ x[~basic])
        except np.linalg.LinAlgError:
            return None
        return x


class WarmStartLP:
    """A sequence of LPs of the same shape (given column-wise), each solved from the previous
    optimal basis: the candidates of Algorithm 1 and consecutive steps give similar LPs.

    Under ``lp_engine("linprog")`` every LP goes to ``scipy.optimize.linprog`` instead (the
    benchmark baseline)."""

    def __init__(self, where: str = "LP", options: dict[str, OptionValue] | None = None) -> None:
        self.where = where
        self.options = dict(options or {})
        self._h: highspy.Highs | None = None
        self.ncols = 0
        self._data: tuple = ()
        self._basis: highspy.HighsBasis | None = None
        self._shape: tuple[int, int] | None = None
        self._status: tuple[np.ndarray, np.ndarray] | None = None
        self._holds_basis = False

    def solve(self, cost, lb, ub, row_lower, row_upper, start, index, value) -> LPResult:
        """min cost^T x s.t. row_lower <= A x <= row_upper, lb <= x <= ub (A column-wise), with
        the retries of ``RETRIES``. The caller checks feasibility of the returned point for its
        own purposes."""
        cost = np.asarray(cost, float)
        if current_engine() == "linprog":
            A = np.zeros((row_lower.size, cost.size))
            cols = np.repeat(np.arange(cost.size), np.diff(start))
            A[index, cols] = value
            ub_rows = np.isfinite(row_upper)
            lo_rows = np.isfinite(row_lower)
            return solve_lp(cost, np.vstack([A[ub_rows], -A[lo_rows]]),
                            np.r_[row_upper[ub_rows], -row_lower[lo_rows]], lb=lb, ub=ub, where=self.where)
        shape = (cost.size, row_lower.size)
        self.ncols, self._data = cost.size, (cost, lb, ub, row_lower, row_upper, start, index, value)
        h = self.h
        self.load_into(h)
        if self._basis is not None and shape == self._shape:
            h.setBasis(self._basis)
        result = solve_with_retries(self)
        if result.elsewhere:  # HiGHS's own instance holds no basis of this LP
            h.clearSolver()
            self._status, self._holds_basis, self._basis = None, False, None
            return result
        self._status, self._holds_basis = None, result.optimal
        if result.optimal:
            self._basis, self._shape = h.getBasis(), shape
        return result

    @property
    def h(self) -> highspy.Highs:
        """The HiGHS instance of these LPs, made on first use with this object's options."""
        if self._h is None:
            self._h = new_highs()
            recycle_on_release(self, self._h)
            for key, option in self.options.items():
                self._h.setOptionValue(key, option)
        return self._h

    def load_into(self, h: highspy.Highs) -> None:
        """Pass the LP of the current ``solve`` to the HiGHS instance ``h``."""
        pass_model(h, *self._data)

    def basis_status(self, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray] | None:
        """(basic columns, rows at a bound) of the last optimal basis as boolean arrays, if it
        belongs to an LP with ``shape`` = (columns, rows); None otherwise (also before the
        first solve and under ``lp_engine("linprog")``). For callers that can check a basis
        against new data themselves before re-solving."""
        if self._basis is None or shape != self._shape:
            return None
        if self._status is None:
            if not self._holds_basis:
                return None  # the last solve failed: HiGHS no longer holds that basis
            # HighsBasis.col_status is a list of enum objects (slow to read); this is an array
            # of basic variables: column j as j, the slack of row i as -1 - i
            # highspy binds getBasicVariables but its stubs omit it
            status, basic = self.h.getBasicVariables()  # type: ignore[attr-defined]
            if status != highspy.HighsStatus.kOk:
                return None
            cols = np.zeros(shape[0], bool)
            cols[basic[basic >= 0]] = True
            rows = np.ones(shape[1], bool)
            rows[-1 - basic[basic < 0]] = False
            self._status = (cols, rows)
        return self._status
