"""One study on one backend, end to end: nominal -> tubes -> Theorem 8 -> controller ->
rollouts, with its outputs (``summary.json``, ``steps.csv``, ``figure.png``, ``sets.npz``).

``run_study`` is what ``setreps run`` calls; everything it writes is also in the returned
``RunResult``.
"""

from __future__ import annotations

import json
import platform
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pandas as pd

from .backend import SetBackend
from .controllability import controllability_report
from .controller import TrackingController
from .errors import ComputationError, ContractError, EmptyBackwardSetError, StudyFileError
from .losses import LossReport, chain_losses, same_box_yardstick
from .memory import release_free_memory
from .problem import TrackingProblem, prepare_problem
from .recursion import BackwardOptions, BackwardResult, backward_recursion
from .registry import accepted_options, get_backend, load_class
from .simulate import RolloutReport, start_rollouts
from .studyfile import Study, load_study
from .trajectory import NominalTrajectory, load_nominal_file


@dataclass
class RunResult:
    """Everything one run produced; ``error`` is set (and later stages missing) if a stage
    failed with a ``ComputationError`` or a ``ContractError``."""

    study: Study
    backend: SetBackend
    problem: TrackingProblem
    result: BackwardResult | None
    controller: TrackingController | None
    report: RolloutReport | None
    summary: dict[str, Any]
    steps: pd.DataFrame
    error: ComputationError | ContractError | None = None
    files: dict[str, Path] = field(default_factory=dict)
    losses: LossReport | None = None  # the loss attribution (``setreps.losses``), if asked for


def load_nominal(study: Study, seed: int | None = None) -> NominalTrajectory:
    """The study's nominal trajectory: its file, or the planner with its seed."""
    nominal = study.nominal
    if "file" in nominal:
        return load_nominal_file(nominal["file"], study.spec,
                                 spec_from_file=nominal.get("spec_from_file", "check"))
    from .planning import plan_nominal

    return plan_nominal(study.system, study.spec, nominal["planner"],
                        seed=nominal.get("seed", 0) if seed is None else seed,
                        **nominal.get("planner_options", {}))


def build_problem(study: Study) -> TrackingProblem:
    """Validate the nominal trajectory against eq. (2), then tubes and linearization."""
    return prepare_problem(study.system, study.spec, load_nominal(study), float(study.backward["alpha"]))


def make_backend(study: Study, backend: str | SetBackend | type[SetBackend] | None = None,
                 **overrides: Any) -> SetBackend:
    """The backend with the study's options: shared ones from [backward] (epsilon, order)
    and its own [backends.NAME] table, then ``overrides``."""
    if isinstance(backend, SetBackend):
        return get_backend(backend)
    name = "zonotope" if backend is None else backend
    cls = load_class(name) if isinstance(name, str) else name
    opts = accepted_options(cls, study.backward, study.backend_options(cls.name))
    return get_backend(cls, **{**opts, **overrides})


def backward_options(study: Study, progress: bool | None = None) -> BackwardOptions:
    b = study.backward
    limit = b.get("time_limit")
    return BackwardOptions(nsc_max=int(b["nsc_max"]), delta_sc=b.get("delta_sc"), progress=progress,
                           time_limit=None if limit is None else float(limit))


def measured(what: str, fn: Callable[..., float | None], *args: Any) -> tuple[float, str]:
    """A diagnostic measurement of a computed set (an exact inscribed radius, a volume):
    (value, "") or, if its own LP fails, (NaN, the reason). A measurement never discards the
    result it measures; a value the backend does not offer (None) is NaN with no reason."""
    try:
        value = fn(*args)
    except ComputationError as exc:
        return float("nan"), f"{what}: {type(exc).__name__}: {exc}"
    return (float("nan") if value is None else float(value)), ""


