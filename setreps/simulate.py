"""Closed-loop rollouts z_{k+1} = f(z_k, mu(z_k, k)) + w_k (Problem 1) and their verdicts.

Disturbance modes: ``"uniform"`` (w_k uniform in W), ``"vertex"`` (bang-bang: a random vertex
of W at every step, the worst case for a box) and ``"zero"``. Initial states: ``"nominal"``
(x~_0, which lies in Xi and in Lambda_0) or ``"lambda0"`` (points of Lambda_0 from the
backend's sampler: extreme points and random combinations).

Verdict per rollout: safe (z_k in Xo \\ Xu for every k), reached (z_N in Xt), feasible (the
controller returned a certified input at every k), each checked exactly as before any batching
(``ReachAvoidSpec.is_safe``, ``Box.contains``, no tolerance).

Rollouts advance in lockstep: at step k the dynamics are evaluated for all of them at once, and
the controller solves the LPs of a group of GROUP rollouts in one compiled call
(``TrackingController.solve_batch``), warm-starting each from the nearest state of its group
solved before at that step. Every group has its own random stream (``numpy.random.SeedSequence``
spawned from the seed), and the step's solvers forget the previous group's bases before each
group (``TrackingController.forget``); so a group's rollouts depend only on the seed and the
group, and the same seed gives the same rollouts in one process or spread over ``workers``
processes (forked; the groups are split into contiguous parts). A controller whose solver
cannot forget runs all rollouts as one group in one process.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.pool
import os
import time
from dataclasses import dataclass, field

import numpy as np

from .controller import TrackingController
from .errors import StudyFileError
from .options import one_of

DISTURBANCES = ("uniform", "vertex", "zero")
INITIALS = ("nominal", "lambda0")


#: Failed rollouts listed in a report's summary (all are in ``RolloutReport.failures``).
LISTED_FAILURES = 10
#: Rollouts per lockstep group (see module docstring): at most the bases a controller LP keeps
#: (``setreps.next_state_lp.BASIS_MEMORY``), so every state of a group can start from any
#: state of the group solved before it at that step.
GROUP = 256


def _worst_exit(z: np.ndarray, box) -> tuple[int, float]:
    """(coordinate, distance) by which z lies farthest outside ``box`` (distance <= 0: inside)."""
    excess = np.maximum(box.lo - z, z - box.hi)
    i = int(np.argmax(excess))
    return i, float(excess[i])


def _why_unsafe(z: np.ndarray, spec) -> tuple[str, int, float]:
    """Which set z violates, the coordinate and by how much: the largest excess over Xo, or
    for an unsafe box the smallest move (over coordinates) that would leave it."""
    i, out = _worst_exit(z, spec.operating)
    if out > 0:
        return "Xo", i, out
    for j, box in enumerate(spec.unsafe):
        if np.all(box.contains(z)):
            depth = np.minimum(z - box.lo, box.hi - z)
            i = int(np.argmin(depth))
            return f"unsafe box {j + 1}", i, float(depth[i])
    return "", 0, 0.0


@dataclass
class RolloutReport:
    """Per-rollout verdicts and the controller's timing; ``failures`` says, for each rollout
    that failed, at which step, in which coordinate and by how much."""

    modes: list[str]
    safe: np.ndarray
    reached: np.ndarray
    feasible: np.ndarray
    fallbacks: np.ndarray
    tolerance_hits: np.ndarray
    first_failure: list[str]
    controller_seconds: np.ndarray  # per call: each step's batch time shared among its states
    trajectories: np.ndarray  # (count, N+1, n), NaN after a controller failure
    meta: dict = field(default_factory=dict)
    failures: list[dict] = field(default_factory=list)

    @property
    def count(self) -> int:
        return int(self.safe.size)

    def summary(self) -> dict:
        ms = self.controller_seconds * 1e3
        return {
            "rollouts": self.count,
            "unsafe": int((~self.safe).sum()),
            "missed_target": int((~self.reached).sum()),
            "infeasible": int((~self.feasible).sum()),
            "fallbacks": int(self.fallbacks.sum()),
            "tolerance_hits": int(self.tolerance_hits.sum()),
            "controller_ms_median": float(np.median(ms)) if ms.size else float("nan"),
            "controller_ms_p95": float(np.percentile(ms, 95)) if ms.size else float("nan"),
            "by_mode": {m: int(sum(1 for x in self.modes if x == m)) for m in sorted(set(self.modes))},
            "failed_rollouts": self.failures[:LISTED_FAILURES],
        }


def disturbances(modes: np.ndarray, w: np.ndarray, draws: np.ndarray) -> np.ndarray:
    """w_k of the rollouts with disturbance modes ``modes`` (R,) from uniform ``draws`` (R, n) in
    [0, 1): uniform in W = [-w, w] (``"uniform"``), the vertex with signs draws < 1/2 negative
    (``"vertex"``: each sign +-1 with probability 1/2) or 0 (``"zero"``)."""
    uniform = w * (2.0 * draws - 1.0)
    vertex = np.where(draws < 0.5, -w, w)
    return np.where((modes == "uniform")[:, None], uniform, np.where((modes == "vertex")[:, None], vertex, 0.0))


def initial_states(controller: TrackingController, initial: str, count: int,
                   rng: np.random.Generator) -> np.ndarray:
    result = controller.result
    if one_of("[simulation] initial", initial, INITIALS) == "nominal":
        return np.repeat(result.problem.traj.x[:1], count, axis=0)
    return result.backend.sample(result.sets[0], rng, count)


@dataclass
class _Part:
    """The outcome of the rollouts ``rows`` (indices into the plan), run in lockstep."""

    rows: np.ndarray
    safe: np.ndarray
    feasible: np.ndarray
    fallbacks: np.ndarray
    tolerance_hits: np.ndarray
    first_failure: list[str]
    failures: list[dict]
    times: np.ndarray
    trajectories: np.ndarray


def _run_groups(controller: TrackingController, plan: np.ndarray, z0: np.ndarray,
                groups: list[np.ndarray], streams: list[np.random.SeedSequence]) -> _Part:
    """Closed-loop rollouts of ``groups`` (index arrays into ``plan``) from z0, step k for all
    of them at once, the controller batched per group (module docstring)."""
    problem = controller.problem
    spec, system = problem.spec, problem.system
    N, n = problem.N, system.n
    rows = np.concatenate(groups) if groups else np.zeros(0, int)
    R = rows.size
    local = np.split(np.arange(R), np.cumsum([g.size for g in groups])[:-1]) if groups else []
    rngs = [np.random.default_rng(s) for s in streams]
    modes = plan[rows]
    z = np.array(z0[rows], float)
    traj = np.full((R, N + 1, n), np.nan)
    traj[:, 0] = z
    safe = np.asarray(spec.is_safe(z), bool).copy()
    feasible = np.ones(R, bool)
    fallbacks = np.zeros(R, int)
    tol_hits = np.zeros(R, int)
    failure = [""] * R
    failures: list[dict] = []
    names = [s.name for s in system.states]

    def record(j: int | np.integer, outcome: str, k: int, where: str = "", i: int | None = None,
               amount: float = np.nan, detail: str = "") -> None:
        failures.append({"rollout": int(rows[j]), "mode": str(modes[j]), "outcome": outcome, "step": int(k),
                         "set": where, "coordinate": None if i is None else names[i], "amount": float(amount),
                         "detail": detail})

    for j in np.flatnonzero(~safe):
        failure[j] = "k=0: initial state unsafe"
        record(j, "unsafe", 0, *_why_unsafe(z[j], spec))
    batch_seconds: list[float] = []  # per state of each batch, and the batch's states
    batch_states: list[int] = []
    w = np.asarray(spec.w, float)
    u = np.zeros((R, system.m))
    for k in range(N):
        if not feasible.any():
            break
        for g, idx in enumerate(local):
            draws = rngs[g].random((idx.size, n))  # drawn for every rollout of the group, live or not
            active = idx[feasible[idx]]
            if active.size == 0:
                continue
            controller.forget(k)  # the group's answers as from new solvers, wherever it runs
            t0 = time.perf_counter()
            out = controller.solve_batch(z[active], k)
            batch_seconds.append((time.perf_counter() - t0) / active.size)
            batch_states.append(active.size)
            u[active] = out.u
            fallbacks[active] += out.fallback
            tol_hits[active] += out.within_tolerance
            for i, exc in out.errors.items():
                j = active[i]
                feasible[j] = False
                failure[j] = failure[j] or f"k={k}: {type(exc).__name__}: {exc}"
                gauge = getattr(exc, "gauge", None)
                record(j, "infeasible", k, f"Lambda_{k}", amount=np.nan if gauge is None else gauge - 1.0,
                       detail=f"{type(exc).__name__}: {exc}")
            live = active[feasible[active]]
            z[live] = system.f(z[live], u[live]) + disturbances(modes[live], w, draws[feasible[idx]])
            traj[live, k + 1] = z[live]
            now_safe = np.asarray(spec.is_safe(z[live]), bool)
            for j in live[~now_safe & safe[live]]:
                where, i, amount = _why_unsafe(z[j], spec)
                failure[j] = failure[j] or f"k={k + 1}: state left Xo \\ Xu ({where}, {names[i]} by {amount:.3g})"
                record(j, "unsafe", k + 1, where, i, amount)
            safe[live] &= now_safe
    return _Part(rows, safe, feasible, fallbacks, tol_hits, failure, failures,
                 np.repeat(np.array(batch_seconds, float), np.array(batch_states, int)), traj)


#: What a forked worker of ``rollouts`` runs on (set just before the fork, read in the child).
_FORKED: tuple | None = None


def _forked_part(part: int) -> _Part:
    """Worker ``part`` of ``rollouts``: its groups, from the arguments inherited through the fork."""
    assert _FORKED is not None  # set by ``rollouts`` before the pool forks
    controller, plan, z0, parts = _FORKED
    groups, streams = parts[part]
    return _run_groups(controller, plan, z0, groups, streams)


#: Most processes ``auto_workers`` gives.
AUTO_WORKERS_MAX = 8


def auto_workers() -> int:
    """The default number of rollout processes of ``setreps run`` (``--workers auto``): the
    cores this process may use, at most AUTO_WORKERS_MAX."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return max(1, min(cores, AUTO_WORKERS_MAX))


