"""The trajectory-optimization planner (setreps.planning.trajopt): eq. (2) with margin on the
paper's Dubins and quadrotor studies, determinism, infeasible specs, option checks, the
sympy -> CasADi translation and the closed-loop (time-varying LQR) replay."""

from __future__ import annotations

import math

import numpy as np
import pytest

from setreps.boxes import Box
from setreps.errors import PlanningError, StudyFileError
from setreps.planning import PlanningRegion, plan_nominal, planner_defaults
from setreps.planning.rrt import replay
from setreps.planning.trajopt import tvlqr_replay, to_casadi
from setreps.spec import ReachAvoidSpec
from setreps.studyfile import load_study
from setreps.system import System

casadi = pytest.importorskip("casadi")

DUBINS_MARGINS = {"state_margin": [0.1, 0.1, math.pi / 10], "input_margin": [0.2, 0.2]}
QUAD_MARGINS = {"state_margin": [0.15, 0.15, 0.1, 0.2, 0.2, 0.2], "input_margin": 0.1191915}


def assert_margins(traj, spec: ReachAvoidSpec, state_margin, input_margin) -> None:
    """x~_1..x~_N in Xo deflated and outside every Xu box inflated by the state margin, x~_N in
    Xt deflated, u~ in U deflated (eq. (2) with margin, Section V)."""
    sm = np.broadcast_to(np.asarray(state_margin, float), (spec.n,))
    um = np.broadcast_to(np.asarray(input_margin, float), (spec.m,))
    x, u = traj.x, traj.u
    assert np.all(x[1:] > spec.operating.lo + sm) and np.all(x[1:] < spec.operating.hi - sm)
    for box in spec.unsafe:
        inside = np.all((x >= box.lo - sm) & (x <= box.hi + sm), axis=1)
        assert not inside.any(), f"a state enters {box} inflated by {sm}"
    assert np.all(x[-1] > spec.target.lo + sm) and np.all(x[-1] < spec.target.hi - sm)
    assert np.all(u >= spec.inputs.lo + um) and np.all(u <= spec.inputs.hi - um)


@pytest.fixture(scope="module")
def dubins():
    return load_study("dubins")


@pytest.fixture(scope="module")
def dubins_plan(dubins):
    return plan_nominal(dubins.system, dubins.spec, "trajopt", 3, **DUBINS_MARGINS)


