"""The per-step hooks of the backend contract (``StepDifference``, the fused ``candidate``
operator and its tag) and the per-check API of the conformance kit (``backend_checks``,
``parametrize_with_checks``, every failing check reported by ``check_backend``)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest

from setreps_backends.box import BoxBackend
from setreps_backends.zonotope import ZonotopeBackend
from setreps.backend import (
    CallableDifference,
    StepDifference,
    Tag,
    as_step_difference,
    check_contract,
    overridden_operators,
)
from setreps.boxes import Box
from setreps.errors import ContractError
from setreps.recursion import BackwardOptions, backward_recursion
from setreps.testing import CHECKS, backend_checks, check_backend, parametrize_with_checks

OPTS = BackwardOptions(1000, [1, 1, 0.4, 0.4, 1], progress=False)


# ---------------------------------------------------------------------------------------------
# StepDifference
# ---------------------------------------------------------------------------------------------


def test_a_plain_callable_is_a_step_difference_without_a_batched_test():
    box = Box(-np.ones(2), np.ones(2))

    def plain(w_bar, final=False):
        return None if (w_bar > box.radius).any() else Box(box.lo + w_bar, box.hi - w_bar)

    d = as_step_difference(plain)
    assert isinstance(d, StepDifference) and not isinstance(plain, StepDifference)
    np.testing.assert_array_equal(d.empty(np.full((3, 2), 5.0)), [False, False, False])  # the default
    assert d(np.full(2, 5.0)) is None and d(np.full(2, 0.5), final=True).radius.tolist() == [0.5, 0.5]
    with_test = CallableDifference(plain, lambda w_bars: (w_bars > box.radius).any(axis=1))
    np.testing.assert_array_equal(with_test.empty(np.array([[0.5, 0.5], [0.5, 1.5]])), [False, True])
    offered = BoxBackend().difference(box)
    assert as_step_difference(offered) is offered
    np.testing.assert_array_equal(offered.empty(np.array([[0.5, 0.5], [0.5, 1.5]])), [False, True])


class _NoEmptyTest(ZonotopeBackend):
    """The zonotope backend with its difference as a plain function (no ``empty``)."""

    name = "no_empty_test"

    def difference(self, minuend):
        lemma6 = super().difference(minuend)
        return lambda w_bar, final=False: lemma6(w_bar, final=final)


class _EmptyTestDefault(ZonotopeBackend):
    """The zonotope backend with a StepDifference subclass that inherits the default ``empty``."""

    name = "empty_test_default"

    def difference(self, minuend):
        lemma6 = super().difference(minuend)

        class Difference(StepDifference):
            def __call__(self, w_bar, *, final=False):
                return lemma6(w_bar, final=final)

        return Difference()


@pytest.fixture(scope="module")
def reference(ext_problem):
    return backward_recursion(ext_problem, ZonotopeBackend(epsilon=0.1, order=30), OPTS)


@pytest.mark.parametrize("backend", [_NoEmptyTest, _EmptyTestDefault], ids=lambda cls: cls.name)
def test_a_difference_without_a_batched_test_gives_the_same_chain(ext_problem, reference, backend):
    """Algorithm 1 without the batched emptiness test builds the leading empty candidates too
    (size 0), and chooses what it chooses with the test."""
    result = backward_recursion(ext_problem, backend(epsilon=0.1, order=30), OPTS)
    assert [s.candidate for s in result.steps] == [s.candidate for s in reference.steps]
    assert [s.candidates_evaluated for s in result.steps] == [s.candidates_evaluated for s in reference.steps]
    for a, b in zip(result.sets, reference.sets):
        np.testing.assert_array_equal(a.G, b.G)


# ---------------------------------------------------------------------------------------------
# The fused operator and its tag
# ---------------------------------------------------------------------------------------------


class _FusedBox(BoxBackend):
    """A box backend whose fused operator returns the composition's R_k scaled about its centre
    by ``factor`` (a superset for factor > 1, a subset below)."""

    name = "fused_box"
    tags = {**BoxBackend.tags, "candidate": Tag.EXACT}
    factor = 1.0

    def candidate(self, difference, w_bar, A_inv, t, input_generators, box, *, final=False):
        rset, phi = super().candidate(difference, w_bar, A_inv, t, input_generators, box, final=final)
        if rset is None:
            return None, None
        return Box(rset.center - self.factor * rset.radius, rset.center + self.factor * rset.radius), phi


class _SameBox(_FusedBox):
    name = "same_box"


class _SupersetBox(_FusedBox):
    name = "superset_box"
    tags = {**BoxBackend.tags, "candidate": Tag.INNER}
    factor = 1.05


class _SubsetBox(_FusedBox):
    name = "subset_box"
    tags = {**BoxBackend.tags, "candidate": Tag.INNER}
    factor = 0.9


class _SubsetClaimedExact(_FusedBox):
    name = "subset_claimed_exact"
    factor = 0.9


class _OtherPhi(_FusedBox):
    """Returns R_k right but a Phi that is not the difference's set."""

    name = "other_phi"

    def candidate(self, difference, w_bar, A_inv, t, input_generators, box, *, final=False):
        rset, phi = super().candidate(difference, w_bar, A_inv, t, input_generators, box, final=final)
        return (None, None) if rset is None else (rset, Box(phi.lo, phi.hi + 0.1))


