"""A planar integrator x+ = x + u between two unsafe boxes: any state path is a trajectory with
u_k = x_{k+1} - x_k. Shared by the eq. (2) tests and the error catalogue."""

from __future__ import annotations

import numpy as np

from setreps.boxes import Box
from setreps.spec import ReachAvoidSpec
from setreps.system import System
from setreps.trajectory import NominalTrajectory

N_STEPS = 250


def integrator_system() -> System:
    return System.from_strings(["x1", "x2"], ["u1", "u2"], ["x1 + u1", "x2 + u2"], name="integrator")


def integrator_spec(**changes) -> ReachAvoidSpec:
    boxes = dict(
        operating=Box([0.0, 0.0], [10.0, 10.0], name="Xo"),
        unsafe=[Box([4.0, 0.0], [6.0, 3.0], name="Xu1"), Box([4.0, 7.0], [6.0, 10.0], name="Xu2")],
        target=Box([8.0, 4.0], [9.5, 6.0], name="Xt"),
        initial=Box([1.0, 5.0], [1.0, 5.0], name="Xi"),
        inputs=Box([-1.0, -1.0], [1.0, 1.0], name="U"),
        disturbance=Box([-0.01, -0.01], [0.01, 0.01], name="W"),
    )
    boxes.update(changes)
    return ReachAvoidSpec(**boxes)


def straight_path(steps: int = N_STEPS) -> np.ndarray:
    """From (1, 5) to (9, 5), between the two unsafe boxes."""
    t = np.linspace(0.0, 1.0, steps + 1)[:, None]
    return np.array([1.0, 5.0]) + t * np.array([8.0, 0.0])


def from_states(x: np.ndarray) -> NominalTrajectory:
    """Inputs u_k = x_{k+1} - x_k, and the states re-integrated so eq. (2)'s first line holds."""
    u = np.diff(x, axis=0)
    xs = np.empty_like(x)
    xs[0] = x[0]
    for k in range(u.shape[0]):
        xs[k + 1] = xs[k] + u[k]
    return NominalTrajectory(xs, u, {"planner": "straight line"})
