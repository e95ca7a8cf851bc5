"""Every registered backend passes the public conformance kit (setreps.testing)."""

from __future__ import annotations

import pytest

from setreps.registry import describe_all, get_backend
from setreps.testing import check_backend

LOADABLE = [e["name"] for e in describe_all() if "error" not in e]


@pytest.mark.parametrize("name", LOADABLE)
def test_builtin_backend_conforms(name):
    report = check_backend(get_backend(name), cases=8)
    assert set(report.checks) >= {"from_box", "pontryagin_difference", "affine_map", "minkowski_sum",
                                  "intersect_box", "reduce", "geometry", "controller"}


@pytest.mark.slow
@pytest.mark.parametrize("name", LOADABLE)
def test_builtin_backend_conforms_long(name):
    check_backend(get_backend(name), dims=(2, 3, 4), cases=60, seed=1)




def _broken(kind: str):
    from backends.zonotope import Zonotope, ZonotopeBackend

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
