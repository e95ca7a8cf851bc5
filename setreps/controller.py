"""The tracking controller of eq. (15) and the two relaxations written under it.

For x in Lambda_k, mu(x, k) is a minimiser over u in T_u,k of the chosen objective s.t.

- ``"eq15"``:   A_k x + B_k u + c_k in Lambda_{k+1} minus W(T_x,k, T_u,k)            (eq. 15)
- ``"hull"``:   A_k x + B_k u + c_k in Lambda_{k+1} minus W(IH(Lambda_k), T_u,k)
- ``"affine"``: f0(x) + f1(x) u in Lambda_{k+1} minus W     (f affine in control)

Objectives: ``"inf"`` min ||u||_inf (the paper's), ``"tracking"`` min ||u - u~_k||_inf,
``"interior"`` min the gauge of the next state in the target (keeps it away from the
boundary). Input set: T_u,k (``"tube"``) or, for the affine relaxation only, all of U.

Feasibility of eq. (15) for every x in Lambda_k follows from the construction (Lemma 1,
Lemma 5); the relaxations enlarge the feasible set for the backends whose difference is
monotone in W. If the chosen relaxation is nevertheless infeasible, the controller falls back
to eq. (15) (which the construction guarantees) and counts it. A state whose target gauge is
at most 1 + GAUGE_TOL is treated as inside (solver precision); ``setreps.tolerances`` states
what that acceptance means for the verdict and the margin that covers it. Otherwise the controller
raises: ``StateOutsideSetError`` if x is not in Lambda_k, ``ControllerInfeasibleError`` if it
is. It never returns an input it could not certify.
"""

from __future__ import annotations

from collections import OrderedDict
from typing import NamedTuple

import numpy as np

from .backend import StepSolver
from .boxes import Box
from .errors import (ControllerError, ControllerInfeasibleError, NotAffineInControlError, SolverError,
                     StateOutsideSetError, StudyFileError)
from .memory import release_free_memory
from .options import one_of
from .recursion import BackwardResult
from .tolerances import GAUGE_TOL
from .tracking_lp import OBJECTIVES

RELAXATIONS = ("eq15", "hull", "affine")
INPUT_SETS = ("tube", "U")
#: Step solvers kept alive at once (see ``TrackingController.step_solver``): step k's and its
#: fallback, which is what rollouts in lockstep use (a solver of the unreduced Dubins CZ chain
#: holds 7.5 MB).
SOLVER_CACHE = 2


class ControlOutcome(NamedTuple):
    """The input, the gauge of the next state in the target, and how it was obtained (a named
    tuple: one is made per call)."""

    u: np.ndarray
    gauge: float
    fallback: bool = False
    within_tolerance: bool = False


class BatchOutcome(NamedTuple):
    """``ControlOutcome`` for the R states of one step (``TrackingController.solve_batch``):
    arrays over the states, and the ``ControllerError`` of each state without an input (its
    row of ``u`` is NaN), or the ``SolverError`` of an LP that failed."""

    u: np.ndarray
    gauge: np.ndarray
    fallback: np.ndarray
    within_tolerance: np.ndarray
    errors: dict[int, ControllerError | SolverError]


