"""Theorem 8 / Algorithm 1 on the backend contract (zonotope backend, external Dubins data)."""

from __future__ import annotations

import numpy as np
import pytest

from setreps_backends.zonotope import ZonotopeBackend
from setreps.backend import Tag
from setreps.controller import TrackingController
from setreps.errors import ContractError, EmptyBackwardSetError, ShapeError, SolverError, StudyFileError
from setreps.geometry import gauge
from setreps.recursion import BackwardOptions, backward_recursion, optimized_boxes
from tests.oracles import box_vertices

OPTS = BackwardOptions(1000, [1, 1, 0.4, 0.4, 1], progress=False)


@pytest.fixture(scope="module")
def ext_result(ext_problem):
    return backward_recursion(ext_problem, ZonotopeBackend(epsilon=0.1, order=30), OPTS)


def test_chain_reaches_k0_and_contains_x0(ext_result, ext_problem):
    be = ext_result.backend
    assert ext_result.N == ext_problem.N == 61
    assert be.contains(ext_result.sets[0], ext_problem.traj.x[0])
    for k, s in enumerate(ext_result.sets):
        # every Lambda_k is centred at x~_k and lies in T_x,k (inside Xo \ Xu)
        np.testing.assert_allclose(s.c, ext_problem.traj.x[k], atol=1e-12)
        assert ext_result.state_box(k).contains_box(be.interval_hull(s), tol=1e-9)
        assert s.num_generators <= 90
    for rec in ext_result.steps:
        assert rec.size > 0 and rec.seconds > 0 and rec.candidates_evaluated >= rec.candidate + 1
        np.testing.assert_array_less(0, rec.rx)


def test_one_step_guarantee_holds_for_the_nonlinear_system(ext_result, ext_problem, rng):
    """Lemma 1 + Lemma 5 in action: from points of Lambda_k (extreme points included) the
    eq. (15) controller's input takes f(x, u) + w into Lambda_{k+1} for every vertex w of W."""
    ctl = TrackingController(ext_result, "eq15", "inf")
    system, w = ext_problem.system, ext_problem.spec.w
    for k in range(0, ext_problem.N, 6):
        nxt = ext_result.sets[k + 1].encoding()
        for x in ext_result.backend.sample(ext_result.sets[k], rng, 12):
            u = ctl(x, k)
            assert ext_result.input_box(k).contains(u, tol=1e-9)
            for v in box_vertices(w):
                assert gauge(nxt, system.f(x, u) + v) <= 1 + 1e-7


def test_algorithm1_keeps_a_running_maximum(ext_problem):
    """Sizes 0, 0, 1, 3, 2, 5: the printed Algorithm 1 (m never updated) would accept 2 since
    2 >= 0; with the running maximum it stops at the first decrease and returns candidate 3."""
    script = [0.0, 0.0, 1.0, 3.0, 2.0, 5.0]

    class Scripted(ZonotopeBackend):
        calls = 0

        def difference(self, minuend):  # never empty, so every candidate reaches size()
            return lambda w_bar, final=False: minuend

        def size(self, s):
            out = script[min(Scripted.calls, len(script) - 1)]
            Scripted.calls += 1
            return out

    be = Scripted(epsilon=0.1)
    factors = OPTS.factors(5)
    lam = be.from_box(ext_problem.tubes.state_box(ext_problem.N))
    i, *_rest, evaluated, size, _final, _failed = optimized_boxes(be, ext_problem, ext_problem.N - 1, lam, factors)
    assert (i, evaluated, size) == (3, 5, 3.0)


class _Flaky(ZonotopeBackend):
    """Zonotopes whose candidate LPs "fail" (SolverError) on the candidates listed in
    ``fail`` (by their index at a step: the call count since the step's difference)."""

    tags = {**ZonotopeBackend.tags, "candidate": Tag.EXACT}  # the composition, as inherited

    def __init__(self, fail, **options):
        super().__init__(**options)
        self.fail, self.calls = set(fail), 0

    def difference(self, minuend):
        self.calls = 0
        return super().difference(minuend)

    def candidate_size(self, *args):  # every candidate is built by ``candidate``
        return None

    def candidate(self, difference, w_bar, A_inv, t, input_generators, box, *, final=False):
        i, self.calls = self.calls, self.calls + 1
        if i in self.fail or (final and "final" in self.fail):
            raise SolverError("candidate LP: HiGHS returned Unknown", status="Unknown")
        return super().candidate(difference, w_bar, A_inv, t, input_generators, box, final=final)


