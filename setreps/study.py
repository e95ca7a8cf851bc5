"""The study runner: a study x a list of backends x an optional parameter grid, executed on any
``concurrent.futures.Executor`` (a local process pool by default, or a Dask cluster), with
tidy pandas tables of size and timing.

A comparison file (TOML)::

    name = "zono_vs_cz"
    study = "dubins.toml"            # relative to this file, or a built-in study name
    rollouts = 100
    seed = 0
    volume_every = 10                # exact / Monte Carlo volume at every 10th k (0: never)
    exact = "H-polytope (exact)"     # optional: the yardstick run of "fraction of exact"
    memory_limit_gb = 8              # optional: address-space cap of each run (default below)
    losses = true                    # optional: every run's loss attribution (docs/losses.md)

    [[runs]]
    label = "zonotope"
    backend = "zonotope"
    options = {reduction = "sum"}   # the backend's options
    study = "other.toml"             # optional: this run on another study (no fraction of exact then)

    [grid]                           # optional: every combination is a run of each entry
    "backward.epsilon" = [0.1, 0.2]
    "disturbance_scale" = [0.5, 1.0]

Grid keys: ``backward.<key>``, ``controller.<key>``, ``simulation.<key>`` (a study table's
entry), ``backend.<option>`` (an option of every backend in the run list that declares it)
and ``disturbance_scale`` (W scaled about 0).

Each run writes its own folder (summary.json, steps.csv, sets.npz, figure.png). The
comparison writes ``runs.csv/.md`` (one row per run, failures included with their error),
``steps.csv/.md`` (one row per run and k) and ``manifest.json`` (versions, git revision,
seed, machine, inputs); with ``losses = true`` also ``losses.csv`` (every run's per-operator
summary of ``setreps.losses``) and ``losses.md`` (those summaries side by side, one column per run).

"Fraction of exact" (Section IV-C-1: polytopes evaluate eq. (9) exactly): every run's exact
inscribed-box radius of Lambda_k about x~_k, and its volume where measured, divided by the
yardstick run's at the same k and grid point. The yardstick is the run labelled ``exact``, by
default the first run without options whose backend is exact on every operator of eq. (13)
(the H-polytope backend).

A run that exhausts its memory cap (default: 80 % of the machine's memory over its CPU count)
is a row with a MemoryError instead of a machine brought down by the kernel's OOM killer; a
worker process that dies all the same (a crash in a C extension) is a row with that error, and
the runs that were waiting in the broken pool are run again, each in a fresh process.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import platform
import resource
import subprocess
import time
import tomllib
import traceback
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np
import pandas as pd

from .errors import ComputationError, InputError, SetrepsError, StudyFileError
from .studyfile import Study, load_study, resolve_study_path

COMPARISON_KEYS = {"name", "title", "description", "study", "rollouts", "seed", "volume_every",
                   "volume_samples", "runs", "grid", "exact", "memory_limit_gb", "losses", "time_limit"}
RUN_KEYS = {"label", "backend", "options", "study", "time_limit"}


@dataclass(frozen=True)
class RunSpec:
    """One run of a comparison: picklable, so it can travel to any executor's worker."""

    run_id: str
    label: str
    study_path: str
    backend: str
    options: dict[str, Any]
    overrides: dict[str, Any]
    rollouts: int
    seed: int
    out: str
    volume_every: int
    volume_samples: int
    memory_limit_bytes: int | None = None
    losses: bool = False
    time_limit: float | None = None  # seconds of the backward recursion (``run_study``)


