"""``setreps.interruptible``: a C call in a child process, stopped by the time limit."""

from __future__ import annotations

import multiprocessing as mp
import time

import numpy as np
import pytest

from setreps.deadline import Deadline
from setreps.errors import ComputationError, TimeLimitError
from setreps.interruptible import can_fork, in_child

pytestmark = pytest.mark.skipif(not can_fork(), reason="no fork here: in_child calls directly")


def _fails(x: float) -> float:
    raise ValueError(f"no answer for {x}")


def test_the_child_gives_the_direct_answer_and_names_its_failure(rng):
    A = rng.normal(size=(40, 5))
    assert np.array_equal(in_child(np.linalg.qr, A)[1], np.linalg.qr(A)[1])
    with pytest.raises(ComputationError, match="_fails in a child process: ValueError: no answer for 2.5"):
        in_child(_fails, 2.5)
    assert not mp.active_children()


def test_a_time_limit_stops_a_call_in_the_child():
    """The call the limit could not stop in the parent (one long C call, here a sleep of 30 s
    in the child) ends with TimeLimitError soon after the limit, and the child is killed."""
    t0 = time.perf_counter()
    with pytest.raises(TimeLimitError):
        with Deadline(0.3) as deadline, deadline.guarded():
            in_child(time.sleep, 30.0)
    assert time.perf_counter() - t0 < 10.0
    assert not mp.active_children()


def test_an_isolated_hull_is_the_direct_one(rng, monkeypatch):
    """``hull_of_points`` from ISOLATED_DIM dimensions up runs qhull in a child: the same rows
    and vertices as the direct call."""
    from setreps_backends.hpolytope import hull, vertices

    Z = rng.normal(size=(40, 7))
    isolated = hull.hull_of_points(Z, np.zeros(7))
    monkeypatch.setattr(vertices, "ISOLATED_DIM", 8)
    direct = hull.hull_of_points(Z, np.zeros(7))
    assert np.array_equal(isolated.H, direct.H) and np.array_equal(isolated.h, direct.h)
    assert np.array_equal(isolated.vertices, direct.vertices)


def test_an_isolated_enumeration_is_the_direct_one_and_fails_as_a_polytope_error(rng, monkeypatch):
    """The vertex enumeration of a 7-D set runs each method in a child: the same vertices as the
    direct calls; a method that fails in the child fails as ``PolytopeComputationError``, so
    the next method of the list is tried (here the last one, which gives the vertices)."""
    from setreps_backends.hpolytope import HPolytope, vertices

    n = 7
    H = np.vstack([np.eye(n), -np.eye(n), rng.normal(size=(6, n))])
    P = HPolytope(H, np.r_[np.ones(2 * n), np.abs(rng.normal(size=6)) + 1.0])
    child = vertices.enumerate_vertices(P, vertices.FAST)
    monkeypatch.setattr(vertices, "ISOLATED_DIM", n + 1)
    direct = vertices.enumerate_vertices(P, vertices.FAST)
    assert np.array_equal(child.vertices, direct.vertices)
    assert np.array_equal(child.incidence, direct.incidence)
    monkeypatch.setattr(vertices, "ISOLATED_DIM", n)

    def broken(A: np.ndarray, b: np.ndarray) -> np.ndarray:
        raise vertices.PolytopeComputationError("a broken enumeration")

    with pytest.raises(vertices.PolytopeComputationError, match="broken in a child process.*a broken enumeration"):
        vertices.isolated(broken, P.H, P.h)
    both = vertices.enumerate_vertices(P, (broken, vertices.qhull_vertices))
    assert np.array_equal(both.vertices, child.vertices)
    assert not mp.active_children()
