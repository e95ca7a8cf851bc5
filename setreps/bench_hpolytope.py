"""How far the exact H-polytope pipeline gets, and what its inner cap costs (Section IV-C-1).

The sets of eq. (9) "can be evaluated exactly using polytopes, but the complexity of such
sets grows with the number of steps". ``exact_growth`` measures that growth: it runs Theorem 8
backwards from Lambda_N = T_x,N with the H-polytope backend uncapped, one step of eq. (14) at a
time (Algorithm 1, then the backend's reduction), and records per step the facets and vertices
of Lambda_k, the step's seconds, the process's peak memory and the exact inscribed max-norm
radius of Lambda_k about x~_k. It stops at the first step that has not finished after
``step_budget`` seconds (a SIGALRM interrupts it), after ``total_budget`` seconds in all, or
over the memory cap (a MemoryError under a soft address-space limit, not the machine's OOM
killer). Each capped configuration then runs the same steps (or
``cap_steps``, if more, under the same budgets), so the loss of the cap is the ratio of the
radii at the same k (each chain on its own candidate boxes: the cap changes Lambda_{k+1} and so
Algorithm 1's choice), and its cost per step shows where the exact chain could not go.

``setreps bench --exact-growth STUDY`` prints the table and writes it as markdown.
"""

from __future__ import annotations

import resource
import signal
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterable, Iterator

import pandas as pd

from .errors import EmptyBackwardSetError, StudyFileError
from .problem import TrackingProblem
from .recursion import optimized_boxes
from .run import backward_options, build_problem, make_backend
from .study import address_space_cap
from .studyfile import Study, load_study

#: (label, max_facets, max_vertices); (0, 0) is the exact pipeline.
DEFAULT_CAPS: tuple[tuple[str, int, int], ...] = (("cap 200 facets / 400 vertices", 200, 400),
                                                  ("cap 100 facets / 200 vertices", 100, 200))


class _Overrun(Exception):
    """A step of the probe outlived its budget."""


@contextmanager
def _deadline(seconds: float) -> Iterator[None]:
    """Raise _Overrun in this (main) thread once ``seconds`` have passed; inf: no deadline."""
    if seconds == float("inf"):
        yield
        return

    def overrun(signum: int, frame: Any) -> None:
        raise _Overrun

    previous = signal.signal(signal.SIGALRM, overrun)
    signal.setitimer(signal.ITIMER_REAL, max(seconds, 1e-3))
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


COLUMNS = ["k", "steps_done", "facets", "vertices", "seconds", "candidates", "inscribed_radius", "peak_rss_mb"]


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _chain(study: Study, problem: TrackingProblem, max_facets: int, max_vertices: int, steps: int | None,
           step_budget: float, total_budget: float, memory_limit_gb: float,
           progress: bool = False) -> tuple[list[dict[str, Any]], str]:
    """Eq. (14) for k = N-1, N-2, ...: one row per step, and why the chain stopped."""
    backend = make_backend(study, "hpolytope", max_facets=max_facets, max_vertices=max_vertices)
    sized = [0]  # candidates of Algorithm 1 built so far in this step (each one is sized)
    size = backend.size

    def counting_size(s: Any) -> float:
        sized[0] += 1
        return size(s)

    backend.size = counting_size  # type: ignore[method-assign]
    factors = backward_options(study, progress=False).factors(problem.system.n + problem.system.m)
    lam = backend.from_box(problem.tubes.state_box(problem.N))
    rows: list[dict[str, Any]] = []
    start = time.perf_counter()
    last = problem.N - (steps if steps is not None else problem.N)
    with address_space_cap(int(memory_limit_gb * 2**30)):
        for k in range(problem.N - 1, last - 1, -1):
            t0, sized[0] = time.perf_counter(), 0
            try:
                with _deadline(step_budget):
                    _, rset, *_ = optimized_boxes(backend, problem, k, lam, factors)
                    lam = backend.reduce(rset)
            except _Overrun:
                return rows, f"step k={k} not done after {step_budget:g} s ({sized[0]} candidates built)"
            except MemoryError:
                return rows, f"MemoryError at k={k} (cap {memory_limit_gb:g} GiB)"
            except EmptyBackwardSetError:
                return rows, f"empty backward set at k={k}"
            seconds = time.perf_counter() - t0
            rows.append({"k": k, "steps_done": problem.N - k, **backend.complexity(lam), "seconds": seconds,
                         "candidates": sized[0], "inscribed_radius": backend.inscribed_radius(lam, problem.traj.x[k]),
                         "peak_rss_mb": _peak_rss_mb()})
            if progress:
                print(f"[hpolytope {max_facets}/{max_vertices}] k={k}: {rows[-1]['facets']} facets, "
                      f"{rows[-1]['vertices']} vertices, {seconds:.3g} s", file=sys.stderr, flush=True)
            if time.perf_counter() - start > total_budget:
                return rows, f"{time.perf_counter() - start:.3g} s in all > {total_budget:g} s"
    return rows, f"all {len(rows)} steps done"


