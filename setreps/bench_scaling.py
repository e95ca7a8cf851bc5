"""``setreps bench --scaling``: how the cost of Theorem 8 grows with the state dimension n and
the horizon N, per backend.

The family (``chain_system``, ``chain_problem``): a diffusively coupled chain of n nonlinear
cells, each with its own input (m = n), Euler-discretized with step tau,

    x_i+ = x_i + tau (-a sin x_i + c (x_{i-1} - 2 x_i + x_{i+1}) + b u_i)

(free ends: the missing neighbours are left out). The nominal input is a known sinusoid,
u~_k,i = 0.5 sin(2 pi k / 200 + i pi / n), and the nominal states are that input sent through
f itself from x~_0 = 0, so eq. (2) holds to the last bit and no planner is needed. Around it:
Xo = [-1.5, 1.5]^n, one unsafe box x_1 in [1, 1.5] (the whole of Xo in the other coordinates),
Xt = x~_N + [-0.3, 0.3]^n, Xi = {x~_0}, U = [-1, 1]^n, W = [-1e-4, 1e-4]^n. Every input acts
on its own cell: with one input per pair of states (a chain of pendulums, a chain of
integrators) the box backend loses the unactuated coordinates within a few dozen steps.

Each run (one backend, n, N) goes to a fresh worker process (a fork server), after one untimed
run of each backend in the parent (``warm_up``: Numba compiles and caches the kernels there, so
no run's time includes a first compilation), so its time and peak memory are its own, and it is
killed at the per-run cap: the backward recursion of Theorem 8 with Algorithm 1 (wall and CPU
seconds), then the tracking controller of eq. (15) timed by ``setreps.bench.bench_controller``
(median milliseconds per call over states sampled from Lambda_k at a few steps k, as many per
step as the lockstep rollouts). Memory: the worker's resident high-water mark (``ru_maxrss``)
after the recursion and after the controller, and the recursion's own share (the high-water
mark after it less the resident size before it). A backend whose run exceeded the cap or failed
(other than by an emptied chain), or whose next run is predicted to exceed it (from the growth
fitted so far), is not run at the larger sizes of that sweep; both are rows of the table with
the reason.

Exponents: least squares of log(seconds per backward step) on log(n), resp. of log(seconds
per step times N) on log(N), over each backend's timed runs (``fit_exponent``), with the largest
local exponent between neighbouring sizes (growing local exponents are the mark of faster than
polynomial growth). A run whose chain empties (``EMPTIED``) is timed over the steps it computed:
the cost per step is measured whether or not the backend keeps the set, and the sweep goes on.

The heavy imports (the toolkit, pandas, matplotlib) are inside the functions: the command line
builds its parser with ``add_arguments`` for every command.

One module of about 600 lines on purpose: it is one benchmark (the family, the isolated worker
process, the sweep, the fit and its report), each part small and all sharing ``RunRow``.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import os
import resource
import subprocess
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

if TYPE_CHECKING:
    import pandas as pd

    from .problem import TrackingProblem
    from .studyfile import Study
    from .system import System
    from .trajectory import NominalTrajectory

#: Coupling and step of the family (see the module docstring).
TAU, SIN_GAIN, COUPLING, INPUT_GAIN = 0.05, 1.0, 0.5, 1.0
#: Nominal input: amplitude and period in steps.
INPUT_AMPLITUDE, INPUT_PERIOD = 0.5, 200
OPERATING_RADIUS, TARGET_RADIUS, DISTURBANCE = 1.5, 0.3, 1e-4
#: The unsafe slab's range in x_1.
UNSAFE_X1 = (1.0, 1.5)

BACKENDS = ("zonotope", "constrained_zonotope", "hpolytope", "ellipsoid", "box")
#: The state dimensions and horizons of the full run, and the size the other sweep holds fixed.
DIMENSIONS = (2, 4, 6, 8, 10, 12, 16, 20)
HORIZONS = (100, 300, 1000, 3000, 10000)
FIXED_N, FIXED_HORIZON = 4, 200
QUICK_DIMENSIONS, QUICK_HORIZONS, QUICK_BACKENDS = (2, 4), (20, 40), ("zonotope", "box")
QUICK_FIXED_N, QUICK_FIXED_HORIZON = 2, 20
#: Per-run wall-clock cap [s] (recursion and controller together) and address-space cap [GiB].
RUN_CAP, QUICK_RUN_CAP, MEMORY_CAP_GB = 120.0, 60.0, 6.0
#: Controller timing: steps k sampled, states per step (the lockstep rollouts).
CONTROLLER_STEPS, CONTROLLER_STATES = 20, 5

#: Backend options beyond the study's [backward] ones: the CZ's inner reduction and the
#: H-polytope's inner cap, as in studies/dubins.toml (the CZ's caps per state dimension), and
#: the CZ's reconditioning: the family contracts, and without it the CZ's generators grow by
#: A_k^{-1} to 1e10 times the set (docs/operators.md#cz-conditioning).
CZ_GENERATORS_PER_N, CZ_CONSTRAINTS_PER_N = 20, 5
CZ_RECONDITION = "project"
HPOLYTOPE_CAP = {"max_facets": 100, "max_vertices": 200}

SWEEP_N, SWEEP_HORIZON = "n", "N"
#: The status of a run whose chain emptied (EmptyBackwardSetError): its steps are timed, it has
#: no Lambda_0 and no controller figure; the sweep goes on past it.
EMPTIED = "emptied"
#: The runs whose recursion time enters the fits.
MEASURED = ("ok", "x~_0 not in Lambda_0", EMPTIED)


# ---------------------------------------------------------------------------------------------
# The family
# ---------------------------------------------------------------------------------------------


def chain_system(n: int) -> "System":
    """The coupled chain of n cells (module docstring), built with ``System.from_strings``."""
    from .system import System

    states = [f"x{i}" for i in range(1, n + 1)]
    inputs = [f"u{i}" for i in range(1, n + 1)]
    dynamics = []
    for i in range(1, n + 1):
        neighbours = [f"(x{j} - x{i})" for j in (i - 1, i + 1) if 1 <= j <= n]
        coupling = f" + c*({' + '.join(neighbours)})" if neighbours else ""
        dynamics.append(f"x{i} + tau*(-a*sin(x{i}){coupling} + b*u{i})")
    params = {"tau": TAU, "a": SIN_GAIN, "c": COUPLING, "b": INPUT_GAIN}
    return System.from_strings(states, inputs, dynamics, params, name=f"chain{n}")


def chain_study(n: int, N: int) -> tuple["Study", "NominalTrajectory"]:
    """The family's member of dimension n and horizon N: a ``Study`` (what the benchmark
    helpers of ``setreps.bench`` and ``setreps.run`` take) and its nominal trajectory."""
    from .boxes import Box
    from .spec import ReachAvoidSpec
    from .studyfile import DEFAULTS, Study
    from .trajectory import NominalTrajectory

    if n < 1 or N < 1:
        raise ValueError(f"the family needs n >= 1 and N >= 1, got n={n}, N={N}")
    system = chain_system(n)
    k = np.arange(N)[:, None]
    u = INPUT_AMPLITUDE * np.sin(2 * np.pi * k / INPUT_PERIOD + np.arange(n)[None, :] * np.pi / n)
    x = np.zeros((N + 1, n))
    for j in range(N):
        x[j + 1] = system.f(x[j], u[j])
    lim = np.full(n, OPERATING_RADIUS)
    unsafe_lo, unsafe_hi = -lim.copy(), lim.copy()
    unsafe_lo[0], unsafe_hi[0] = UNSAFE_X1
    w = np.full(n, DISTURBANCE)
    spec = ReachAvoidSpec(operating=Box(-lim, lim, name="Xo"),
                          unsafe=[Box(unsafe_lo, unsafe_hi, name="Xu1")],
                          target=Box(x[-1] - TARGET_RADIUS, x[-1] + TARGET_RADIUS, name="Xt"),
                          initial=Box(x[0], x[0], name="Xi"),
                          inputs=Box(-np.ones(n), np.ones(n), name="U"),
                          disturbance=Box(-w, w, name="W"))
    traj = NominalTrajectory(x, u, {"family": "coupled chain", "n": n, "N": N})
    # delta_sc: shrink the states (the Hessian of sin x_i involves them all), not the inputs
    backward = {**DEFAULTS["backward"], "epsilon": 0.2, "order": 30, "delta_sc": [0.7] * n + [1.0] * n}
    simulation = {**DEFAULTS["simulation"], "rollouts": CONTROLLER_STATES}
    cz = {"max_generators": CZ_GENERATORS_PER_N * n, "max_constraints": CZ_CONSTRAINTS_PER_N * n,
          "recondition": CZ_RECONDITION}
    backends: dict[str, dict[str, Any]] = {"constrained_zonotope": cz, "hpolytope": dict(HPOLYTOPE_CAP)}
    return Study(name=f"chain{n}_N{N}", title=f"coupled chain, n = {n}, N = {N}", system=system, spec=spec,
                 nominal={}, backward=backward, controller=dict(DEFAULTS["controller"]),
                 simulation=simulation, plot=dict(DEFAULTS["plot"]), backends=backends), traj


def chain_problem(n: int, N: int) -> tuple["Study", "TrackingProblem"]:
    """The family's member (n, N) with eq. (2) checked, its tubes and linearization."""
    from .problem import prepare_problem

    study, traj = chain_study(n, N)
    return study, prepare_problem(study.system, study.spec, traj, float(study.backward["alpha"]))