class _Untagged(BoxBackend):
    name = "untagged_candidate"

    def candidate(self, *args, **kwargs):
        return super().candidate(*args, **kwargs)


class _OuterCandidate(_Untagged):
    name = "outer_candidate"
    tags = {**BoxBackend.tags, "candidate": Tag.OUTER}


def test_the_candidate_tag_is_required_only_of_a_backend_that_overrides_it():
    assert overridden_operators(BoxBackend()) == frozenset()
    assert overridden_operators(_SameBox) == {"candidate"}
    check_contract(BoxBackend())  # no "candidate" tag, the default composition
    check_contract(_SameBox())
    with pytest.raises(ContractError, match="overrides the fused operator but declares no tag for 'candidate'"):
        check_contract(_Untagged())
    with pytest.raises(ContractError, match="'candidate' is declared outer"):
        check_contract(_OuterCandidate())


def test_the_default_candidate_is_the_composition():
    be = BoxBackend()
    s = Box(-np.ones(2), np.ones(2))
    A_inv, t, G = np.array([[1.0, 0.2], [0.0, 1.0]]), np.array([0.5, 0.0]), 0.1 * np.eye(2)
    w = np.array([0.2, 0.1])
    phi = be.difference(s)(w)
    pre = be.minkowski_sum(be.affine_map(phi, A_inv, t), np.zeros(2), G)
    box = Box(pre.center - 0.5, pre.center + 0.5)
    rset, phi_c = be.candidate(be.difference(s), w, A_inv, t, G, box)
    expected = be.intersect_box(pre, box)
    np.testing.assert_array_equal([rset.lo, rset.hi, phi_c.lo, phi_c.hi], [expected.lo, expected.hi, phi.lo, phi.hi])
    # an empty stage gives (None, None): the difference, or the intersection
    assert be.candidate(be.difference(s), np.full(2, 2.0), A_inv, t, G, box) == (None, None)
    far = Box(box.lo + 10, box.hi + 10)
    with pytest.raises(ContractError):  # the box is not co-centred: refused, not empty
        be.candidate(be.difference(s), w, A_inv, t, G, far)


@pytest.mark.parametrize("backend", [_SameBox(), _SubsetBox()], ids=lambda b: b.name)
def test_a_sound_fused_operator_passes_the_kit(backend):
    report = check_backend(backend, cases=4, checks=("candidate",))
    assert report.checks["candidate"] > 0


@pytest.mark.parametrize("backend, what", [
    (_SupersetBox(), "not in the exact set"),
    (_SubsetClaimedExact(), "declared exact"),
    (_OtherPhi(), "Phi is the difference's set"),
], ids=lambda v: v if isinstance(v, str) else v.name)
def test_the_kit_catches_a_wrong_fused_operator(backend, what):
    with pytest.raises(AssertionError, match=rf"(?s)check_backend\({backend.name!r}\): candidate failed.*{what}"):
        check_backend(backend, cases=4, checks=("candidate",))