def rollouts(controller: TrackingController, count: int, *, seed: int = 0,
             modes: tuple[str, ...] = ("uniform", "vertex"), initial: str = "nominal",
             include_zero: bool = True, workers: int = 1) -> RolloutReport:
    """``count`` closed-loop rollouts, split evenly over ``modes`` (plus one zero-disturbance
    rollout first if ``include_zero``), in groups of GROUP over ``workers`` processes (see the
    module docstring: the result does not depend on ``workers``)."""
    with start_rollouts(controller, count, seed=seed, modes=modes, initial=initial, include_zero=include_zero,
                        workers=workers) as job:
        return job.report()


def start_rollouts(controller: TrackingController, count: int, *, seed: int = 0,
                   modes: tuple[str, ...] = ("uniform", "vertex"), initial: str = "nominal",
                   include_zero: bool = True, workers: int = 1) -> "RolloutJob":
    """``rollouts`` begun: with ``workers`` > 1 the forked workers run while the caller goes
    on (e.g. ``setreps.run`` measures the steps table meanwhile); ``RolloutJob.report`` waits
    for them. With one worker the rollouts run in ``report``. Use it as a context manager:
    leaving the block stops workers whose report was not collected."""
    for mode in modes:
        one_of("disturbance mode", mode, DISTURBANCES)
    if int(workers) < 1:
        raise StudyFileError(f"rollouts: workers must be at least 1, got {workers}")
    problem = controller.problem
    N = problem.N
    names = (["zero"] if include_zero and count > 0 else [])
    names += [modes[i % len(modes)] for i in range(count - len(names))]
    plan = np.array(names, dtype=object)
    R = plan.size
    initial_stream, group_streams = np.random.SeedSequence(seed).spawn(2)
    z0 = initial_states(controller, initial, R, np.random.default_rng(initial_stream))
    size = GROUP if R and N and controller.forgets(0) else max(R, 1)
    groups = [np.arange(i, min(i + size, R)) for i in range(0, R, size)]
    streams = group_streams.spawn(len(groups))
    workers = max(1, min(int(workers), len(groups)))
    job = RolloutJob(controller, plan, {"seed": seed, "initial": initial, "workers": workers, "group": size})
    if workers <= 1:
        job._serial = (z0, groups, streams)
        return job
    cuts = np.linspace(0, len(groups), workers + 1).round().astype(int)
    parts = [(groups[a:b], streams[a:b]) for a, b in zip(cuts[:-1], cuts[1:])]
    global _FORKED
    controller.clear_solvers()  # each worker builds its own (no solver state crosses the fork)
    _FORKED = (controller, plan, z0, parts)
    try:
        job._pool = multiprocessing.get_context("fork").Pool(workers)  # the workers fork here
        job._pending = job._pool.map_async(_forked_part, range(workers))
    finally:
        _FORKED = None
    return job


