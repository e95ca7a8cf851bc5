"""The nominal planner (setreps.planning): determinism, eq. (2), budget errors, option checks,
the planar-quadrotor steering law, and the committed trajectories of studies/data."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from setreps.boxes import Box
from setreps.errors import InputError, ModelError, PlanningError, StudyFileError
from setreps.planning import PlanningRegion, plan_nominal, planner_defaults, seed_search
from setreps.planning.rrt import Tree, replay
from setreps.planning.steering import (PlanarQuadrotorSteering, eval_quintic,
                                       identify_planar_quadrotor, quintic)
from setreps.spec import ReachAvoidSpec
from setreps.system import System
from setreps.trajectory import NominalTrajectory

DATA = Path(__file__).resolve().parent.parent / "studies" / "data"
DUBINS_MARGINS = {"state_margin": [0.1, 0.1, math.pi / 10], "input_margin": 0.2}
QUAD_MARGINS = {"state_margin": [0.15, 0.15, 0.1, 0.2, 0.2, 0.2]}
#: replay residual allowed by these tests (f evaluated on one row vs. on a batch of rows)
REPLAY_RESIDUAL = 1e-13

QUAD_PARAMS = {"tau": 0.01, "g": 9.81, "m": 0.486, "l": 0.25, "J": 0.00383}


def quadrotor_system(**overrides: float) -> System:
    """The model of eq. (17) with the paper's misprint fixed (the last row updates x6)."""
    params = {**QUAD_PARAMS, **overrides}
    return System.from_strings(
        ["x1", "x2", "x3", "x4", "x5", "x6"], ["u1", "u2"],
        ["x1 + tau*(x4*cos(x3) - x5*sin(x3))", "x2 + tau*(x4*sin(x3) + x5*cos(x3))",
         "x3 + tau*x6", "x4 + tau*(x5*x6 - g*sin(x3))",
         "x5 + tau*(-x4*x6 - g*cos(x3) + (u1 + u2)/m)", "x6 + tau*l*(u1 - u2)/J"],
        params, name="quadrotor")


def quadrotor_spec() -> ReachAvoidSpec:
    """The sets of Section V-B."""
    pi = math.pi
    tail = [[-pi / 3, pi / 3], [-3, 3], [-2, 2], [-pi, pi]]
    mg2 = 2 * QUAD_PARAMS["m"] * QUAD_PARAMS["g"]
    return ReachAvoidSpec(
        operating=Box.from_pairs([[0, 3], [0, 3]] + tail),
        unsafe=[Box.from_pairs([[0.25, 1.25], [1.5, 2]] + tail),
                Box.from_pairs([[2, 2.5], [0.5, 1.5]] + tail)],
        target=Box.from_pairs([[2, 3], [2, 3], [-pi / 4, pi / 4], [-1, 1], [-1, 1], [-pi / 4, pi / 4]]),
        initial=Box(np.array([0.5, 0.5, 0, 0, 0, 0]), np.array([0.5, 0.5, 0, 0, 0, 0])),
        inputs=Box([0, 0], [mg2, mg2]),
        disturbance=Box(np.zeros(6), np.zeros(6)))


@pytest.fixture(scope="module")
def quad():
    return quadrotor_system(), quadrotor_spec()


def check_plan(system: System, spec: ReachAvoidSpec, traj: NominalTrajectory,
               region: PlanningRegion) -> None:
    """The conditions of eq. (2) and the planner's margins."""
    traj.validate(system, spec)
    residual = np.abs(traj.x[1:] - system.f(traj.x[:-1], traj.u))
    assert residual.max() <= REPLAY_RESIDUAL * (1 + np.abs(traj.x).max())
    assert np.array_equal(traj.x, replay(system, traj.x[0], traj.u))
    assert np.all(region.is_free(traj.x[1:]))
    assert region.in_target(traj.x[-1]) and not np.any(region.in_target(traj.x[1:-1]))
    assert np.all(region.inputs.contains(traj.u))
    assert np.array_equal(traj.x[0], spec.initial.center)