# ---------------------------------------------------------------------------------------------
# One run, in its own process
# ---------------------------------------------------------------------------------------------


@dataclass
class RunRequest:
    """One measurement: a backend on the family's member (n, N)."""

    sweep: str
    backend: str
    n: int
    N: int


@dataclass
class RunRow:
    """A row of the table: what was measured, or why it was not."""

    sweep: str
    backend: str
    n: int
    N: int
    status: str = "not run"
    brs_seconds: float = math.nan
    brs_cpu_seconds: float = math.nan
    #: Backward steps of eq. (14) computed (N, or fewer where the chain emptied), and the
    #: recursion's wall time per step: the quantity the growth exponents are fitted to.
    steps: int = 0
    brs_seconds_per_step: float = math.nan
    emptied_at: float = math.nan
    controller_ms_median: float = math.nan
    controller_linprog_ms_median: float = math.nan
    rss_before_brs_mb: float = math.nan
    brs_rss_growth_mb: float = math.nan
    peak_rss_brs_mb: float = math.nan
    peak_rss_mb: float = math.nan
    lambda0_contains_x0: bool | None = None
    inscribed_radius_lambda0: float = math.nan
    complexity_lambda0: str = ""
    setup_seconds: float = math.nan
    error: str = ""


def _rss_mb() -> float:
    import psutil

    return psutil.Process().memory_info().rss / 2**20


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _worker(request: RunRequest, conn: Any, memory_cap_gb: float) -> None:
    """Measure one run and send its results through ``conn``: a ``("brs", dict)`` message after
    the recursion, then ``("controller", dict)``, or ``("error", dict)`` for an exception."""
    from .bench import bench_controller
    from .errors import EmptyBackwardSetError
    from .recursion import backward_recursion
    from .run import backward_options, make_backend
    from .study import address_space_cap

    stage = "setup"
    try:
        with address_space_cap(int(memory_cap_gb * 2**30)):
            t0 = time.perf_counter()
            study, problem = chain_problem(request.n, request.N)
            backend = make_backend(study, request.backend)
            setup = time.perf_counter() - t0
            stage = "brs"
            before = _rss_mb()
            w0, c0 = time.perf_counter(), time.process_time()
            try:
                result = backward_recursion(problem, backend, backward_options(study, False))
            except EmptyBackwardSetError as exc:  # the steps done are measured; the chain is lost
                wall, cpu, k = time.perf_counter() - w0, time.process_time() - c0, exc.step
                conn.send(("emptied", {"brs_seconds": wall, "brs_cpu_seconds": cpu, "setup_seconds": setup,
                                       "steps": request.N - k, "brs_seconds_per_step": wall / (request.N - k),
                                       "emptied_at": k, "peak_rss_mb": _peak_rss_mb(),
                                       "error": f"{type(exc).__name__}: {str(exc).split('. ')[0]}"}))
                return
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            x0 = problem.traj.x[0]
            peak = _peak_rss_mb()
            conn.send(("brs", {"brs_seconds": wall, "brs_cpu_seconds": cpu, "setup_seconds": setup,
                               "steps": request.N, "brs_seconds_per_step": wall / request.N,
                               "rss_before_brs_mb": before, "peak_rss_brs_mb": peak,
                               "brs_rss_growth_mb": peak - before,
                               "lambda0_contains_x0": bool(backend.contains(result.sets[0], x0)),
                               "inscribed_radius_lambda0": float(backend.inscribed_radius(result.sets[0], x0)),
                               "complexity_lambda0": ", ".join(f"{k} {v}" for k, v in
                                                               backend.complexity(result.sets[0]).items())}))
            stage = "controller"
            m = bench_controller(result, study, CONTROLLER_STEPS, small_batch=None)
            conn.send(("controller", {"controller_ms_median": m.seconds,
                                      "controller_linprog_ms_median": m.baseline_seconds or math.nan,
                                      "peak_rss_mb": _peak_rss_mb()}))
    except MemoryError:
        conn.send(("error", {"error": f"MemoryError in {stage}: over the {memory_cap_gb:g} GiB cap"}))
    except Exception as exc:  # every failure is a row of the table, with its stage
        conn.send(("error", {"error": f"{type(exc).__name__} in {stage}: {exc}"}))
    finally:
        conn.close()


