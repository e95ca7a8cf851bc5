"""HiGHS: pooled instances, one-shot LPs, and the one retry policy of every repeated solve.

- ``new_highs`` / ``recycle_on_release``: silent single-threaded instances, reused.
- ``solve_lp``: a one-shot LP (the intersection LP of eq. (12), membership tests, interval
  hulls). It goes to a reused ``highspy.Highs`` object (presolve off: these LPs are small and
  dense), or, under ``lp_engine("linprog")``, to ``scipy.optimize.linprog`` (the baseline the
  benchmarks compare against). A one-shot LP is not retried: a failure is the caller's
  ``SolverError`` (and its callers have another way to the answer, or stop).
- ``solve_with_retries``: a loaded LP (``setreps.lp.model``: ``HighsModel``, ``WarmStartLP``)
  solved by the attempts of ``RETRIES``, in order, until one answers.

Every result is checked: a status other than optimal/infeasible/unbounded, or a returned point
of ``solve_lp`` that violates its constraints by more than ``FEASIBILITY_TOL``, raises
``SolverError``. An LP result is never turned into a set without that check.
"""

from __future__ import annotations

import collections
import contextlib
import os
import threading
import weakref
from typing import Callable, Iterator, Mapping, NamedTuple, Protocol

import highspy
import numpy as np
from scipy import sparse

from ..errors import SolverError
from ..memory import release_free_memory
from ..options import one_of
from ..tolerances import FEASIBILITY_TOL

#: HiGHS's default feasibility tolerances (what the retries loosen tighter ones to).
DEFAULT_TOL = 1e-7
#: A one-shot LP with more nonzeros is cleared from the reused HiGHS instance after its solve
#: and its memory given back (the exact inscribed box of an unreduced CZ: 40 MB).
LARGE_LP_NONZEROS = 100_000
#: HiGHS's simplex variants (option ``simplex_strategy``).
DUAL_SIMPLEX, PRIMAL_SIMPLEX = 1, 4
INF = highspy.kHighsInf
assert INF == np.inf, "setreps passes infinite bounds to HiGHS as IEEE infinity"
TOLERANCES = ("primal_feasibility_tolerance", "dual_feasibility_tolerance")
#: The value of a HiGHS option.
OptionValue = bool | int | float | str

_state = threading.local()
_ENGINES = ("highspy", "linprog")


@contextlib.contextmanager
def lp_engine(name: str) -> Iterator[None]:
    """Route ``solve_lp`` to ``"highspy"`` (default) or ``"linprog"`` within the block."""
    one_of("LP engine", name, _ENGINES)
    previous = getattr(_state, "engine", "highspy")
    _state.engine = name
    try:
        yield
    finally:
        _state.engine = previous


def current_engine() -> str:
    return getattr(_state, "engine", "highspy")


# ---------------------------------------------------------------------------------------------
# Instances
# ---------------------------------------------------------------------------------------------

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


def recycle(h: highspy.Highs) -> None:
    """Give ``h`` back to the pool of ``new_highs`` (its model cleared), if the pool has room."""
    if len(_POOL) < POOL_SIZE:
        h.clearModel()  # a pooled instance holds no model
        _POOL.append(h)


def recycle_on_release(owner: object, h: highspy.Highs) -> None:
    """Give ``h`` back to the pool of ``new_highs`` when ``owner`` (its only user) is freed."""
    weakref.finalize(owner, recycle, h).atexit = False


def option(h: highspy.Highs, name: str):
    """The value of HiGHS option ``name`` of ``h``."""
    value = h.getOptionValue(name)
    return value[1] if isinstance(value, tuple) else value


@contextlib.contextmanager
def options(h: highspy.Highs, values: Mapping[str, OptionValue]) -> Iterator[None]:
    """HiGHS options ``values`` set on ``h`` within the block, the previous values after."""
    saved = {key: option(h, key) for key in values}
    for key, value in values.items():
        h.setOptionValue(key, value)
    try:
        yield
    finally:
        for key, value in saved.items():
            h.setOptionValue(key, value)


# ---------------------------------------------------------------------------------------------
# Loading and running
# ---------------------------------------------------------------------------------------------