# ---------------------------------------------------------------------------------------------
# Dubins (open-loop random-input RRT)
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [3, 7])
def test_dubins_plan_satisfies_eq2_and_margins(dubins_system, dubins_study, seed):
    spec = dubins_study.spec
    traj = plan_nominal(dubins_system, spec, "rrt", seed, **DUBINS_MARGINS)
    check_plan(dubins_system, spec, traj, PlanningRegion.from_spec(spec, **DUBINS_MARGINS))
    assert traj.meta["seed"] == seed and traj.meta["planner"] == "rrt"
    assert traj.meta["N"] == traj.N
    assert traj.meta["options"]["state_margin"] == pytest.approx(DUBINS_MARGINS["state_margin"])


def test_dubins_same_seed_same_trajectory_other_seed_differs(dubins_system, dubins_study):
    spec = dubins_study.spec
    a = plan_nominal(dubins_system, spec, "rrt", 7, **DUBINS_MARGINS)
    b = plan_nominal(dubins_system, spec, "rrt", 7, **DUBINS_MARGINS)
    c = plan_nominal(dubins_system, spec, "rrt", 3, **DUBINS_MARGINS)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.u, b.u) and a.meta == b.meta
    assert a.N != c.N or not np.array_equal(a.u, c.u)


def test_default_margins_plan(dubins_system, dubins_study):
    """Default margins (5 % of Xo, 2.5 % of U) also give a valid plan, with goal bias."""
    spec = dubins_study.spec
    traj = plan_nominal(dubins_system, spec, "rrt", 1, goal_bias=0.1)
    check_plan(dubins_system, spec, traj, PlanningRegion.from_spec(spec))


def test_unreachable_target_raises_planning_error(dubins_system, dubins_study):
    """A wall across the map: the budget runs out and the error says what was tried."""
    s = dubins_study.spec
    wall = Box([2.0, 0.0, -math.pi / 2], [2.4, 2.0, math.pi / 2])
    spec = ReachAvoidSpec(s.operating, [wall], s.target, s.initial, s.inputs, s.disturbance)
    with pytest.raises(PlanningError) as info:
        plan_nominal(dubins_system, spec, "rrt", 0, max_nodes=800, **DUBINS_MARGINS)
    msg = str(info.value)
    assert "budget of 800 nodes" in msg and "iterations" in msg
    assert "closest node" in msg and "max-norm distance" in msg
    # the wall (inflated by 0.1) stops the tree at x1 < 1.9: at least 1.6 from Xt deflated
    dist = float(msg.rsplit("distance", 1)[1].split()[0])
    assert dist >= 1.6


def test_start_inside_target_still_takes_a_step(dubins_system, dubins_study):
    s = dubins_study.spec
    start = Box([4.2, 1.75, 0.0], [4.2, 1.75, 0.0])
    spec = ReachAvoidSpec(s.operating, s.unsafe, s.target, start, s.inputs, s.disturbance)
    traj = plan_nominal(dubins_system, spec, "rrt", 0, **DUBINS_MARGINS)
    assert traj.N >= 1
    check_plan(dubins_system, spec, traj, PlanningRegion.from_spec(spec, **DUBINS_MARGINS))


def test_small_budget_raises_instead_of_partial_path(dubins_system, dubins_study):
    with pytest.raises(PlanningError, match="budget of 30 nodes"):
        plan_nominal(dubins_system, dubins_study.spec, "rrt", 0, max_nodes=30, **DUBINS_MARGINS)


