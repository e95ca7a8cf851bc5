"""Failed rollouts come with the step, the coordinate and the amount."""

from __future__ import annotations

import numpy as np
import pytest

from setreps.controller import TrackingController
from setreps.problem import prepare_problem
from setreps.recursion import BackwardOptions, backward_recursion
from setreps.registry import get_backend
from setreps.simulate import rollouts
from tests.integrator import from_states, integrator_spec, integrator_system, straight_path


@pytest.fixture(scope="module")
def chain():
    problem = prepare_problem(integrator_system(), integrator_spec(), from_states(straight_path(40)), 0.99)
    return backward_recursion(problem, get_backend("zonotope"), BackwardOptions(nsc_max=5, delta_sc=[0.9, 0.9, 1, 1]))


class Pushed(TrackingController):
    """The tracking controller, with its last input pushed by ``push`` (a broken controller)."""

    push = np.zeros(2)

    def solve(self, x, k):
        out = super().solve(x, k)
        return out._replace(u=out.u + self.push) if k == self.result.N - 1 else out

    def solve_batch(self, X, k):  # what the rollouts call
        out = super().solve_batch(X, k)
        if k == self.result.N - 1:
            out.u[:] += self.push
        return out


def test_missed_target_names_coordinate_step_and_amount(chain):
    ctl = Pushed(chain, "affine", "inf")
    ctl.push = np.array([0.0, 2.0])  # x2 jumps by 2 at the last step: out of Xt = [4, 6] in x2
    report = rollouts(ctl, 4, seed=1, modes=("zero",))
    summary = report.summary()
    assert summary["missed_target"] == 4
    xt = chain.problem.spec.target
    for f in summary["failed_rollouts"]:
        assert f["outcome"] == "missed_target" and f["step"] == chain.N and f["coordinate"] == "x2"
        z = report.trajectories[f["rollout"], -1]
        assert f["set"] == "Xt" and f["amount"] == pytest.approx(z[1] - xt.hi[1]) and f["amount"] > 0


def test_unsafe_names_the_set(chain):
    ctl = Pushed(chain, "affine", "inf")
    ctl.push = np.array([5.0, 0.0])  # x1 beyond Xo = [0, 10] by about 4
    report = rollouts(ctl, 2, seed=1, modes=("zero",))
    unsafe = [f for f in report.failures if f["outcome"] == "unsafe"]
    assert len(unsafe) == 2 and all(f["set"] == "Xo" and f["coordinate"] == "x1" for f in unsafe)
    assert all(f["step"] == chain.N and 3.0 < f["amount"] < 5.0 for f in unsafe)
