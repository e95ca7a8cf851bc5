"""The limits of the method are stated before the recursion: directions that the inputs of the
linearization cannot move (``setreps.controllability``)."""

from __future__ import annotations

import numpy as np

from setreps.boxes import Box
from setreps.controllability import controllability_report
from setreps.problem import prepare_problem
from setreps.spec import ReachAvoidSpec
from setreps.system import System
from setreps.trajectory import NominalTrajectory


def _problem(dynamics: list[str], w: float = 1e-4):
    system = System.from_strings(["x1", "x2", "x3"], ["u1"], dynamics, name="yaw")
    N = 60
    x = np.empty((N + 1, 3))
    u = np.full((N, 1), 0.1)
    x[0] = [0.0, 0.5, 0.0]
    for k in range(N):
        x[k + 1] = system.f(x[k:k + 1], u[k:k + 1])[0]
    spec = ReachAvoidSpec(Box([-20, -20, -20], [20, 20, 20]), [], Box(x[-1] - 0.5, x[-1] + 0.5), Box(x[0], x[0]),
                          Box([-1], [1]), Box(-w * np.ones(3), w * np.ones(3)))
    return prepare_problem(system, spec, NominalTrajectory(x, u), 0.99)


def test_a_constant_rate_is_named_uncontrollable():
    """x2 is a constant rate (x2+ = x2) that drives x1; no input reaches either."""
    report = controllability_report(_problem(["x1 + 0.1*x2", "x2", "x3 + 0.1*u1"]))
    assert report["verdict"] == "uncontrollable" and report["disturbed"]
    assert set(report["coordinates"]) <= {"x1", "x2"} and report["coordinates"]
    assert "empty" in report["text"]


def test_a_chain_of_integrators_is_controllable():
    report = controllability_report(_problem(["x1 + 0.1*x2", "x2 + 0.1*x3", "x3 + 0.1*u1"]))
    assert report["verdict"] == "controllable" and report["ratio"] > 1e-4


def test_a_weak_coupling_is_named_weak():
    """x1 feels the input only through a 1e-5 coupling to x2."""
    report = controllability_report(_problem(["x1 + 1e-5*x2", "x2 + 0.1*x3", "x3 + 0.1*u1"]))
    assert report["verdict"] == "weak" and report["coordinates"][0] == "x1"