@dataclass
class Comparison:
    name: str
    title: str
    study_path: Path
    runs: list[dict[str, Any]]
    grid: dict[str, list[Any]]
    rollouts: int
    seed: int
    volume_every: int
    volume_samples: int
    exact: str | None = None
    memory_limit_gb: float | None = None
    losses: bool = False
    time_limit: float | None = None
    path: Path | None = None
    raw: dict[str, Any] = field(default_factory=dict)

    def specs(self, out: Path) -> list[RunSpec]:
        keys = sorted(self.grid)
        combos = list(itertools.product(*(self.grid[k] for k in keys))) or [()]
        specs: list[RunSpec] = []
        for entry, combo in itertools.product(self.runs, combos):
            overrides = dict(zip(keys, combo))
            suffix = "".join(f"_{k.split('.')[-1]}={v}" for k, v in overrides.items())
            run_id = f"{len(specs):03d}_{_slug(entry['label'])}{_slug(suffix)}"
            specs.append(RunSpec(run_id, entry["label"], str(entry.get("study_path", self.study_path)),
                                 entry["backend"], dict(entry.get("options", {})), overrides, self.rollouts, self.seed,
                                 str(out / "runs" / run_id), self.volume_every, self.volume_samples,
                                 int(self.memory_limit_gb * 2**30) if self.memory_limit_gb else None,
                                 self.losses, entry.get("time_limit", self.time_limit)))
        return specs