def steps_table(result: BackwardResult) -> pd.DataFrame:
    """One row per k = 0..N: Algorithm 1's choice, sizes, complexity, seconds. A failed
    measurement is NaN with its reason in ``measurement_error``."""
    backend, problem = result.backend, result.problem
    n, m = problem.system.n, problem.system.m
    rows = []
    for k, s in enumerate(result.sets):
        if s is None:  # a partial chain (the recursion stopped above k)
            continue
        row: dict[str, Any] = {"k": k}
        rec = result.steps[k] if k < result.N else None
        x = problem.traj.x[k]
        hull = backend.interval_hull(s)
        row["size"] = rec.size if rec else backend.size(s)
        row["size_reduced"] = backend.size(s)  # of Lambda_k itself (after OrderReduction)
        row["inscribed_radius"], why = measured("inscribed radius", backend.inscribed_radius, s, x)
        row["inscribed_radius_exact"], why_exact = measured(
            "exact inscribed radius", backend.exact_inscribed_radius, s, x)
        row["measurement_error"] = "; ".join(w for w in (why, why_exact) if w)
        for i in range(n):
            row[f"hull_radius_{i + 1}"] = float(max(hull.hi[i] - x[i], x[i] - hull.lo[i]))
        for key, value in backend.complexity(s).items():
            row[key] = value
        if rec:
            for key, value in rec.complexity_unreduced.items():
                row[f"{key}_unreduced"] = value
            row["candidate"] = rec.candidate
            row["candidates_evaluated"] = rec.candidates_evaluated
            row["candidates_failed"] = rec.candidates_failed
            row["seconds"] = rec.seconds
        rx = rec.rx if rec else problem.tubes.x_radius[k]
        for i in range(n):
            row[f"rx_{i + 1}"] = rx[i]
        for j in range(m):
            row[f"ru_{j + 1}"] = rec.ru[j] if rec else np.nan
        for i in range(n):
            row[f"w_bar_{i + 1}"] = rec.w_bar[i] if rec else np.nan
        rows.append(row)
    return pd.DataFrame(rows)


def versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for pkg in ("setreps", "numpy", "scipy", "sympy", "highspy", "cvxpy", "pandas"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "missing"
    return out


def _measure_steps(result: BackwardResult, summary: dict[str, Any]) -> pd.DataFrame:
    """``steps_table(result)``, its failed measurements added to ``summary["measurement_errors"]``."""
    steps = steps_table(result)
    failed = [f"k={k}: {e}" for k, e in zip(steps["k"], steps["measurement_error"]) if e]
    if failed:
        summary["measurement_errors"] = summary.get("measurement_errors", []) + failed
    return steps


def run_study(study: Study | str | Path, backend: str | SetBackend | None = None, *,
              rollouts_count: int | None = None, seed: int | None = None,
              out: str | Path | None = None, progress: bool | None = None,
              on_error: str = "raise", figure: bool = True,
              backend_options: dict[str, Any] | None = None, losses: bool = False,
              losses_every: int = 1, losses_yardstick: str | None = None, workers: int = 1,
              time_limit: float | None = None) -> RunResult:
    """Run a study on one backend; write the outputs to ``out`` if given.

    ``on_error="record"`` turns a ``ComputationError`` (an empty backward set, a controller
    failure) or a ``ContractError`` (a backend that breaks its contract mid-run) into
    ``RunResult.error``; ``"raise"`` re-raises it. Either way the outputs computed so far are
    written first: for a recursion that stopped at step k, steps.csv holds k+1..N and
    summary.json the BRS seconds, ``failed_step`` and the per-coordinate ``diagnosis``.
    ``workers`` processes run the rollouts while this process measures the steps table
    (``setreps.simulate.start_rollouts``: the same rollouts with any number). ``time_limit``
    (seconds, else the study's ``[backward] time_limit``) interrupts the recursion in the step
    during which it passes: a ``TimeLimitError``, recorded as above.
    """
    if on_error not in ("raise", "record"):
        raise StudyFileError(f"on_error must be 'raise' or 'record', got {on_error!r}")
    study = study if isinstance(study, Study) else load_study(study)
    if time_limit is not None:
        study = study.with_backward(time_limit=time_limit)
    be = make_backend(study, backend, **(backend_options or {}))
    problem = build_problem(study)
    sim = study.simulation
    count = int(sim["rollouts"] if rollouts_count is None else rollouts_count)
    seed = int(sim["seed"] if seed is None else seed)
    summary: dict[str, Any] = {
        "study": study.name, "study_path": str(study.path) if study.path else None,
        "backend": be.name, "backend_params": be.params, "N": problem.N,
        "n": problem.system.n, "m": problem.system.m, "tubes_seconds": problem.tubes_seconds,
        "controller": dict(study.controller), "seed": seed, "versions": versions(),
        "machine": f"{platform.machine()} {platform.system()} ({platform.node()})",
    }
    # the limits of the method, before the recursion (setreps.controllability)
    summary["controllability"] = controllability_report(problem)
    result = controller = report = None
    steps = pd.DataFrame()
    error: ComputationError | ContractError | None = None
    try:
        t0 = time.perf_counter()
        result = backward_recursion(problem, be, backward_options(study, progress))
        summary["brs_seconds"] = time.perf_counter() - t0
        summary["candidates_failed"] = sum(rec.candidates_failed for rec in result.steps)
        x0 = problem.traj.x[0]
        summary["lambda0_contains_x0"] = bool(be.contains(result.sets[0], x0))
        summary["size_lambda0"] = float(be.size(result.sets[0]))
        summary["inscribed_radius_lambda0"] = float(be.inscribed_radius(result.sets[0], x0))
        exact, why = measured("exact inscribed radius of Lambda_0", be.exact_inscribed_radius,
                              result.sets[0], x0)
        summary["inscribed_radius_exact_lambda0"] = None if np.isnan(exact) else exact
        if why:
            summary["measurement_errors"] = [why]
        ctl = study.controller
        controller = TrackingController(result, ctl["relaxation"], ctl["objective"], ctl["input_set"])
        with start_rollouts(controller, count, seed=seed, modes=tuple(sim["disturbances"]),
                            initial=sim["initial"], workers=workers) as job:
            steps = _measure_steps(result, summary)  # while the rollout workers run
            if out is not None and figure:
                from . import plotting  # noqa: F401  (the figure's imports, while they run)
            report = job.report()
        summary.update(report.summary())
    except (ComputationError, ContractError) as exc:
        error = exc
        summary["error"] = f"{type(exc).__name__}: {exc}"
        summary.setdefault("lambda0_contains_x0", False)
        if exc.partial is not None:  # the recursion stopped at exc.step: what it had computed
            summary["brs_seconds"] = exc.partial.seconds
            summary["failed_step"] = exc.step
            steps = steps_table(exc.partial)
        elif result is not None and steps.empty:  # the controller or its rollouts failed
            steps = _measure_steps(result, summary)
        if isinstance(exc, EmptyBackwardSetError) and exc.diagnosis is not None:
            summary["diagnosis"] = exc.diagnosis
    summary["ok"] = bool(error is None and summary.get("lambda0_contains_x0") and report is not None
                         and summary["unsafe"] == 0 and summary["missed_target"] == 0
                         and summary["infeasible"] == 0)
    loss_report = None
    if losses and result is not None:
        loss_report = chain_losses(result, losses_every)
        summary["losses_seconds"] = loss_report.seconds
        if losses_yardstick is not None:
            t0 = time.perf_counter()
            loss_report.yardstick = same_box_yardstick(result, make_backend(study, losses_yardstick))
            summary["losses_yardstick_seconds"] = time.perf_counter() - t0
        summary["losses_every"] = losses_every
    run = RunResult(study, be, problem, result, controller, report, summary, steps, error, losses=loss_report)
    if out is not None:
        release_free_memory()  # the rollouts' freed LP models, before the figure's allocations
        write_outputs(run, Path(out), figure=figure)
    if error is not None and on_error == "raise":
        raise error
    return run


def write_outputs(run: RunResult, out: Path, *, figure: bool = True) -> None:
    """summary.json, steps.csv, sets.npz (every Lambda_k, serialized), figure.png and, with
    ``run.losses``, losses.csv, losses_summary.csv and losses.png."""
    out.mkdir(parents=True, exist_ok=True)
    run.files["summary"] = out / "summary.json"
    run.files["summary"].write_text(json.dumps(run.summary, indent=2, default=_json_default) + "\n")
    run.files["steps"] = out / "steps.csv"
    run.steps.to_csv(run.files["steps"], index=False)
    if run.result is not None:
        run.files["sets"] = out / "sets.npz"
        save_sets(run.result, run.files["sets"])
    from .plotting import pick_rollout

    shown = pick_rollout(run)
    if shown is not None:
        run.files["rollout"] = out / "rollout.npy"
        np.save(run.files["rollout"], shown)
    if run.losses is not None:
        from .losses import write_losses

        run.files.update(write_losses(run.losses, out, f"{run.study.name}: {run.backend.name}, loss per operator"))
    if figure:
        from .plotting import figure_run

        run.files["figure"] = out / "figure.png"
        figure_run(run, run.files["figure"])


def save_sets(result: BackwardResult, path: Path) -> None:
    """Every Lambda_k as the backend's arrays, keyed ``k{k}_{name}``, the eq. (15) targets Phi_k
    (``phi{k}_{name}``) and the chosen boxes, in an ``np.load``-able .npz written one array at
    a time (the targets are computed on demand, ``ControllerTargets``: they never all exist
    at once)."""
    be = result.backend

    def arrays():
        yield "backend", np.array(be.name)
        yield "N", np.array(result.N)
        for k, s in enumerate(result.sets):
            for key, value in be.to_arrays(s).items():
                yield f"k{k}_{key}", value
        for k in range(result.N):  # the controller targets of eq. (15)
            for key, value in be.to_arrays(result.phi[k]).items():
                yield f"phi{k}_{key}", value
        yield "rx", result.rx()
        yield "ru", result.ru()
        yield "w_bar", result.w_bar()
        yield "x_nominal", result.problem.traj.x
        yield "u_nominal", result.problem.traj.u

    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, allowZip64=True) as zf:
        for key, value in arrays():
            with zf.open(f"{key}.npy", "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asarray(value), allow_pickle=False)


def redraw_figure(run_dir: str | Path, path: str | Path, title: str | None = None):
    """Draw a run's figure again from its folder (sets.npz, rollout.npy, summary.json): no
    backward recursion is recomputed."""
    from .plotting import drawn_steps, figure_sets

    run_dir = Path(run_dir)
    summary = json.loads((run_dir / "summary.json").read_text())
    study = load_study(summary["study_path"])
    backend = make_backend(study, summary["backend"], **summary.get("backend_params", {}))
    problem = build_problem(study)
    sets = load_sets(backend, run_dir / "sets.npz")
    rollout = np.load(run_dir / "rollout.npy") if (run_dir / "rollout.npy").exists() else None
    dims = study.plot_dims
    return figure_sets(problem, dims, [backend.project(sets[k], dims) for k in drawn_steps(len(sets) - 1)], rollout,
                       title or f"{study.title}: {backend.name}", path)


def load_sets(backend: SetBackend, path: Path) -> list[Any]:
    """Inverse of ``save_sets``: the list Lambda_0..Lambda_N."""
    with np.load(path, allow_pickle=False) as data:
        N = int(data["N"])
        out = []
        for k in range(N + 1):
            prefix = f"k{k}_"
            out.append(backend.from_arrays({key[len(prefix):]: data[key] for key in data.files
                                            if key.startswith(prefix)}))
        return out


def _json_default(obj: Any) -> Any:
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    return str(obj)