def exact_growth(study_name: str, *, steps: int | None = None, step_budget: float = 30.0,
                 total_budget: float = 300.0, memory_limit_gb: float = 8.0,
                 caps: Iterable[tuple[str, int, int]] = DEFAULT_CAPS, cap_steps: int = 0,
                 progress: bool = False) -> tuple[pd.DataFrame, dict[str, str]]:
    """The exact chain until a budget stops it, then every cap over the same steps.

    Returns (one row per configuration and step, with ``radius_fraction_of_exact``; why each
    configuration stopped)."""
    study = load_study(study_name)
    problem = build_problem(study)  # shared by every chain: they differ only in the backend's cap
    rows, reason = _chain(study, problem, 0, 0, steps, step_budget, total_budget, memory_limit_gb, progress)
    frames = [pd.DataFrame(rows, columns=COLUMNS).assign(configuration="exact")]
    stopped = {"exact": reason}
    done = max(len(rows), cap_steps)
    for label, facets, vertices in caps:
        capped, why = _chain(study, problem, facets, vertices, done, step_budget, total_budget,
                             memory_limit_gb, progress)
        frames.append(pd.DataFrame(capped, columns=COLUMNS).assign(configuration=label))
        stopped[label] = why
    table = pd.concat(frames, ignore_index=True)
    exact = table[table.configuration == "exact"].set_index("k")["inscribed_radius"]
    table["radius_fraction_of_exact"] = table["inscribed_radius"] / table["k"].map(exact)
    return table, stopped


def growth_markdown(study_name: str, table: pd.DataFrame, stopped: dict[str, str], every: int = 1,
                    command: str | None = None) -> str:
    """The table as a page: why each chain stopped, then the rows (every ``every``-th step);
    ``command`` is the one that made it."""
    shown = table[(table.steps_done % every == 0) | (table.steps_done == 1)]
    cols = ["configuration", *COLUMNS, "radius_fraction_of_exact"]
    summary = table.groupby("configuration", sort=False).agg(
        steps=("k", "size"), seconds=("seconds", "sum"), last_facets=("facets", "last"),
        last_vertices=("vertices", "last"), radius_fraction_at_last_exact_k=("radius_fraction_of_exact", "last"))
    summary = summary.reindex(list(stopped))
    summary["steps"] = summary["steps"].fillna(0).astype(int)
    summary["stopped"] = summary.index.map(stopped)
    return (f"# Exact H-polytopes on {study_name}: how far they get, and what the inner cap costs\n\n"
            f"Made by `{command or 'setreps bench --exact-growth ' + study_name}`: Theorem 8 from "
            "Lambda_N, Algorithm 1 at each step, uncapped until a budget stops it; then each "
            "inner cap over the same steps. radius_fraction_of_exact: the exact inscribed "
            "max-norm radius of Lambda_k about x~_k over the exact chain's at the same k.\n\n"
            + summary.reset_index().to_markdown(index=False, floatfmt=".4g")
            + "\n\n## Per step\n\n" + shown[cols].to_markdown(index=False, floatfmt=".4g") + "\n")


def parse_cap(text: str) -> tuple[str, int, int]:
    """"FACETS/VERTICES" -> (label, max_facets, max_vertices)."""
    try:
        facets, vertices = (int(v) for v in text.split("/"))
    except ValueError:
        raise StudyFileError(f"a cap is FACETS/VERTICES, e.g. 200/400; got {text!r}") from None
    return f"cap {facets} facets / {vertices} vertices", facets, vertices


def write_growth(study_name: str, out: str | Path, command: str | None = None,
                 **kwargs: Any) -> tuple[pd.DataFrame, Path]:
    table, stopped = exact_growth(study_name, **kwargs)
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(growth_markdown(study_name, table, stopped, command=command))
    return table, path
