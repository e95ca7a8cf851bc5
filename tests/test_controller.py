"""The tracking controller of eq. (15), its relaxations and objectives, and closed-loop
rollouts under random and vertex disturbances."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from setreps_backends.zonotope import Zonotope, ZonotopeBackend
from setreps.controller import TrackingController
from setreps.errors import (ControllerInfeasibleError, NotAffineInControlError,
                            StateOutsideSetError, StudyFileError)
from setreps.geometry import gauge
from setreps.recursion import BackwardOptions, backward_recursion
from setreps.simulate import rollouts
from tests.oracles import box_vertices


@pytest.fixture(scope="module")
def ext_result(ext_problem):
    return backward_recursion(ext_problem, ZonotopeBackend(epsilon=0.1, order=30),
                              BackwardOptions(1000, [1, 1, 0.4, 0.4, 1], progress=False))


@pytest.mark.parametrize("relaxation", ["eq15", "hull", "affine"])
@pytest.mark.parametrize("objective", ["inf", "tracking", "interior"])
def test_inputs_keep_every_disturbance_inside(ext_result, relaxation, objective, rng):
    ctl = TrackingController(ext_result, relaxation, objective)
    problem = ext_result.problem
    for k in range(0, problem.N, 10):
        nxt = ext_result.sets[k + 1].encoding()
        for x in ext_result.backend.sample(ext_result.sets[k], rng, 6):
            out = ctl.solve(x, k)
            assert ext_result.input_box(k).contains(out.u, tol=1e-9)
            for v in box_vertices(problem.spec.w):
                assert gauge(nxt, problem.system.f(x, out.u) + v) <= 1 + 1e-7


def test_objectives_do_what_they_say(ext_result, rng):
    k = 5
    xs = ext_result.backend.sample(ext_result.sets[k], rng, 20)
    by = {o: [TrackingController(ext_result, "affine", o).solve(x, k) for x in xs]
          for o in ("inf", "tracking", "interior")}
    u_nom = ext_result.problem.traj.u[k]
    system = ext_result.problem.system
    target = TrackingController(ext_result, "affine", "interior").step_solver(k)
    for x, a, b, c in zip(xs, by["inf"], by["tracking"], by["interior"]):
        assert np.abs(a.u).max() <= np.abs(b.u).max() + 1e-9
        assert np.abs(b.u - u_nom).max() <= np.abs(a.u - u_nom).max() + 1e-9
        y, M = system.f0_f1_point(x)
        gauges = [target.gauge(y + M @ o.u, np.zeros_like(M)) for o in (a, b)]
        assert c.gauge <= min(gauges) + 1e-9 and max(gauges) <= 1 + 1e-7


def test_state_outside_lambda_is_refused(ext_result):
    x = ext_result.problem.traj.x[3] + 10 * ext_result.steps[3].rx
    with pytest.raises(StateOutsideSetError, match="not in Lambda_3") as err:
        TrackingController(ext_result, "affine", "inf").solve(x, 3)
    assert err.value.step == 3 and err.value.gauge > 1


def test_infeasible_lp_is_an_error_not_an_input(ext_result):
    """A (deliberately broken) target far from the reachable states: the state is in
    Lambda_k, the LP has no solution, and the controller says so."""
    broken = dataclasses.replace(ext_result, phi=list(ext_result.phi))
    k = 7
    far = Zonotope(broken.phi[k].c + 100.0, broken.phi[k].G)
    broken.phi[k] = far
    ctl = TrackingController(broken, "eq15", "inf")
    with pytest.raises(ControllerInfeasibleError, match="k=7"):
        ctl.solve(ext_result.problem.traj.x[k], k)


def test_relaxation_checks(ext_result, dubins_system):
    with pytest.raises(StudyFileError, match="relaxation"):
        TrackingController(ext_result, "nonsense")
    with pytest.raises(StudyFileError, match="input_set"):
        TrackingController(ext_result, "eq15", input_set="U")
    non_affine = dataclasses.replace(ext_result.problem, system=_non_affine(dubins_system))
    with pytest.raises(NotAffineInControlError):
        TrackingController(dataclasses.replace(ext_result, problem=non_affine), "affine")


def _non_affine(system):
    from setreps.system import System

    return System.from_strings(["x1", "x2", "x3"], ["u1", "u2"],
                               ["x1 + u1*cos(x3)", "x2 + u1*sin(x3)", "x3 + u2**3"])


@pytest.mark.parametrize("initial", ["nominal", "lambda0"])
def test_rollouts_random_and_vertex_disturbances(ext_result, initial):
    ctl = TrackingController(ext_result, "affine", "inf")
    rep = rollouts(ctl, 40, seed=3, modes=("uniform", "vertex"), initial=initial)
    s = rep.summary()
    assert s["rollouts"] == 40 and s["by_mode"] == {"uniform": 20, "vertex": 19, "zero": 1}
    assert (s["unsafe"], s["missed_target"], s["infeasible"]) == (0, 0, 0)
    assert np.isfinite(rep.trajectories).all()
    assert ext_result.problem.spec.target.contains(rep.trajectories[:, -1]).all()
