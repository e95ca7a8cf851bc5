"""The backward recursion of Theorem 8 with OptimizedBoxes (Algorithm 1), for any backend.

    Lambda_N = T_x,N,
    (T_x,k, T_u,k) = OptimizedBoxes_k(T_x,k, T_u,k, Lambda_{k+1}),
    Lambda_k = OrderReduction(R_k(T_x,k, T_u,k, Lambda_{k+1}), o),                 eq. (14)

with the one-step operator of eq. (13),

    R_k(T_x, T_u, S) = (A_k^{-1}(Phi + Psi)) intersect T_x,
    Phi = S minus W(T_x, T_u),   Psi = -(c_k + B_k T_u).

Each candidate of Algorithm 1 is one call of the backend's fused operator ``candidate`` (by
default the composition of its difference, affine map, sum and intersection), with the
backend's ``StepDifference`` of Lambda_{k+1} made once per step.

Only the backend contract is used; every operator is exact or inner (``check_contract``), so
every Lambda_k is a subset of the exact backward reachable set of eq. (9) through the chosen
boxes, which is what Theorem 8 needs.
"""

from __future__ import annotations

import math
import sys
import time
from collections import OrderedDict
from collections.abc import Sequence as SequenceABC
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from .backend import SetBackend, StepDifference, as_step_difference, check_contract
from .boxes import Box
from .deadline import Deadline
from .errors import ContractError, EmptyBackwardSetError, SetrepsError, ShapeError, SolverError, StudyFileError
from .problem import TrackingProblem
from .memory import long_lived_frozen, release_free_memory

#: Candidates of Algorithm 1 per step whose error boxes are computed ahead, and per later block
#: (at most: ``CandidateErrorBoxes`` adapts its block between MIN_BLOCK and this).
CANDIDATE_BLOCK = 64
MIN_BLOCK = 8
#: The adapted block: this times the most candidates a recent step needed.
BLOCK_MARGIN = 1.5
#: Entries of the Hessian bounds H_bar (float64) one batched interval evaluation may hold.
PREFETCH_ENTRIES = 2**21
#: Controller targets Phi_k a ``ControllerTargets`` keeps computed (rollouts advance in lockstep).
TARGET_CACHE = 8
#: Steps of the recursion between two returns of freed memory to the OS (``setreps.memory``).
RELEASE_EVERY = 4


@dataclass(frozen=True)
class BackwardOptions:
    """Parameters of Algorithm 1: N_sc,max and delta_sc (one factor per state and input)."""

    nsc_max: int = 1000
    delta_sc: Sequence[float] | None = None
    progress: bool | None = None  # None: a progress bar when stderr is a terminal
    time_limit: float | None = None  # seconds (``setreps.deadline``: a ``TimeLimitError``)

    def factors(self, d: int) -> np.ndarray:
        """(N_sc + 1, d): row i is delta_sc^i (elementwise), the scaling of candidate i, for
        i = 0..N_sc with N_sc <= N_sc,max: the rows stop at the first one equal to its
        successor (delta_sc all ones, or entries 0 and 1 only), since from there every
        candidate is the same box and gives the same set, so Algorithm 1's choice is unchanged
        (without this, delta_sc = 1 evaluates N_sc,max + 1 identical candidates per step)."""
        delta = np.ones(d) if self.delta_sc is None else np.asarray(self.delta_sc, float)
        if delta.shape != (d,):
            raise ShapeError(f"delta_sc needs {d} entries (states then inputs), got {delta.shape}")
        if np.any(delta < 0) or np.any(delta > 1) or not np.all(np.isfinite(delta)):
            raise StudyFileError(f"delta_sc must lie in [0, 1], got {delta.tolist()}")
        if int(self.nsc_max) < 0:
            raise StudyFileError(f"N_sc,max must be >= 0, got {self.nsc_max}")
        rows = delta[None, :] ** np.arange(int(self.nsc_max) + 1)[:, None]
        same = np.flatnonzero((rows[1:] == rows[:-1]).all(axis=1))
        return rows[:same[0] + 1] if same.size else rows


