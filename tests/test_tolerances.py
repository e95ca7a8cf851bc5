"""Theorem 8 in floating point (``setreps.tolerances``): what the controller accepts lies in
the sets that the verdict checks, exactly."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from setreps.controller import TrackingController
from setreps.problem import prepare_problem
from setreps.recursion import BackwardOptions, backward_recursion
from setreps.registry import get_backend
from setreps.tolerances import ACCEPTANCE, SET_MARGIN
from tests.integrator import from_states, integrator_spec, integrator_system, straight_path


@pytest.fixture(scope="module")
def chain():
    system, spec = integrator_system(), integrator_spec()
    problem = prepare_problem(system, spec, from_states(straight_path(60)), 0.99)
    return backward_recursion(problem, get_backend("zonotope"), BackwardOptions(nsc_max=5, delta_sc=[0.9, 0.9, 1, 1]))


def test_margin_covers_what_the_controller_accepts(chain):
    """Every tube scaled up by 1 + ACCEPTANCE about x~_k stays in Xo \\ Xu (Xt at k = N):
    the vertices of the enlarged boxes, with no tolerance."""
    problem = chain.problem
    spec, x, r = problem.spec, problem.traj.x, problem.tubes.x_radius
    signs = np.array(list(itertools.product((-1.0, 1.0), repeat=x.shape[1])))
    for k in range(problem.N + 1):
        corners = x[k] + (1.0 + ACCEPTANCE) * signs * r[k]
        inside = spec.target.contains(corners) if k == problem.N else spec.is_safe(corners)
        assert np.all(inside), k
    assert SET_MARGIN > ACCEPTANCE


@pytest.mark.parametrize("objective", ["inf", "tracking"])
def test_accepted_inputs_keep_every_vertex_disturbance_in_the_target(chain, objective):
    """The paper's objective pushes x+ onto the boundary of Phi_{N-1}, and Lambda_N shares a
    face with Xt; with each vertex w of W the last state must still be in Xt exactly, and every
    input in U exactly."""
    problem = chain.problem
    spec, system = problem.spec, problem.system
    ctl = TrackingController(chain, "affine", objective)
    rng = np.random.default_rng(3)
    k = problem.N - 1
    states = chain.backend.sample(chain.sets[k], rng, 200)
    w = spec.w * np.array(list(itertools.product((-1.0, 1.0), repeat=system.n)))
    for x in states:
        u = ctl(x, k)
        assert np.all(spec.inputs.contains(u))
        nxt = system.f(np.repeat(x[None], len(w), axis=0), np.repeat(u[None], len(w), axis=0)) + w
        assert np.all(spec.target.contains(nxt)), (x, u)
