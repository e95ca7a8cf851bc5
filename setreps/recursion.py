"""The backward recursion of Theorem 8 with OptimizedBoxes (Algorithm 1), for any backend.

    Lambda_N = T_x,N,
    (T_x,k, T_u,k) = OptimizedBoxes_k(T_x,k, T_u,k, Lambda_{k+1}),
    Lambda_k = OrderReduction(R_k(T_x,k, T_u,k, Lambda_{k+1}), o),                 (eq. 14)

with the one-step operator of eq. (13),

    R_k(T_x, T_u, S) = (A_k^{-1}(Phi + Psi)) intersect T_x,
    Phi = S minus W(T_x, T_u),   Psi = -(c_k + B_k T_u).

Only the backend contract is used; every operator is exact or inner (``check_contract``), so
every Lambda_k is a subset of the exact backward reachable set of eq. (9) through the chosen
boxes, which is what Theorem 8 needs.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from .backend import SetBackend, check_contract
from .boxes import Box
from .errors import EmptyBackwardSetError, ShapeError, StudyFileError
from .problem import TrackingProblem

#: Candidate boxes of Algorithm 1 whose error boxes are computed per interval evaluation (at
#: least; the chunk adapts to how many candidates the previous step needed).
CANDIDATE_CHUNK = 16


@dataclass(frozen=True)
class BackwardOptions:
    """Parameters of Algorithm 1: N_sc,max and delta_sc (one factor per state and input)."""

    nsc_max: int = 1000
    delta_sc: Sequence[float] | None = None
    progress: bool | None = None  # None: a progress bar when stderr is a terminal

    def factors(self, d: int) -> np.ndarray:
        """(N_sc,max + 1, d): row i is delta_sc^i (elementwise), the scaling of candidate i."""
        delta = np.ones(d) if self.delta_sc is None else np.asarray(self.delta_sc, float)
        if delta.shape != (d,):
            raise ShapeError(f"delta_sc needs {d} entries (states then inputs), got {delta.shape}")
        if np.any(delta < 0) or np.any(delta > 1) or not np.all(np.isfinite(delta)):
            raise StudyFileError(f"delta_sc must lie in [0, 1], got {delta.tolist()}")
        if int(self.nsc_max) < 0:
            raise StudyFileError(f"N_sc,max must be >= 0, got {self.nsc_max}")
        return delta[None, :] ** np.arange(int(self.nsc_max) + 1)[:, None]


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


@dataclass
class BackwardResult:
    """Lambda_0..Lambda_N, with per-step records; ``phi[k]`` = Lambda_{k+1} minus W(T_x,k, T_u,k)
    (the target set of the controller of eq. 15)."""

    backend: SetBackend
    problem: TrackingProblem
    sets: list[Any]
    phi: list[Any]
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


def one_step(backend: SetBackend, problem: TrackingProblem, k: int, difference, rx: np.ndarray,
             ru: np.ndarray, w_bar: np.ndarray, *, final: bool = False):
    """R_k(T_x, T_u, Lambda_{k+1}) of eq. (13) with ``difference`` = backend.difference(Lambda_{k+1}).

    Returns (R_k, Phi), or (None, None) if a stage is empty.
    """
    lin, traj = problem.lin, problem.traj
    phi = difference(w_bar, final=final)
    if phi is None:
        return None, None
    A_inv, B = lin.A_inv[k], lin.B[k]
    t = -A_inv @ (lin.c[k] + B @ traj.u[k])
    pre = backend.affine_map(phi, A_inv, t)
    pre = backend.minkowski_sum(pre, np.zeros(problem.system.n), (A_inv @ B) * ru)
    box = Box._of(traj.x[k] - rx, traj.x[k] + rx)
    return backend.intersect_box(pre, box, final=final), phi


def _leading_empty(problem: TrackingProblem, k: int, difference, radii: np.ndarray,
                   chunk: int) -> tuple[int, np.ndarray]:
    """(i0, w_bar of candidates i0, i0+1, ... already computed): i0 leading candidates have an
    empty difference (i0 = 0 if the backend offers no batched ``empty`` test). Under the
    running maximum they would all be accepted with size 0, so skipping them does not change
    Algorithm 1's choice."""
    n = problem.system.n
    empty = getattr(difference, "empty", None)
    if empty is None:
        return 0, np.empty((0, n))
    block = max(chunk, 64)
    for lo in range(0, len(radii), block):
        part = radii[lo:lo + block]
        w_bar = problem.lin.disturbance_radius(k, part[:, :n], part[:, n:])
        flags = empty(w_bar)
        if not flags.all():
            first = int(np.argmin(flags))
            return lo + first, w_bar[first:]
    return len(radii), np.empty((0, n))