@dataclass
class StepRecord:
    """What Algorithm 1 chose at step k and what it cost."""

    k: int
    candidate: int
    candidates_evaluated: int
    rx: np.ndarray
    ru: np.ndarray
    w_bar: np.ndarray
    size: float
    complexity: dict[str, int]
    complexity_unreduced: dict[str, int]
    seconds: float
    final: bool = False  # Phi_k came from the backend's final (refined) difference
    #: candidates (and a final refinement) Algorithm 1 rejected because their LPs failed
    candidates_failed: int = 0


class ControllerTargets(SequenceABC):
    """Phi_k = Lambda_{k+1} minus W(T_x,k, T_u,k) for k = 0..N-1, the targets of eq. (15),
    computed when first asked for: the same operator call Algorithm 1 made (the difference of
    the reduced Lambda_{k+1} by the recorded w_bar, final or not as recorded), so the same set.
    The last TARGET_CACHE are kept. Keeping all would double the chain's memory (98 MB more
    for the unreduced Dubins CZ chain). An entry can be replaced (``phi[k] = S``, e.g. a test
    that breaks a target on purpose)."""

    def __init__(self, backend: SetBackend, sets: list[Any], steps: list[StepRecord]) -> None:
        self.backend, self.sets, self.steps = backend, sets, steps
        self._cache: OrderedDict[int, Any] = OrderedDict()
        self._replaced: dict[int, Any] = {}

    def __len__(self) -> int:
        return len(self.steps)

    def __getitem__(self, k: int | np.integer | slice) -> Any:
        if isinstance(k, slice):
            return [self[i] for i in range(*k.indices(len(self)))]
        k = int(k) + (len(self) if int(k) < 0 else 0)
        if not 0 <= k < len(self):
            raise IndexError(f"controller target Phi_{k}: k outside [0, {len(self) - 1}]")
        if k in self._replaced:
            return self._replaced[k]
        if k not in self._cache:
            rec = self.steps[k]
            phi = self.backend.difference(self.sets[k + 1])(rec.w_bar, final=rec.final)
            if phi is None:
                raise ContractError(f"{self.backend.name}: the difference of Lambda_{k + 1} by the recorded "
                                    f"w_bar is empty now, but it was not in the recursion (not deterministic)")
            self._cache[k] = phi
            if len(self._cache) > TARGET_CACHE:
                self._cache.popitem(last=False)
        self._cache.move_to_end(k)
        return self._cache[k]

    def __setitem__(self, k: int, value: Any) -> None:
        self._replaced[int(k)] = value


@dataclass
class BackwardResult:
    """Lambda_0..Lambda_N, with per-step records; ``phi[k]`` = Lambda_{k+1} minus W(T_x,k, T_u,k)
    (the target set of the controller of eq. (15): ``ControllerTargets``, or a list)."""

    backend: SetBackend
    problem: TrackingProblem
    sets: list[Any]
    phi: Sequence[Any]
    steps: list[StepRecord]
    seconds: float
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def N(self) -> int:
        return len(self.sets) - 1

    def rx(self) -> np.ndarray:
        return np.array([s.rx for s in self.steps])

    def ru(self) -> np.ndarray:
        return np.array([s.ru for s in self.steps])

    def w_bar(self) -> np.ndarray:
        return np.array([s.w_bar for s in self.steps])

    def state_box(self, k: int) -> Box:
        """T_x,k chosen by Algorithm 1 (T_x,N for k = N)."""
        x = self.problem.traj.x[k]
        r = self.problem.tubes.x_radius[k] if k == self.N else self.steps[k].rx
        return Box.from_center_radius(x, r, name=f"T_x,{k}")

    def input_box(self, k: int) -> Box:
        """T_u,k chosen by Algorithm 1."""
        return Box.from_center_radius(self.problem.traj.u[k], self.steps[k].ru, name=f"T_u,{k}")


def one_step(backend: SetBackend, problem: TrackingProblem, k: int, difference: StepDifference[Any],
             rx: np.ndarray, ru: np.ndarray, w_bar: np.ndarray, *, final: bool = False) -> tuple[Any, Any]:
    """R_k(T_x, T_u, Lambda_{k+1}) of eq. (13) for T_x = x~_k + [[-rx, rx]] and
    T_u = u~_k + [[-ru, ru]], by the backend's fused operator ``candidate``, with
    ``difference`` = backend.difference(Lambda_{k+1}) and w_bar the radius of W(T_x, T_u).

    Returns (R_k, Phi), or (None, None) if a stage is empty.
    """
    return backend.candidate(difference, w_bar, *_candidate_data(problem, k, rx, ru), final=final)