class RolloutJob:
    """Rollouts under way (``start_rollouts``); ``report`` gives their ``RolloutReport``."""

    def __init__(self, controller: TrackingController, plan: np.ndarray, settings: dict) -> None:
        self.controller, self.plan, self.settings = controller, plan, settings
        self._serial: tuple | None = None
        self._pool: multiprocessing.pool.Pool | None = None
        self._pending: multiprocessing.pool.AsyncResult | None = None

    def __enter__(self) -> "RolloutJob":
        return self

    def __exit__(self, *exc: object) -> None:
        if self._pool is not None:
            self._pool.terminate()  # a no-op once ``report`` has collected the workers
            self._pool.join()
            self._pool = None

    def report(self) -> RolloutReport:
        """The verdicts: the workers' parts (waited for) or the rollouts run here."""
        if self._serial is not None:
            z0, groups, streams = self._serial
            results = [_run_groups(self.controller, self.plan, z0, groups, streams)]
        else:
            assert self._pending is not None and self._pool is not None  # set by start_rollouts
            results = self._pending.get()
            self._pool.close()
            self._pool.join()
            self._pool = None
        return self._assemble(results)

    def _assemble(self, results: list[_Part]) -> RolloutReport:
        problem, plan = self.controller.problem, self.plan
        spec, N, R = problem.spec, problem.N, plan.size
        if len(results) == 1:  # in rollout order already: no copies (10 000 Dubins trajectories are 62 MB)
            (part,) = results
            safe, feasible, fallbacks, tol_hits = part.safe, part.feasible, part.fallbacks, part.tolerance_hits
            first_failure, traj = part.first_failure, part.trajectories
        else:
            safe, feasible = np.empty(R, bool), np.empty(R, bool)
            fallbacks, tol_hits = np.empty(R, int), np.empty(R, int)
            first_failure = [""] * R
            traj = np.empty((R, N + 1, problem.system.n))
            for part in results:
                safe[part.rows], feasible[part.rows] = part.safe, part.feasible
                fallbacks[part.rows], tol_hits[part.rows] = part.fallbacks, part.tolerance_hits
                traj[part.rows] = part.trajectories
                for r, text in zip(part.rows.tolist(), part.first_failure):
                    first_failure[r] = text
        failures = [f for p in results for f in p.failures]
        z = traj[:, -1]
        reached = feasible & np.asarray(spec.target.contains(np.where(feasible[:, None], z, 0.0)), bool)
        names_x = [s.name for s in problem.system.states]
        for r in np.flatnonzero(feasible & ~reached):
            i, amount = _worst_exit(z[r], spec.target)
            first_failure[r] = first_failure[r] or f"k={N}: final state not in Xt ({names_x[i]} by {amount:.3g})"
            failures.append({"rollout": int(r), "mode": str(plan[r]), "outcome": "missed_target", "step": N,
                             "set": "Xt", "coordinate": names_x[i], "amount": float(amount), "detail": ""})
        failures.sort(key=lambda f: (f["step"], f["rollout"]))
        times = results[0].times if len(results) == 1 else np.concatenate([p.times for p in results])
        return RolloutReport(list(plan), safe, reached, feasible, fallbacks, tol_hits, first_failure,
                             times, traj, dict(self.settings), failures)
