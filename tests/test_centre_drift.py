"""eq. (12) on a stable system over a long horizon: A_k^{-1} expands, so a rounding offset of
the centre of A_k^{-1}(Phi + Psi) from x~_k would compound tenfold every few steps. Each
backend recentres its intersection at x~_k (inner), so the chain reaches k = 0 centred."""

from __future__ import annotations

import numpy as np
import pytest

from setreps.boxes import Box
from setreps.problem import prepare_problem
from setreps.recursion import BackwardOptions, backward_recursion
from setreps.registry import get_backend
from setreps.spec import ReachAvoidSpec
from setreps.system import System
from setreps.trajectory import NominalTrajectory

N_STEPS = 150


@pytest.fixture(scope="module")
def stable_problem():
    system = System.from_strings(["x1", "x2"], ["u1"],
                                 ["0.8*x1 + 0.1*x2", "0.8*x2 + 0.1*u1 + 0.01*x1**2"], name="stable")
    x = np.empty((N_STEPS + 1, 2))
    u = np.full((N_STEPS, 1), 0.5)
    x[0] = [1.0, 0.2]
    for k in range(N_STEPS):
        x[k + 1] = system.f(x[k:k + 1], u[k:k + 1])[0]
    spec = ReachAvoidSpec(Box([-3, -3], [3, 3]), [], Box(x[-1] - 0.5, x[-1] + 0.5), Box(x[0], x[0]),
                          Box([-2], [2]), Box([-1e-4, -1e-4], [1e-4, 1e-4]))
    return prepare_problem(system, spec, NominalTrajectory(x, u), 0.99)


# the CZ's closed-form difference ([G; A]^+ [I; 0]) empties this chain at k = 51 for the method's
# own reasons; its LP-optimized Gamma with a reduction reaches k = 0
@pytest.mark.parametrize("backend, options", [
    ("zonotope", {}), ("constrained_zonotope", {"gamma": "lp", "max_generators": 20, "max_constraints": 8}),
    ("ellipsoid", {}), ("box", {})])
def test_long_stable_horizon_stays_centred(stable_problem, backend, options):
    be = get_backend(backend, **options)
    result = backward_recursion(stable_problem, be, BackwardOptions(nsc_max=10, delta_sc=[0.9, 0.9, 1]))
    x = stable_problem.traj.x
    assert be.contains(result.sets[0], x[0])
    offsets = np.array([np.abs(be.center(s) - x[k]).max() for k, s in enumerate(result.sets)])
    assert offsets.max() <= 1e-11, int(offsets.argmax())  # CZ: recentred once above 1e-12 (relative)
    rng = np.random.default_rng(0)
    for k in (0, N_STEPS // 2, N_STEPS - 1):  # inner: every point of Lambda_k lies in T_x,k
        pts = be.sample(result.sets[k], rng, 50)
        assert np.all(result.state_box(k).contains(pts, tol=1e-7)), k  # CZ samples: LP points
