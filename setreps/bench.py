"""``setreps bench``: the benchmark suite (speed is measured here, never asserted in tests).

Every workload is timed in this process next to its baseline where one exists, so ratios hold
on a noisy shared machine: the backward recursion against the same recursion with every LP
sent to ``scipy.optimize.linprog`` (``lp_engine("linprog")``), the controller against the
same LP solved by ``linprog`` per call. Times are medians of the repeats (wall clock) with the
CPU time beside them. ``peak_rss_mb`` is the benchmark process's peak resident memory after
the workload (a high-water mark, so an upper bound for that workload).
"""

from __future__ import annotations

import platform
import resource
import statistics
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pandas as pd

from .controller import TrackingController
from .lp import lp_engine
from .recursion import backward_recursion
from .run import backward_options, build_problem, make_backend
from .studyfile import builtin_studies_dir, load_study
from .tubes import compute_tubes


@dataclass
class Measurement:
    workload: str
    seconds: float
    cpu_seconds: float
    baseline_seconds: float | None = None
    detail: str = ""

    def row(self) -> dict[str, Any]:
        ratio = self.baseline_seconds / self.seconds if self.baseline_seconds else None
        return {"workload": self.workload, "seconds": self.seconds, "cpu_seconds": self.cpu_seconds,
                "baseline_seconds": self.baseline_seconds, "speedup_vs_baseline": ratio,
                "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
                "detail": self.detail}


def _timed(fn: Callable[[], Any], repeats: int) -> tuple[float, float, Any]:
    walls, cpus, out = [], [], None
    for _ in range(repeats):
        w, c = time.perf_counter(), time.process_time()
        out = fn()
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    return statistics.median(walls), statistics.median(cpus), out


def bench_brs(study_name: str, backend: str, repeats: int, baseline: bool, label: str | None = None,
              **options: Any) -> tuple[Measurement, Any]:
    study = load_study(study_name)
    problem = build_problem(study)
    be = make_backend(study, backend, **options)
    opts = backward_options(study, progress=False)
    wall, cpu, result = _timed(lambda: backward_recursion(problem, be, opts), repeats)
    base = None
    if baseline:
        with lp_engine("linprog"):
            base, _, _ = _timed(lambda: backward_recursion(problem, make_backend(study, backend, **options), opts), 1)
    size = be.inscribed_radius(result.sets[0], problem.traj.x[0])
    detail = f"N={problem.N}, inscribed radius of Lambda_0 {size:.4g}"
    counts = getattr(be, "lp_counts", None)
    if counts:
        detail += (f"; eq. (12) LPs per run: {counts['solved'] / repeats:.0f} solved by HiGHS, "
                   f"{counts['basis_kept'] / repeats:.0f} answered by the previous optimal basis")
    return Measurement(label or f"{study_name} {backend} BRS", wall, cpu, base, detail), result


def _linprog_step(solver, y: np.ndarray, M: np.ndarray) -> None:
    """The controller LP of one call solved by scipy's linprog (the baseline): the same LP
    as the HiGHS solver's, for this state."""
    from scipy.optimize import linprog

    d = solver.lp_data(y, M)
    A, rl, ru = d["A"], d["row_lower"], d["row_upper"]
    eq = np.isfinite(rl) & (rl == ru)
    up = ~eq & np.isfinite(ru)
    lo = ~eq & np.isfinite(rl)
    bounds = np.column_stack([np.where(np.isinf(d["lb"]), None, d["lb"]),
                              np.where(np.isinf(d["ub"]), None, d["ub"])])
    linprog(d["cost"], A_ub=np.vstack([A[up], -A[lo]]), b_ub=np.r_[ru[up], -rl[lo]], A_eq=A[eq],
            b_eq=rl[eq], bounds=bounds, method="highs-ds")


#: A smaller lockstep batch, also reported (states per step): with fewer rollouts each
#: step's solver has fewer solved states to start from, and each call starts farther away.
SMALL_BATCH = 20
#: Calls of the controller LP sent to ``linprog`` for the baseline (the first ones).
BASELINE_CALLS = 200


def _controller_calls(result, study, steps: int, per_step: int, seed: int):
    """Per-call milliseconds (steps x per_step), solver build times, the compiled path's
    outcomes, and the controller with the states and steps it was called at."""
    ctl = study.controller
    controller = TrackingController(result, ctl["relaxation"], ctl["objective"], ctl["input_set"])
    rng = np.random.default_rng(seed)
    chosen = np.sort(rng.choice(result.N, size=min(steps, result.N), replace=False))
    ks = np.repeat(chosen, per_step)
    xs = [x for k in chosen for x in result.backend.sample(result.sets[k], rng, per_step)]
    times: list[float] = []
    builds: list[float] = []
    compiled: Counter[str] = Counter()
    for x, k in zip(xs, ks):
        t0 = time.perf_counter()
        controller.step_solver(int(k))
        if len(times) % per_step == 0:
            builds.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        controller.solve(x, int(k))
        times.append(time.perf_counter() - t0)
        if len(times) % per_step == 0:  # the step's solver is still cached: read its counts
            compiled.update(getattr(controller.step_solver(int(k)), "dense_counts", {}))
    return np.array(times).reshape(-1, per_step) * 1e3, builds, compiled, controller, xs, ks