def test_the_kit_checks_the_cz_fused_operator():
    from setreps_backends.constrained_zonotope import ConstrainedZonotopeBackend

    assert check_backend(ConstrainedZonotopeBackend(), cases=3, checks=("candidate",)).checks["candidate"] > 0


# ---------------------------------------------------------------------------------------------
# The kit, check by check
# ---------------------------------------------------------------------------------------------


class _TwoBrokenChecks(BoxBackend):
    """Two independent faults: a batched emptiness test that calls candidates empty at half the
    radius (the difference_empty check), and a volume 0.7 times too small (the claims check)."""

    name = "two_broken_checks"

    def difference(self, minuend):
        exact = super().difference(minuend)
        return CallableDifference(exact, lambda w_bars: (np.asarray(w_bars) > 0.5 * minuend.radius).any(axis=1))

    def volume(self, s):
        return 0.7 * super().volume(s)


def test_check_backend_reports_every_failing_check():
    with pytest.raises(AssertionError) as info:
        check_backend(_TwoBrokenChecks(), cases=4)
    text = str(info.value)
    assert text.startswith(f"check_backend('two_broken_checks'): 2 of {len(CHECKS)} checks failed "
                           "(difference_empty, claims):")
    assert "\n- difference_empty: check_backend('two_broken_checks'): difference_empty failed in R^2" in text
    assert "\n- claims: check_backend('two_broken_checks'): volume failed in R^2" in text
    assert isinstance(info.value.__cause__, AssertionError)  # chained to the first failure


def test_backend_checks_yields_lazy_checks_in_order_and_a_factory_builds_one_instance_per_check():
    built = []

    def factory():
        built.append(BoxBackend())
        return built[-1]

    checks = list(backend_checks(factory, cases=2, checks=("claims", "from_box")))
    assert [name for name, _ in checks] == ["from_box", "claims"] and built == []
    for _, run in checks:
        run()
    assert len(built) == 2 and built[0] is not built[1]
    with pytest.raises(ValueError, match="unknown check"):
        list(backend_checks(BoxBackend(), checks=("sizes",)))


def test_a_contract_error_is_raised_before_any_check():
    with pytest.raises(ContractError):
        check_backend(_Untagged(), cases=2)
    (name, run), *_ = backend_checks(_Untagged(), cases=2)
    with pytest.raises(ContractError):
        run()


def test_parametrize_with_checks_makes_one_param_per_check():
    mark = parametrize_with_checks([BoxBackend(), _TwoBrokenChecks], cases=2)
    names, params = mark.args
    assert names == "check"
    assert [p.id for p in params] == [f"{b}-{c}" for b in ("box", "two_broken_checks") for c in CHECKS]
    by_id = {p.id: p.values[0] for p in params}
    by_id["two_broken_checks-from_box"]()
    with pytest.raises(AssertionError, match="volume failed"):
        by_id["two_broken_checks-claims"]()


@parametrize_with_checks([BoxBackend(), _SameBox()], cases=2)
def test_the_box_backends_conform(check):
    check()


PLUGIN_TESTS = """
from setreps_backends.box import BoxBackend
from setreps.testing import parametrize_with_checks


class HalfVolume(BoxBackend):
    name = "half_volume"

    def volume(self, s):
        return 0.5 * super().volume(s)


@parametrize_with_checks([HalfVolume()], cases=3)
def test_half_volume(check):
    check()
"""


def test_pytest_reports_each_failing_check_on_its_own(tmp_path):
    (tmp_path / "test_plugin.py").write_text(textwrap.dedent(PLUGIN_TESTS))
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rf", "-p", "no:cacheprovider", "test_plugin.py"],
                          capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert done.returncode == 1, done.stdout + done.stderr
    assert f"1 failed, {len(CHECKS) - 1} passed" in done.stdout
    assert "FAILED test_plugin.py::test_half_volume[half_volume-claims]" in done.stdout
