"""The ZonoOpt comparison of ``setreps bench`` (issue 9), on the last 3 backward steps of the
Dubins study: the replay reproduces the recursion, ZonoOpt's formulas on setreps' arrays give
ZonoOpt's sets, the backend's chain is close to ZonoOpt's and inside the exact chain, the Vinod
difference has its defining property, and membership answers match the known gauge.

Skipped where zonoopt (``pip install setreps[bench]``) is missing, except the error test."""

from __future__ import annotations

import sys
from itertools import product

import numpy as np
import pytest

from setreps_backends.constrained_zonotope import sample
from setreps import bench_zonoopt as bz
from setreps.errors import InputError, ShapeError
from setreps.geometry import gauge

STEPS = 3
#: The backend's chain (box faces pruned, redundancy removed) and ZonoOpt's (every face kept)
#: are different inner approximations of the same sets: their support functions differ by
#: 0.2 % after 15 steps; after 3 they must agree to this.
CHAIN_GAP = 0.01
#: LP tolerance on support values and gauges (the LPs' feasibility tolerance is 1e-7 on
#: factors of size 1; supports are ~0.1-1 here).
LP_TOL = 1e-6


@pytest.fixture(scope="module")
def zonoopt():
    return pytest.importorskip("zonoopt")


@pytest.fixture(scope="module")
def replay(zonoopt):
    return bz.replay_data(STEPS)


@pytest.fixture(scope="module")
def chain(replay):
    return bz.setreps_chain(replay)


def test_missing_zonoopt_is_an_input_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "zonoopt", None)  # `import zonoopt` raises ImportError
    assert not bz.zonoopt_available()
    with pytest.raises(InputError, match=r"pip install setreps\[bench\]"):
        bz.bench_zonoopt(1, steps=1)


def test_replay_steps_are_bad_input(zonoopt):
    with pytest.raises(InputError, match="steps"):
        bz.replay_data(0)


def test_conversion_round_trip(chain, zonoopt):
    s = chain[-1]
    back = bz.from_zonoopt(bz.to_zonoopt(s))
    assert bz.same_arrays(back, s)
    with pytest.raises(ShapeError):
        bz.from_zonoopt(zonoopt.EmptySet(3))


def test_replay_reproduces_the_recursion(replay, chain):
    """The backend's chain on the fixed data gives the sets Algorithm 1 + reduce computed."""
    assert [st.k for st in replay.steps] == list(range(replay.problem.N - 1, replay.problem.N - 1 - STEPS, -1))
    assert len(chain) == STEPS + 1
    for ours, recorded in zip(chain, replay.sets):
        assert bz.same_arrays(ours, recorded)


def test_zonoopt_formulas_give_zonoopt_sets(replay):
    """setreps' arrays through ZonoOpt's formulas (every face intersected) = ZonoOpt's chain."""
    theirs = bz.from_zonoopt(bz.zonoopt_chain(replay))
    ours = bz.setreps_algebra_chain(replay)
    assert bz.same_arrays(ours, theirs)
    rng = np.random.default_rng(1)
    dirs = bz.unit_directions(rng, 50, ours.dim)
    np.testing.assert_allclose(bz.support_values(ours, dirs), bz.support_values(theirs, dirs), rtol=0, atol=1e-12)


def test_backend_chain_close_to_zonoopt(replay, chain):
    theirs = bz.from_zonoopt(bz.zonoopt_chain(replay))
    cmp = bz.compare_sets(chain[-1], theirs, replay.backend, np.random.default_rng(2), 100, 40)
    assert cmp.max_rel_gap < CHAIN_GAP
    assert abs(cmp.radius_a - cmp.radius_b) <= CHAIN_GAP * cmp.radius_b
    # neither is far outside the other
    assert cmp.a_in_b < 1 + CHAIN_GAP and cmp.b_in_a < 1 + CHAIN_GAP


def test_both_chains_inside_the_exact_chain(replay, chain):
    """ZonoOpt's exact Pontryagin difference (translates intersected: another algorithm than
    Vinod's) gives the exact chain through the same boxes; both inner chains lie inside it."""
    exact = bz.from_zonoopt(bz.zonoopt_chain(replay, exact=True))
    rng = np.random.default_rng(3)
    dirs = bz.unit_directions(rng, 40, exact.dim)
    h_exact = bz.support_values(exact, dirs)
    for inner in (chain[-1], bz.from_zonoopt(bz.zonoopt_chain(replay))):
        assert np.all(bz.support_values(inner, dirs) <= h_exact + LP_TOL)
    for x in sample(chain[-1], rng, 20):
        assert exact.contains(x, tol=1e-7)


def test_vinod_difference_has_its_defining_property(replay):
    """z in S minus W  <=>  z + v in S for every vertex v of the box W (exact LPs)."""
    be = replay.backend
    rng = np.random.default_rng(4)
    for i, step in enumerate(replay.steps):
        minuend = replay.sets[i]
        phi = be.difference(minuend)(step.w_bar)
        vertices = np.array(list(product((-1.0, 1.0), repeat=minuend.dim))) * step.w_bar
        for z in sample(phi, rng, 24):
            assert all(minuend.contains(z + v) for v in vertices)


def test_vinod_difference_inside_zonoopt_exact(replay):
    cmp = bz.exact_difference_gap(replay, STEPS - 1, np.random.default_rng(5), 60, 30)
    assert cmp.a_in_b <= 1 + LP_TOL  # the Vinod set is inside the exact difference
    assert cmp.mean_rel_gap <= 0  # and smaller on average
    assert cmp.max_rel_gap < CHAIN_GAP


def test_membership_matches_the_known_gauge(chain, zonoopt):
    """c + (1 + d)(p - c) with p a support point has gauge 1 + d: setreps' LP gets every point
    right, the generic gauge LP confirms the gauge, and ZonoOpt's ADMM errs only one way
    (it calls a point outside only with an infeasibility certificate)."""
    s = chain[-1]
    rng = np.random.default_rng(6)
    points, delta = bz.membership_points(s, rng, rays=6)
    enc = s.encoding()
    np.testing.assert_allclose([gauge(enc, x) for x in points], 1 + delta, rtol=0, atol=LP_TOL)
    inside_sr = np.array([s.contains(x) for x in points])
    z = bz.to_zonoopt(s)
    inside_zo = np.array([z.contains_point(x) for x in points])
    m = bz.compare_membership(inside_sr, inside_zo, delta)
    assert m.setreps_wrong == 0
    assert m.zonoopt_false_outside == 0
    assert m.points == len(points) == 6 * len(bz.DELTAS)
    assert m.zonoopt_wrong == m.zonoopt_false_inside == sum(m.wrong_by_delta.values())
    assert m.worst_delta < 0.1  # ADMM at 1e-3 tolerances: wrong only near the boundary


def test_bench_rows(zonoopt):
    rows = bz.bench_zonoopt(1, steps=2)
    assert [r.workload for r in rows] == ["CZ 2 backward steps: setreps vs ZonoOpt",
                                          "CZ 2 backward steps, ZonoOpt's formulas (no LP): setreps vs ZonoOpt",
                                          "CZ point membership: setreps vs ZonoOpt [ms/point]"]
    for r in rows:
        row = r.row()
        assert np.isfinite(row["seconds"]) and row["seconds"] > 0
        assert np.isfinite(row["baseline_seconds"]) and row["baseline_seconds"] > 0
    assert "same sets as ZonoOpt to 1e-12: True" in rows[1].detail
    assert "exact LP wrong 0" in rows[2].detail
    assert "support gap setreps vs ZonoOpt" in rows[0].detail