def test_a_candidate_whose_lp_fails_is_rejected(ext_problem):
    """Algorithm 1 rejects a candidate whose LPs fail and goes on scaling: the step keeps one
    of the other candidates' exact sets (the same set the backend makes for it), and the
    steps record how many failed."""
    factors = OPTS.factors(5)
    flaky, plain = _Flaky({1}, epsilon=0.1, order=30), ZonotopeBackend(epsilon=0.1, order=30)
    k = ext_problem.N - 1
    lam = plain.from_box(ext_problem.tubes.state_box(ext_problem.N))
    i, rset, _, wb, _, evaluated, _, _, failed = optimized_boxes(flaky, ext_problem, k, lam, factors)
    assert failed == 1 and i != 1 and evaluated >= 3
    from setreps.recursion import _candidate_data
    radii = factors[i] * np.r_[ext_problem.tubes.x_radius[k], ext_problem.tubes.u_radius[k]]
    want, _ = plain.candidate(plain.difference(lam), wb, *_candidate_data(ext_problem, k, radii[:3], radii[3:]))
    np.testing.assert_allclose(rset.G, want.G, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(rset.c, want.c, rtol=1e-12, atol=1e-15)
    result = backward_recursion(ext_problem, _Flaky({1}, epsilon=0.1, order=30), OPTS)
    assert result.backend.contains(result.sets[0], ext_problem.traj.x[0])
    assert all(rec.candidates_failed == (1 if rec.candidates_evaluated >= 2 else 0) for rec in result.steps)


def test_every_candidate_failing_raises_the_solver_error(ext_problem):
    with pytest.raises(SolverError, match=f"k={ext_problem.N - 1}.*Unknown") as err:
        backward_recursion(ext_problem, _Flaky(range(10_000), epsilon=0.1, order=30), OPTS)
    assert err.value.step == ext_problem.N - 1


def test_a_failed_final_refinement_leaves_the_set_unrefined(ext_problem):
    """The zonotope's LP difference refines the chosen candidate (``refines_final``); when that
    LP fails the step keeps the unrefined set of Lemma 6 and counts the failure."""
    be = _Flaky({"final"}, epsilon=0.1, order=30, difference="lp")
    assert be.refines_final
    factors = OPTS.factors(5)
    lam = be.from_box(ext_problem.tubes.state_box(ext_problem.N))
    *_, final, failed = optimized_boxes(be, ext_problem, ext_problem.N - 1, lam, factors)
    assert (final, failed) == (False, 1)


def test_empty_step_is_a_typed_error_naming_k(ext_problem):
    from setreps.problem import prepare_problem

    spec = ext_problem.spec.with_disturbance(np.array([0.5, 0.5, 0.5]))
    problem = prepare_problem(ext_problem.system, spec, ext_problem.traj, 0.99)
    with pytest.raises(EmptyBackwardSetError, match=f"k={problem.N - 1}") as err:
        backward_recursion(problem, ZonotopeBackend(), BackwardOptions(20, [1, 1, .4, .4, 1], progress=False))
    assert err.value.step == problem.N - 1


def test_the_recursion_refuses_outer_operators(ext_problem):
    class Outer(ZonotopeBackend):
        name = "outer_zonotope"
        tags = {**ZonotopeBackend.tags, "reduce": Tag.OUTER}

    with pytest.raises(ContractError, match="outer"):
        backward_recursion(ext_problem, Outer(), OPTS)

    class Untagged(ZonotopeBackend):
        tags = {k: v for k, v in ZonotopeBackend.tags.items() if k != "intersect_box"}

    with pytest.raises(ContractError, match="intersect_box"):
        backward_recursion(ext_problem, Untagged(), OPTS)


def test_options_are_checked():
    with pytest.raises(ShapeError, match="delta_sc"):
        BackwardOptions(10, [1, 1]).factors(5)
    with pytest.raises(StudyFileError, match="delta_sc"):
        BackwardOptions(10, [1, 1, 2, 1, 1]).factors(5)
    f = BackwardOptions(3, [1, 0.5]).factors(2)
    np.testing.assert_allclose(f, [[1, 1], [1, 0.5], [1, 0.25], [1, 0.125]])


def test_candidate_error_boxes_prefetch_matches_per_step(dubins_study, monkeypatch):
    """The error boxes of Algorithm 1's candidates, prefetched for many steps at once and
    extended on demand past the first block, are those of a per-step evaluation."""
    from setreps.recursion import CandidateErrorBoxes
    from setreps.run import build_problem

    problem = build_problem(dubins_study)
    n = problem.system.n
    factors = OPTS.factors(n + problem.system.m)
    errors = CandidateErrorBoxes(problem, factors, block=16)
    d = n + problem.system.m
    monkeypatch.setattr("setreps.recursion.PREFETCH_ENTRIES", 4 * 16 * n * d * d)  # 4 steps a batch
    k = problem.N - 1

    def direct(step: int, count: int) -> np.ndarray:
        radii = factors[:count] * errors.r0[step]
        return problem.lin.disturbance_radius(step, radii[:, :n], radii[:, n:])

    rows = errors.rows(k, 20)  # a prefetched block of 16, extended to at least 20
    assert len(rows) >= 20
    np.testing.assert_array_equal(rows, direct(k, len(rows)))
    assert k - 3 in errors._rows  # prefetched with step k
    below = errors.rows(k - 3, 1)
    assert len(below) == 16
    np.testing.assert_array_equal(below, direct(k - 3, 16))
    # each batch takes BLOCK_MARGIN times the most candidates a step released since the last
    # batch needed, between MIN_BLOCK and the given block; the rows stay the per-step ones
    from setreps.recursion import BLOCK_MARGIN, MIN_BLOCK

    def release_batch(needed: int) -> int:
        first = min(errors._rows)
        for step in sorted(errors._rows, reverse=True):
            errors.release(step, needed)
        assert not errors._rows
        return first - 1

    nxt = release_batch(20)
    assert len(errors.rows(nxt, 1)) == 16  # 1.5 x 20 = 30 is above the given block
    nxt = release_batch(3)
    small = errors.rows(nxt, 1)
    assert len(small) == errors.block == max(MIN_BLOCK, int(np.ceil(BLOCK_MARGIN * 3))) < 16
    np.testing.assert_array_equal(small, direct(nxt, len(small)))


def test_prefetched_and_per_step_algorithm1_agree(ext_problem):
    """optimized_boxes with the recursion's prefetch and with one step at a time choose the
    same candidate and the same set."""
    from setreps.recursion import CandidateErrorBoxes

    be = ZonotopeBackend(epsilon=0.1, order=30)
    factors = OPTS.factors(ext_problem.system.n + ext_problem.system.m)
    k = ext_problem.N - 1
    lam = be.from_box(ext_problem.tubes.state_box(ext_problem.N))
    shared = CandidateErrorBoxes(ext_problem, factors)
    i1, r1, _, w1, *_ = optimized_boxes(be, ext_problem, k, lam, factors, shared)
    i2, r2, _, w2, *_ = optimized_boxes(be, ext_problem, k, lam, factors)
    assert i1 == i2
    np.testing.assert_allclose(w1, w2, rtol=1e-14, atol=0)
    np.testing.assert_allclose(r1.G, r2.G, rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("difference", ["lemma6", "lp"])
def test_controller_targets_are_the_sets_algorithm1_computed(ext_problem, difference):
    """phi[k] is recomputed on demand (ControllerTargets): it must be the very set Algorithm 1
    built R_k from, the refined one where the backend refines its final choice."""
    be = ZonotopeBackend(epsilon=0.1, order=30, difference=difference)
    result = backward_recursion(ext_problem, be, OPTS)
    factors = OPTS.factors(ext_problem.system.n + ext_problem.system.m)
    for k in (0, 17, result.N - 1):
        _, _, phi, *_, final, _failed = optimized_boxes(be, ext_problem, k, result.sets[k + 1], factors)
        assert final == result.steps[k].final == be.refines_final
        target = result.phi[k]
        np.testing.assert_array_equal(target.c, phi.c)
        np.testing.assert_array_equal(target.G, phi.G)
    assert len(result.phi) == result.N and result.phi[-1] is result.phi[result.N - 1]
    with pytest.raises(IndexError):
        result.phi[result.N]


def test_identical_candidates_are_evaluated_once():
    """delta_sc = 1 (the default) makes every candidate the same box: one row, not
    N_sc,max + 1 identical ones (Algorithm 1's choice is the same set)."""
    assert BackwardOptions(1000).factors(5).shape == (1, 5)
    f = BackwardOptions(1000, [1, 1, 0, 1, 1]).factors(5)
    np.testing.assert_array_equal(f, [[1, 1, 1, 1, 1], [1, 1, 0, 1, 1]])
    assert BackwardOptions(1000, [1, 1, 0.5, 1, 1]).factors(5).shape == (1001, 5)
