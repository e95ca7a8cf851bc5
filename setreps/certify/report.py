"""The certificate of a run (``certify_run``): the checks of ``setreps.certify`` in order,
the report written to RUN_DIR/certificate.json, and its text for the terminal."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from .checks import DISTURBANCES, Findings, check_rollouts, check_sets, check_steps
from ..tolerances import GAUGE_TOL
from .gauges import set_gauge
from .loading import load_run, run_controller


def certify_run(run_dir: str | Path, rollouts: int = 10000, seed: int = 0, progress: bool | None = None,
                *, samples_per_step: int = 8) -> dict[str, Any]:
    """Certify the chain of a ``setreps run`` output folder (``setreps.certify``); write
    RUN_DIR/certificate.json and return the same report.

    ``rollouts`` closed loops, split evenly over ``DISTURBANCES``; ``samples_per_step`` points
    of ``backend.sample`` per Lambda_k in the step check, besides its 2n + EXTREME_DIRECTIONS
    support points (polyhedral sets). ``progress``: tqdm bars (None: when stderr is a
    terminal). Bad input raises a typed ``InputError``; violations are reported, not raised.

    Margins (``report["margins"]``, negative = violated): ``operating``, ``state_box``,
    ``target``, ``input_box``: the smallest gap between a set's interval hull and the box, as
    a fraction of the box's radius; ``unsafe``: the smallest relative growth of a Lambda_k
    that would reach an unsafe box; ``initial``, ``steps``, ``rollouts``: 1 - gauge (x~_0 in
    Lambda_0; the robust next state f(x, u) + W in Lambda_{k+1}; rollout states z_k, k >= 1, in
    Lambda_k, also by disturbance kind as ``rollouts_uniform`` etc.). ``worst_margin`` is the
    smaller of ``steps`` and ``rollouts``.
    """
    if int(rollouts) < 0 or int(samples_per_step) < 0:
        raise InputError(f"certify: rollouts and samples_per_step must be >= 0, got {rollouts}, {samples_per_step}")
    t_start = time.perf_counter()
    run = load_run(run_dir)
    show = progress if progress is not None else sys.stderr.isatty()
    rng = np.random.default_rng(seed)
    seconds: dict[str, float] = {"load": time.perf_counter() - t_start}
    findings = Findings()

    t0 = time.perf_counter()
    gauges = [set_gauge(run.backend, s) for s in run.sets]
    check_sets(run, gauges, findings, rng)
    seconds["sets"] = time.perf_counter() - t0

    cache: dict[str, Any] = {}

    def controller():
        if "ctl" not in cache:
            t = time.perf_counter()
            cache["ctl"] = run_controller(run)
            seconds["controller_build"] = time.perf_counter() - t
        return cache["ctl"]

    t0 = time.perf_counter()
    points = check_steps(run, gauges, controller, findings, rng, int(samples_per_step), show)
    seconds["steps"] = time.perf_counter() - t0 - seconds.get("controller_build", 0.0)
    count = int(rollouts)
    ctl = controller() if count else None
    t0 = time.perf_counter()
    bad_rollouts = check_rollouts(run, gauges, ctl, findings, rng, count, show)
    seconds["rollouts"] = time.perf_counter() - t0
    seconds["total"] = time.perf_counter() - t_start

    system = run.study.system
    margins = findings.margins
    gauge_margins = [margins[key] for key in ("steps", "rollouts") if key in margins]
    report: dict[str, Any] = {
        "run_dir": str(run.run_dir), "study": run.study.name, "study_path": run.summary["study_path"],
        "backend": run.backend.name, "backend_params": run.backend.params,
        "N": run.N, "n": system.n, "m": system.m, "seed": int(seed),
        "certified": findings.total == 0,
        "points_checked": points["exact_lp"] + points["controller"],
        "points_by_method": points,
        "rollouts": count,
        "rollouts_by_disturbance": {kind: sum(1 for r in range(count) if DISTURBANCES[r % len(DISTURBANCES)] == kind)
                                    for kind in DISTURBANCES},
        "adversary": "the vertex w * sign(grad gauge_{k+1}(y)) of W at the undisturbed next state y",
        "violating_rollouts": bad_rollouts,
        "violations": findings.total,
        "violations_by_check": dict(sorted(findings.counts.items())),
        "violation_list": findings.listed,
        "worst_margin": min(gauge_margins) if gauge_margins else None,
        "margins": {key: float(value) for key, value in sorted(margins.items())},
        "seconds": seconds,
    }
    text = json.dumps(_plain(report), indent=2, allow_nan=False)
    (run.run_dir / "certificate.json").write_text(text + "\n")
    return report


def format_margin(margin: float | None) -> str:
    """A worst margin 1 - gauge as printed, with how the verdict reads a negative one: down to
    -GAUGE_TOL it is rounding (the point counts as inside), below that a violation."""
    if margin is None:
        return "n/a"
    if margin >= 0.0:
        return f"{margin:.3g}"
    if margin >= -GAUGE_TOL:
        return f"{margin:.3g} (within the rounding tolerance {GAUGE_TOL:g}: counts as inside)"
    return f"{margin:.3g} (beyond the rounding tolerance {GAUGE_TOL:g}: a violation)"


def format_report(report: dict[str, Any]) -> str:
    """The certificate as lines for the terminal."""
    verdict = "CERTIFIED" if report["certified"] else f"{report['violations']} VIOLATION(S)"
    by = ", ".join(f"{v} {k}" for k, v in report["rollouts_by_disturbance"].items())
    lines = [
        f"certificate of {report['run_dir']}: {verdict}",
        f"  study {report['study']} (N = {report['N']}), backend {report['backend']} {report['backend_params']}",
        f"  points checked: {report['points_checked']} ({report['points_by_method']['exact_lp']} by the "
        f"exact robust LP, {report['points_by_method']['controller']} through the run's controller)",
        f"  rollouts: {report['rollouts']} ({by}); violating: {report['violating_rollouts']}",
        f"  worst margin (1 - gauge): {format_margin(report['worst_margin'])}",
        "  margins: " + ", ".join(f"{k} {v:.3g}" for k, v in report["margins"].items()),
        "  seconds: " + ", ".join(f"{k} {v:.2f}" for k, v in report["seconds"].items()),
    ]
    if report["violations"]:
        by_check = report["violations_by_check"].items()
        lines.append("  violations by check: " + ", ".join(f"{k} {v}" for k, v in by_check))
        for v in report["violation_list"][:10]:
            where = f" (rollout {v['rollout']}, {v['disturbance']})" if "rollout" in v else ""
            lines.append(f"    k={v['k']} {v['check']}{where}: {v['detail']}")
        if report["violations"] > 10:
            lines.append(f"    ... {report['violations'] - 10} more in certificate.json")
    return "\n".join(lines)


def _plain(obj: Any) -> Any:
    """JSON-ready copy: numpy scalars and arrays as numbers and lists, infinities as strings."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, (np.integer, np.bool_)):
        return obj.item()
    if isinstance(obj, (float, np.floating)):
        return float(obj) if np.isfinite(obj) else str(float(obj))
    if obj is None or isinstance(obj, (str, int, bool)):
        return obj
    return str(obj)
