"""The study library (studies/library): six systems from public model libraries, each with a
reach-avoid spec and a stored trajopt nominal. Every study loads, its nominal satisfies eq. (2)
with the margins it was planned with and passes the checks of a run (tubes of Theorem 4, the
linearization of eq. (7)), and re-planning reproduces it; the slow tests run each study on
zonotopes and on reduced constrained zonotopes with 100 closed-loop rollouts (Section V:
Lambda_0 contains x~_0, no rollout unsafe, off target or infeasible)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from setreps.planning import PlanningRegion, plan_nominal
from setreps.run import build_problem, run_study
from setreps.studyfile import load_study
from setreps.trajectory import NominalTrajectory

LIBRARY = Path(__file__).resolve().parent.parent / "studies" / "library"
NAMES = ["arm2", "kinematic_car", "laub_loomis", "quadrotor12", "platoon", "unicycle"]
#: (n, m) of each study, and whether f is affine in the input
SHAPES = {"arm2": (4, 2, True), "kinematic_car": (4, 2, False), "laub_loomis": (7, 3, True),
          "quadrotor12": (12, 4, True), "platoon": (8, 4, True), "unicycle": (5, 2, True)}


def test_the_library_holds_exactly_these_studies():
    assert sorted(p.stem for p in LIBRARY.glob("*.toml")) == sorted(NAMES)


@pytest.fixture(scope="module", params=NAMES)
def study(request):
    return load_study(LIBRARY / f"{request.param}.toml")


def test_study_shape_and_relaxation(study):
    n, m, affine = SHAPES[study.name]
    assert (study.system.n, study.system.m) == (n, m)
    assert study.system.is_affine_in_control is affine
    # "affine" only for control-affine systems (the relaxation under eq. (15))
    assert (study.controller["relaxation"] == "affine") <= affine
    delta = np.asarray(study.backward["delta_sc"])
    assert delta.shape == (n + m,) and np.any(delta < 1)  # Algorithm 1 actually scales


def test_stored_nominal_satisfies_eq2_with_margin(study):
    traj = NominalTrajectory.load(study.nominal["file"])
    traj.validate(study.system, study.spec)
    assert study.nominal["planner"] == "trajopt"
    assert traj.meta["planner"] == "trajopt" and traj.meta["seed"] == study.nominal["seed"]
    opts = study.nominal["planner_options"]
    region = PlanningRegion.from_spec(study.spec, opts.get("state_margin"), opts.get("input_margin"))
    assert region.is_free(traj.x[1:]).all()
    assert np.all(region.inputs.contains(traj.u))
    tm = np.broadcast_to(np.asarray(opts.get("target_margin", region.state_margin), float), (study.system.n,))
    assert np.all(traj.x[-1] > study.spec.target.lo + tm) and np.all(traj.x[-1] < study.spec.target.hi - tm)
    problem = build_problem(study)  # eq. (2), the tubes of Theorem 4, the linearization of eq. (7)
    assert problem.N == traj.N and np.all(problem.tubes.x_radius > 0)


def test_replanning_reproduces_the_stored_nominal(study):
    stored = NominalTrajectory.load(study.nominal["file"])
    again = plan_nominal(study.system, study.spec, "trajopt", study.nominal["seed"],
                         **study.nominal["planner_options"])
    assert again.N == stored.N
    np.testing.assert_allclose(again.x, stored.x, rtol=0, atol=1e-6)
    np.testing.assert_allclose(again.u, stored.u, rtol=0, atol=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_study_verifies_on_zonotopes(name):
    run = run_study(LIBRARY / f"{name}.toml", "zonotope", rollouts_count=100, figure=False)
    s = run.summary
    assert s["lambda0_contains_x0"] is True
    assert s["rollouts"] == 100
    assert (s["unsafe"], s["missed_target"], s["infeasible"]) == (0, 0, 0)


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_study_verifies_on_reduced_constrained_zonotopes(name):
    """The CZ backend with the library's inner reduction (200 generators, 60 constraints) and
    its default ``recondition = "select"`` (docs/operators.md#cz-conditioning) verifies every
    library study; without it the arm and the 12-state quadrotor empty."""
    run = run_study(LIBRARY / f"{name}.toml", "constrained_zonotope", rollouts_count=100, figure=False,
                    backend_options={"max_generators": 200, "max_constraints": 60})
    s = run.summary
    assert s["lambda0_contains_x0"] is True
    assert s["inscribed_radius_lambda0"] > 0
    assert (s["unsafe"], s["missed_target"], s["infeasible"]) == (0, 0, 0)