def measure(request: RunRequest, cap_seconds: float, context: Any,
            memory_cap_gb: float = MEMORY_CAP_GB) -> RunRow:
    """Run ``request`` in a fresh worker of ``context``; kill it at ``cap_seconds``."""
    row = RunRow(request.sweep, request.backend, request.n, request.N)
    parent, child = context.Pipe(duplex=False)
    proc = context.Process(target=_worker, args=(request, child, memory_cap_gb), daemon=True)
    deadline = time.perf_counter() + cap_seconds
    proc.start()
    child.close()
    stage = "brs"
    try:
        while True:
            left = deadline - time.perf_counter()
            if left <= 0 or not parent.poll(left):
                row.status = "time cap"
                row.error = f"over the {cap_seconds:g} s cap in the {stage} (killed)"
                break
            try:
                kind, values = parent.recv()
            except EOFError:
                row.status, row.error = "error", f"the worker died in the {stage} (exit code {proc.exitcode})"
                break
            for key, value in values.items():
                setattr(row, key, value)
            if kind == "error":
                row.status = "error"
                break
            if kind == "emptied":
                row.status = EMPTIED
                break
            if kind == "brs":
                stage = "controller"
                row.status = "brs only"
            if kind == "controller":
                row.status = "ok" if row.lambda0_contains_x0 else "x~_0 not in Lambda_0"
                break
    finally:
        if proc.is_alive():
            proc.kill()
        proc.join()
        parent.close()
    return row


