"""The paper's studies end to end (issue acceptance runs). The full runs are marked slow."""

from __future__ import annotations

import pytest

from setreps.run import run_study
from tests.conftest import EXTERNAL_FILES, external_study, needs_external


def _assert_safe(summary, rollouts):
    assert summary["lambda0_contains_x0"] is True
    assert summary["rollouts"] == rollouts
    assert (summary["unsafe"], summary["missed_target"], summary["infeasible"]) == (0, 0, 0)


def test_dubins_paper_study_quick():
    run = run_study("dubins", "zonotope", rollouts_count=20, progress=False, figure=False)
    _assert_safe(run.summary, 20)
    assert run.summary["N"] == 259


@pytest.mark.slow
def test_dubins_paper_study_1000_rollouts():
    _assert_safe(run_study("dubins", "zonotope", rollouts_count=1000, progress=False, figure=False).summary, 1000)


@pytest.mark.slow
@needs_external
@pytest.mark.parametrize("name", sorted(EXTERNAL_FILES))
def test_external_trajectories_1000_rollouts(name):
    run = run_study(external_study(name), "zonotope", rollouts_count=1000, progress=False, figure=False)
    _assert_safe(run.summary, 1000)


@pytest.mark.slow
def test_quadrotor_paper_study():
    run = run_study("quadrotor", "zonotope", rollouts_count=50, progress=False, figure=False)
    _assert_safe(run.summary, 50)
    assert run.summary["N"] == 1192


@pytest.mark.slow
@pytest.mark.parametrize("options", [{"max_generators": "none", "max_constraints": "none"},
                                     {"max_generators": 200, "max_constraints": 60}],
                         ids=["no reduction", "inner reduction"])
def test_dubins_constrained_zonotope(options):
    run = run_study("dubins", "constrained_zonotope", rollouts_count=200, progress=False, figure=False,
                    backend_options=options)
    _assert_safe(run.summary, 200)
