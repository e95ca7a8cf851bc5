"""How large a disturbance can a study take? A search on the scale s of W = s W_1.

The paper's planar quadrotor (Section V-B) runs with W = {0}: footnote 6 says its zonotope
computation "could not handle nonzero disturbances". This module measures how far a backend
(and a choice of its options, delta_sc, epsilon, order, nominal trajectory) goes: for a unit
disturbance box W_1 = [[-w_1, w_1]] (the study's own W, or ``unit``) it finds the largest s for
which the whole method works with W = s W_1 (Assumption 2 keeps W a centred box):

1. the Theorem 8 chain (eq. 14, Algorithm 1) reaches k = 0 (no ``EmptyBackwardSetError``),
2. x~_0 lies in Lambda_0 (so Xi meets Lambda_0, Theorem 8),
3. closed-loop rollouts z_{k+1} = f(z_k, mu(z_k, k)) + w_k (Problem 1) with the controller of
   eq. (15), from x~_0 and from points of Lambda_0, with uniform and vertex (bang-bang)
   disturbances w_k in W, stay in Xo \\ Xu, end in Xt, and the controller is feasible at every
   step.

Monotonicity. Nothing in the method makes the set of good s an interval: Lemma 6 and the
eq. (12) LP are monotone in W for fixed boxes, but Algorithm 1 picks different boxes for a
different W and stops at the first decrease of a size heuristic, so a larger W can succeed where
a smaller one failed. The search assumes an interval [0, s*] (a bisection) and checks it: it
evaluates extra points below the largest good s (``checks``) and any scan the caller asks for
(``grid``), and reports every evaluated pair (good s above a bad s) that contradicts it
(``DisturbanceSearch.violations``). ``s_star`` is the largest evaluated s below which every
evaluated s was good, so it is honest also when the assumption fails (it can then only drop
when more points are evaluated). On the external Dubins problems the good s were an interval
on every point evaluated. On the planar quadrotor they are not: its 1192-step chain is
chaotic (a one-ulp change of W changes Algorithm 1's choices some 500 steps later and flips the
verdict), so there the answer is a scan, see docs/results/quadrotor_disturbance.md.

Bracketing. s = 0 first (a backend that fails with W = 0 has no largest s), then ``s_max``;
while no good s > 0 is known, s steps down by ``DECADE`` (to ``s_min``); then geometric
bisection (s spans decades) until s_fail <= (1 + tol) s_ok.

Timing. Every evaluation records the wall seconds of the backward recursion (``run_study``'s
``brs_seconds``) and the process CPU seconds of ``run_study`` (tubes, linearization, the
recursion and its per-k table: on a shared machine CPU time is the honest measure) and of the
rollouts.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import re
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .arrays import finite_array
from .errors import EmptyBackwardSetError, InputError
from .run import make_backend, run_study
from .simulate import rollouts as run_rollouts
from .studyfile import Study, load_study

#: While no good s > 0 is known, the next s is the smallest bad one divided by this.
DECADE = 10.0
#: Default lower end of the search: s_min = s_max * S_MIN_RATIO (below it, s* is "< s_min").
S_MIN_RATIO = 1e-6
#: Disturbance modes of the rollouts, alternating (with W = {0} both are the zero sequence).
ROLLOUT_MODES = ("uniform", "vertex")
#: Initial states of the rollouts: x~_0, then points of Lambda_0 (extreme and random).
ROLLOUT_INITIALS = ("nominal", "lambda0")

#: outcome -> meaning (the column ``outcome`` of the evaluations table)
OUTCOMES = {
    "ok": "chain reaches k = 0, x~_0 in Lambda_0, every rollout safe, in Xt, feasible",
    "empty_set": "Theorem 8 chain broke (EmptyBackwardSetError at step k)",
    "x0_outside": "x~_0 is not in Lambda_0",
    "computation_error": "another ComputationError (a solver or controller failure) at step k",
    "infeasible": "a rollout's controller found no certified input (step k)",
    "unsafe": "a rollout left Xo \\ Xu (step k)",
    "missed_target": "a rollout ended outside Xt",
}

_STEP = re.compile(r"k=(\d+)")


def _first_step(text: str) -> int | None:
    found = _STEP.search(text or "")
    return int(found.group(1)) if found else None


def _scaled(study: Study, unit: np.ndarray, s: float) -> Study:
    """A copy of ``study`` with W = s [[-unit, unit]] and the rollout settings of this module
    (the study itself is not modified)."""
    spec = study.spec.with_disturbance(unit * s)
    simulation = {**study.simulation, "disturbances": list(ROLLOUT_MODES), "initial": "nominal"}
    return dataclasses.replace(study, spec=spec, simulation=simulation)


def _check_count(value: Any, name: str, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise InputError(f"largest_disturbance: {name} must be an integer >= {low}, got {value!r}")
    return int(value)


def _check_positive(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) \
            or not math.isfinite(value) or value <= 0:
        raise InputError(f"largest_disturbance: {name} must be a finite number > 0, got {value!r}")
    return float(value)


def unit_disturbance(study: Study, unit: Sequence[float] | np.ndarray | None = None) -> np.ndarray:
    """The radius w_1 of the unit box W_1: ``unit``, else the study's W. A zero w_1 is an
    ``InputError`` (scaling W = {0} changes nothing)."""
    n = study.system.n
    w = np.asarray(study.spec.w, float) if unit is None else finite_array(unit, "unit disturbance", (n,))
    if (w < 0).any():
        raise InputError(f"the unit disturbance radius must be >= 0, got {w.tolist()}")
    if not (w > 0).any():
        raise InputError(f"the unit disturbance of study {study.name!r} is W = {{0}}: scaling it "
                         "changes nothing; give a nonzero `unit` (e.g. tau * ones)")
    return np.array(w, float)


def evaluate_scale(study: Study | str | Path, backend: str, s: float, *,
                   backend_options: dict[str, Any] | None = None,
                   unit: Sequence[float] | np.ndarray | None = None,
                   rollouts: int = 3, seed: int = 0) -> dict[str, Any]:
    """Run the method with W = s W_1 once and judge it (the three conditions of the module
    docstring). ``rollouts`` rollouts start from x~_0 and as many from points of Lambda_0,
    each group with uniform and vertex disturbances alternately (rollouts >= 2 tries both).

    Returns one row of the evaluations table: s, outcome (a key of ``OUTCOMES``), feasible,
    step (the failing k, if any), brs_seconds (wall), run_cpu_seconds, rollout_cpu_seconds,
    inscribed_radius (of Lambda_0 about x~_0), min_inscribed_radius and its k over the chain,
    rollout counts, and the error text.
    """
    study = study if isinstance(study, Study) else load_study(study)
    w1 = unit_disturbance(study, unit)
    if isinstance(s, bool) or not isinstance(s, (int, float, np.floating, np.integer)) \
            or not math.isfinite(s) or s < 0:
        raise InputError(f"evaluate_scale: s must be a finite number >= 0, got {s!r}")
    rollouts = _check_count(rollouts, "rollouts", 1)
    seed = _check_count(seed, "seed", 0)
    row: dict[str, Any] = {"s": float(s), "w_max": float(s * w1.max()), "outcome": "ok",
                           "feasible": False, "step": None}
    cpu0 = time.process_time()
    run = run_study(_scaled(study, w1, float(s)), backend, rollouts_count=0, seed=seed,
                    on_error="record", figure=False, progress=False,
                    backend_options=dict(backend_options or {}))
    row["run_cpu_seconds"] = time.process_time() - cpu0
    summary = run.summary
    row["brs_seconds"] = summary.get("brs_seconds")
    row["inscribed_radius"] = summary.get("inscribed_radius_lambda0")
    row["size"] = summary.get("size_lambda0")
    if not run.steps.empty:
        radii = run.steps["inscribed_radius"].to_numpy()
        row["min_inscribed_radius"] = float(radii.min())
        row["k_min_radius"] = int(run.steps["k"].to_numpy()[int(np.argmin(radii))])
    row["error"] = summary.get("error", "")
    if run.error is not None:
        row["outcome"] = "empty_set" if isinstance(run.error, EmptyBackwardSetError) \
            else "computation_error"
        row["step"] = getattr(run.error, "step", None)
        row["rollout_cpu_seconds"] = 0.0
        return row
    if not summary["lambda0_contains_x0"]:
        row["outcome"] = "x0_outside"
        row["rollout_cpu_seconds"] = 0.0
        return row
    assert run.controller is not None  # a run without an error has built its controller
    cpu0 = time.process_time()
    reports = [run_rollouts(run.controller, rollouts, seed=seed + i, modes=ROLLOUT_MODES,
                            initial=initial, include_zero=False)
               for i, initial in enumerate(ROLLOUT_INITIALS)]
    row["rollout_cpu_seconds"] = time.process_time() - cpu0
    safe = np.concatenate([r.safe for r in reports])
    reached = np.concatenate([r.reached for r in reports])
    feasible = np.concatenate([r.feasible for r in reports])
    failures = [f for r in reports for f in r.first_failure]
    row.update(rollouts=int(safe.size), unsafe=int((~safe).sum()),
               missed_target=int((~reached).sum()), infeasible=int((~feasible).sum()),
               controller_ms_median=float(np.median(np.concatenate(
                   [r.controller_seconds for r in reports])) * 1e3))
    for outcome, bad in (("infeasible", ~feasible), ("unsafe", ~safe), ("missed_target", ~reached)):
        if bad.any():
            first = failures[int(np.argmax(bad))]
            row.update(outcome=outcome, step=_first_step(first), error=first)
            return row
    row["feasible"] = True
    return row


@dataclass
class DisturbanceSearch:
    """Every evaluation of a search and its verdict.

    ``s_star``: the largest evaluated s below which every evaluated s was good (None if s = 0
    itself failed); ``s_fail``: the smallest evaluated bad s (None if s_max was good);
    ``monotone``: no evaluated good s lies above an evaluated bad one; ``violations``: those
    (good s, bad s) pairs.
    """

    study: str
    backend: str
    label: str
    options: dict[str, Any]
    unit: np.ndarray
    evaluations: pd.DataFrame
    s_star: float | None
    s_fail: float | None
    monotone: bool
    violations: list[tuple[float, float]]
    cpu_seconds: float
    settings: dict[str, Any] = field(default_factory=dict)

    def at(self, s: float | None) -> dict[str, Any]:
        """The evaluation row at s (the first one if s was evaluated twice); {} if none."""
        if s is None:
            return {}
        hit = self.evaluations[self.evaluations["s"] == s]
        return {} if hit.empty else hit.iloc[0].to_dict()

    def summary(self) -> dict[str, Any]:
        """One row of the final table: backend, method, largest s, seconds and inscribed radius
        at s*, and what stopped the method beyond s*."""
        best, bad = self.at(self.s_star), self.at(self.s_fail)
        if self.s_fail is None:
            stopped = f"not bracketed: s_max = {self.settings.get('s_max')} was good"
        else:
            stopped = bad.get("outcome", "")
            if bad.get("step") is not None and not pd.isna(bad.get("step")):
                stopped += f" at k = {int(bad['step'])}"
            stopped += f" (s = {self.s_fail:.3g})"
        return {
            "backend": self.backend, "method": self.label,
            "largest_s": self.s_star, "s_fail": self.s_fail,
            "largest_good_s": max((float(v) for v in self.evaluations.loc[self.evaluations["feasible"], "s"]),
                                  default=None),
            "w_max_at_s_star": None if self.s_star is None else float(self.s_star * self.unit.max()),
            "brs_seconds": best.get("brs_seconds"), "run_cpu_seconds": best.get("run_cpu_seconds"),
            "inscribed_radius_lambda0": best.get("inscribed_radius"),
            "stopped_by": stopped, "evaluations": len(self.evaluations),
            "monotone": self.monotone, "search_cpu_seconds": self.cpu_seconds,
        }

    def to_markdown(self) -> str:
        cols = [c for c in ("s", "outcome", "step", "brs_seconds", "run_cpu_seconds",
                            "rollout_cpu_seconds", "inscribed_radius", "min_inscribed_radius",
                            "k_min_radius", "rollouts", "unsafe", "missed_target", "infeasible")
                if c in self.evaluations]
        table = self.evaluations.sort_values("s")[cols].to_markdown(index=False, floatfmt=".4g")
        s = self.summary()
        head = (f"# {self.study} on {self.backend} ({self.label})\n\n"
                f"unit disturbance w_1 = {self.unit.tolist()}; options {json.dumps(self.options)}\n\n"
                f"largest s = {s['largest_s']}, smallest failing s = {s['s_fail']}, "
                f"monotone on the evaluated points: {self.monotone}\n\n")
        return head + table + "\n"

    def write(self, out: str | Path) -> dict[str, Path]:
        """``OUT/evaluations.csv``, ``OUT/evaluations.md`` and ``OUT/search.json``."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        files = {"csv": out / "evaluations.csv", "md": out / "evaluations.md", "json": out / "search.json"}
        self.evaluations.to_csv(files["csv"], index=False)
        files["md"].write_text(self.to_markdown())
        meta = {**self.summary(), "study": self.study, "options": self.options,
                "unit": self.unit.tolist(), "violations": self.violations, "settings": self.settings}
        files["json"].write_text(json.dumps(meta, indent=2, default=str) + "\n")
        return files