# ---------------------------------------------------------------------------------------------
# Sweeps and fits
# ---------------------------------------------------------------------------------------------


def fit_exponent(sizes: Sequence[float], values: Sequence[float]) -> tuple[float, float]:
    """(p, c) of the least-squares fit log(value) = p log(size) + c; NaNs if fewer than two
    distinct sizes."""
    s, v = np.log(np.asarray(sizes, float)), np.log(np.asarray(values, float))
    if len(np.unique(s)) < 2:
        return math.nan, math.nan
    p, c = np.polyfit(s, v, 1)
    return float(p), float(c)


def local_exponents(sizes: Sequence[float], values: Sequence[float]) -> np.ndarray:
    """Slopes of log(value) against log(size) between neighbouring sizes (sorted)."""
    order = np.argsort(sizes)
    s, v = np.log(np.asarray(sizes, float)[order]), np.log(np.asarray(values, float)[order])
    return np.diff(v) / np.diff(s)


def _predicted_seconds(done: list[tuple[int, float]], size: int) -> float:
    """The recursion's seconds at ``size`` from a backend's completed runs of a sweep: the
    largest run scaled by the power law fitted to them, its exponent raised to at least 1
    (from one run: linear)."""
    if not done:
        return 0.0
    sizes, secs = zip(*done)
    p, _ = fit_exponent(sizes, secs)
    return secs[-1] * (size / sizes[-1]) ** (1.0 if math.isnan(p) else max(p, 1.0))