def bench_controller(result, study, steps: int, seed: int = 0, small_batch: int | None = SMALL_BATCH) -> Measurement:
    """Median milliseconds per controller evaluation, as in the study's closed-loop run.

    The study's rollouts go in lockstep and share each step-k solver (what does not depend on
    x: the LP of eq. (15) or its relaxation, built once per k, re-solved from the basis of the
    nearest state solved before at that step). So ``steps`` random steps k are taken, and at
    each as many states sampled from Lambda_k as the study has rollouts; the solver is built
    before the calls are timed (its build time, and the first, cold-basis call of each step
    apart from the others, are in the detail). The same with ``small_batch`` states per step
    goes in the detail too."""
    per_step = int(study.simulation["rollouts"])
    calls, builds, compiled, controller, xs, ks = _controller_calls(result, study, steps, per_step, seed)
    base = []
    if hasattr(controller.step_solver(int(ks[0])), "lp_data"):
        for x, k in list(zip(xs, ks))[:BASELINE_CALLS]:
            solver = controller.step_solver(int(k))
            y, M = controller._dynamics(x, int(k), controller.relaxation != "affine")
            t0 = time.perf_counter()
            _linprog_step(solver, y, M)
            base.append(time.perf_counter() - t0)
    ms = float(np.median(calls))
    smaller = ""
    if small_batch:
        few = _controller_calls(result, study, steps, small_batch, seed)[0]
        smaller = f"; with {small_batch} states per step: median {np.median(few):.3g} ms"
    ctl = study.controller
    return Measurement(f"{study.name} {result.backend.name} controller [ms/call]", ms, ms,
                       float(np.median(base)) * 1e3 if base else None,
                       f"{len(calls)} steps x {per_step} states (the study's rollouts), relaxation "
                       f"{ctl['relaxation']}, objective {ctl['objective']}; median of the first call per step "
                       f"(cold basis) {np.median(calls[:, 0]):.3g} ms, of the others {np.median(calls[:, 1:]):.3g} ms, "
                       f"mean of all {calls.mean():.3g} ms{smaller}; step solver built in "
                       f"{np.median(builds) * 1e3:.3g} ms; LPs answered by the compiled dual simplex (the first "
                       f"of each step from a slack basis): {compiled['optimal']} of {sum(compiled.values())}")


def bench_tubes(study_name: str, repeats: int) -> Measurement:
    study = load_study(study_name)
    problem = build_problem(study)
    wall, cpu, _ = _timed(lambda: compute_tubes(problem.traj, problem.spec, float(study.backward["alpha"])),
                          max(repeats, 20))
    return Measurement(f"{study_name} tubes", wall, cpu, None, f"N={problem.N}")


def bench_planner(study_name: str, repeats: int) -> Measurement:
    from .planning import plan_nominal

    study = load_study(study_name)
    nominal = study.nominal
    wall, cpu, traj = _timed(lambda: plan_nominal(study.system, study.spec, nominal["planner"],
                                                  seed=int(nominal.get("seed", 0)),
                                                  **nominal.get("planner_options", {})), repeats)
    return Measurement(f"{study_name} planner", wall, cpu, None, f"N={traj.N}, seed {nominal.get('seed')}")


def run_benchmarks(quick: bool = False, out: str | Path | None = None) -> pd.DataFrame:
    """All workloads (``quick``: Dubins only, one repeat, fewer controller states)."""
    repeats = 1 if quick else 3
    steps = 2 if quick else 25
    rows: list[Measurement] = []
    m, dub = bench_brs("dubins", "zonotope", repeats, baseline=True)
    rows += [m, bench_controller(dub, load_study("dubins"), steps, small_batch=None if quick else SMALL_BATCH),
             bench_tubes("dubins", repeats), bench_planner("dubins", repeats)]
    if not quick:
        for label, opts in (("dubins CZ BRS, no reduction", {"max_generators": "none", "max_constraints": "none"}),
                            ("dubins CZ BRS, inner reduction", {"max_generators": 200, "max_constraints": 60})):
            m, cz = bench_brs("dubins", "constrained_zonotope", 1, baseline=False, label=label, **opts)
            rows.append(m)
        rows.append(bench_controller(cz, load_study("dubins"), steps))
        for backend in ("hpolytope", "ellipsoid"):
            m, res = bench_brs("dubins", backend, 1, baseline=False)
            rows += [m, bench_controller(res, load_study("dubins"), steps)]
        m, quad = bench_brs("quadrotor", "zonotope", 1, baseline=False)
        rows += [m, bench_controller(quad, load_study("quadrotor"), steps), bench_tubes("quadrotor", repeats),
                 bench_planner("quadrotor", repeats)]
        long = builtin_studies_dir() / "bench" / "quadrotor12_n1000.toml"  # n = 12, N = 1000
        m, q12 = bench_brs(str(long), "zonotope", 1, baseline=False, label="quadrotor12 N=1000 zonotope BRS")
        rows += [m, bench_controller(q12, load_study(long), steps)]
        from .bench_zonoopt import bench_zonoopt, zonoopt_available

        if zonoopt_available():  # optional extra: pip install setreps[bench]
            rows += bench_zonoopt(repeats)
    table = pd.DataFrame([r.row() for r in rows])
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        table.to_csv(out / "bench.csv", index=False)
        header = f"Machine: {platform.platform()}, {platform.processor() or platform.machine()}\n\n"
        (out / "bench.md").write_text(header + table.to_markdown(index=False, floatfmt=".4g") + "\n")
    return table