def _slug(text: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_=." else "_" for ch in text)


def load_comparison(path: str | Path) -> Comparison:
    """Read and validate a comparison file."""
    path = Path(path).resolve()
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise StudyFileError(f"cannot read comparison file {path}: {exc}") from None
    unknown = set(data) - COMPARISON_KEYS
    if unknown:
        raise StudyFileError(f"{path.name}: unknown key(s) {sorted(unknown)}; known: {sorted(COMPARISON_KEYS)}")
    for key in ("name", "study", "runs"):
        if key not in data:
            raise StudyFileError(f"{path.name}: needs the key {key!r}")
    runs = data["runs"]
    if not isinstance(runs, list) or not runs:
        raise StudyFileError(f"{path.name}: 'runs' must be a non-empty array of tables")
    for i, entry in enumerate(runs):
        bad = set(entry) - RUN_KEYS
        if bad or "backend" not in entry:
            raise StudyFileError(f"{path.name}: runs[{i}] needs 'backend' and allows only {sorted(RUN_KEYS)}")
        entry.setdefault("label", entry["backend"])
    grid = data.get("grid", {})
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise StudyFileError(f"{path.name}: grid {key!r} must be a non-empty list")
        head = key.split(".")[0]
        if key != "disturbance_scale" and head not in ("backward", "controller", "simulation", "backend"):
            raise StudyFileError(f"{path.name}: grid key {key!r} is not backward.*, controller.*, "
                                 "simulation.*, backend.* or disturbance_scale")
    labels = [entry["label"] for entry in runs]
    if len(set(labels)) != len(labels):
        raise StudyFileError(f"{path.name}: run labels must be distinct; got {labels}")

    def resolve(study: str) -> Path:
        return (path.parent / study) if (path.parent / study).exists() else resolve_study_path(study)

    study_path = resolve(data["study"])
    study_obj = load_study(study_path)  # validate early: a bad study fails before any run starts
    for entry in runs:
        if "study" in entry:  # a run on another study (a library of studies in one file)
            entry["study_path"] = resolve(entry["study"])
            load_study(entry["study_path"])
    one_study = all(entry.get("study_path", study_path) == study_path for entry in runs)
    if "exact" in data and not one_study:
        raise StudyFileError(f"{path.name}: 'exact' (fraction of exact) needs every run on the same study")
    exact = data.get("exact", _default_exact(runs, study_obj) if one_study else None)
    if exact is not None and exact not in labels:
        raise StudyFileError(f"{path.name}: exact = {exact!r} is not the label of a run; labels: {labels}")
    losses = data.get("losses", False)
    if not isinstance(losses, bool):
        raise StudyFileError(f"{path.name}: losses must be true or false, got {losses!r}")
    for where, table in [("the top level", data)] + [(f"runs[{i}]", entry) for i, entry in enumerate(runs)]:
        limit = table.get("time_limit")
        if limit is not None and (isinstance(limit, bool) or not isinstance(limit, (int, float)) or limit <= 0):
            raise StudyFileError(f"{path.name}: time_limit of {where} must be a positive number of seconds, "
                                 f"got {limit!r}")
    return Comparison(name=data["name"], title=data.get("title", data["name"]), study_path=Path(study_path),
                      runs=runs, grid=grid, rollouts=int(data.get("rollouts", 100)),
                      seed=int(data.get("seed", 0)), volume_every=int(data.get("volume_every", 0)),
                      volume_samples=int(data.get("volume_samples", 400)), exact=exact,
                      memory_limit_gb=_memory_limit_gb(data.get("memory_limit_gb"), path),
                      losses=losses, time_limit=data.get("time_limit"), path=path, raw=data)


#: Share of the machine's memory that the runs of a sweep may use together.
MEMORY_SHARE = 0.8


def _memory_limit_gb(value: Any, path: Path) -> float | None:
    """The per-run cap: as given (0 or false: none), else MEMORY_SHARE of the physical memory
    split over the CPUs (one run per CPU by default)."""
    if value is None:
        try:
            total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
        except (ValueError, OSError, AttributeError):  # pragma: no cover - not POSIX
            return None
        return MEMORY_SHARE * total / 2**30 / (os.cpu_count() or 1)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value < 0:
        raise StudyFileError(f"{path.name}: memory_limit_gb must be a non-negative number, got {value!r}")
    return float(value) or None


EXACT_PATH = ("from_box", "difference", "affine_map", "minkowski_sum", "intersect_box", "reduce")


def _default_exact(runs: list[dict[str, Any]], study: Study) -> str | None:
    """The first run whose backend, with the study's and the run's options, tags every operator
    of eq. (13) and its reduction exact (an H-polytope backend with a complexity cap does not)."""
    from .backend import Tag
    from .run import make_backend

    for entry in runs:
        try:
            backend = make_backend(study, entry["backend"], **entry.get("options", {}))
        except SetrepsError:
            continue  # an unknown backend or bad options fail their own run, with the error in the table
        if all(backend.tags.get(op) == Tag.EXACT for op in EXACT_PATH):
            return entry["label"]
    return None


def add_fraction_of_exact(runs: pd.DataFrame, steps: pd.DataFrame, exact: str | None) -> None:
    """Columns ``fraction_of_exact_radius`` (and ``fraction_of_exact_volume`` where both
    volumes exist) in place: each run's value over the yardstick run's, per k in ``steps`` and
    at k = 0 in ``runs``."""
    if exact is None or runs.empty or steps.empty or "inscribed_radius_exact" not in steps:
        return
    keys = [c for c in steps.columns if c.startswith("param:")]
    cols = ["inscribed_radius_exact"] + (["volume"] if "volume" in steps else [])
    ref = steps.loc[steps["label"] == exact, keys + ["k"] + cols]
    ref = ref.rename(columns={c: f"_ref_{c}" for c in cols})
    merged = steps[keys + ["k", "run"] + cols].merge(ref, on=keys + ["k"], how="left")
    merged.index = steps.index
    steps["fraction_of_exact_radius"] = merged["inscribed_radius_exact"] / merged["_ref_inscribed_radius_exact"]
    if "volume" in cols:
        steps["fraction_of_exact_volume"] = merged["volume"] / merged["_ref_volume"]
    at0 = steps[steps["k"] == 0].set_index("run")
    for col in ("fraction_of_exact_radius", "fraction_of_exact_volume"):
        if col in at0:
            runs[col] = runs["run"].map(at0[col])


# ---------------------------------------------------------------------------------------------
# One run (executes in a worker process)
# ---------------------------------------------------------------------------------------------


def _apply_overrides(study, spec: RunSpec, backend_cls) -> dict[str, Any]:
    """Apply the grid values of ``spec`` to the study in place; return the backend options."""
    options = dict(spec.options)
    for key, value in spec.overrides.items():
        if key == "disturbance_scale":
            study.spec = study.spec.with_disturbance(np.asarray(study.spec.w) * float(value))
            continue
        table, name = key.split(".", 1)
        if table == "backend":
            if name in backend_cls.options:
                options[name] = value
        else:
            getattr(study, table)[name] = value
    return options


def monte_carlo_volume(backend, s, rng: np.random.Generator, samples: int) -> tuple[float, float]:
    """Volume of s by uniform sampling in its interval hull: (estimate, standard error)."""
    hull = backend.interval_hull(s)
    pts = hull.sample(rng, samples)
    hits = np.array([backend.contains(s, p) for p in pts], float)
    box_volume = float(np.prod(hull.hi - hull.lo))
    p = hits.mean()
    return box_volume * p, box_volume * float(np.sqrt(p * (1 - p) / samples))


def execute_run(spec: RunSpec) -> dict[str, Any]:
    """Run one comparison entry; never raises: a failure becomes a row with its error. The
    process's address space is capped at ``spec.memory_limit_bytes`` meanwhile (the soft limit,
    restored afterwards: a Dask worker lives on)."""
    with address_space_cap(spec.memory_limit_bytes):
        return _execute_run(spec)


@contextmanager
def address_space_cap(limit: int | None) -> Iterator[None]:
    """Cap this process's address space at ``limit`` bytes (soft RLIMIT_AS) meanwhile; a
    MemoryError then stops an exploding computation before the machine's OOM killer does."""
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    if limit is None or (hard != resource.RLIM_INFINITY and hard < limit):
        yield
        return
    resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


def _execute_run(spec: RunSpec) -> dict[str, Any]:
    from .geometry import polygon_area
    from .registry import load_class
    from .run import measured, run_study

    row: dict[str, Any] = {"run": spec.run_id, "label": spec.label, "study": Path(spec.study_path).stem,
                           "backend": spec.backend,
                           **{f"param:{k}": v for k, v in spec.overrides.items()}}
    steps = losses = pd.DataFrame()
    try:
        study = load_study(spec.study_path)
        options = _apply_overrides(study, spec, load_class(spec.backend))
        t0 = time.perf_counter()
        run = run_study(study, spec.backend, rollouts_count=spec.rollouts, seed=spec.seed,
                        out=spec.out, progress=False, on_error="record", backend_options=options,
                        losses=spec.losses, time_limit=spec.time_limit)
        row["wall_seconds"] = time.perf_counter() - t0
        s = run.summary
        if run.losses is not None:
            losses = run.losses.summary.copy()
            losses.insert(0, "run", spec.run_id)
            losses.insert(1, "label", spec.label)
        for key in ("N", "lambda0_contains_x0", "tubes_seconds", "brs_seconds", "controller_ms_median",
                    "rollouts", "unsafe", "missed_target", "infeasible", "fallbacks",
                    "inscribed_radius_lambda0", "inscribed_radius_exact_lambda0", "size_lambda0",
                    "losses_seconds", "error", "ok"):
            if key in s:
                row[key] = s[key]
        row["backend_params"] = json.dumps(run.backend.params, default=str, sort_keys=True)
        steps = run.steps.copy()
        if run.result is not None:
            be, dims = run.backend, run.study.plot_dims
            steps["projection_area"] = [polygon_area(be.project(x, dims)) for x in run.result.sets]
            vol, vol_se, vol_kind = [], [], []
            rng = np.random.default_rng(spec.seed)
            for k, x in enumerate(run.result.sets):
                entry: tuple[float, float, str] = (np.nan, np.nan, "")
                if spec.volume_every and k % spec.volume_every == 0:
                    exact, why = measured("volume", be.volume, x)
                    if not np.isnan(exact):
                        entry = (exact, 0.0, "exact")
                    elif not why:
                        try:
                            v, se = monte_carlo_volume(be, x, rng, spec.volume_samples)
                            entry = (v, se, "monte_carlo")
                        except ComputationError as exc:
                            entry = (np.nan, np.nan, f"failed: {exc}")
                    else:
                        entry = (np.nan, np.nan, f"failed: {why}")
                vol.append(entry[0])
                vol_se.append(entry[1])
                vol_kind.append(entry[2])
            steps["volume"], steps["volume_se"], steps["volume_kind"] = vol, vol_se, vol_kind
    except (SetrepsError, ValueError, OSError) as exc:
        row["error"] = f"{type(exc).__name__}: {exc}"
        row["ok"] = False
    except MemoryError:
        cap = spec.memory_limit_bytes
        row["error"] = ("MemoryError: the run ran out of memory" if cap is None
                        else f"MemoryError: the run exceeded its memory cap of {cap / 2**30:.3g} GiB")
        row["ok"] = False
    except Exception as exc:  # a bug in one run must not lose the sweep
        row["error"] = f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=5)}"
        row["ok"] = False
    row["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    if not steps.empty:
        steps.insert(0, "run", spec.run_id)
        steps.insert(1, "label", spec.label)
        steps.insert(2, "study", Path(spec.study_path).stem)
        steps.insert(3, "backend", spec.backend)
        for key, value in spec.overrides.items():
            steps[f"param:{key}"] = value
    return {"row": row, "steps": steps.to_dict(orient="list"), "losses": losses.to_dict(orient="list")}


# ---------------------------------------------------------------------------------------------
# The sweep
# ---------------------------------------------------------------------------------------------


@dataclass
class ComparisonResult:
    comparison: Comparison
    runs: pd.DataFrame
    steps: pd.DataFrame
    out: Path


def default_executor(jobs: int | None = None) -> Executor:
    """A local process pool sized to the machine (one fresh process per run, so that each
    run's peak memory is its own)."""
    return ProcessPoolExecutor(max_workers=jobs or os.cpu_count() or 1, max_tasks_per_child=1)


def dask_executor(scheduler: str | None = None, **cluster_kwargs: Any) -> tuple[Executor, Any]:
    """An executor on a Dask distributed cluster (``scheduler`` address, or a LocalCluster).

    Returns (executor, client); close the client when done."""
    try:
        from distributed import Client, LocalCluster
    except ImportError as exc:  # pragma: no cover - depends on the extra
        raise InputError("the Dask executor needs `pip install setreps[dask]`") from exc
    client = Client(scheduler) if scheduler else Client(LocalCluster(**cluster_kwargs))
    return client.get_executor(pure=False), client


def run_comparison(comparison: Comparison | str | Path, out: str | Path, *,
                   executor: Executor | None = None, jobs: int | None = None,
                   progress: bool | None = None) -> ComparisonResult:
    """Execute every run of ``comparison`` and write the tables to ``out``."""
    import sys

    comp = comparison if isinstance(comparison, Comparison) else load_comparison(comparison)
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    specs = comp.specs(out)
    own = executor is None
    executor = executor or default_executor(jobs)
    results: list[dict[str, Any] | None] = [None] * len(specs)
    died: dict[int, BaseException] = {}
    try:
        futures: list[Future] = [executor.submit(execute_run, spec) for spec in specs]
        iterator: Iterable = enumerate(futures)
        show = progress if progress is not None else sys.stderr.isatty()
        if show:
            from tqdm import tqdm

            iterator = tqdm(iterator, total=len(futures), desc=f"compare [{comp.name}]", unit="run")
        for i, future in iterator:
            try:
                results[i] = future.result()
            except Exception as exc:  # the worker died (killed, or a crash in C code)
                died[i] = exc
    finally:
        if own:
            executor.shutdown()
    for i, err in died.items():
        results[i] = _rerun_alone(specs[i], err) if own else _died_row(specs[i], err)
    done = [r for r in results if r is not None]
    assert len(done) == len(specs)  # each run either returned or died and got its row above
    runs = pd.DataFrame([r["row"] for r in done])
    steps = pd.concat([pd.DataFrame(r["steps"]) for r in done if r["steps"]], ignore_index=True) \
        if any(r["steps"] for r in done) else pd.DataFrame()
    add_fraction_of_exact(runs, steps, comp.exact)
    write_tables(comp, runs, steps, out)
    if comp.losses:
        write_losses_tables([pd.DataFrame(r.get("losses", {})) for r in done], out)
    return ComparisonResult(comp, runs, steps, out)


#: The per-operator figures ``losses.md`` puts side by side (one table each).
LOSS_FIGURES = ("cumulative_median", "cumulative_min", "geomean_min")


def write_losses_tables(summaries: list[pd.DataFrame], out: Path) -> None:
    """losses.csv (every run's per-operator summary of ``setreps.losses``, stacked) and
    losses.md (for each of LOSS_FIGURES, operators down, runs across)."""
    table = pd.concat([s for s in summaries if not s.empty], ignore_index=True) \
        if any(not s.empty for s in summaries) else pd.DataFrame(columns=["run", "label", "operator"])
    table.to_csv(out / "losses.csv", index=False)
    from .losses import OPERATORS

    across = "label" if not table.duplicated(["label", "operator"]).any() else "run"  # a grid repeats labels
    parts = []
    for figure in LOSS_FIGURES:
        if figure in table:
            wide = table.pivot(index="operator", columns=across, values=figure)
            wide = wide.reindex([op for op in OPERATORS if op in wide.index])
            parts.append(f"### {figure}\n\n" + wide.to_markdown(floatfmt=".4g") + "\n")
    (out / "losses.md").write_text("\n".join(parts))


def _rerun_alone(spec: RunSpec, exc: BaseException) -> dict[str, Any]:
    """A run lost with a broken process pool, again in a fresh process of its own: the runs
    that were only waiting in the pool succeed; the one that broke it becomes its error row."""
    with ProcessPoolExecutor(max_workers=1, max_tasks_per_child=1) as alone:
        try:
            return alone.submit(execute_run, spec).result()
        except Exception as again:
            return _died_row(spec, again)


def _died_row(spec: RunSpec, exc: BaseException) -> dict[str, Any]:
    return {"row": {"run": spec.run_id, "label": spec.label, "study": Path(spec.study_path).stem,
                    "backend": spec.backend, **{f"param:{k}": v for k, v in spec.overrides.items()},
                    "error": f"{type(exc).__name__}: the worker process died ({exc})", "ok": False},
            "steps": {}}


def write_tables(comp: Comparison, runs: pd.DataFrame, steps: pd.DataFrame, out: Path) -> None:
    runs.to_csv(out / "runs.csv", index=False)
    (out / "runs.md").write_text(runs.drop(columns=["backend_params"], errors="ignore")
                                 .to_markdown(index=False, floatfmt=".4g") + "\n")
    steps.to_csv(out / "steps.csv", index=False)
    if not steps.empty:
        (out / "steps.md").write_text(steps.to_markdown(index=False, floatfmt=".4g") + "\n")
    manifest = {
        "comparison": comp.name, "file": str(comp.path), "study": str(comp.study_path),
        "inputs_sha256": _digest([comp.path, comp.study_path]), "seed": comp.seed,
        "exact_reference": comp.exact, "git_revision": _git_revision(), "machine": {"platform": platform.platform(),
                                                     "processor": platform.processor(),
                                                     "cpus": os.cpu_count()},
        "versions": _versions(), "runs": len(runs), "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2, default=str) + "\n")


def _digest(paths: list[Path | None]) -> str:
    h = hashlib.sha256()
    for p in paths:
        if p is not None and Path(p).exists():
            h.update(Path(p).read_bytes())
    return h.hexdigest()


def _git_revision() -> str:
    try:
        root = Path(__file__).resolve().parent.parent
        rev = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5)
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain"], capture_output=True,
                               text=True, timeout=5)
        return rev.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "") if rev.returncode == 0 else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _versions() -> dict[str, str]:
    from .run import versions

    return versions()