def run_sweep(sweep: str, backends: Sequence[str], sizes: Sequence[int], fixed: int, cap_seconds: float,
              context: Any, progress: bool = True) -> list[RunRow]:
    """One sweep (over n at N = ``fixed``, or over N at n = ``fixed``) of every backend, up to
    the first size that exceeded the cap or is predicted to."""
    rows = []
    for backend in backends:
        done: list[tuple[int, float]] = []
        stop = ""
        for size in sorted(sizes):
            n, N = (size, fixed) if sweep == SWEEP_N else (fixed, size)
            if not stop:
                predicted = _predicted_seconds(done, size)
                if predicted > cap_seconds:
                    stop = f"not run: predicted {predicted:.3g} s from the smaller runs > the {cap_seconds:g} s cap"
            if stop:
                rows.append(RunRow(sweep, backend, n, N, status="skipped", error=stop))
                continue
            row = measure(RunRequest(sweep, backend, n, N), cap_seconds, context)
            rows.append(row)
            if progress:
                print(f"[scaling] {backend} n={n} N={N}: {row.status}, BRS {row.brs_seconds:.3g} s, controller "
                      f"{row.controller_ms_median:.3g} ms, peak {row.peak_rss_mb:.0f} MB {row.error}", flush=True)
            if row.status in MEASURED:
                done.append((size, row.brs_seconds_per_step * N))
            elif row.status == "time cap":
                stop = f"not run: the run at {sweep} = {size} exceeded the {cap_seconds:g} s cap"
            else:
                stop = f"not run: the run at {sweep} = {size} failed"
    return rows


def exponents_table(table: "pd.DataFrame") -> "pd.DataFrame":
    """Per sweep and backend: the fitted exponents of BRS seconds and controller milliseconds,
    the largest local exponent of BRS seconds, and the sizes the fit covers."""
    import pandas as pd

    out = []
    for (sweep, backend), group in table.groupby(["sweep", "backend"], sort=False):
        ok = group[group.status == "ok"]
        timed = group[group.status.isin(MEASURED)]
        sizes, ok_sizes = timed[sweep].to_numpy(), ok[sweep].to_numpy()
        # over n: seconds per backward step (the runs whose chain emptied count with the steps
        # they computed); over N: the recursion's seconds
        per = timed.brs_seconds_per_step if sweep == SWEEP_N else timed.brs_seconds_per_step * timed.N
        brs, _ = fit_exponent(sizes, per) if len(timed) else (math.nan, math.nan)
        ctl, _ = fit_exponent(ok_sizes, ok.controller_ms_median) if len(ok) else (math.nan, math.nan)
        mem, _ = fit_exponent(sizes, timed.peak_rss_mb) if len(timed) else (math.nan, math.nan)
        local = local_exponents(sizes, per.to_numpy()) if len(timed) > 1 else np.array([])
        out.append({"sweep": f"vs {sweep}", "backend": backend, "runs_fitted": len(timed),
                    "sizes": ", ".join(str(int(s)) for s in sorted(sizes)),
                    "emptied": ", ".join(str(int(s)) for s in sorted(group[group.status == EMPTIED][sweep])),
                    "brs_exponent": brs, "brs_max_local_exponent": local.max() if local.size else math.nan,
                    "controller_exponent": ctl, "peak_rss_exponent": mem})
    return pd.DataFrame(out)


# ---------------------------------------------------------------------------------------------
# The page
# ---------------------------------------------------------------------------------------------


@dataclass
class ScalingConfig:
    """What one run of the benchmark measures."""

    backends: tuple[str, ...] = BACKENDS
    dimensions: tuple[int, ...] = DIMENSIONS
    horizons: tuple[int, ...] = HORIZONS
    fixed_n: int = FIXED_N
    fixed_horizon: int = FIXED_HORIZON
    cap_seconds: float = RUN_CAP
    quick: bool = False

    @classmethod
    def quick_grid(cls) -> "ScalingConfig":
        return cls(QUICK_BACKENDS, QUICK_DIMENSIONS, QUICK_HORIZONS, QUICK_FIXED_N, QUICK_FIXED_HORIZON,
                   QUICK_RUN_CAP, True)


def worker_context() -> Any:
    """A fork-server context with the toolkit preloaded (a clean, cheap process per run), one
    BLAS thread per worker as the command line sets it."""
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(["setreps.bench_scaling", "setreps.bench", "setreps.recursion"])
    return context


class _Discard:
    """A pipe end that drops what the warm-up run sends."""

    def send(self, message: Any) -> None:
        pass

    def close(self) -> None:
        pass


def warm_up(backends: Sequence[str]) -> None:
    """Run each backend once on the smallest member (n = 2, N = 20) in this process, so that
    Numba compiles the kernels it uses (and caches them on disk, where the workers load them)
    before any run is timed: a fresh machine's compilation is not the cost being measured."""
    for backend in backends:
        _worker(RunRequest(SWEEP_N, backend, 2, 20), _Discard(), MEMORY_CAP_GB)