@pytest.mark.parametrize("planner, options, match", [
    ("rrt", {"max_node": 10}, "unknown planner option 'max_node'"),
    ("rrt", {"speed": 1.0}, "unknown planner option 'speed'"),
    ("rrt", {"steering": "planar_quadrotor"}, "unknown planner option 'steering'"),
    ("closed_loop_rrt", {"steering": "nope"}, "steering law 'nope'"),
    ("closed_loop_rrt", {"steering": "random_input"}, "steering law 'random_input'"),
    ("bogus", {}, "unknown planner 'bogus'"),
    ("rrt", {"max_nodes": 0}, "max_nodes"),
    ("rrt", {"goal_bias": 1.5}, "goal_bias"),
    ("rrt", {"state_margin": [0.1, 0.1]}, "state_margin"),
    ("rrt", {"state_margin": -0.1}, "state_margin"),
    ("rrt", {"state_margin": 0.8}, "deflating Xt"),
    ("rrt", {"input_margin": 9}, "input_margin"),
])
def test_bad_options_raise_study_file_error(dubins_system, dubins_study, planner, options, match):
    with pytest.raises(StudyFileError, match=match):
        plan_nominal(dubins_system, dubins_study.spec, planner, 0, **options)


def test_margins_accept_constant_expressions(dubins_system, dubins_study):
    region = PlanningRegion.from_spec(dubins_study.spec, [0.1, 0.1, "pi/10"], 0.2)
    assert region.state_margin == pytest.approx([0.1, 0.1, math.pi / 10], rel=1e-15)
    with pytest.raises(InputError, match="state_margin"):
        PlanningRegion.from_spec(dubins_study.spec, [0.1, 0.1, "x3"], 0.2)


def test_bad_seed(dubins_system, dubins_study):
    for seed in (-1, 1.5, True):
        with pytest.raises(StudyFileError, match="seed"):
            plan_nominal(dubins_system, dubins_study.spec, "rrt", seed)


def test_no_progress_bar_off_terminal(dubins_system, dubins_study, capsys):
    plan_nominal(dubins_system, dubins_study.spec, "rrt", 7, **DUBINS_MARGINS)
    assert capsys.readouterr().err == ""


def test_planner_defaults_lists_every_option():
    opts = planner_defaults("closed_loop_rrt")
    assert opts["steering"] == "planar_quadrotor"
    assert {"max_nodes", "extend_steps", "goal_bias", "speed", "kp", "ka"} <= set(opts)
    assert "steering" not in planner_defaults("rrt")


def test_seed_search_picks_closest(dubins_system, dubins_study):
    spec = dubins_study.spec
    lengths = {s: plan_nominal(dubins_system, spec, "rrt", s, **DUBINS_MARGINS).N for s in (3, 7)}
    seed, traj = seed_search(dubins_system, spec, "rrt", [3, 7], lengths[7] + 1, **DUBINS_MARGINS)
    assert seed == 7 and traj.N == lengths[7]


def test_tree_paths():
    tree = Tree(np.zeros(2), 1, 10, np.empty(0))
    tree.add_chain(0, np.array([[1.0, 0], [2, 0]]), np.array([[1.0], [1]]), np.empty((2, 0)))
    tree.add_chain(1, np.array([[1.0, 1]]), np.array([[2.0]]), np.empty((1, 0)))
    x, u = tree.path_to(3)
    assert np.array_equal(x, [[0, 0], [1, 0], [1, 1]]) and np.array_equal(u, [[1], [2]])
    x, u = tree.path_to(2)
    assert np.array_equal(x, [[0, 0], [1, 0], [2, 0]]) and np.array_equal(u, [[1], [1]])


# ---------------------------------------------------------------------------------------------
# Planar quadrotor (closed-loop RRT)
# ---------------------------------------------------------------------------------------------