def _verdict(evals: list[dict[str, Any]]) -> tuple[float | None, float | None, bool, list[tuple[float, float]]]:
    """(s_star, s_fail, monotone, violations) from the evaluated points (see the class)."""
    good = sorted({e["s"] for e in evals if e["feasible"]})
    bad = sorted({e["s"] for e in evals if not e["feasible"]})
    violations = [(g, b) for g in good for b in bad if g > b]
    s_fail = bad[0] if bad else None
    below = [g for g in good if s_fail is None or g < s_fail]
    return (below[-1] if below else None), s_fail, not violations, violations


def largest_disturbance(study: Study | str | Path, backend: str,
                        backend_options: dict[str, Any] | None = None, *, s_max: float, tol: float,
                        rollouts: int, seed: int, unit: Sequence[float] | np.ndarray | None = None,
                        s_min: float | None = None, checks: int = 1,
                        grid: Sequence[float] = (), label: str | None = None,
                        log: Any = None, checkpoint: str | Path | None = None) -> DisturbanceSearch:
    """The largest s in [0, s_max] for which the method works with W = s W_1 (module docstring).

    Parameters
    ----------
    study, backend, backend_options:
        as for ``setreps.run.run_study`` (a Study object may carry a changed [backward] table
        or nominal file).
    s_max:
        upper end of the search (> 0); evaluated right after s = 0.
    tol:
        relative width of the final bracket: the search stops when s_fail <= (1 + tol) s_ok.
    rollouts:
        rollouts per initial mode (x~_0 and Lambda_0) at every evaluation whose chain reaches 0.
    seed:
        seed of the rollouts (evaluation-independent: every s sees the same draws).
    unit:
        the radius w_1 of W_1 (default: the study's W, which must then be nonzero).
    s_min:
        lower end of the downward decade steps (default s_max * S_MIN_RATIO).
    checks:
        monotonicity checks: s_ok * 2^-j, j = 1..checks, evaluated after the bisection.
    grid:
        further s values evaluated at the end (a scan of the transition, see the module
        docstring; values evaluated already are not run again); they enter the verdict like
        every other evaluation.
    label:
        the method's name in the tables.
    log:
        a text stream that gets one line per evaluation (None: silent).
    checkpoint:
        a CSV file rewritten with the evaluations so far after each one (long searches).
    """
    study = study if isinstance(study, Study) else load_study(study)
    w1 = unit_disturbance(study, unit)
    s_max = _check_positive(s_max, "s_max")
    tol = _check_positive(tol, "tol")
    rollouts = _check_count(rollouts, "rollouts", 1)
    seed = _check_count(seed, "seed", 0)
    checks = _check_count(checks, "checks", 0)
    grid = [float(g) for g in grid]
    if any(not math.isfinite(g) or g < 0 for g in grid):
        raise InputError(f"largest_disturbance: grid values must be finite and >= 0, got {grid}")
    s_min = s_max * S_MIN_RATIO if s_min is None else _check_positive(s_min, "s_min")
    if s_min >= s_max:
        raise InputError(f"largest_disturbance: s_min = {s_min} must be below s_max = {s_max}")
    if not isinstance(backend, str):
        raise InputError(f"largest_disturbance: backend must be a registered name, got {backend!r}")
    options = dict(backend_options or {})
    make_backend(study, backend, **options)  # an unknown backend or option fails before any run
    evals: list[dict[str, Any]] = []
    cpu0 = time.process_time()

    def good(s: float) -> bool:
        row = evaluate_scale(study, backend, s, backend_options=options, unit=w1,
                             rollouts=rollouts, seed=seed)
        evals.append(row)
        if checkpoint is not None:
            pd.DataFrame(evals).to_csv(checkpoint, index=False)
        if log is not None:
            print(f"[{label or backend}] s = {s:.6g}: {row['outcome']}"
                  + (f" at k = {row['step']}" if row["step"] is not None else "")
                  + f" (run {row['run_cpu_seconds']:.1f} s CPU)", file=log, flush=True)
        return bool(row["feasible"])

    if good(0.0) and not good(s_max):
        lo, hi = 0.0, s_max
        while lo == 0.0 and hi / DECADE >= s_min:
            s = hi / DECADE
            lo, hi = (s, hi) if good(s) else (lo, s)
        while lo > 0.0 and hi > (1.0 + tol) * lo:
            s = math.sqrt(lo * hi)
            lo, hi = (s, hi) if good(s) else (lo, s)
        for j in range(1, checks + 1 if lo > 0.0 else 1):
            good(lo * 2.0 ** -j)
        for g in grid:
            if g not in {e["s"] for e in evals}:
                good(g)
    s_star, s_fail, monotone, violations = _verdict(evals)
    table = pd.DataFrame(evals)
    table.insert(0, "order", np.arange(len(table)))
    return DisturbanceSearch(
        study=study.name, backend=backend, label=label or backend, options=options, unit=w1,
        evaluations=table, s_star=s_star, s_fail=s_fail, monotone=monotone,
        violations=violations, cpu_seconds=time.process_time() - cpu0,
        settings={"s_max": s_max, "s_min": s_min, "tol": tol, "rollouts": rollouts, "seed": seed,
                  "checks": checks, "grid": grid, "backward": dict(study.backward),
                  "nominal": str(study.nominal.get("file", study.nominal.get("planner")))})