def dense_to_csc(M: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Column-wise (start, index, value) of a dense matrix, zeros dropped."""
    Mt = np.asarray(M, dtype=float).T
    mask = Mt != 0.0
    start = np.concatenate([[0], np.cumsum(mask.sum(axis=1))]).astype(np.int32)
    index = np.nonzero(mask)[1].astype(np.int32)
    return start, index, Mt[mask]


class LPResult(NamedTuple):
    """``status`` is "optimal", "infeasible" or "unbounded"; ``x`` and ``objective`` are set
    only when optimal; ``basis`` where the solve reports it (``HighsModel.solve_warm``);
    ``certified`` if ``x`` was checked against every row and bound of the LP at MODEL_TOL
    (the compiled path's answers), so that callers need not check the same rows again;
    ``row_dual`` the compiled path's row duals (``HighsModel.row_dual`` gives them either way);
    ``attempt`` the attempt of ``RETRIES`` that answered (None: not HiGHS by the retry policy)."""

    status: str
    x: np.ndarray | None = None
    objective: float | None = None
    basis: object | None = None  # a DenseBasis or status array (dense models), or a highspy.HighsBasis
    certified: bool = False
    row_dual: np.ndarray | None = None
    attempt: "Attempt | None" = None

    @property
    def optimal(self) -> bool:
        return self.status == "optimal"

    @property
    def elsewhere(self) -> bool:
        """True if a fresh HiGHS instance answered (the attempt "fresh" of RETRIES): the LP's
        own instance holds neither its basis nor its duals."""
        return self.attempt is not None and self.attempt.fresh


def pass_model(h: highspy.Highs, cost, lb, ub, row_lower, row_upper, start, index, value) -> None:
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


_STATUS = {
    highspy.HighsModelStatus.kOptimal: "optimal",
    highspy.HighsModelStatus.kInfeasible: "infeasible",
    highspy.HighsModelStatus.kUnbounded: "unbounded",
}


def run(h: highspy.Highs, where: str, ncols: int) -> LPResult:
    """Run HiGHS on the LP loaded in ``h``; SolverError unless it ends optimal, infeasible or
    unbounded."""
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


# ---------------------------------------------------------------------------------------------
# The retry policy
# ---------------------------------------------------------------------------------------------


class Attempt(NamedTuple):
    """One way of running HiGHS on a loaded LP (see RETRIES)."""

    name: str
    fresh: bool = False  # in a fresh instance at HiGHS's defaults, presolve on (else the LP's own)
    clear: bool = False  # HiGHS's basis and factorization cleared first: from scratch
    loosen: bool = False  # feasibility tolerances tighter than DEFAULT_TOL loosened to it
    other_simplex: bool = False  # the other simplex variant (dual <-> primal)


#: The retry policy of every repeated HiGHS solve in setreps (``solve_with_retries``): these
#: attempts in order, each only if the one before failed, i.e. HiGHS ended with a status other
#: than optimal/infeasible/unbounded (numerical trouble: "Unknown" after a degenerate warm
#: start, e.g. a state exactly at a target's centre) or the caller's ``check`` rejected its
#: optimal point. Options an attempt changes are restored after it.
#:
#: 1. "warm": from the basis HiGHS holds, with the LP's own options;
#: 2. "default tolerances": again, with feasibility tolerances tighter than HiGHS's defaults
#:    loosened to DEFAULT_TOL;
#: 3. "fresh": the same LP in a fresh instance at HiGHS's default options, presolve and
#:    scaling included (its basis is not kept);
#: 4. "cleared": in the LP's own instance from scratch (basis and factorization cleared);
#: 5. "other simplex": from scratch with the other simplex variant (primal if the LP uses
#:    the dual simplex, else dual), at tolerances of at least DEFAULT_TOL.
#:
#: If all fail, the last attempt's SolverError is raised.
RETRIES: tuple[Attempt, ...] = (
    Attempt("warm"),
    Attempt("default tolerances", loosen=True),
    Attempt("fresh", fresh=True),
    Attempt("cleared", clear=True),
    Attempt("other simplex", clear=True, loosen=True, other_simplex=True),
)


class LoadedLP(Protocol):
    """An LP loaded in a HiGHS instance ``h`` (what ``solve_with_retries`` solves): ``where``
    names it in errors, ``ncols`` is its number of columns, ``load_into`` passes the same LP
    to another instance."""

    where: str
    ncols: int

    @property
    def h(self) -> highspy.Highs: ...

    def load_into(self, h: highspy.Highs) -> None: ...


def _try(lp: LoadedLP, attempt: Attempt) -> LPResult:
    """One attempt (see RETRIES) at ``lp``."""
    if attempt.fresh:
        h = new_highs()
        h.setOptionValue("presolve", "on")
        try:
            lp.load_into(h)
            return run(h, lp.where, lp.ncols)
        finally:
            recycle(h)
    h = lp.h
    if attempt.clear:
        h.clearSolver()
    changes: dict[str, OptionValue] = {}
    if attempt.loosen:
        changes.update({key: DEFAULT_TOL for key in TOLERANCES if option(h, key) < DEFAULT_TOL})
    if attempt.other_simplex:
        changes["simplex_strategy"] = DUAL_SIMPLEX if option(h, "simplex_strategy") != DUAL_SIMPLEX else PRIMAL_SIMPLEX
    with options(h, changes):
        return run(h, lp.where, lp.ncols)


#: The caller's check of an optimal answer: the answer to return (e.g. with a repaired point),
#: or None to reject it (the next attempt follows).
Check = Callable[[LPResult], "LPResult | None"]


def solve_with_retries(lp: LoadedLP, check: Check | None = None) -> LPResult:
    """The first answer of the attempts of RETRIES at ``lp`` (``LPResult.attempt`` says which
    one); SolverError if none answers."""
    error: SolverError | None = None
    for attempt in RETRIES:
        try:
            res = _try(lp, attempt)
        except SolverError as exc:
            error = exc
            continue
        if res.optimal and check is not None:
            checked = check(res)
            if checked is None:
                error = SolverError(f"{lp.where}: the optimal point of attempt {attempt.name!r} misses "
                                    "its constraints", status="residual")
                continue
            res = checked
        return res._replace(attempt=attempt)
    assert error is not None
    raise error


# ---------------------------------------------------------------------------------------------
# One-shot LPs
# ---------------------------------------------------------------------------------------------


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
    pass_model(h, cost, lb, ub, rl, ru, *csc)
    try:
        return run(h, where, cost.size)
    finally:
        if csc[2].size > LARGE_LP_NONZEROS:  # not kept loaded in the reused instance
            h.clearModel()
            release_free_memory()
