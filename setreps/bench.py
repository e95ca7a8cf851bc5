"""``setreps bench``: the benchmark suite (speed is measured here, never asserted in tests).

Every workload is timed in this process next to its baseline where one exists, so ratios hold
on a noisy shared machine: the backward recursion against the same recursion with every LP
sent to ``scipy.optimize.linprog`` (``lp_engine("linprog")``), the controller against the
same LP solved by ``linprog`` per call. Times are medians of the repeats (wall clock) with the
CPU time beside them. ``peak_rss_mb`` is the benchmark process's peak resident memory after
the workload (a high-water mark, so an upper bound for that workload), except in the rows of a
whole ``setreps run`` (``bench_main_job``), which run in a process of their own: there it is
that process's peak (with its rollout workers', ``child_usage``), and so is the CPU time.
"""

from __future__ import annotations

import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import pandas as pd

from .controller import TrackingController
from .lp import lp_engine
from .recursion import backward_recursion
from .run import backward_options, build_problem, make_backend
from .simulate import auto_workers, rollouts
from .studyfile import builtin_studies_dir, load_study
from .tubes import compute_tubes


@dataclass
class Measurement:
    workload: str
    seconds: float
    cpu_seconds: float
    baseline_seconds: float | None = None
    detail: str = ""
    peak_rss_mb: float | None = None  # a child process's peak (None: this process's high-water mark)

    def row(self) -> dict[str, Any]:
        ratio = self.baseline_seconds / self.seconds if self.baseline_seconds else None
        rss = self.peak_rss_mb
        if rss is None:
            rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        return {"workload": self.workload, "seconds": self.seconds, "cpu_seconds": self.cpu_seconds,
                "baseline_seconds": self.baseline_seconds, "speedup_vs_baseline": ratio,
                "peak_rss_mb": rss, "detail": self.detail}


def _timed(fn: Callable[[], Any], repeats: int) -> tuple[float, float, Any]:
    """(median wall seconds, median CPU seconds, the last result) of ``repeats`` calls."""
    return _timed_side_by_side([fn], repeats)[0]


def _timed_side_by_side(fns: Sequence[Callable[[], Any]], repeats: int) -> list[tuple[float, float, Any]]:
    """``_timed`` of each of ``fns``, run in turn (one call of each per round, ``repeats``
    rounds), so that a drift of the host's speed falls on all of them alike."""
    walls: list[list[float]] = [[] for _ in fns]
    cpus: list[list[float]] = [[] for _ in fns]
    outs: list[Any] = [None] * len(fns)
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            w, c = time.perf_counter(), time.process_time()
            outs[i] = fn()
            walls[i].append(time.perf_counter() - w)
            cpus[i].append(time.process_time() - c)
    return [(statistics.median(w), statistics.median(c), out) for w, c, out in zip(walls, cpus, outs)]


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
#: Rollouts of the README's main job (``setreps run dubins --rollouts 1000``) ...
MAIN_JOB_ROLLOUTS = 1000
#: ... and of the long closed-loop row (zonotope, in this process).
MANY_ROLLOUTS = 10_000


def _controller_calls(result, study, steps: int, per_step: int, seed: int):
    """Milliseconds per state (one per step, wall and CPU) with each step's states solved as the
    rollouts solve them, in one batch (``TrackingController.solve_batch``), the batch's time
    shared among its states; the same one state at a time (steps x per_step,
    ``TrackingController.solve``); solver build times; the compiled path's outcomes; and the
    controller with the states and steps it was called at."""
    ctl = study.controller
    make = lambda: TrackingController(result, ctl["relaxation"], ctl["objective"], ctl["input_set"])  # noqa: E731
    controller, single = make(), make()
    rng = np.random.default_rng(seed)
    chosen = np.sort(rng.choice(result.N, size=min(steps, result.N), replace=False))
    states = [result.backend.sample(result.sets[k], rng, per_step) for k in chosen]
    warm = make()  # loads the compiled kernels (Numba's cache) before anything is timed
    warm.solve_batch(states[0][:2], int(chosen[0]))
    warm.solve(states[0][0], int(chosen[0]))
    batched: list[float] = []
    batched_cpu: list[float] = []  # a batch of milliseconds is often preempted on a busy machine
    one: list[float] = []
    builds: list[float] = []
    compiled: Counter[str] = Counter()
    for k, X in zip(chosen.tolist(), states):
        t0 = time.perf_counter()
        controller.step_solver(k)
        builds.append(time.perf_counter() - t0)
        single.step_solver(k)
        t0, c0 = time.perf_counter(), time.process_time()
        controller.solve_batch(X, k)
        batched.append((time.perf_counter() - t0) / len(X))
        batched_cpu.append((time.process_time() - c0) / len(X))
        compiled.update(getattr(controller.step_solver(k), "dense_counts", {}))
        for x in X:
            t0 = time.perf_counter()
            single.solve(x, k)
            one.append(time.perf_counter() - t0)
    xs = [x for X in states for x in X]
    ks = np.repeat(chosen, per_step)
    return (np.array(batched) * 1e3, np.array(batched_cpu) * 1e3, np.array(one).reshape(-1, per_step) * 1e3,
            builds, compiled, controller, xs, ks)