def run_scaling(config: ScalingConfig, progress: bool = True) -> "pd.DataFrame":
    """Both sweeps, after ``warm_up``; one row per (sweep, backend, size)."""
    import pandas as pd

    warm_up(config.backends)
    context = worker_context()
    rows = run_sweep(SWEEP_N, config.backends, config.dimensions, config.fixed_horizon, config.cap_seconds,
                     context, progress)
    rows += run_sweep(SWEEP_HORIZON, config.backends, config.horizons, config.fixed_n, config.cap_seconds,
                      context, progress)
    return pd.DataFrame([asdict(r) for r in rows])


def git_commit() -> str:
    """``git rev-parse --short HEAD`` of the repository this module is in."""
    root = Path(__file__).resolve().parent.parent
    try:
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 else "unknown"


def plot_scaling(table: "pd.DataFrame", path: Path) -> None:
    """Log-log BRS seconds against n and against N, one line per backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, sweep, label in ((axes[0], SWEEP_N, "state dimension n"), (axes[1], SWEEP_HORIZON, "horizon N")):
        part = table[(table.sweep == sweep) & table.status.isin(MEASURED)]
        fixed = (f"N = {int(table[table.sweep == sweep].N.iloc[0])}" if sweep == SWEEP_N
                 else f"n = {int(table[table.sweep == sweep].n.iloc[0])}") if (table.sweep == sweep).any() else ""
        for backend, group in part.groupby("backend", sort=False):
            group = group.sort_values(sweep)
            ms = 1e3 * group.brs_seconds_per_step
            p, _ = fit_exponent(group[sweep], ms)
            tag = f" (slope {p:.2f})" if not math.isnan(p) else ""
            line, = ax.loglog(group[sweep], ms, "o-", label=f"{backend}{tag}")
            emptied = group.status == EMPTIED
            ax.loglog(group[sweep][emptied], ms[emptied], "x", color=line.get_color(), markersize=9)
        ax.set_xlabel(label)
        ax.set_ylabel("backward recursion per step [ms]")
        ax.set_title(f"BRS time per step against {label} ({fixed}; x: chain emptied)", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


TABLE_COLUMNS = ["backend", "n", "N", "status", "steps", "brs_seconds", "brs_cpu_seconds", "brs_seconds_per_step",
                 "controller_ms_median",
                 "controller_linprog_ms_median", "peak_rss_mb", "brs_rss_growth_mb", "lambda0_contains_x0",
                 "inscribed_radius_lambda0", "complexity_lambda0", "error"]


def scaling_markdown(table: "pd.DataFrame", exponents: "pd.DataFrame", config: ScalingConfig, command: str,
                     commit: str, date: str, image: str) -> str:
    """The results page: the family, the settings, the exponents and both sweeps' rows."""
    def md(frame: "pd.DataFrame") -> str:
        return frame.to_markdown(index=False, floatfmt=".4g")

    sweeps = []
    for sweep, title in ((SWEEP_N, f"Against the state dimension n (N = {config.fixed_horizon})"),
                         (SWEEP_HORIZON, f"Against the horizon N (n = {config.fixed_n})")):
        part = table[table.sweep == sweep].assign(
            error=lambda t: t.error.str.replace("\n", " ").str.replace("|", "/"))
        sweeps.append(f"### {title}\n\n{md(part[TABLE_COLUMNS])}\n")
    return (
        f"# Scaling of the backward recursion with n and N\n\n"
        f"Date: {date}. Made by `{command}` on commit `{commit}`; the rows are in "
        f"`scaling.csv`, the fits in `scaling_exponents.csv`.\n\n"
        "The family: a diffusively coupled chain of n nonlinear cells with one input each, "
        f"x_i+ = x_i + tau (-a sin x_i + c (x_(i-1) - 2 x_i + x_(i+1)) + b u_i), tau = {TAU:g}, "
        f"a = {SIN_GAIN:g}, c = {COUPLING:g}, b = {INPUT_GAIN:g}; nominal input "
        f"{INPUT_AMPLITUDE:g} sin(2 pi k / {INPUT_PERIOD} + i pi / n) sent through f from x~_0 = 0 "
        f"(eq. (2) exact); Xo = [-{OPERATING_RADIUS:g}, {OPERATING_RADIUS:g}]^n, one unsafe slab "
        f"x_1 in [{UNSAFE_X1[0]:g}, {UNSAFE_X1[1]:g}], Xt = x~_N + [-{TARGET_RADIUS:g}, {TARGET_RADIUS:g}]^n, "
        f"U = [-1, 1]^n, W = [-{DISTURBANCE:g}, {DISTURBANCE:g}]^n; alpha = 0.99, epsilon = 0.2, "
        "order 30, N_sc,max = 1000, delta_sc = 0.7 on the states. Backend options: constrained "
        f"zonotope with the inner reduction to {CZ_GENERATORS_PER_N} n generators and "
        f"{CZ_CONSTRAINTS_PER_N} n constraints and `recondition = \"{CZ_RECONDITION}\"` "
        "([operators.md](../operators.md#cz-conditioning)), H-polytope with the inner cap of "
        f"{HPOLYTOPE_CAP['max_facets']} facets / {HPOLYTOPE_CAP['max_vertices']} vertices, the others "
        "as the toolkit defines them.\n\n"
        "Each run is a fresh process (a fork server), killed at "
        f"{config.cap_seconds:g} s for the recursion and the controller together, with a "
        f"{MEMORY_CAP_GB:g} GiB address-space cap. brs_seconds: the backward recursion of Theorem 8 "
        "with Algorithm 1 (wall clock; CPU beside it). controller_ms_median: the tracking "
        f"controller of eq. (15) (affine relaxation, min ||u||_inf), median over {CONTROLLER_STEPS} "
        f"random steps k x {CONTROLLER_STATES} states of Lambda_k, the step's solver built before "
        "the calls are timed (`setreps.bench.bench_controller`), with the same LPs by scipy's "
        "`linprog` beside it where the solver is an LP. peak_rss_mb: the worker's resident "
        "high-water mark (interpreter and imports included); brs_rss_growth_mb: the recursion's "
        "share (high-water mark after it less the resident size before it). A run whose chain "
        f"empties (status `{EMPTIED}`: EmptyBackwardSetError, a loss of the backend or the system, "
        "not a cost) is timed over the `steps` it computed and has no controller figure; the "
        "sweep goes on past it. A backend is not run "
        "at the sizes after a run that exceeded the cap or failed otherwise, nor where the power law fitted "
        "to its smaller runs predicts more than the cap; those rows say so. The machine is a "
        "shared 2-core container with other jobs beside it: read the exponents, not the third "
        "digit.\n\n"
        "## Growth exponents\n\n"
        "Least squares of log(time) on log(size) over each backend's timed runs (against n: "
        "the recursion's seconds per backward step, so that a chain that emptied counts with the "
        "steps it computed; against N: seconds per step times N; `emptied` lists the sizes whose "
        "chain emptied). brs_max_local_exponent: the steepest slope between neighbouring sizes; a "
        "local exponent that keeps growing would mean faster than polynomial growth.\n\n"
        f"{md(exponents)}\n\n"
        f"![scaling]({image})\n\n"
        "## Runs\n\n" + "\n".join(sweeps))