def test_dubins_satisfies_eq2_with_margin(dubins, dubins_plan):
    traj = dubins_plan
    traj.validate(dubins.system, dubins.spec)
    assert np.array_equal(traj.x, replay(dubins.system, dubins.spec.initial.center, traj.u))
    assert_margins(traj, dubins.spec, DUBINS_MARGINS["state_margin"], DUBINS_MARGINS["input_margin"])
    meta = traj.meta
    assert meta["planner"] == "trajopt" and meta["seed"] == 3 and meta["N"] == traj.N
    assert meta["solver_status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    assert meta["ipopt_iterations"] > 0 and meta["seconds"] > 0
    assert meta["options"]["state_margin"] == pytest.approx(DUBINS_MARGINS["state_margin"])
    assert set(meta["options"]) == set(planner_defaults("trajopt"))


def test_quadrotor_satisfies_eq2_with_margin():
    study = load_study("quadrotor")
    traj = plan_nominal(study.system, study.spec, "trajopt", 0, **QUAD_MARGINS)
    traj.validate(study.system, study.spec)
    assert_margins(traj, study.spec, QUAD_MARGINS["state_margin"], QUAD_MARGINS["input_margin"])


def test_same_seed_same_trajectory(dubins, dubins_plan):
    again = plan_nominal(dubins.system, dubins.spec, "trajopt", 3, **DUBINS_MARGINS)
    assert np.array_equal(again.x, dubins_plan.x) and np.array_equal(again.u, dubins_plan.u)


def test_steps_option_sets_the_horizon(dubins):
    traj = plan_nominal(dubins.system, dubins.spec, "trajopt", 0, steps=140, **DUBINS_MARGINS)
    assert traj.N == 140
    traj.validate(dubins.system, dubins.spec)


def test_walled_off_target_is_a_planning_error(dubins):
    s = dubins.spec
    wall = Box([3.0, 0.0, -math.pi / 2], [3.3, 2.0, math.pi / 2])  # across all of Xo in x2
    spec = ReachAvoidSpec(operating=s.operating, unsafe=[*s.unsafe, wall], target=s.target,
                          initial=s.initial, inputs=s.inputs, disturbance=s.disturbance)
    with pytest.raises(PlanningError, match="no trajectory into the deflated target"):
        plan_nominal(dubins.system, spec, "trajopt", 0, restarts=1, **DUBINS_MARGINS)


@pytest.mark.parametrize("options, key", [({"max_nodes": 10}, "max_nodes"),
                                          ({"stepz": 10}, "stepz")])
def test_unknown_option_is_a_study_file_error(dubins, options, key):
    with pytest.raises(StudyFileError, match=f"'{key}'"):
        plan_nominal(dubins.system, dubins.spec, "trajopt", 0, **options)


@pytest.mark.parametrize("options", [{"steps": 0}, {"speed": 0}, {"speed": 1.5}, {"restarts": -1},
                                     {"tol": -1.0}, {"u_ref": [1.0]}])
def test_bad_option_values_are_study_file_errors(dubins, options):
    with pytest.raises(StudyFileError):
        plan_nominal(dubins.system, dubins.spec, "trajopt", 0, **options)


def test_translation_to_casadi_matches_system_f():
    system = System.from_strings(
        ["a", "b"], ["c"],
        ["a + 0.1*(sin(a)*cos(b) + tan(b/3) - exp(-a**2)/(1 + b**2) + sqrt(2 + a**2))",
         "b + 0.1*(log(3 + cosh(a)) + atan(c) * tanh(b) + sinh(c)**3 + pi/(2 + c**2))"],
        name="all_functions")
    xs, us = casadi.SX.sym("x", 2), casadi.SX.sym("u", 1)
    exprs = to_casadi(system.f_exprs, system.states + system.inputs, [xs[0], xs[1], us[0]])
    fun = casadi.Function("f", [xs, us], [casadi.vertcat(*exprs)])
    rng = np.random.default_rng(1)
    for _ in range(20):
        x, u = rng.uniform(-2, 2, 2), rng.uniform(-2, 2, 1)
        np.testing.assert_allclose(np.asarray(fun(x, u)).ravel(), system.f(x, u), rtol=1e-13, atol=1e-14)


def test_tvlqr_replay_holds_an_unstable_system_near_its_plan():
    # x+ = 1.2 x + 0.1 u: an input error of 1e-6 grows by 1.2^k in the open-loop replay
    system = System.from_strings(["p", "v"], ["u"], ["1.2*p + 0.1*v", "1.2*v + 0.1*u"], name="unstable")
    N = 120
    x_plan = np.zeros((N + 1, 2))
    u_plan = np.zeros((N, 1))
    x0 = np.array([1e-6, 0.0])
    inputs = Box([-1.0], [1.0])
    open_loop = replay(system, x0, u_plan)
    x, u = tvlqr_replay(system, x0, x_plan, u_plan, inputs)
    assert np.abs(open_loop).max() > 1.0
    assert np.abs(x).max() < 1e-5
    np.testing.assert_array_equal(x, replay(system, x0, u))
    assert np.all(np.abs(u) <= 1.0)


def test_planning_region_default_margins_are_used(dubins):
    traj = plan_nominal(dubins.system, dubins.spec, "trajopt", 0)
    region = PlanningRegion.from_spec(dubins.spec)
    assert traj.meta["options"]["state_margin"] == pytest.approx(region.state_margin.tolist())
    assert_margins(traj, dubins.spec, region.state_margin, region.input_margin)
