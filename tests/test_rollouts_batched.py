"""Rollouts in lockstep groups: the batched controller gives the answers of the one-state
controller, the same seed gives the same rollouts over any number of workers, and the
disturbances have the distribution of their mode."""

from __future__ import annotations

import numpy as np
import pytest

from setreps import simulate
from setreps.controller import TrackingController
from setreps.errors import StudyFileError
from setreps.problem import prepare_problem
from setreps.recursion import BackwardOptions, backward_recursion
from setreps.registry import get_backend
from setreps.simulate import disturbances, rollouts
from tests.integrator import from_states, integrator_spec, integrator_system, straight_path


@pytest.fixture(scope="module")
def chain():
    problem = prepare_problem(integrator_system(), integrator_spec(), from_states(straight_path(30)), 0.99)
    return backward_recursion(problem, get_backend("zonotope"), BackwardOptions(nsc_max=5, delta_sc=[0.9, 0.9, 1, 1]))


@pytest.mark.parametrize("objective", ["inf", "interior"])
@pytest.mark.parametrize("relaxation", ["affine", "eq15"])
def test_batch_is_the_one_state_controller(chain, objective, relaxation):
    rng = np.random.default_rng(4)
    for k in (0, chain.N // 2, chain.N - 1):
        X = chain.backend.sample(chain.sets[k], rng, 40)
        whole = TrackingController(chain, relaxation, objective).solve_batch(X, k)
        one_by_one = TrackingController(chain, relaxation, objective)
        rows = [one_by_one.solve_batch(X[i:i + 1], k) for i in range(len(X))]
        assert not whole.errors and not any(r.errors for r in rows)
        np.testing.assert_array_equal(whole.u, np.vstack([r.u for r in rows]))  # the same bases, bit for bit
        single = TrackingController(chain, relaxation, objective)
        U = np.array([single.solve(x, k).u for x in X])  # f0, f1 through ``math``: rounding apart
        np.testing.assert_allclose(whole.u, U, rtol=0, atol=1e-9)
        lo, hi = single.input_box(k).lo, single.input_box(k).hi
        assert np.all((whole.u >= lo) & (whole.u <= hi))


def test_forget_gives_a_new_solvers_answers(chain):
    k = chain.N // 3
    rng = np.random.default_rng(5)
    first, second = chain.backend.sample(chain.sets[k], rng, 30), chain.backend.sample(chain.sets[k], rng, 30)
    used = TrackingController(chain, "affine", "inf")
    used.solve_batch(first, k)
    used.forget(k)
    np.testing.assert_array_equal(used.solve_batch(second, k).u,
                                  TrackingController(chain, "affine", "inf").solve_batch(second, k).u)


@pytest.mark.parametrize("initial", ["nominal", "lambda0"])
def test_same_seed_same_rollouts_over_any_workers(chain, monkeypatch, initial):
    monkeypatch.setattr(simulate, "GROUP", 16)  # 70 rollouts: 5 groups
    reports = [rollouts(TrackingController(chain, "affine", "inf"), 70, seed=9, initial=initial, workers=w)
               for w in (1, 2, 3)]
    for other in reports[1:]:
        np.testing.assert_array_equal(reports[0].trajectories, other.trajectories)
        for name in ("safe", "reached", "feasible", "fallbacks", "tolerance_hits"):
            np.testing.assert_array_equal(getattr(reports[0], name), getattr(other, name))
        assert reports[0].failures == other.failures and reports[0].modes == other.modes
    s = reports[0].summary()
    assert (s["unsafe"], s["missed_target"], s["infeasible"]) == (0, 0, 0)
    assert np.isfinite(reports[0].trajectories).all()
    assert reports[1].meta["workers"] == 2 and reports[0].meta["group"] == 16
    other_seed = rollouts(TrackingController(chain, "affine", "inf"), 70, seed=10, initial=initial)
    assert not np.array_equal(other_seed.trajectories, reports[0].trajectories)


class Pushed(TrackingController):
    """The tracking controller with its inputs at the last step pushed out of Xt."""

    def solve_batch(self, X, k):
        out = super().solve_batch(X, k)
        if k == self.result.N - 1:
            out.u[:, 1] += 2.0
        return out


def test_failures_are_the_same_over_workers(chain, monkeypatch):
    monkeypatch.setattr(simulate, "GROUP", 8)
    one, two = (rollouts(Pushed(chain, "affine", "inf"), 30, seed=2, workers=w) for w in (1, 2))
    assert one.summary()["missed_target"] == 30
    assert one.failures == two.failures and one.first_failure == two.first_failure
    assert [f["rollout"] for f in one.failures] == list(range(30))


def test_disturbances_have_their_modes_distribution():
    w = np.array([0.5, 0.0, 2.0])
    draws = np.random.default_rng(0).random((20000, 3))
    uniform = disturbances(np.array(["uniform"] * 20000, dtype=object), w, draws)
    assert np.all(np.abs(uniform) <= w) and np.all(uniform[:, 1] == 0)
    np.testing.assert_allclose(uniform.mean(axis=0), 0.0, atol=0.03)
    np.testing.assert_allclose(uniform.var(axis=0), w ** 2 / 3, rtol=0.05)
    vertex = disturbances(np.array(["vertex"] * 20000, dtype=object), w, draws)
    assert np.all(np.abs(vertex) == w)
    np.testing.assert_allclose((vertex[:, [0, 2]] > 0).mean(axis=0), 0.5, atol=0.02)
    modes = np.array(["zero", "uniform", "vertex"], dtype=object)
    mixed = disturbances(modes, w, draws[:3])
    assert np.all(mixed[0] == 0) and np.all(np.abs(mixed[2]) == w)


def test_workers_must_be_positive(chain):
    with pytest.raises(StudyFileError, match="workers"):
        rollouts(TrackingController(chain, "affine", "inf"), 4, workers=0)


def test_interior_in_perspective_form_is_the_minimal_gauge(chain):
    from setreps.tracking_lp import SIGMA_MAX

    ctl = TrackingController(chain, "affine", "interior")
    rng = np.random.default_rng(6)
    for k in (1, chain.N // 2):
        solver = ctl.step_solver(k)
        assert solver._perspective is not None  # a zonotope target: the compiled path's form
        X = chain.backend.sample(chain.sets[k], rng, 30)
        out = ctl.solve_batch(X, k)
        ys, Ms = ctl._dynamics_batch(X, k, False)
        for i in range(len(X)):
            minimal = solver.gauge(ys[i], Ms[i])  # the original form, s free above
            assert out.gauge[i] == pytest.approx(max(minimal, 1 / SIGMA_MAX), abs=1e-8)
            nxt = ys[i] + Ms[i] @ out.u[i]
            assert chain.backend.contains(chain.sets[k + 1], nxt, tol=1e-7)
        assert solver.dense_counts["optimal"] >= len(X)


def test_single_factor_bounds_without_factors():
    from setreps.tracking_lp import _single_factor_bounds

    lb, ub = np.full(3, -np.inf), np.full(3, np.inf)
    single = _single_factor_bounds(np.ones((4, 3)), 3, np.ones(4), lb, ub, np.zeros(0, int))
    assert not single.any() and np.all(np.isinf(lb)) and np.all(np.isinf(ub))


def test_started_rollouts_run_while_the_caller_works_and_stop_with_the_block(chain, monkeypatch):
    """``start_rollouts``: the forked workers' report is the one of ``rollouts``; the state the
    caller changes after the start does not reach them; a block left without the report stops
    the workers (``setreps run`` measures its steps table inside such a block)."""
    import multiprocessing

    from setreps.simulate import start_rollouts

    monkeypatch.setattr(simulate, "GROUP", 16)
    ctl = TrackingController(chain, "affine", "inf")
    expected = rollouts(TrackingController(chain, "affine", "inf"), 40, seed=3, workers=1)
    with start_rollouts(ctl, 40, seed=3, workers=2) as job:
        ctl.solve_batch(chain.backend.sample(chain.sets[0], np.random.default_rng(1), 8), 0)  # the caller works
        report = job.report()
    np.testing.assert_array_equal(report.trajectories, expected.trajectories)
    assert report.meta["workers"] == 2 and report.safe.all() and report.reached.all()
    with pytest.raises(RuntimeError, match="the caller failed"):
        with start_rollouts(TrackingController(chain, "affine", "inf"), 40, seed=3, workers=2):
            assert len(multiprocessing.active_children()) >= 2
            raise RuntimeError("the caller failed")
    assert not multiprocessing.active_children()