def optimized_boxes(backend: SetBackend, problem: TrackingProblem, k: int, lambda_next,
                    factors: np.ndarray, chunk: int = CANDIDATE_CHUNK):
    """Algorithm 1 (OptimizedBoxes_k), with the running maximum m.

    As printed, Algorithm 1 never updates m, so every candidate would be compared with the
    unscaled box; the text asks for a local maximum, so m is the largest size so far (as in
    the authors' follow-up code). Candidates whose set is empty have size 0 and scaling goes
    on. Error boxes of the candidates are computed in chunks by one batched interval
    evaluation each; backend.difference(Lambda_{k+1}) is prepared once for all candidates.

    Returns (chosen index, R_k, Phi, w_bar, radii of the choice, candidates evaluated, size).
    """
    n = problem.system.n
    r0 = np.concatenate([problem.tubes.x_radius[k], problem.tubes.u_radius[k]])
    radii = factors * r0
    difference = backend.difference(lambda_next)
    best = (-1, None, None, None)
    m = -np.inf
    evaluated = 0
    start, w_bar = _leading_empty(problem, k, difference, radii, chunk)
    if start:
        best, m, evaluated = (start - 1, None, None, None), 0.0, start
    for i in range(start, len(radii)):
        if i >= len(w_bar) + start:
            block = radii[i:i + chunk]
            w_bar = np.vstack([w_bar, problem.lin.disturbance_radius(k, block[:, :n], block[:, n:])])
        wb = w_bar[i - start]
        rset, phi = one_step(backend, problem, k, difference, radii[i, :n], radii[i, n:], wb)
        evaluated += 1
        s = backend.size(rset) if rset is not None else 0.0
        if s >= m:
            m = s
            best = (i, rset, phi, wb)
        else:
            break
    i, rset, phi, wb = best
    if rset is None or m <= 0:
        raise EmptyBackwardSetError(
            f"Theorem 8, step k={k}: no candidate box of Algorithm 1 gives a non-empty set "
            f"(backend {backend.name!r}, {evaluated} candidates tried; the linearization error "
            "and disturbance exceed what Lambda_{k+1} can absorb)", step=k)
    if backend.refines_final:
        refined, refined_phi = one_step(backend, problem, k, difference, radii[i, :n], radii[i, n:],
                                        wb, final=True)
        if refined is not None:
            rset, phi = refined, refined_phi
    return i, rset, phi, wb, radii[i].copy(), evaluated, m  # a copy: a view would keep all radii alive


def backward_recursion(problem: TrackingProblem, backend: SetBackend,
                       options: BackwardOptions = BackwardOptions()) -> BackwardResult:
    """Theorem 8: Lambda_N = T_x,N, then eq. (14) for k = N-1, ..., 0.

    Raises ``EmptyBackwardSetError`` naming k if a step has no non-empty candidate.
    """
    backend = check_contract(backend)
    n = problem.system.n
    factors = options.factors(n + problem.system.m)
    N = problem.N
    sets: list[Any] = [None] * (N + 1)
    phi: list[Any] = [None] * N
    steps: list[StepRecord] = [None] * N  # type: ignore[list-item]
    sets[N] = backend.from_box(problem.tubes.state_box(N))
    show = options.progress if options.progress is not None else sys.stderr.isatty()
    iterator = range(N - 1, -1, -1)
    if show:
        from tqdm import tqdm

        iterator = tqdm(iterator, total=N, desc=f"BRS [{backend.name}]", unit="step", leave=False)
    start = time.perf_counter()
    chunk = CANDIDATE_CHUNK
    for k in iterator:
        t0 = time.perf_counter()
        i, rset, phi_k, wb, radii, evaluated, size = optimized_boxes(backend, problem, k, sets[k + 1],
                                                                     factors, chunk)
        chunk = max(CANDIDATE_CHUNK, evaluated + evaluated // 4)
        reduced = backend.reduce(rset)
        sets[k], phi[k] = reduced, phi_k
        steps[k] = StepRecord(
            k=k, candidate=i, candidates_evaluated=evaluated, rx=radii[:n], ru=radii[n:], w_bar=wb,
            size=float(size),
            complexity=backend.complexity(reduced), complexity_unreduced=backend.complexity(rset),
            seconds=time.perf_counter() - t0)
    return BackwardResult(backend, problem, sets, phi, steps, time.perf_counter() - start)
