"""A measurement that fails (a diagnostic LP) leaves the run standing, marked."""

from __future__ import annotations

import json

import numpy as np

from setreps.errors import SolverError
from setreps.run import run_study
from tests.conftest import STUDIES


def test_failing_exact_radius_lp_leaves_the_run_standing(monkeypatch, tmp_path):
    from setreps_backends.zonotope import ZonotopeBackend

    def broken(self, s, x):
        raise SolverError("inscribed box LP: the solver's point violates its constraints by 0.000625")

    monkeypatch.setattr(ZonotopeBackend, "exact_inscribed_radius", broken)
    run = run_study(STUDIES / "dubins.toml", "zonotope", rollouts_count=3, out=tmp_path, figure=False)
    assert run.error is None and run.report is not None and run.summary["ok"]
    assert run.summary["lambda0_contains_x0"] and run.summary["inscribed_radius_exact_lambda0"] is None
    assert any("inscribed box LP" in e for e in run.summary["measurement_errors"])
    assert np.isnan(run.steps["inscribed_radius_exact"]).all()
    assert run.steps["measurement_error"].str.contains("exact inscribed radius: SolverError").all()
    assert (run.steps["inscribed_radius"] > 0).all()  # the other measurements stand
    written = json.loads((tmp_path / "summary.json").read_text())
    assert written["ok"] and written["measurement_errors"]


def test_a_controller_failure_in_the_rollout_workers_keeps_the_steps_table(monkeypatch, tmp_path):
    """The rollout workers run while the steps table is measured: a controller failure in a
    worker is the run's error (recorded), the pool is stopped, and steps.csv still holds every
    k = 0..N with its measurements."""
    import multiprocessing

    from setreps.controller import TrackingController

    def broken(self, X, k):
        raise SolverError(f"controller LP at k={k}: infeasible")

    monkeypatch.setattr(TrackingController, "solve_batch", broken)
    run = run_study(STUDIES / "dubins.toml", "zonotope", rollouts_count=600, out=tmp_path, figure=False,
                    on_error="record", workers=2)
    assert isinstance(run.error, SolverError) and "controller LP" in run.summary["error"]
    assert run.report is None and not run.summary["ok"] and run.summary["lambda0_contains_x0"]
    assert len(run.steps) == run.problem.N + 1 and (run.steps["inscribed_radius"] > 0).all()
    assert len((tmp_path / "steps.csv").read_text().splitlines()) == run.problem.N + 2
    assert not multiprocessing.active_children()
