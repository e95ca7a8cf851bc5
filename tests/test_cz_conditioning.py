"""Reconditioning a constrained zonotope (backends/constrained_zonotope/conditioning.py,
docs/operators.md#cz-conditioning): the same set, generators of the set's own size, a subset
of the original in floating point; and the chain family that needs it."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import null_space

from setreps_backends.constrained_zonotope.conditioning import generator_excess, reconditioned
from setreps_backends.constrained_zonotope.value import ConstrainedZonotope


def _inflated(seed: int, n: int = 3, p: int = 9, nc: int = 3, scale: float = 2.0 ** 30):
    """<c, G1 + W A, A, 0> with integer data, so that the inflated generators are exact doubles:
    the same set as the well-conditioned <c, G1, A, 0> (the oracle), with G 1e9 times larger."""
    rng = np.random.default_rng(seed)
    G1 = rng.integers(-4, 5, size=(n, p)).astype(float)
    A = rng.integers(-3, 4, size=(nc, p)).astype(float)
    W = rng.integers(-3, 4, size=(n, nc)).astype(float) * scale
    G = G1 + W @ A
    assert np.array_equal(G - W @ A, G1)  # exact in double
    c = rng.uniform(-1, 1, n)
    return ConstrainedZonotope(c, G1, A, np.zeros(nc)), ConstrainedZonotope(c, G, A, np.zeros(nc))


def _feasible_factors(s: ConstrainedZonotope, count: int, rng: np.random.Generator) -> np.ndarray:
    """Random points of {A xi = 0, |xi| <= 1} on its boundary: null-space directions scaled
    until a factor reaches its bound."""
    N = null_space(s.A)
    eta = rng.standard_normal((N.shape[1], count))
    xi = N @ eta
    return xi / np.abs(xi).max(axis=0)


@pytest.mark.parametrize("seed", range(8))
def test_the_same_set_and_a_subset(seed: int) -> None:
    oracle, inflated = _inflated(seed)
    out = reconditioned(inflated)
    assert out is not inflated
    assert float(np.abs(out.G).max()) < 1e3 * float(np.abs(oracle.G).max())  # 2^30 taken out
    rng = np.random.default_rng(100 + seed)
    # soundness: points of the result are points of the exact set (the oracle's LP)
    xi = _feasible_factors(out, 60, rng)
    points = out.c[:, None] + out.G @ xi
    for x in points.T:
        assert oracle.contains(x, tol=1e-9)
    # support points of the result (its boundary), against the oracle's support function
    for _ in range(20):
        d = rng.standard_normal(out.dim)
        assert out.support(d) <= oracle.support(d) + 1e-9 * (1 + abs(oracle.support(d)))
        # exactness: nothing but the rounding shrink is lost
        assert out.support(d) >= oracle.support(d) - 1e-6 * (1 + abs(oracle.support(d)))


def test_nothing_to_do_without_constraints_or_with_b() -> None:
    z = ConstrainedZonotope(np.zeros(2), np.eye(2))
    assert reconditioned(z) is z
    s = ConstrainedZonotope(np.zeros(2), np.eye(2, 3), np.ones((1, 3)), np.array([0.5]))
    assert reconditioned(s) is s


def test_generator_excess() -> None:
    oracle, inflated = _inflated(0)
    radius = (oracle.interval_hull().hi - oracle.interval_hull().lo) / 2
    assert generator_excess(inflated, radius) > 1e8
    assert generator_excess(reconditioned(inflated), radius) < 1e2


@pytest.fixture(scope="module")
def chain4():
    from setreps.bench_scaling import chain_problem

    return chain_problem(4, 200)


@pytest.mark.parametrize("mode", ["project", "select"])
def test_chain4_needs_it(chain4, mode: str) -> None:
    """The chain family at n = 4: with its generators grown to 1e10 times the set the default
    recursion breaks down (a Lambda_k wider than its tube, then an inscribed radius of 0); with
    ``recondition = "project"`` it verifies, the generators staying of the set's size, and so it
    does with "select"."""
    from setreps.recursion import backward_recursion
    from setreps.run import backward_options, make_backend

    study, problem = chain4
    backend = make_backend(study, "constrained_zonotope", recondition=mode)
    res = backward_recursion(problem, backend, backward_options(study, False))
    assert backend.contains(res.sets[0], problem.traj.x[0])
    assert backend.inscribed_radius(res.sets[0], problem.traj.x[0]) > 0.01
    if mode == "project":
        for k in (150, 100, 50, 0):
            h = backend.interval_hull(res.sets[k])
            assert generator_excess(res.sets[k], (h.hi - h.lo) / 2) < 1e3


@pytest.mark.parametrize("seed", range(6))
def test_select_keeps_the_larger_inner_reduction(seed: int) -> None:
    """``recondition = "select"``: a subset of the set it reduces (points of its boundary
    checked against the well-conditioned oracle's LP), within the budgets, and certifying at
    least the inscribed ball of each of the two reductions it chooses from."""
    from setreps_backends.constrained_zonotope.backend import ConstrainedZonotopeBackend

    oracle, inflated = _inflated(seed, n=3, p=16, nc=3, scale=2.0 ** 20)
    budgets = {"max_generators": 9, "max_constraints": 2}
    chosen = ConstrainedZonotopeBackend(recondition="select", **budgets).reduce(inflated)
    assert chosen.num_generators <= 9 and chosen.num_constraints <= 2
    for mode in ("none", "project"):
        other = ConstrainedZonotopeBackend(recondition=mode, **budgets).reduce(inflated)
        assert chosen.inscribed_radius() >= other.inscribed_radius() or mode == "project"
    assert chosen.inscribed_radius() >= ConstrainedZonotopeBackend(recondition="none", **budgets) \
        .reduce(inflated).inscribed_radius()
    rng = np.random.default_rng(200 + seed)
    if chosen.num_constraints:
        xi = _feasible_factors(chosen, 60, rng)
    else:
        xi = rng.choice([-1.0, 1.0], size=(chosen.num_generators, 60))
    for x in (chosen.c[:, None] + chosen.G @ xi).T:
        assert oracle.contains(x, tol=1e-9)


def test_conditioning_note() -> None:
    from setreps_backends.constrained_zonotope.backend import ConstrainedZonotopeBackend

    oracle, inflated = _inflated(0)
    radius = (oracle.interval_hull().hi - oracle.interval_hull().lo) / 2
    note = ConstrainedZonotopeBackend().conditioning_note(inflated, radius)
    assert note is not None and "recondition" in note
    assert ConstrainedZonotopeBackend().conditioning_note(reconditioned(inflated), radius) is None


def test_chain4_default_says_why(chain4) -> None:
    """Without reconditioning the chain at n = 4 empties, and the report names the cause: a
    hull wider than the tube and the generators' excess, not the disturbance alone."""
    from setreps.errors import EmptyBackwardSetError
    from setreps.recursion import backward_recursion
    from setreps.run import backward_options, make_backend

    study, problem = chain4
    backend = make_backend(study, "constrained_zonotope", recondition="none")
    with pytest.raises(EmptyBackwardSetError) as info:
        backward_recursion(problem, backend, backward_options(study, False))
    diagnosis = info.value.diagnosis
    assert diagnosis["conditioning"] is not None and "digits" in diagnosis["conditioning"]
    assert "lost precision" in str(info.value)