def write_scaling(config: ScalingConfig, out: str | Path, command: str, date: str,
                  progress: bool = True) -> tuple["pd.DataFrame", "pd.DataFrame", Path]:
    """Run the sweeps; write ``scaling.csv``, ``scaling_exponents.csv``, ``scaling.png`` and
    ``scaling.md`` to ``out``. Returns (rows, exponents, the page's path)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    commit = git_commit()
    table = run_scaling(config, progress)
    exponents = exponents_table(table)
    table.to_csv(out / "scaling.csv", index=False)
    exponents.to_csv(out / "scaling_exponents.csv", index=False)
    plot_scaling(table, out / "scaling.png")
    page = out / "scaling.md"
    page.write_text(scaling_markdown(table, exponents, config, command, commit, date, "scaling.png"))
    return table, exponents, page


# ---------------------------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------------------------


def _ints(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if any(v < 1 for v in values):
        raise argparse.ArgumentTypeError(f"sizes must be >= 1, got {text!r}")
    return values


def _names(text: str) -> tuple[str, ...]:
    return tuple(v.strip() for v in text.split(",") if v.strip())


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The scaling benchmark's options (``--scaling`` and ``--scaling-*``). The parser is
    expected to have ``--quick`` (a store_true flag) already: with it, the small grid."""
    parser.add_argument("--scaling", action="store_true",
                        help="instead: BRS seconds, controller ms and peak memory against n and N, per backend")
    parser.add_argument("--scaling-out", default="docs/results", metavar="DIR",
                        help="--scaling: where scaling.md/.csv/.png go (default docs/results)")
    parser.add_argument("--scaling-date", default=time.strftime("%Y-%m-%d"),
                        help="--scaling: the date the page carries (default today)")
    parser.add_argument("--scaling-cap", type=float, metavar="SECONDS",
                        help=f"--scaling: per-run cap (default {RUN_CAP:g}, with --quick {QUICK_RUN_CAP:g})")
    parser.add_argument("--scaling-backends", type=_names, metavar="A,B",
                        help=f"--scaling: backends (default {','.join(BACKENDS)})")
    parser.add_argument("--scaling-n", type=_ints, metavar="N1,N2",
                        help=f"--scaling: state dimensions (default {','.join(map(str, DIMENSIONS))})")
    parser.add_argument("--scaling-horizons", type=_ints, metavar="N1,N2",
                        help=f"--scaling: horizons (default {','.join(map(str, HORIZONS))})")
    parser.add_argument("--scaling-fixed-n", type=int, metavar="N",
                        help=f"--scaling: the n of the horizon sweep (default {FIXED_N})")
    parser.add_argument("--scaling-fixed-horizon", type=int, metavar="N",
                        help=f"--scaling: the N of the dimension sweep (default {FIXED_HORIZON})")