def bench_controller(result, study, steps: int, seed: int = 0, small_batch: int | None = SMALL_BATCH) -> Measurement:
    """Median milliseconds per controller evaluation, as in the study's closed-loop run.

    The study's rollouts go in lockstep and share each step-k solver (what does not depend on
    x: the LP of eq. (15) or its relaxation, built once per k, re-solved from the basis of the
    nearest state solved before at that step), and each step's states are solved in one batch.
    So ``steps`` random steps k are taken, and at each as many states sampled from Lambda_k as
    the study has rollouts, solved in one batch with the solver built (the time per state is
    the batch's, divided by its states: the median over the steps is the row's figure, wall
    clock and CPU time; a batch lasts milliseconds, so on a busy machine its wall time includes
    the time it was preempted, which a median over single calls leaves out). The
    detail gives the same states solved one call at a time (the first, cold-basis call of
    each step apart from the others), the solver's build time and, with ``small_batch``
    states per step, the batched figure again."""
    per_step = int(study.simulation["rollouts"])
    batched, batched_cpu, calls, builds, compiled, controller, xs, ks = _controller_calls(result, study, steps,
                                                                                         per_step, seed)
    base = []
    if hasattr(controller.step_solver(int(ks[0])), "lp_data"):
        for x, k in list(zip(xs, ks))[:BASELINE_CALLS]:
            solver = controller.step_solver(int(k))
            y, M = controller._dynamics(x, int(k), controller.relaxation != "affine")
            t0 = time.perf_counter()
            _linprog_step(solver, y, M)
            base.append(time.perf_counter() - t0)
    ms, cpu_ms = float(np.median(batched)), float(np.median(batched_cpu))
    smaller = ""
    if small_batch:
        few = _controller_calls(result, study, steps, small_batch, seed)[0]
        smaller = f"; with {small_batch} states per step: median {np.median(few):.3g} ms per state"
    ctl = study.controller
    return Measurement(f"{study.name} {result.backend.name} controller [ms/call]", ms, cpu_ms,
                       float(np.median(base)) * 1e3 if base else None,
                       f"{len(calls)} steps x {per_step} states (the study's rollouts), relaxation "
                       f"{ctl['relaxation']}, objective {ctl['objective']}, each step's states in one batch; "
                       f"one call per state: median {np.median(calls):.3g} ms (of the first call per step, "
                       f"cold basis, {np.median(calls[:, 0]):.3g} ms, of the others {np.median(calls[:, 1:]):.3g} ms)"
                       f"{smaller}; step solver built in {np.median(builds) * 1e3:.3g} ms; LPs answered by the "
                       f"compiled dual simplex in the batches (the first of each step from a slack basis): "
                       f"{compiled['optimal']} of {sum(compiled.values())}")


def bench_rollouts(result, study, count: int, workers: int = 1, seed: int = 0) -> Measurement:
    """``count`` closed-loop rollouts of the study on a computed chain (``setreps.simulate``),
    timed in this process (with ``workers`` > 1 the CPU time includes the workers')."""
    ctl, sim = study.controller, study.simulation
    controller = TrackingController(result, ctl["relaxation"], ctl["objective"], ctl["input_set"])
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    w, c = time.perf_counter(), time.process_time()
    report = rollouts(controller, count, seed=seed, modes=tuple(sim["disturbances"]), initial=sim["initial"],
                      workers=workers)
    wall, cpu = time.perf_counter() - w, time.process_time() - c
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu += (after.ru_utime + after.ru_stime) - (children.ru_utime + children.ru_stime)
    s = report.summary()
    return Measurement(f"{count} {study.name} rollouts, {result.backend.name}", wall, cpu, None,
                       f"workers {workers}, groups of {report.meta['group']}; unsafe {s['unsafe']}, missed "
                       f"{s['missed_target']}, infeasible {s['infeasible']}, fallbacks {s['fallbacks']}; "
                       f"controller median {s['controller_ms_median']:.3g} ms per state")


