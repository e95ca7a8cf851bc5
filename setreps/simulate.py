"""Closed-loop rollouts z_{k+1} = f(z_k, mu(z_k, k)) + w_k (Problem 1) and their verdicts.

Disturbance modes: ``"uniform"`` (w_k uniform in W), ``"vertex"`` (bang-bang: a random vertex
of W at every step, the worst case for a box) and ``"zero"``. Initial states: ``"nominal"``
(x~_0, which lies in Xi and in Lambda_0) or ``"lambda0"`` (points of Lambda_0 from the
backend's sampler: extreme points and random combinations).

Verdict per rollout: safe (z_k in Xo \\ Xu for every k), reached (z_N in Xt), feasible (the
controller returned a certified input at every k). Rollouts advance in lockstep, so the
dynamics are evaluated for all of them at once.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .controller import TrackingController
from .errors import ControllerError, SolverError
from .options import one_of

DISTURBANCES = ("uniform", "vertex", "zero")
INITIALS = ("nominal", "lambda0")


#: Failed rollouts listed in a report's summary (all are in ``RolloutReport.failures``).
LISTED_FAILURES = 10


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
    controller_seconds: np.ndarray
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


def draw_disturbance(mode: str, w: np.ndarray, rng: np.random.Generator, count: int) -> np.ndarray:
    one_of("disturbance mode", mode, DISTURBANCES)
    if mode == "uniform":
        return rng.uniform(-w, w, size=(count, w.size))
    if mode == "vertex":
        return w * rng.choice((-1.0, 1.0), size=(count, w.size))
    return np.zeros((count, w.size))


def initial_states(controller: TrackingController, initial: str, count: int,
                   rng: np.random.Generator) -> np.ndarray:
    result = controller.result
    if one_of("[simulation] initial", initial, INITIALS) == "nominal":
        return np.repeat(result.problem.traj.x[:1], count, axis=0)
    return result.backend.sample(result.sets[0], rng, count)


def rollouts(controller: TrackingController, count: int, *, seed: int = 0,
             modes: tuple[str, ...] = ("uniform", "vertex"), initial: str = "nominal",
             include_zero: bool = True) -> RolloutReport:
    """``count`` closed-loop rollouts, split evenly over ``modes`` (plus one zero-disturbance
    rollout first if ``include_zero``)."""
    for mode in modes:
        one_of("disturbance mode", mode, DISTURBANCES)
    rng = np.random.default_rng(seed)
    problem = controller.problem
    spec, system = problem.spec, problem.system
    N, n = problem.N, system.n
    plan = (["zero"] if include_zero and count > 0 else [])
    plan += [modes[i % len(modes)] for i in range(count - len(plan))]
    z = initial_states(controller, initial, len(plan), rng)
    R = len(plan)
    traj = np.full((R, N + 1, n), np.nan)
    traj[:, 0] = z
    safe = np.asarray(spec.is_safe(z), bool).copy()
    feasible = np.ones(R, bool)
    fallbacks = np.zeros(R, int)
    tol_hits = np.zeros(R, int)
    failure = [""] * R
    failures: list[dict] = []
    names = [s.name for s in system.states]

    def record(r: int | np.integer, outcome: str, k: int, where: str = "", i: int | None = None, amount: float = np.nan,
               detail: str = "") -> None:
        failures.append({"rollout": int(r), "mode": plan[r], "outcome": outcome, "step": int(k), "set": where,
                         "coordinate": None if i is None else names[i], "amount": float(amount),
                         "detail": detail})

    for r in np.flatnonzero(~safe):
        failure[r] = "k=0: initial state unsafe"
        record(r, "unsafe", 0, *_why_unsafe(z[r], spec))
    times: list[float] = []
    w = np.asarray(spec.w, float)
    for k in range(N):
        active = np.flatnonzero(feasible)
        if active.size == 0:
            break
        u = np.zeros((active.size, system.m))
        for j, r in enumerate(active):
            t0 = time.perf_counter()
            try:
                out = controller.solve(z[r], k)
            except (ControllerError, SolverError) as exc:
                feasible[r] = False
                failure[r] = failure[r] or f"k={k}: {type(exc).__name__}: {exc}"
                gauge = getattr(exc, "gauge", None)
                record(r, "infeasible", k, f"Lambda_{k}", amount=np.nan if gauge is None else gauge - 1.0,
                       detail=f"{type(exc).__name__}: {exc}")
                continue
            finally:
                times.append(time.perf_counter() - t0)
            u[j] = out.u
            fallbacks[r] += out.fallback
            tol_hits[r] += out.within_tolerance
        ok = feasible[active]
        live = active[ok]
        wk = np.vstack([draw_disturbance(plan[r], w, rng, 1) for r in live]) if live.size else np.zeros((0, n))
        z[live] = system.f(z[live], u[ok]) + wk
        traj[live, k + 1] = z[live]
        now_safe = np.asarray(spec.is_safe(z[live]), bool)
        for r in live[~now_safe & safe[live]]:
            where, i, amount = _why_unsafe(z[r], spec)
            failure[r] = failure[r] or f"k={k + 1}: state left Xo \\ Xu ({where}, {names[i]} by {amount:.3g})"
            record(r, "unsafe", k + 1, where, i, amount)
        safe[live] &= now_safe
    reached = feasible & np.asarray(spec.target.contains(z), bool)
    for r in np.flatnonzero(feasible & ~reached):
        i, amount = _worst_exit(z[r], spec.target)
        failure[r] = failure[r] or f"k={N}: final state not in Xt ({names[i]} by {amount:.3g})"
        record(r, "missed_target", N, "Xt", i, amount)
    return RolloutReport(plan, safe, reached, feasible, fallbacks, tol_hits, failure,
                         np.asarray(times), traj, {"seed": seed, "initial": initial}, failures)