class TrackingController:
    """mu(x, k) of eq. (15) for a computed chain Lambda_0..Lambda_N (see module docstring)."""

    def __init__(self, result: BackwardResult, relaxation: str = "affine", objective: str = "inf",
                 input_set: str = "tube") -> None:
        one_of("controller relaxation", relaxation, RELAXATIONS)
        one_of("controller objective", objective, OBJECTIVES)
        one_of("controller input_set", input_set, INPUT_SETS)
        problem = result.problem
        if relaxation == "affine" and not problem.system.is_affine_in_control:
            raise NotAffineInControlError(
                f"the affine-in-control relaxation of eq. (15) needs f = f0(x) + f1(x) u; "
                f"{problem.system.name} is not")
        if input_set == "U" and relaxation != "affine":
            raise StudyFileError("input_set 'U' is valid only with the affine relaxation: Lemma 5 "
                                 "bounds the linearization error on T_u,k only")
        self.result = result
        self.relaxation = relaxation
        self.objective = objective
        self.input_set = input_set
        self.backend = result.backend
        self.problem = problem
        self._cache: OrderedDict[tuple[int, bool], StepSolver | None] = OrderedDict()

    def step_solver(self, k: int, fallback: bool = False) -> StepSolver | None:
        """The LP (or SOCP) of step k: the chosen relaxation's, or with ``fallback`` that of
        eq. (15) itself (None if the relaxation is eq. (15)). Built on first use and kept in a
        small cache: rollouts advance k in lockstep, and one solver per k for a long horizon
        would hold a HiGHS model per step in memory."""
        key = (k, fallback)
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        result, problem = self.result, self.problem
        u_box, u_nom = result.input_box(k), problem.traj.u[k]
        eq15 = lambda: self.backend.step_solver(result.phi[k], u_box, self.objective, u_nom)  # noqa: E731
        if self.relaxation == "eq15":
            solver = None if fallback else eq15()
        else:
            target = self.backend.difference(result.sets[k + 1])(self._w_bar(k), final=True)
            if target is None:  # the relaxation's difference is empty: eq. (15) only
                solver = None if fallback else eq15()
            elif fallback:
                solver = eq15()
            else:
                box = problem.spec.inputs if self.input_set == "U" else u_box
                solver = self.backend.step_solver(target, box, self.objective, u_nom)
        self._cache[key] = solver
        if len(self._cache) > SOLVER_CACHE:
            self._cache.popitem(last=False)
            release_free_memory()  # the dropped solver's pages (0.5 ms, once per step of the rollouts)
        return solver

    def _w_bar(self, k: int) -> np.ndarray:
        """Radius of the subtracted box of the relaxation at step k."""
        lin = self.problem.lin
        if self.relaxation == "affine":
            return np.asarray(lin.w, float)
        hull = self.backend.interval_hull(self.result.sets[k])
        x = self.problem.traj.x[k]
        r = np.maximum(hull.hi - x, x - hull.lo)
        r = np.minimum(r, self.result.steps[k].rx)  # Lambda_k lies in T_x,k
        return lin.disturbance_radius(k, r[None, :], self.result.steps[k].ru[None, :])[0]

    def _dynamics(self, x: np.ndarray, k: int, linearized: bool) -> tuple[np.ndarray, np.ndarray]:
        if linearized:
            lin = self.problem.lin
            return lin.A[k] @ x + lin.c[k], lin.B[k]
        return self.problem.system.f0_f1_point(x)

    def _dynamics_batch(self, X: np.ndarray, k: int, linearized: bool) -> tuple[np.ndarray, np.ndarray]:
        """(y, M) of ``_dynamics`` for the states X (R, n) at once: (R, n) and (R, n, m)."""
        if linearized:
            lin = self.problem.lin
            return X @ lin.A[k].T + lin.c[k], np.broadcast_to(lin.B[k], (len(X), *lin.B[k].shape))
        return self.problem.system.f0_f1(X)

    def _attempt(self, solver: StepSolver, y: np.ndarray, M: np.ndarray, fallback: bool) -> ControlOutcome | float:
        sol = solver.solve(y, M)
        if sol is not None:
            return ControlOutcome(sol.u, sol.gauge, fallback=fallback)
        g = solver.gauge(y, M)
        if g <= 1.0 + GAUGE_TOL:
            sol = solver.solve_scaled(y, M, max(g, 1.0) * (1.0 + 1e-12))
            if sol is not None:
                return ControlOutcome(sol.u, sol.gauge, fallback=fallback, within_tolerance=True)
        return g

    def _check_step(self, k: int) -> None:
        if not 0 <= k < self.result.N:
            raise IndexError(f"controller step k={k} outside [0, {self.result.N - 1}]")

    def solve(self, x: np.ndarray, k: int) -> ControlOutcome:
        """mu(x, k) with how it was obtained; raises a ``ControllerError`` if there is none."""
        x = np.asarray(x, dtype=float)
        self._check_step(k)
        return self._clipped(self._solve(x, k, *self._dynamics(x, k, self.relaxation != "affine")), k)

    def _solve(self, x: np.ndarray, k: int, y: np.ndarray, M: np.ndarray) -> ControlOutcome:
        """``solve`` before clipping, with the chosen relaxation's next state y + M u given."""
        solver = self.step_solver(k)
        assert solver is not None  # step_solver returns None only with fallback=True
        out = self._attempt(solver, y, M, False)
        if isinstance(out, ControlOutcome):
            return out
        gauge = out
        fallback = self.step_solver(k, fallback=True)
        if fallback is not None:
            out = self._attempt(fallback, *self._dynamics(x, k, True), True)
            if isinstance(out, ControlOutcome):
                return out
            gauge = min(gauge, out)
        if not self.backend.contains(self.result.sets[k], x, tol=GAUGE_TOL):
            raise StateOutsideSetError(
                f"controller at k={k}: the state {x.tolist()} is not in Lambda_{k}", step=k, gauge=gauge)
        raise ControllerInfeasibleError(
            f"controller LP at k={k} is infeasible for a state in Lambda_{k} (target gauge "
            f"{gauge:.6g} > 1): the chain violates its own guarantee", step=k, gauge=gauge)

    def solve_batch(self, X: np.ndarray, k: int) -> BatchOutcome:
        """mu(x, k) for every row x of X (R, n), as ``solve`` called on the rows in turn gives
        it (the same inputs, the same stored bases), with the step's LPs solved in one compiled
        call where the solver has one (``LinearStepSolver.solve_batch``) and only the states it
        does not answer passed to ``solve`` one at a time. A state without an input has its
        ``ControllerError`` (or the ``SolverError`` of its LP) in ``errors`` and NaN in ``u``."""
        X = np.asarray(X, dtype=float)
        self._check_step(k)
        R, m = len(X), self.problem.system.m
        ys, Ms = self._dynamics_batch(X, k, self.relaxation != "affine")
        out = BatchOutcome(np.full((R, m), np.nan), np.full(R, np.nan), np.zeros(R, bool), np.zeros(R, bool), {})
        solver = self.step_solver(k)
        batched = getattr(solver, "solve_batch", None)
        i = 0
        while i < R:
            if batched is not None:
                i += batched(ys[i:], Ms[i:], out.u[i:], out.gauge[i:])
                if i == R:
                    break
            try:
                one = self._solve(X[i], k, ys[i], Ms[i])
                out.u[i], out.gauge[i] = one.u, one.gauge
                out.fallback[i], out.within_tolerance[i] = one.fallback, one.within_tolerance
            except (ControllerError, SolverError) as exc:
                out.errors[i] = exc
            i += 1
        lo, hi = self._input_bounds(k)
        np.clip(out.u, lo, hi, out=out.u)
        return out

    def forget(self, k: int) -> None:
        """Make step k's solvers forget the states solved so far (their stored bases, where they
        keep any: ``LinearStepSolver.forget``), so the states solved next get the answers they
        would get from new solvers. Rollouts in groups use it to give each group the answers it
        gets on its own, however the groups are spread over processes."""
        for fallback in (False, True):
            forget = getattr(self._cache.get((k, fallback)), "forget", None)
            if forget is not None:
                forget()

    def clear_solvers(self) -> None:
        """Drop every cached step solver (they are built again on use)."""
        self._cache.clear()

    def forgets(self, k: int) -> bool:
        """Whether step k's solver can ``forget`` (only then do groups of rollouts get answers
        independent of one another)."""
        return hasattr(self.step_solver(k), "forget")

    def _input_bounds(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The bounds of the input box (T_u,k or U)."""
        if self.input_set == "U":
            box = self.problem.spec.inputs
            return box.lo, box.hi
        u_nom, ru = self.problem.traj.u[k], self.result.steps[k].ru
        return u_nom - ru, u_nom + ru

    def _clipped(self, out: ControlOutcome, k: int) -> ControlOutcome:
        """The input clipped into its box (T_u,k or U): the LP may leave a bound by its
        feasibility tolerance, and u_k must lie in U exactly (``setreps.tolerances``, item 3)."""
        lo, hi = self._input_bounds(k)
        return out._replace(u=np.minimum(np.maximum(out.u, lo), hi))

    def __call__(self, x: np.ndarray, k: int) -> np.ndarray:
        return self.solve(x, k).u

    def input_box(self, k: int) -> Box:
        return self.problem.spec.inputs if self.input_set == "U" else self.result.input_box(k)
