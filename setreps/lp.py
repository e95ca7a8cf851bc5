"""Linear programs through HiGHS.

Two ways in:
- ``solve_lp``: a one-shot LP (the intersection LP of eq. 12, membership tests, interval
  hulls). It goes to a reused ``highspy.Highs`` object (presolve off: these LPs are small and
  dense), or, under ``lp_engine("linprog")``, to ``scipy.optimize.linprog`` (the baseline the
  benchmarks compare against).
- ``HighsModel``: a persistent model whose coefficients and bounds are changed in place and
  re-solved from the previous basis (the online controller).

Every result is checked: a status other than optimal/infeasible/unbounded, or a returned point
that violates its constraints by more than ``FEASIBILITY_TOL``, raises ``SolverError``. An LP
result is never turned into a set without that check.
"""

from __future__ import annotations

import collections
import contextlib
import os
import threading
import weakref
from dataclasses import dataclass
from typing import Iterator, NamedTuple

import highspy
import numpy as np
from scipy import sparse

from .dense_simplex import (CODES, NO_INVERSE, OPTIMAL, STATUS_BASIC, STATUS_LOWER, STATUS_UPPER, STATUS_ZERO,
                            dual_simplex)
from .errors import SolverError
from .memory import release_free_memory

#: Largest constraint violation (scaled by 1 + |rhs|) accepted in a returned LP solution.
FEASIBILITY_TOL = 1e-7
#: HiGHS feasibility tolerances of persistent models (``HighsModel``), below FEASIBILITY_TOL.
MODEL_TOL = 1e-9
#: HiGHS's default feasibility tolerances (the retry of ``HighsModel.solve``).
DEFAULT_TOL = 1e-7
#: LPs with at most this many rows, and no more rows than columns, go to the compiled dual
#: simplex first (``solve_warm``). Its dense B^{-1} does not exploit a basis of mostly slack
#: columns, so on a tall LP HiGHS is faster (measured on the H-polytope controller, 100 rows
#: and 7 columns: 0.65 ms against HiGHS's 0.33 ms).
DENSE_MAX_ROWS = 128
#: A one-shot LP with more nonzeros is cleared from the reused HiGHS instance after its solve
#: and its memory given back (the exact inscribed box of an unreduced CZ: 40 MB).
LARGE_LP_NONZEROS = 100_000
#: Dual simplex iterations the compiled path may take before HiGHS is asked instead.
DENSE_MAX_ITER = 200
INF = highspy.kHighsInf
_BASIS_STATUS = [highspy.HighsBasisStatus(i) for i in range(5)]  # by code (dense_simplex.STATUS_*)
assert INF == np.inf, "setreps passes infinite bounds to HiGHS as IEEE infinity"

_state = threading.local()
_ENGINES = ("highspy", "linprog")


@contextlib.contextmanager
def lp_engine(name: str) -> Iterator[None]:
    """Route ``solve_lp`` to ``"highspy"`` (default) or ``"linprog"`` within the block."""
    if name not in _ENGINES:
        raise ValueError(f"unknown LP engine {name!r}; expected one of {_ENGINES}")
    previous = getattr(_state, "engine", "highspy")
    _state.engine = name
    try:
        yield
    finally:
        _state.engine = previous


def current_engine() -> str:
    return getattr(_state, "engine", "highspy")


#: HiGHS instances kept for reuse (``new_highs`` / ``recycle_on_release``): constructing one
#: costs about 0.2 ms, more than re-solving a small LP, and Algorithm 1 builds models per step.
POOL_SIZE = 64
_POOL: collections.deque = collections.deque()


def new_highs() -> highspy.Highs:
    """A silent, single-threaded HiGHS instance: a pooled one (its options reset to HiGHS's
    defaults) if any, else a new one (the one-time banner of the library goes
    to /dev/null)."""
    try:
        h = _POOL.pop()
    except IndexError:
        h = None
    if h is not None:
        h.resetOptions()
    elif not getattr(new_highs, "_bannered", False):
        saved = os.dup(1)
        try:
            with open(os.devnull, "w") as null:
                os.dup2(null.fileno(), 1)
                h = highspy.Highs()
        finally:
            os.dup2(saved, 1)
            os.close(saved)
        new_highs._bannered = True  # type: ignore[attr-defined]
    else:
        h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("presolve", "off")
    # one thread: with HiGHS's task pool (threads = 0) every run of these small LPs pays about
    # 50 us of scheduling, more than the few simplex iterations of a warm-started re-solve
    h.setOptionValue("threads", 1)
    return h