def _candidate_data(problem: TrackingProblem, k: int, rx: np.ndarray,
                    ru: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, Box]:
    """(A_k^{-1}, t, A_k^{-1} B_k diag(r_u), T_x) of eq. (13) for one candidate (T_x, T_u)."""
    A_inv, t, a_inv_b = problem.lin.preimage(k)
    x = problem.traj.x[k]
    return A_inv, t, a_inv_b * ru, Box._of(x - rx, x + rx)


class CandidateErrorBoxes:
    """w_bar = w + e(T_x, T_u) (eq. (8), Lemma 5) of the candidate boxes of Algorithm 1.

    The candidates of a step do not depend on Lambda_{k+1} (they are delta_sc^i times the tube
    radii), so the first ``block`` candidates of many steps (k, k-1, ..., as the recursion goes)
    go through one batched interval evaluation, as many as fit ``PREFETCH_ENTRIES``; a step that
    needs more candidates gets them ``block`` at a time. ``steps=1`` evaluates one step at a
    time (a single call of Algorithm 1).

    Consecutive steps need similar numbers of candidates, so after the first batch ``block``
    is BLOCK_MARGIN times the most that a step released since the previous batch needed
    (``release``), between MIN_BLOCK and the given block. Each row is computed entry by entry,
    so the rows do not depend on how they were batched.
    """

    def __init__(self, problem: TrackingProblem, factors: np.ndarray, *, block: int = CANDIDATE_BLOCK,
                 steps: int | None = None) -> None:
        self.lin = problem.lin
        self.n = problem.system.n
        self.factors = factors
        self.r0 = np.concatenate([problem.tubes.x_radius[:-1], problem.tubes.u_radius], axis=1)
        self.max_block = max(1, min(int(block), len(factors)))
        self.block = self.max_block
        self._steps = steps
        self._needed = 0  # the most candidates a step released since the last batch needed
        self._rows: dict[int, np.ndarray] = {}

    def radii(self, k: int, lo: int = 0, hi: int | None = None) -> np.ndarray:
        """(hi - lo, n + m): row i is [r_x; r_u] of candidate lo + i at step k (all by default)."""
        return self.factors[lo:hi] * self.r0[k]

    def _evaluate(self, ks: np.ndarray, radii: np.ndarray) -> np.ndarray:
        return self.lin.disturbance_radius(ks, radii[:, :self.n], radii[:, self.n:])

    def _prefetch(self, k: int) -> None:
        if self._needed:
            self.block = min(self.max_block, max(MIN_BLOCK, math.ceil(BLOCK_MARGIN * self._needed)))
            self._needed = 0
        d = self.r0.shape[1]
        fit = max(1, PREFETCH_ENTRIES // (self.block * self.n * d * d))
        steps = fit if self._steps is None else max(1, min(int(self._steps), fit))
        ks = np.arange(k, max(k - steps, -1), -1)
        radii = self.factors[None, :self.block] * self.r0[ks][:, None, :]
        w_bar = self._evaluate(np.repeat(ks, self.block), radii.reshape(-1, radii.shape[-1]))
        for j, step in enumerate(ks.tolist()):
            self._rows[step] = w_bar[j * self.block:(j + 1) * self.block]

    def rows(self, k: int, count: int) -> np.ndarray:
        """w_bar of candidates 0, 1, ... of step k: at least ``count`` rows (fewer only if there
        are fewer candidates)."""
        if k not in self._rows:
            self._prefetch(k)
        have = self._rows[k]
        if len(have) < min(count, len(self.factors)):
            hi = min(max(count, len(have) + self.block), len(self.factors))
            more = self._evaluate(np.full(hi - len(have), k), self.radii(k, len(have), hi))
            have = self._rows[k] = np.vstack([have, more])
        return have

    def release(self, k: int, needed: int = 0) -> None:
        """Forget step k (the recursion has passed it), which needed ``needed`` candidates."""
        self._rows.pop(k, None)
        self._needed = max(self._needed, int(needed))


def _leading_empty(errors: CandidateErrorBoxes, k: int, difference: StepDifference[Any], count: int) -> int:
    """i0: the number of leading candidates (of ``count``) whose difference is empty by the
    batched ``difference.empty`` (0 under its default). Under the running maximum they would
    all be accepted with size 0, so skipping them does not change Algorithm 1's choice."""
    lo = 0
    while lo < count:
        w_bar = errors.rows(k, lo + errors.block)[lo:lo + errors.block]
        flags = difference.empty(w_bar)
        if not flags.all():
            return lo + int(np.argmin(flags))
        lo += len(w_bar)
    return count


#: A candidate ranked by ``SetBackend.candidate_size``, not built (yet).
_UNBUILT = object()


def optimized_boxes(backend: SetBackend, problem: TrackingProblem, k: int, lambda_next,
                    factors: np.ndarray, errors: CandidateErrorBoxes | None = None):
    """Algorithm 1 (OptimizedBoxes_k), with the running maximum m.

    As printed, Algorithm 1 never updates m, so every candidate would be compared with the
    unscaled box; the text asks for a local maximum, so m is the largest size so far (as in
    the authors' follow-up code). Candidates whose set is empty have size 0 and scaling goes
    on. Error boxes of the candidates come from ``errors`` (batched interval evaluations,
    shared across steps by ``backward_recursion``); backend.difference(Lambda_{k+1}) is
    prepared once for all candidates, and each candidate is one call of the fused operator
    ``backend.candidate`` on its eq. (13) data (``_candidate_data``), or of ``backend.candidate_size`` where the backend
    gives it: then only the chosen candidate is built, and m is the size of that set.

    A candidate whose LPs fail (``SolverError``: HiGHS ends without an answer, e.g. "Unknown")
    is rejected, as one Algorithm 1 cannot use, and scaling goes on: no set is made from a
    failure, and the set chosen is still one of the candidates' exact sets of eq. (13), so
    Theorem 8 holds; the failures are counted (``StepRecord.candidates_failed``). When no
    candidate that did not fail gives a non-empty set, the first failure is raised (not
    ``EmptyBackwardSetError``: a failed candidate might have been non-empty). A failed final
    refinement leaves the chosen set unrefined (and is counted too).

    Returns (chosen index, R_k, Phi, w_bar, radii of the choice, candidates evaluated, size,
    whether R_k and Phi come from the final refinement, candidates whose LPs failed).
    """
    n = problem.system.n
    if errors is None:
        errors = CandidateErrorBoxes(problem, factors, steps=1)
    count = len(factors)
    difference = as_step_difference(backend.difference(lambda_next))
    best: tuple[int, Any, Any, Any, Any, Any] = (-1, None, None, None, None, None)
    m = -np.inf
    evaluated = 0
    start = _leading_empty(errors, k, difference, count)
    if start:
        best, m, evaluated = (start - 1, None, None, None, None, None), 0.0, start
    failures: list[SolverError] = []
    w_bar = errors.rows(k, start + 1)
    for i in range(start, count):
        if i >= len(w_bar):
            w_bar = errors.rows(k, i + 1)
        wb = w_bar[i]
        radii = errors.radii(k, i, i + 1)[0]
        data = _candidate_data(problem, k, radii[:n], radii[n:])
        evaluated += 1
        try:
            s = backend.candidate_size(difference, wb, *data)
            if s is None:
                rset, phi = backend.candidate(difference, wb, *data)
                s = backend.size(rset) if rset is not None else 0.0
            else:
                rset = phi = _UNBUILT
        except SolverError as exc:  # rejected: Algorithm 1 cannot use this candidate
            failures.append(exc)
            continue
        if s >= m:
            m = s
            best = (i, rset, phi, wb, radii, data)
        else:
            break
    i, rset, phi, wb, radii, data = best
    if rset is _UNBUILT:
        rset, phi = backend.candidate(difference, wb, *data)
        m = backend.size(rset) if rset is not None else 0.0
    if rset is None or m <= 0:
        if failures:  # the failed LPs may have hidden a non-empty candidate
            raise failures[0]
        raise EmptyBackwardSetError(
            f"Theorem 8, step k={k}: no candidate box of Algorithm 1 gives a non-empty set "
            f"(backend {backend.name!r}, {evaluated} candidates tried; the linearization error "
            "and disturbance exceed what Lambda_{k+1} can absorb)", step=k, evaluated=evaluated)
    final = False
    if backend.refines_final:
        try:
            refined, refined_phi = backend.candidate(difference, wb, *data, final=True)
        except SolverError as exc:  # the unrefined set stands
            failures.append(exc)
            refined = None
        if refined is not None:
            rset, phi, final = refined, refined_phi, True
    # a copy: a view would keep all error boxes of the step alive
    return i, rset, phi, wb.copy(), radii, evaluated, m, final, len(failures)


def _at_step(exc: SetrepsError, k: int, partial: BackwardResult, errors: CandidateErrorBoxes) -> SetrepsError:
    """``exc`` naming step k, with the chain computed so far (``exc.partial``: Lambda_{k+1..N}
    and their records, None below) and, for an empty step, why (``exc.diagnosis``,
    ``setreps.diagnosis``)."""
    exc.partial = partial
    if isinstance(exc, EmptyBackwardSetError):
        from .diagnosis import explain_empty_step

        try:
            tried = errors.rows(k, exc.evaluated)[:max(1, exc.evaluated)]
            exc.diagnosis = explain_empty_step(partial.problem, partial.backend, partial.sets[k + 1], k, tried)
            exc.args = (f"{exc.args[0]}. {exc.diagnosis['text']}",)
        except SetrepsError as why:  # the diagnosis is a measurement: it never hides the error
            exc.diagnosis = {"step": k, "text": f"no diagnosis: {type(why).__name__}: {why}"}
        return exc
    if exc.step is None:
        exc.step = k
        exc.args = (f"Theorem 8, step k={k}: {exc.args[0] if exc.args else ''}",) + tuple(exc.args[1:])
    return exc


def backward_recursion(problem: TrackingProblem, backend: SetBackend,
                       options: BackwardOptions = BackwardOptions()) -> BackwardResult:
    """Theorem 8: Lambda_N = T_x,N, then eq. (14) for k = N-1, ..., 0.

    Raises ``EmptyBackwardSetError`` naming k if a step has no non-empty candidate, with the
    chain computed so far (``exc.partial``) and a per-coordinate explanation
    (``exc.diagnosis``); any other error raised within a step is re-raised naming the step,
    with the partial chain too; so is ``TimeLimitError`` once ``options.time_limit`` seconds
    have passed (``setreps.deadline``: it interrupts the step being computed).
    """
    backend = check_contract(backend)
    n = problem.system.n
    factors = options.factors(n + problem.system.m)
    N = problem.N
    sets: list[Any] = [None] * (N + 1)
    steps: list[StepRecord] = [None] * N  # type: ignore[list-item]
    sets[N] = backend.from_box(problem.tubes.state_box(N))
    show = options.progress if options.progress is not None else sys.stderr.isatty()
    iterator = range(N - 1, -1, -1)
    if show:
        from tqdm import tqdm

        iterator = tqdm(iterator, total=N, desc=f"BRS [{backend.name}]", unit="step", leave=False)
    start = time.perf_counter()
    errors = CandidateErrorBoxes(problem, factors)
    with Deadline(options.time_limit) as deadline, long_lived_frozen():
        for k in iterator:
            t0 = time.perf_counter()
            try:
                with deadline.guarded():
                    i, rset, _, wb, radii, evaluated, size, final, failed = optimized_boxes(
                        backend, problem, k, sets[k + 1], factors, errors)
                    errors.release(k, evaluated)
                    reduced = backend.reduce(rset)
                    record = StepRecord(
                        k=k, candidate=i, candidates_evaluated=evaluated, rx=radii[:n], ru=radii[n:], w_bar=wb,
                        size=float(size),
                        complexity=backend.complexity(reduced), complexity_unreduced=backend.complexity(rset),
                        seconds=time.perf_counter() - t0, final=final, candidates_failed=failed)
            except SetrepsError as exc:
                deadline.cancel()
                partial = BackwardResult(backend, problem, sets, ControllerTargets(backend, sets, steps), steps,
                                         time.perf_counter() - start)
                raise _at_step(exc, k, partial, errors) from None
            sets[k], steps[k] = reduced, record
            if k % RELEASE_EVERY == 0:
                release_free_memory()
    return BackwardResult(backend, problem, sets, ControllerTargets(backend, sets, steps), steps,
                          time.perf_counter() - start)
