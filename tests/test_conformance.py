"""Every registered backend passes the public conformance kit (setreps.testing)."""

from __future__ import annotations

import pytest

import numpy as np

from setreps_backends.box import BoxBackend
from setreps.backend import CallableDifference
from setreps.boxes import Box
from setreps.registry import describe_all, get_backend
from setreps.testing import check_backend, smoke_chain

LOADABLE = [e["name"] for e in describe_all() if "error" not in e]


@pytest.mark.parametrize("name", LOADABLE)
def test_builtin_backend_conforms(name):
    report = check_backend(get_backend(name), cases=8)
    assert set(report.checks) >= {"from_box", "difference", "affine_map", "minkowski_sum",
                                  "intersect_box", "reduce", "geometry", "controller", "contains",
                                  "exact_inscribed_radius", "size"}
    if name == "hpolytope":  # the one built-in backend that ranks candidates without building them
        assert "candidate_size" in report.checks


@pytest.mark.slow
@pytest.mark.parametrize("name", LOADABLE)
def test_builtin_backend_conforms_long(name):
    check_backend(get_backend(name), dims=(2, 3, 4), cases=60, seed=1)


def _broken(kind: str):
    from setreps_backends.zonotope import Zonotope, ZonotopeBackend

    class Broken(ZonotopeBackend):
        name = f"broken_{kind}"

        def difference(self, minuend):
            if kind == "difference":  # forgets to subtract: an outer result
                return lambda w_bar, final=False: minuend
            return super().difference(minuend)

        def reduce(self, s):
            if kind == "reduce":  # grows the set by 5 %
                return Zonotope(s.c, 1.05 * s.G)
            return super().reduce(s)

        def minkowski_sum(self, s, center, generators):
            if kind == "minkowski_sum":  # exact tag, but drops the second generator
                return super().minkowski_sum(s, center, generators[:, :1])
            return super().minkowski_sum(s, center, generators)

    return Broken()


@pytest.mark.parametrize("kind", ["difference", "reduce", "minkowski_sum"])
def test_the_kit_catches_a_broken_operator(kind):
    with pytest.raises(AssertionError, match="check_backend"):
        check_backend(_broken(kind), cases=4)


class _WideContains(BoxBackend):
    """contains accepts twice the set (gauge <= 2)."""

    name = "wide_contains"

    def contains(self, s, x, tol=1e-9):
        if isinstance(s, Box):
            s = Box(s.center - 2 * s.radius, s.center + 2 * s.radius)
        return super().contains(s, x, tol)


class _BarelyWideContains(BoxBackend):
    """contains accepts the set enlarged by 1e-4 about its centre."""

    name = "barely_wide_contains"

    def contains(self, s, x, tol=1e-9):
        return super().contains(s, x, tol + 1e-4)


class _WrongEmptyHook(BoxBackend):
    """difference's batched empty(w_bars) calls a candidate empty at half the radius."""

    name = "wrong_empty_hook"

    def difference(self, minuend):
        return CallableDifference(super().difference(minuend),
                                  lambda w_bars: (np.asarray(w_bars) > 0.5 * minuend.radius).any(axis=1))


class _InscribedScaled(BoxBackend):
    """exact_inscribed_radius off by a factor."""

    factor = 1.0

    def exact_inscribed_radius(self, s, x):
        return self.factor * super().exact_inscribed_radius(s, x)


class _InscribedTooLarge(_InscribedScaled):
    name = "inscribed_too_large"
    factor = 1.5


class _InscribedTooSmall(_InscribedScaled):
    name = "inscribed_too_small"
    factor = 0.5


class _VolumeTooSmall(BoxBackend):
    name = "volume_too_small"

    def volume(self, s):
        return 0.7 * super().volume(s)


class _VolumeTooLarge(BoxBackend):
    name = "volume_too_large"

    def volume(self, s):
        return 1.3 * super().volume(s)


class _SizeDecreasing(BoxBackend):
    """size larger for smaller sets (positive, but not monotone under inclusion)."""

    name = "size_decreasing"

    def size(self, s):
        return 1.0 / super().size(s)


class _SizeNegative(BoxBackend):
    """size shifted down: monotone, but negative for small sets (which an empty candidate,
    scored 0, would outrank)."""

    name = "size_negative"

    def size(self, s):
        return super().size(s) - 0.05


class _SizeFloor(BoxBackend):
    """size bounded away from 0: a set next to nothing outranks an empty candidate by 1."""

    name = "size_floor"

    def size(self, s):
        return 1.0 + super().size(s)


class _CandidateSizeTooLarge(BoxBackend):
    """candidate_size 10 % above the size of the candidate's set."""

    name = "candidate_size_too_large"

    def candidate_size(self, difference, w_bar, A_inv, t, input_generators, box):
        rset, _ = self.candidate(difference, w_bar, A_inv, t, input_generators, box)
        return 0.0 if rset is None else 1.1 * self.size(rset)


@pytest.mark.parametrize("backend, check", [
    (_WideContains(), "contains"),
    (_BarelyWideContains(), "contains"),
    (_WrongEmptyHook(), "difference_empty"),
    (_InscribedTooLarge(), "exact_inscribed_radius"),
    (_InscribedTooSmall(), "exact_inscribed_radius"),
    (_VolumeTooSmall(), "volume"),
    (_VolumeTooLarge(), "volume"),
    (_SizeDecreasing(), "size"),
    (_SizeNegative(), "size"),
    (_SizeFloor(), "size"),
    (_CandidateSizeTooLarge(), "candidate_size"),
], ids=lambda v: v if isinstance(v, str) else v.name)
def test_the_kit_catches_a_broken_claim(backend, check):
    with pytest.raises(AssertionError, match=rf"check_backend\({backend.name!r}\): {check} failed"):
        check_backend(backend, cases=4)


class _LossySum(BoxBackend):
    """A sound Minkowski sum (half the inner box: still inside) that loses half the set per step."""

    name = "lossy_sum"

    def minkowski_sum(self, s, center, generators):
        b = super().minkowski_sum(s, center, generators)
        return Box(b.center - 0.5 * b.radius, b.center + 0.5 * b.radius)


def test_a_lossy_but_sound_backend_passes_the_kit_and_fails_the_smoke_chain():
    check_backend(_LossySum(), cases=4)
    with pytest.raises(AssertionError, match=r"(?s)collapsed at step k=\d+ .*the set shrank most at k=\d+, "
                                             r"in minkowski_sum") as info:
        smoke_chain(_LossySum())
    assert "difference came out empty" in str(info.value)


def test_the_smoke_chain_reports_every_stage():
    report = smoke_chain("box", steps=4)
    assert [st.k for st in report.steps] == [258, 257, 256, 255]
    assert all(set(st.ratios) == {"difference", "minkowski_sum", "intersect_box", "reduce"}
               for st in report.steps)
    k, op, ratio = report.worst()
    assert 0 < ratio < 1 and f"the set shrank most at k={k}, in {op}" in report.message()
