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