def config_from_args(args: argparse.Namespace) -> ScalingConfig:
    """The grid: the full or quick one, with the ``--scaling-*`` values in place of its own."""
    base = ScalingConfig.quick_grid() if args.quick else ScalingConfig()
    pick = lambda value, default: default if value is None else value  # noqa: E731
    return ScalingConfig(pick(args.scaling_backends, base.backends), pick(args.scaling_n, base.dimensions),
                         pick(args.scaling_horizons, base.horizons), pick(args.scaling_fixed_n, base.fixed_n),
                         pick(args.scaling_fixed_horizon, base.fixed_horizon),
                         pick(args.scaling_cap, base.cap_seconds), base.quick)


def command_line(config: ScalingConfig) -> str:
    """The command that remakes ``config``'s page."""
    default = ScalingConfig.quick_grid() if config.quick else ScalingConfig()
    words = ["setreps bench --scaling"] + (["--quick"] if config.quick else [])
    for flag, attr in (("--scaling-backends", "backends"), ("--scaling-n", "dimensions"),
                       ("--scaling-horizons", "horizons")):
        if getattr(config, attr) != getattr(default, attr):
            words.append(f"{flag} {','.join(map(str, getattr(config, attr)))}")
    for flag, attr in (("--scaling-fixed-n", "fixed_n"), ("--scaling-fixed-horizon", "fixed_horizon"),
                       ("--scaling-cap", "cap_seconds")):
        if getattr(config, attr) != getattr(default, attr):
            words.append(f"{flag} {getattr(config, attr):g}")
    return " ".join(words)


def run_from_args(args: argparse.Namespace) -> int:
    """``setreps bench --scaling``: run, write the page, print the exponents; 0 if every run
    that was made completed (time caps and predicted skips included), 1 if one failed."""
    config = config_from_args(args)
    unknown = set(config.backends) - set(BACKENDS)
    if unknown:
        print(f"setreps bench --scaling: unknown backend(s) {sorted(unknown)}; known: {list(BACKENDS)}")
        return 2
    table, exponents, page = write_scaling(config, args.scaling_out, command_line(config), args.scaling_date)
    print(exponents.to_string(index=False, float_format=lambda v: f"{v:.3g}"))
    print(f"saved to {page}")
    return 1 if (table.status == "error").any() or (table.status == "x~_0 not in Lambda_0").any() else 0


def main(argv: list[str] | None = None) -> int:
    """``setreps bench --scaling [--quick] [--scaling-* ...]`` as a function (``argv`` without
    the ``--scaling`` flag, which it accepts and ignores)."""
    parser = argparse.ArgumentParser(prog="setreps bench --scaling", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the small grid (n in {2, 4}, N in {20, 40}, "
                                                             "zonotope and box)")
    add_arguments(parser)
    return run_from_args(parser.parse_args(argv))