def test_quintic_boundary_conditions():
    rng = np.random.default_rng(5)
    for _ in range(50):
        p0, v0, a0, p1, v1 = rng.normal(size=(5, 2))
        T = rng.uniform(0.1, 3)
        pos, vel, acc = eval_quintic(quintic(p0, v0, a0, p1, v1, T), np.array([0.0, T]))
        np.testing.assert_allclose([pos[0], vel[0], acc[0]], [p0, v0, a0], atol=1e-12)
        np.testing.assert_allclose([pos[1], vel[1], acc[1]], [p1, v1, np.zeros(2)], atol=1e-9)
        # velocity and acceleration are the derivatives of position
        t = np.linspace(0.2 * T, 0.8 * T, 5)
        h = 1e-6
        p_hi, v_hi, _ = eval_quintic(quintic(p0, v0, a0, p1, v1, T), t + h)
        p_lo, v_lo, _ = eval_quintic(quintic(p0, v0, a0, p1, v1, T), t - h)
        _, v_mid, a_mid = eval_quintic(quintic(p0, v0, a0, p1, v1, T), t)
        np.testing.assert_allclose((p_hi - p_lo) / (2 * h), v_mid, atol=1e-6)
        np.testing.assert_allclose((v_hi - v_lo) / (2 * h), a_mid, atol=1e-6)


def test_identify_quadrotor_parameters(quad):
    system, spec = quad
    model = identify_planar_quadrotor(system, spec)
    p = QUAD_PARAMS
    assert model.tau == pytest.approx(p["tau"], rel=1e-12)
    assert model.g == pytest.approx(p["g"], rel=1e-12)
    assert model.mass == pytest.approx(p["m"], rel=1e-12)
    assert model.kappa == pytest.approx(p["l"] / p["J"], rel=1e-12)


def test_identify_rejects_other_models(quad, dubins_system, dubins_study):
    _, spec = quad
    with pytest.raises(ModelError, match="n = 6, m = 2"):
        identify_planar_quadrotor(dubins_system, dubins_study.spec)
    # eq. (17) as misprinted in the paper (the last row updates x5) is not the model
    misprint = System.from_strings(
        ["x1", "x2", "x3", "x4", "x5", "x6"], ["u1", "u2"],
        ["x1 + tau*(x4*cos(x3) - x5*sin(x3))", "x2 + tau*(x4*sin(x3) + x5*cos(x3))",
         "x3 + tau*x6", "x4 + tau*(x5*x6 - g*sin(x3))",
         "x5 + tau*(-x4*x6 - g*cos(x3) + (u1 + u2)/m)", "x5 + x6 + tau*l*(u1 - u2)/J"],
        QUAD_PARAMS)
    with pytest.raises(ModelError, match="not the planar quadrotor"):
        identify_planar_quadrotor(misprint, spec)


def test_quadrotor_law_tracks_a_reference(quad):
    """From hover at (0.5, 0.5), a quintic to (1.5, 1.2) in 3 s then hold for 2 s: the closed
    loop of eq. (17) follows it within 5 cm and settles within 5 mm at near-zero attitude."""
    system, spec = quad
    region = PlanningRegion.from_spec(spec)
    law = PlanarQuadrotorSteering(system, spec, region, PlanarQuadrotorSteering.Options())
    tau = law.model.tau
    p0, p1 = np.array([0.5, 0.5]), np.array([1.5, 1.2])
    t = tau * np.arange(500)
    pos, vel, acc = eval_quintic(quintic(p0, np.zeros(2), np.zeros(2), p1, np.zeros(2), 3.0),
                                 np.minimum(t, 3.0))
    vel[t > 3.0] = 0.0
    acc[t > 3.0] = 0.0
    x0 = spec.initial.center
    xs, us = law.track(x0, pos, vel, acc)
    assert xs.shape == (500, 6), "left the planning region"
    assert np.abs(xs[:, :2] - pos).max() < 0.05
    assert np.abs(xs[-1, :2] - p1).max() < 5e-3
    assert np.abs(xs[-1, 2:]).max() < 1e-2
    assert np.all(region.inputs.contains(us))
    # the recorded inputs reproduce the states through f
    assert np.abs(replay(system, x0, us)[1:] - xs).max() < 1e-12