#: Default relative step of ``verdict_spread``: W is scaled by 1 + j * this (j = 0..count-1),
#: a few hundred ulps, far below any physical meaning of s.
SPREAD_STEP = 1e-12


def verdict_spread(study: Study | str | Path, backend: str, s: float, *, count: int,
                   relative: float = SPREAD_STEP, backend_options: dict[str, Any] | None = None,
                   unit: Sequence[float] | np.ndarray | None = None) -> pd.DataFrame:
    """The chain's verdict (conditions 1 and 2 of the module docstring, no rollouts) at the
    ``count`` scales s (1 + j relative), j = 0..count-1: how sensitive the answer at s is.

    A well-conditioned chain gives the same verdict for all of them; a chaotic one (the planar
    quadrotor's) gives a mixture, whose good fraction is the meaningful statistic at s. Returns
    one row per scale: s, good (chain reached k = 0 with x~_0 in Lambda_0), outcome, step,
    inscribed_radius, run_cpu_seconds.
    """
    study = study if isinstance(study, Study) else load_study(study)
    w1 = unit_disturbance(study, unit)
    count = _check_count(count, "count", 1)
    s = _check_positive(s, "s")
    relative = _check_positive(relative, "relative")
    options = dict(backend_options or {})
    make_backend(study, backend, **options)
    rows = []
    for j in range(count):
        sj = s * (1.0 + j * relative)
        cpu0 = time.process_time()
        run = run_study(_scaled(study, w1, sj), backend, rollouts_count=0, on_error="record",
                        figure=False, progress=False, backend_options=options)
        ok = run.error is None and bool(run.summary["lambda0_contains_x0"])
        outcome = "ok" if ok else ("x0_outside" if run.error is None else
                                   "empty_set" if isinstance(run.error, EmptyBackwardSetError)
                                   else "computation_error")
        rows.append({"s": sj, "good": ok, "outcome": outcome,
                     "step": getattr(run.error, "step", None),
                     "inscribed_radius": run.summary.get("inscribed_radius_lambda0"),
                     "run_cpu_seconds": time.process_time() - cpu0})
    return pd.DataFrame(rows)