#: Runs ``argv[2:]`` and writes its wall time, CPU time, peak RSS and exit code to ``argv[1]``
#: (JSON). It runs as a child of the benchmark so that the command is a grandchild: Linux
#: carries a process's resident high-water mark across exec, so a command forked straight
#: from the benchmark would report the benchmark's own size as its peak (``ru_maxrss``).
_USAGE_LAUNCHER = """
import json, os, subprocess, sys, time
start = time.perf_counter()
child = subprocess.Popen(sys.argv[2:])
_, status, usage = os.wait4(child.pid, 0)
json.dump({"wall": time.perf_counter() - start, "cpu": usage.ru_utime + usage.ru_stime,
           "maxrss_kb": usage.ru_maxrss, "code": os.waitstatus_to_exitcode(status)}, open(sys.argv[1], "w"))
"""


def child_usage(cmd: list[str], env: dict[str, str]) -> tuple[dict[str, float], str]:
    """(wall, CPU seconds with its own children's, peak RSS in kB, exit code) of a command run in
    a fresh process (``_USAGE_LAUNCHER``), and its output (stdout and stderr)."""
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "usage.json"
        done = subprocess.run([sys.executable, "-c", _USAGE_LAUNCHER, str(report), *cmd], env=env, text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, check=False)
        return json.loads(report.read_text()), done.stdout


def bench_main_job(study_name: str, rollouts_count: int | None = None, workers: int | None = None) -> Measurement:
    """A whole ``setreps run STUDY --backend zonotope`` (recursion, rollouts, outputs, figure),
    in a process of its own (``child_usage``): its wall time, CPU time (with its rollout
    workers') and peak resident memory (the kernels are compiled already: the rows before this
    one used them). ``workers`` None: the command's default (``--workers auto``)."""
    with tempfile.TemporaryDirectory() as out:
        cmd = [sys.executable, "-m", "setreps.cli", "run", study_name, "--backend", "zonotope", "--out", out]
        if workers is not None:
            cmd += ["--workers", str(workers)]
        if rollouts_count is not None:
            cmd += ["--rollouts", str(rollouts_count)]
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        usage, stdout = child_usage(cmd, env)
    verdict = ", ".join(line.strip() for line in stdout.splitlines()
                        if line.strip().split(":")[0] in ("unsafe", "missed_target", "infeasible"))
    label = f"setreps run {study_name}" + (f" --rollouts {rollouts_count}" if rollouts_count else "")
    return Measurement(label + (f" --workers {workers}" if workers is not None else ""), usage["wall"],
                       usage["cpu"], None,
                       f"exit code {usage['code']}; {verdict}; rollout workers "
                       f"{workers if workers is not None else auto_workers()}; a process of its own (its peak RSS)",
                       peak_rss_mb=usage["maxrss_kb"] / 1024.0)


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
    """All workloads (``quick``: Dubins only, one repeat, fewer controller states), after one
    small untimed run of each backend they use (``bench_scaling.warm_up``), so that Numba's
    compilation on a fresh machine or after a change of a kernel is not what the first timed
    call of each backend measures."""
    from .bench_scaling import warm_up

    warm_up(("zonotope",) if quick else ("zonotope", "constrained_zonotope", "hpolytope", "ellipsoid"))
    repeats = 1 if quick else 3
    steps = 2 if quick else 25
    rows: list[Measurement] = []
    m, dub = bench_brs("dubins", "zonotope", repeats, baseline=True)
    rows += [m, bench_controller(dub, load_study("dubins"), steps, small_batch=None if quick else SMALL_BATCH),
             bench_tubes("dubins", repeats), bench_planner("dubins", repeats),
             bench_main_job("dubins", MAIN_JOB_ROLLOUTS)]
    if not quick:
        rows.append(bench_rollouts(dub, load_study("dubins"), MANY_ROLLOUTS))
        for label, opts in (("dubins CZ BRS, no reduction", {"max_generators": "none", "max_constraints": "none"}),
                            ("dubins CZ BRS, inner reduction", {"max_generators": 200, "max_constraints": 60})):
            m, cz = bench_brs("dubins", "constrained_zonotope", repeats, baseline=False, label=label, **opts)
            rows.append(m)
        rows.append(bench_controller(cz, load_study("dubins"), steps))
        for backend in ("hpolytope", "ellipsoid"):
            m, res = bench_brs("dubins", backend, repeats, baseline=False)
            rows += [m, bench_controller(res, load_study("dubins"), steps)]
        rows.append(bench_brs("quadrotor", "ellipsoid", repeats, baseline=False)[0])  # W = 0
        m, quad = bench_brs("quadrotor", "zonotope", repeats, baseline=False)
        rows += [m, bench_controller(quad, load_study("quadrotor"), steps), bench_tubes("quadrotor", repeats),
                 bench_planner("quadrotor", repeats), bench_main_job("quadrotor")]
        long = builtin_studies_dir() / "bench" / "quadrotor12_n1000.toml"  # n = 12, N = 1000
        m, q12 = bench_brs(str(long), "zonotope", repeats, baseline=False, label="quadrotor12 N=1000 zonotope BRS")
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