def test_quadrotor_law_rejects_bad_gain(quad):
    system, spec = quad
    region = PlanningRegion.from_spec(spec)
    with pytest.raises(StudyFileError, match="kp"):
        PlanarQuadrotorSteering(system, spec, region, PlanarQuadrotorSteering.Options(kp=-1.0))


def test_quadrotor_plan_deterministic_and_valid(quad):
    system, spec = quad
    a = plan_nominal(system, spec, "closed_loop_rrt", 1, **QUAD_MARGINS)
    b = plan_nominal(system, spec, "closed_loop_rrt", 1, **QUAD_MARGINS)
    c = plan_nominal(system, spec, "closed_loop_rrt", 7, **QUAD_MARGINS)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.u, b.u)
    assert not (a.N == c.N and np.array_equal(a.u, c.u))
    check_plan(system, spec, a, PlanningRegion.from_spec(spec, **QUAD_MARGINS))
    assert a.meta["steering"] == "planar_quadrotor"
    # the reference is C^2 across extensions: the applied inputs change by little per step
    assert np.abs(np.diff(a.u, axis=0)).max() < 0.2


# ---------------------------------------------------------------------------------------------
# The committed trajectories
# ---------------------------------------------------------------------------------------------


def _replan(system, spec, meta):
    opts = dict(meta["options"])
    if meta["planner"] != "rrt":
        opts["steering"] = meta["steering"]
    return plan_nominal(system, spec, meta["planner"], meta["seed"], **opts)


def _assert_replans_to(committed, again, twice):
    """The recorded seed and options give the committed trajectory again: bit for bit on one
    machine (the planner is deterministic), and to rounding on another (numpy's SIMD sin/cos
    differ in the last bits between CPUs: 6e-14 after 1192 quadrotor steps on two of ours)."""
    assert np.array_equal(again.x, twice.x) and np.array_equal(again.u, twice.u)
    assert again.N == committed.N
    np.testing.assert_allclose(again.x, committed.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(again.u, committed.u, rtol=0, atol=1e-9)


def test_committed_dubins_trajectory(dubins_system, dubins_study):
    traj = NominalTrajectory.load(dubins_study.nominal["file"])
    traj.validate(dubins_system, dubins_study.spec)
    assert traj.meta["planner"] == "rrt" and traj.N == traj.meta["N"]
    assert abs(traj.N - 260) <= 10  # the paper's N = 260
    _assert_replans_to(traj, _replan(dubins_system, dubins_study.spec, traj.meta),
                       _replan(dubins_system, dubins_study.spec, traj.meta))


def test_committed_quadrotor_trajectory(quad):
    system, spec = quad
    path = DATA / "quadrotor_nominal.npz"
    if not path.exists():
        pytest.skip("studies/data/quadrotor_nominal.npz not committed yet")
    traj = NominalTrajectory.load(path)
    traj.validate(system, spec)
    assert traj.meta["planner"] == "closed_loop_rrt" and traj.N == traj.meta["N"]
    assert abs(traj.N - 1190) <= 30  # the paper's N = 1190
    _assert_replans_to(traj, _replan(system, spec, traj.meta), _replan(system, spec, traj.meta))


@pytest.mark.slow
def test_many_seeds_valid(dubins_system, dubins_study, quad):
    """20 seeds per planner: every plan that succeeds satisfies eq. (2) and the margins."""
    for system, spec, planner, margins in [
            (dubins_system, dubins_study.spec, "rrt", DUBINS_MARGINS),
            (*quad, "closed_loop_rrt", QUAD_MARGINS)]:
        region = PlanningRegion.from_spec(spec, **margins)
        ok = 0
        for seed in range(20):
            try:
                traj = plan_nominal(system, spec, planner, seed, **margins)
            except PlanningError:
                continue
            check_plan(system, spec, traj, region)
            ok += 1
        assert ok >= 18
