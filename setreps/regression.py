"""Regression fingerprints: change the code without fear.

``save`` runs a list of cases (every run of the built-in comparison files, and every built-in
study file on the zonotope backend) and keeps, per case, the run's ``sets.npz`` (every
Lambda_k, the eq. (15) targets Phi_k, the boxes of Algorithm 1, the nominal) and its verdicts.
``check`` runs the same cases on the code as it is now and reports every array that moved by
more than ``tol`` (relative to the array's magnitude, at least 1) and every verdict that
changed. A refactoring that claims "same sets to 1e-12, same verdicts" is shown to be one by
``setreps regress check DIR`` after ``setreps regress save DIR`` on the code before it.
"""

from __future__ import annotations

import json
import re
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from .study import load_comparison

STUDIES = Path(__file__).resolve().parent.parent / "studies"

#: The comparison files whose runs are cases, and the study files run on the zonotope backend.
COMPARISONS = ("all_backends.toml", "zono_vs_cz.toml", "exact_yardstick.toml", "library.toml")
STUDY_FILES = ("dubins.toml", "quadrotor.toml", "quadrotor_disturbed.toml", "external/*.toml", "library/*.toml",
               "bench/*.toml")

#: Cases that take many minutes each (the ellipsoid's SDPs and the capped H-polytope's vertex
#: enumeration from five states up): run only when asked for (``include_slow``).
SLOW = re.compile(r"^library-(laub_loomis|quadrotor12|platoon|unicycle)__(hpolytope|ellipsoid)")

#: The summary keys a refactoring must leave unchanged.
VERDICTS = ("N", "lambda0_contains_x0", "unsafe", "missed_target", "infeasible", "ok", "error", "failed_step")


@dataclass(frozen=True)
class Case:
    """One run: a study file, a backend and its options (those of a comparison's run)."""

    study: str  # relative to studies/
    backend: str
    options: tuple[tuple[str, Any], ...] = ()

    @property
    def key(self) -> str:
        opts = "".join(f"_{k}={v}" for k, v in self.options)
        return re.sub(r"[^A-Za-z0-9_.=-]+", "-", f"{self.study.removesuffix('.toml')}__{self.backend}{opts}")


def cases(select: str | None = None, include_slow: bool = False) -> list[Case]:
    """Every case, deduplicated, in a fixed order, without the SLOW ones unless
    ``include_slow``; ``select`` keeps those whose key matches the regular expression."""
    found: list[Case] = []
    for name in COMPARISONS:
        comp = load_comparison(STUDIES / name)
        if comp.grid:
            raise ValueError(f"{name}: a comparison with a parameter grid is not a regression case")
        for run in comp.runs:
            study = Path(run.get("study_path", comp.study_path)).resolve().relative_to(STUDIES)
            found.append(Case(study.as_posix(), run["backend"], tuple(sorted(run.get("options", {}).items()))))
    for pattern in STUDY_FILES:
        found += [Case(p.relative_to(STUDIES).as_posix(), "zonotope") for p in sorted(STUDIES.glob(pattern))]
    unique = list(dict.fromkeys(found))
    return [c for c in unique if (select is None or re.search(select, c.key))
            and (include_slow or not SLOW.search(c.key))]


def _run(case: Case, out: Path, rollouts: int) -> dict[str, Any]:
    from .run import run_study

    t0 = time.perf_counter()
    run = run_study(STUDIES / case.study, case.backend, rollouts_count=rollouts, out=out, progress=False,
                    on_error="record", figure=False, backend_options=dict(case.options))
    verdicts = {k: run.summary.get(k) for k in VERDICTS}
    verdicts["seconds"] = time.perf_counter() - t0
    (out / "verdicts.json").write_text(json.dumps(verdicts, default=str, indent=1))
    return verdicts


def save(folder: str | Path, *, select: str | None = None, include_slow: bool = False,
         rollouts: int = 10) -> Iterator[tuple[Case, dict]]:
    """Run every case into ``folder/<case key>``; yield each case with its verdicts."""
    folder = Path(folder)
    for case in cases(select, include_slow):
        yield case, _run(case, folder / case.key, rollouts)


@dataclass
class Difference:
    case: Case
    what: str
    detail: str = field(default="")

    def __str__(self) -> str:
        return f"{self.case.key}: {self.what} {self.detail}".rstrip()


def compare_sets(before: Path, after: Path, tol: float) -> list[tuple[str, str]]:
    """(array, how it differs) for every array of two sets.npz files that differs by more than
    ``tol`` relative to max(1, its largest magnitude), or exists in one only."""
    with np.load(before) as a, np.load(after) as b:
        out = [(k, "only before") for k in sorted(set(a.files) - set(b.files))]
        out += [(k, "only after") for k in sorted(set(b.files) - set(a.files))]
        for k in sorted(set(a.files) & set(b.files)):
            x, y = a[k], b[k]
            if x.shape != y.shape:
                out.append((k, f"shape {x.shape} -> {y.shape}"))
            elif x.dtype.kind in "fc":
                scale = max(1.0, float(np.max(np.abs(x), initial=0.0)))
                gap = float(np.max(np.abs(x - y), initial=0.0)) / scale
                if not gap <= tol:  # NaN in one of them counts
                    out.append((k, f"moved by {gap:.3g} (relative)"))
            elif not np.array_equal(x, y):
                out.append((k, "changed"))
    return out


def check(folder: str | Path, *, select: str | None = None, include_slow: bool = False,
          rollouts: int = 10, tol: float = 1e-12) -> Iterator[tuple[Case, dict, list[Difference]]]:
    """Rerun every case saved in ``folder``; yield each with its verdicts and differences."""
    folder = Path(folder)
    with tempfile.TemporaryDirectory() as tmp:
        for case in cases(select, include_slow):
            saved = folder / case.key
            if not (saved / "verdicts.json").is_file():
                yield case, {}, [Difference(case, "not saved in", str(folder))]
                continue
            verdicts = _run(case, Path(tmp) / case.key, rollouts)
            old = json.loads((saved / "verdicts.json").read_text())
            diffs = [Difference(case, f"verdict {k}:", f"{old.get(k)!r} -> {verdicts.get(k)!r}")
                     for k in VERDICTS if json.loads(json.dumps(verdicts.get(k), default=str)) != old.get(k)]
            if (saved / "sets.npz").is_file() and (Path(tmp) / case.key / "sets.npz").is_file():
                diffs += [Difference(case, f"array {k}", how)
                          for k, how in compare_sets(saved / "sets.npz", Path(tmp) / case.key / "sets.npz", tol)]
            elif (saved / "sets.npz").is_file() != (Path(tmp) / case.key / "sets.npz").is_file():
                diffs.append(Difference(case, "sets.npz written by only one of the runs"))
            yield case, verdicts, diffs