def summary_table(searches: Sequence[DisturbanceSearch]) -> pd.DataFrame:
    """One row per search (``DisturbanceSearch.summary``): the table of the results file."""
    return pd.DataFrame([s.summary() for s in searches])


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m setreps.disturbance STUDY --backend NAME [--option KEY=VALUE ...]
    [--backward KEY=VALUE ...] [--nominal FILE] --s-max S --tol T --rollouts R --out DIR``:
    one search, its tables written to DIR, its summary printed as JSON."""
    ap = argparse.ArgumentParser(prog="python -m setreps.disturbance", description=main.__doc__)
    ap.add_argument("study")
    ap.add_argument("--backend", default="zonotope")
    ap.add_argument("--label")
    ap.add_argument("--option", action="append", default=[], help="backend option KEY=JSON")
    ap.add_argument("--backward", action="append", default=[], help="[backward] entry KEY=JSON")
    ap.add_argument("--nominal", help="a nominal trajectory file instead of the study's")
    ap.add_argument("--unit", help="JSON list: the unit disturbance radius w_1")
    ap.add_argument("--s-max", type=float, required=True)
    ap.add_argument("--s-min", type=float)
    ap.add_argument("--tol", type=float, default=0.1)
    ap.add_argument("--rollouts", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--checks", type=int, default=1)
    ap.add_argument("--grid", help="JSON list of further s values to evaluate")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)

    def pairs(items: list[str], what: str) -> dict[str, Any]:
        out = {}
        for item in items:
            key, sep, value = item.partition("=")
            if not sep:
                raise InputError(f"--{what} {item!r}: expected KEY=VALUE")
            out[key] = json.loads(value)
        return out

    Path(args.out).mkdir(parents=True, exist_ok=True)
    study = load_study(args.study)
    backward = {**study.backward, **pairs(args.backward, "backward")}
    nominal = {"file": Path(args.nominal).resolve()} if args.nominal else study.nominal
    study = dataclasses.replace(study, backward=backward, nominal=nominal)
    search = largest_disturbance(study, args.backend, pairs(args.option, "option"), s_max=args.s_max,
                                 tol=args.tol, rollouts=args.rollouts, seed=args.seed,
                                 unit=None if args.unit is None else json.loads(args.unit),
                                 s_min=args.s_min, checks=args.checks,
                                 grid=json.loads(args.grid) if args.grid else (), label=args.label,
                                 log=sys.stderr, checkpoint=Path(args.out) / "partial.csv")
    search.write(args.out)
    print(json.dumps(search.summary(), default=str))
    return 0


if __name__ == "__main__":  # pragma: no cover - command line
    raise SystemExit(main())