def _recycle(h: highspy.Highs) -> None:
    if len(_POOL) < POOL_SIZE:
        h.clearModel()  # a pooled instance holds no model
        _POOL.append(h)


def recycle_on_release(owner: object, h: highspy.Highs) -> None:
    """Give ``h`` back to the pool of ``new_highs`` when ``owner`` (its only user) is freed."""
    weakref.finalize(owner, _recycle, h).atexit = False


def dense_to_csc(M: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Column-wise (start, index, value) of a dense matrix, zeros dropped."""
    Mt = np.asarray(M, dtype=float).T
    mask = Mt != 0.0
    start = np.concatenate([[0], np.cumsum(mask.sum(axis=1))]).astype(np.int32)
    index = np.nonzero(mask)[1].astype(np.int32)
    return start, index, Mt[mask]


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


class LPResult(NamedTuple):
    """``status`` is "optimal", "infeasible" or "unbounded"; ``x`` and ``objective`` are set
    only when optimal; ``basis`` where the solve reports it (``HighsModel.solve_warm``);
    ``certified`` if ``x`` was checked against every row and bound of the LP at MODEL_TOL
    (the compiled path's answers), so that callers need not check the same rows again;
    ``row_dual`` the compiled path's row duals (``HighsModel.row_dual`` gives them either way)."""

    status: str
    x: np.ndarray | None = None
    objective: float | None = None
    basis: object | None = None  # a DenseBasis or status array (dense models), or a highspy.HighsBasis
    certified: bool = False
    row_dual: np.ndarray | None = None

    @property
    def optimal(self) -> bool:
        return self.status == "optimal"


def _matrix(A, nv: int):
    """A as a float array, or as given if it is a scipy.sparse matrix; (0, nv) if None."""
    if A is None:
        return np.zeros((0, nv))
    return A if sparse.issparse(A) else np.asarray(A, float)


def _stack(cost: np.ndarray, A_ub, b_ub, A_eq, b_eq):
    nv = cost.size
    A_ub = _matrix(A_ub, nv)
    b_ub = np.zeros(0) if b_ub is None else np.asarray(b_ub, float)
    A_eq = _matrix(A_eq, nv)
    b_eq = np.zeros(0) if b_eq is None else np.asarray(b_eq, float)
    return A_ub, b_ub, A_eq, b_eq


def _check_point(x, A_ub, b_ub, A_eq, b_eq, lb, ub, where: str) -> None:
    viol = 0.0
    if b_ub.size:
        viol = max(viol, float(np.max((A_ub @ x - b_ub) / (1.0 + np.abs(b_ub)))))
    if b_eq.size:
        viol = max(viol, float(np.max(np.abs(A_eq @ x - b_eq) / (1.0 + np.abs(b_eq)))))
    with np.errstate(invalid="ignore"):
        viol = max(viol, float(np.nanmax(np.r_[lb - x, x - ub, 0.0])))
    if viol > FEASIBILITY_TOL:
        raise SolverError(f"{where}: the solver's point violates its constraints by {viol:.3g}",
                          status="residual")


def solve_lp(
    cost: np.ndarray,
    A_ub: np.ndarray | None = None,
    b_ub: np.ndarray | None = None,
    A_eq: np.ndarray | None = None,
    b_eq: np.ndarray | None = None,
    lb: np.ndarray | float = 0.0,
    ub: np.ndarray | float = np.inf,
    *,
    where: str = "LP",
) -> LPResult:
    """min cost^T x s.t. A_ub x <= b_ub, A_eq x = b_eq, lb <= x <= ub (dense arrays, or
    scipy.sparse matrices for large structured LPs)."""
    cost = np.asarray(cost, dtype=float)
    nv = cost.size
    A_ub, b_ub, A_eq, b_eq = _stack(cost, A_ub, b_ub, A_eq, b_eq)
    lb = np.broadcast_to(np.asarray(lb, float), (nv,))
    ub = np.broadcast_to(np.asarray(ub, float), (nv,))
    if current_engine() == "linprog":
        result = _solve_linprog(cost, A_ub, b_ub, A_eq, b_eq, lb, ub, where)
    else:
        result = _solve_highs(cost, A_ub, b_ub, A_eq, b_eq, lb, ub, where)
    if result.optimal:
        _check_point(result.x, A_ub, b_ub, A_eq, b_eq, lb, ub, where)
    return result


def _solve_linprog(cost, A_ub, b_ub, A_eq, b_eq, lb, ub, where) -> LPResult:
    from scipy.optimize import linprog

    res = linprog(cost, A_ub=A_ub if b_ub.size else None, b_ub=b_ub if b_ub.size else None,
                  A_eq=A_eq if b_eq.size else None, b_eq=b_eq if b_eq.size else None,
                  bounds=np.column_stack([np.where(np.isinf(lb), None, lb),
                                          np.where(np.isinf(ub), None, ub)]),
                  method="highs-ds")
    if res.status == 0:
        return LPResult("optimal", np.asarray(res.x), float(res.fun))
    if res.status == 2:
        return LPResult("infeasible")
    if res.status == 3:
        return LPResult("unbounded")
    raise SolverError(f"{where}: linprog failed: {res.message}", status=str(res.status))


def _one_shot_highs() -> highspy.Highs:
    h = getattr(_state, "highs", None)
    if h is None:
        h = _state.highs = new_highs()
    return h


def _pass(h: highspy.Highs, cost, lb, ub, row_lower, row_upper, start, index, value) -> None:
    """Load a column-wise LP into ``h`` (the array form of passModel: no HighsLp object)."""
    cost = np.asarray(cost, float)
    # kHighsInf is IEEE infinity, so infinite bounds pass as they are
    status = h.passModel(
        cost.size, len(row_lower), len(value), 1, 1, 0.0, cost,
        np.asarray(lb, float), np.asarray(ub, float), np.asarray(row_lower, float),
        np.asarray(row_upper, float), np.asarray(start, np.int32), np.asarray(index, np.int32),
        np.asarray(value, float), np.zeros(cost.size, np.int32))
    if status == highspy.HighsStatus.kError:  # kWarning: e.g. tiny entries dropped
        raise SolverError(f"HiGHS refused the model ({status})", status=str(status))


def _solve_highs(cost, A_ub, b_ub, A_eq, b_eq, lb, ub, where) -> LPResult:
    h = _one_shot_highs()
    rl = np.r_[np.full(b_ub.size, -INF), b_eq]
    ru = np.r_[b_ub, b_eq]
    if sparse.issparse(A_ub) or sparse.issparse(A_eq):
        A = sparse.vstack([A_ub, A_eq], format="csc")
        A.sum_duplicates()
        csc = (A.indptr, A.indices, A.data)
    else:
        csc = dense_to_csc(np.vstack([A_ub, A_eq]))
    _pass(h, cost, lb, ub, rl, ru, *csc)
    try:
        return _run(h, where, cost.size)
    finally:
        if csc[2].size > LARGE_LP_NONZEROS:  # not kept loaded in the reused instance
            h.clearModel()
            release_free_memory()


_STATUS = {
    highspy.HighsModelStatus.kOptimal: "optimal",
    highspy.HighsModelStatus.kInfeasible: "infeasible",
    highspy.HighsModelStatus.kUnbounded: "unbounded",
}


def _run(h: highspy.Highs, where: str, ncols: int) -> LPResult:
    h.run()
    model_status = h.getModelStatus()
    status = _STATUS.get(model_status)
    if status is None and model_status == highspy.HighsModelStatus.kUnboundedOrInfeasible:
        status = "infeasible"
    if status is None:
        raise SolverError(f"{where}: HiGHS returned {h.modelStatusToString(model_status)}",
                          status=h.modelStatusToString(model_status))
    if status != "optimal":
        return LPResult(status)
    x = np.asarray(h.allVariableValues()[:ncols], dtype=float)
    return LPResult("optimal", x, float(h.getObjectiveValue()))


class HighsModel:
    """A persistent HiGHS LP (rows l <= A x <= u, bounds lb <= x <= ub) for repeated solves with
    changed coefficients and bounds; each solve starts from the previous basis. A dense copy of
    the data is kept for ``polish``."""

    #: Options of persistent models: they feed certified inputs, so they solve well inside
    #: FEASIBILITY_TOL; their rows come normalized (``setreps.tracking_lp``), so HiGHS's own
    #: scaling is skipped, and from the previous basis the primal simplex re-solves fastest
    #: (measured on the controller LPs). Models with other data pass their own ``options``.
    DEFAULT_OPTIONS: dict[str, object] = {
        "primal_feasibility_tolerance": MODEL_TOL, "dual_feasibility_tolerance": MODEL_TOL,
        "simplex_scale_strategy": 0, "simplex_strategy": 4}

    def __init__(self, cost, A, row_lower, row_upper, lb, ub, *, where: str = "LP",
                 options: dict[str, object] | None = None) -> None:
        self.where = where
        self.options = {**self.DEFAULT_OPTIONS, **(options or {})}
        self.A = np.array(A, dtype=float)
        self.rl, self.ru = np.array(row_lower, float), np.array(row_upper, float)
        self.lb, self.ub = np.array(lb, float), np.array(ub, float)
        self._load(cost, None)

    def _load(self, cost, csc: tuple[np.ndarray, np.ndarray, np.ndarray] | None) -> None:
        self._h: highspy.Highs | None = None
        self._cost = np.array(cost, dtype=float)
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
            _pass(h, self._cost, self.lb, self.ub, self.rl, self.ru, *self.csc())
            self._dirty_A[:] = self._dirty_rows[:] = self._dirty_cols[:] = False
            self._dirty_cost, self._written = False, None
            self._h = h
        return self._h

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

    def dense_data(self) -> tuple[np.ndarray, ...]:
        """(cost, A, row_lower, row_upper, lb, ub, volatile columns): the dense copy the
        compiled path reads, and may write in place (then ``written`` is called)."""
        return self._cost, self.A, self.rl, self.ru, self.lb, self.ub, self._volatile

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

    def set_col_bounds(self, cols: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> None:
        self.lb[cols], self.ub[cols] = lower, upper
        self._dirty_cols[cols] = True

    def set_cost(self, cost: np.ndarray) -> None:
        self._cost = np.array(cost, dtype=float)
        self._dirty_cost = True

    def sync(self) -> None:
        """Pass the changes made since the last HiGHS call to HiGHS. The setters change only
        the dense copy (the compiled path of ``solve_warm`` reads it); HiGHS gets them here,
        before it is used."""
        if self._h is None:  # made with the current data when first used
            return
        h = self._h
        if self._written is not None:
            rows, cols = self._written
            self._dirty_A[:rows, :cols] = True
            self._dirty_rows[:rows] = True
            self._written = None
        if self._dirty_A.any():
            rows, cols = np.nonzero(self._dirty_A)
            for r, c, v in zip(rows.tolist(), cols.tolist(), self.A[rows, cols].tolist()):
                h.changeCoeff(r, c, v)
            self._dirty_A[:] = False
        if self._dirty_rows.any():
            rows = np.flatnonzero(self._dirty_rows).astype(np.int32)
            h.changeRowsBounds(rows.size, rows, self.rl[rows], self.ru[rows])
            self._dirty_rows[:] = False
        if self._dirty_cols.any():
            cols = np.flatnonzero(self._dirty_cols).astype(np.int32)
            h.changeColsBounds(cols.size, cols, self.lb[cols], self.ub[cols])
            self._dirty_cols[:] = False
        if self._dirty_cost:
            h.changeColsCost(self.ncols, np.arange(self.ncols, dtype=np.int32), self._cost)
            self._dirty_cost = False

    def solve(self) -> LPResult:
        """Solve from the current basis. If HiGHS gives up (status unknown: seen on degenerate
        LPs, e.g. a state exactly at the target's centre), retry at its default tolerances,
        then cold from scratch with HiGHS's default options, before reporting a SolverError."""
        self._last_basis = None
        self.sync()
        try:
            return _run(self.h, self.where, self.ncols)
        except SolverError:
            keys = ("primal_feasibility_tolerance", "dual_feasibility_tolerance")
            for key in keys:
                self.h.setOptionValue(key, DEFAULT_TOL)
            try:
                return _run(self.h, self.where, self.ncols)
            except SolverError:
                return self._cold()
            finally:
                for key in keys:
                    self.h.setOptionValue(key, self.options[key])

    def _cold(self) -> LPResult:
        """The current LP in a fresh HiGHS instance with default options (presolve included)."""
        h = new_highs()
        h.setOptionValue("presolve", "on")
        _pass(h, self._cost, self.lb, self.ub, self.rl, self.ru, *self.csc())
        try:
            return _run(h, self.where, self.ncols)
        finally:
            _recycle(h)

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
        simplex of ``setreps.dense_simplex`` when the start is dual feasible and by HiGHS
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
                code, x, status, _, y, inverse, age = dual_simplex(
                    self._cost, self.A, self.rl, self.ru, self.lb, self.ub, first, DENSE_MAX_ITER, MODEL_TOL,
                    NO_INVERSE if kept is None else kept.inverse, 0 if kept is None else kept.age, self._volatile)
                self.dense_counts[CODES[code]] += 1
                if code == OPTIMAL:
                    self._last_basis = status
                    return LPResult("optimal", x, float(self._cost @ x), certified=True, row_dual=y,
                                    basis=DenseBasis(status, inverse, age, self._owner))
            self.set_basis_status(first)
        elif start is not None:
            self.sync()
            self.h.setBasis(start)
        res = self.solve()
        if not (res.optimal and want_basis):
            return res
        return LPResult(res.status, res.x, res.objective,
                        basis=self.basis_status() if self.dense else self.h.getBasis())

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
        the reduced costs are c - A^T y): the compiled path's, else HiGHS's."""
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

    def __init__(self, where: str = "LP", options: dict[str, object] | None = None) -> None:
        self.where = where
        self.options = dict(options or {})
        self.h: highspy.Highs | None = None
        self._basis = None
        self._shape: tuple[int, int] | None = None
        self._status: tuple[np.ndarray, np.ndarray] | None = None
        self._holds_basis = False

    def solve(self, cost, lb, ub, row_lower, row_upper, start, index, value) -> LPResult:
        """min cost^T x s.t. row_lower <= A x <= row_upper, lb <= x <= ub (A column-wise).

        A solve that HiGHS ends with a status other than optimal/infeasible/unbounded is
        retried once cold in a fresh instance at HiGHS's defaults. The caller checks
        feasibility of the returned point for its own purposes."""
        cost = np.asarray(cost, float)
        if current_engine() == "linprog":
            A = np.zeros((row_lower.size, cost.size))
            cols = np.repeat(np.arange(cost.size), np.diff(start))
            A[index, cols] = value
            ub_rows = np.isfinite(row_upper)
            lo_rows = np.isfinite(row_lower)
            return solve_lp(cost, np.vstack([A[ub_rows], -A[lo_rows]]),
                            np.r_[row_upper[ub_rows], -row_lower[lo_rows]], lb=lb, ub=ub, where=self.where)
        if self.h is None:
            self.h = new_highs()
            recycle_on_release(self, self.h)
            for key, option in self.options.items():
                self.h.setOptionValue(key, option)
        shape = (cost.size, row_lower.size)
        _pass(self.h, cost, lb, ub, row_lower, row_upper, start, index, value)
        if self._basis is not None and shape == self._shape:
            self.h.setBasis(self._basis)
        try:
            result = _run(self.h, self.where, cost.size)
        except SolverError:
            # numerical trouble from the warm start or these options: the same LP cold, in a
            # fresh instance at HiGHS's defaults (presolve and scaling included); a second
            # failure is the caller's SolverError
            fresh = new_highs()
            try:
                _pass(fresh, cost, lb, ub, row_lower, row_upper, start, index, value)
                result = _run(fresh, self.where, cost.size)
            finally:
                _recycle(fresh)
            self.h.clearSolver()
            self._status, self._holds_basis, self._basis = None, False, None
            return result
        self._status, self._holds_basis = None, result.optimal
        if result.optimal:
            self._basis, self._shape = self.h.getBasis(), shape
        return result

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
            status, basic = self.h.getBasicVariables()
            if status != highspy.HighsStatus.kOk:
                return None
            cols = np.zeros(shape[0], bool)
            cols[basic[basic >= 0]] = True
            rows = np.ones(shape[1], bool)
            rows[-1 - basic[basic < 0]] = False
            self._status = (cols, rows)
        return self._status
