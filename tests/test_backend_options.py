"""Backend options: each built-in backend declares its options as ``Option``s; ``SetBackend``
checks every value, names the option and what it accepts, and keeps ``params`` a plain dict."""
from typing import Any

import numpy as np
import pytest

from setreps.backend import SetBackend
from setreps.errors import StudyFileError
from setreps.options import Option
from setreps.registry import describe_all
from setreps_backends.box import BoxBackend
from setreps_backends.constrained_zonotope import ConstrainedZonotopeBackend
from setreps_backends.ellipsoid import EllipsoidBackend
from setreps_backends.hpolytope import HPolytopeBackend
from setreps_backends.zonotope import ZonotopeBackend

BACKENDS = (ZonotopeBackend, ConstrainedZonotopeBackend, HPolytopeBackend, EllipsoidBackend, BoxBackend)


@pytest.mark.parametrize("cls", BACKENDS, ids=lambda c: c.name)
def test_every_option_is_declared_and_params_are_plain_values(cls):
    assert all(isinstance(o, Option) for o in cls.options.values())
    be = cls()
    assert set(be.params) == set(cls.options)
    assert not any(isinstance(v, Option) for v in be.params.values())


@pytest.mark.parametrize("cls, name, value, accepts", [
    (ZonotopeBackend, "epsilon", 0.0, "a number > 0 and <= 1"),
    (ZonotopeBackend, "epsilon", 1.5, "a number > 0 and <= 1"),
    (ZonotopeBackend, "order", 0.5, "a number >= 1"),
    (ZonotopeBackend, "reduction", "girard", "one of ["),
    (ZonotopeBackend, "difference", "exact", "one of ['lemma6', 'lp']"),
    (ConstrainedZonotopeBackend, "size", "volume", "one of ['hull_product', 'inscribed']"),
    (ConstrainedZonotopeBackend, "size_offsets", [0, -1, 0], "a list of non-negative numbers"),
    (ConstrainedZonotopeBackend, "max_constraints", 2.5, "an integer >= 0 or one of ['auto', 'none', None]"),
    (ConstrainedZonotopeBackend, "reduction", "sum+merge", "joined by '+'"),
    (ConstrainedZonotopeBackend, "remove_redundant", "yes", "one of [True, False]"),
    (ConstrainedZonotopeBackend, "headroom", 1.0, "a number >= 0 and < 1"),
    (ConstrainedZonotopeBackend, "gamma", "svd", "one of ['pinv', 'lp']"),
    (HPolytopeBackend, "max_vertices", -3, "an integer >= 0 or one of [None]"),
    (HPolytopeBackend, "max_facets", True, "an integer >= 0 or one of [None]"),
    (EllipsoidBackend, "solver", "MOSEK", "(any case)"),
    (EllipsoidBackend, "refine", "yes", "one of [True, False]"),
])
def test_a_value_out_of_range_names_the_option_and_what_it_accepts(cls, name, value, accepts):
    with pytest.raises(StudyFileError) as info:
        cls(**{name: value})
    text = str(info.value)
    assert text.startswith(f"backend {cls.name!r} option {name} = {value!r}: expected "), text
    assert accepts in text


@pytest.mark.parametrize("cls, values", [
    (ZonotopeBackend, {"epsilon": 1, "order": np.int64(2), "reduction": "merge", "difference": "lp"}),
    (ConstrainedZonotopeBackend, {"size": "inscribed", "size_offsets": [0, 0, 3], "max_generators": 0,
                                  "max_constraints": "none", "reduction": "eliminate+merge",
                                  "remove_redundant": False, "headroom": 0.0, "gamma": "lp"}),
    (ConstrainedZonotopeBackend, {"max_generators": None, "max_constraints": np.int64(40)}),
    (HPolytopeBackend, {"max_vertices": 0, "max_facets": 40}),
    (EllipsoidBackend, {"solver": "scs", "refine": False}),
])
def test_accepted_values_are_kept_as_given(cls, values):
    be = cls(**values)
    for k, v in values.items():
        if k != "solver":  # the ellipsoid backend keeps the solver's canonical name
            assert be.params[k] is v or be.params[k] == v
    if cls is EllipsoidBackend:
        assert be.params["solver"] == "SCS"


def test_an_unknown_option_lists_the_known_ones():
    with pytest.raises(StudyFileError, match=r"backend 'hpolytope': unknown option\(s\) \['max_vertex'\]; "
                                             r"known: \['max_facets', 'max_vertices'\]"):
        HPolytopeBackend(max_vertex=10)


class BareBackend(ZonotopeBackend):
    """A plugin whose own option is a bare default (accepts any value)."""

    name = "bare_zonotope"
    options: dict[str, Any] = {**ZonotopeBackend.options, "drop_tol": 1e-3}


def test_a_plugin_with_bare_defaults_still_loads():
    assert issubclass(BareBackend, SetBackend)
    assert BareBackend().params["drop_tol"] == 1e-3
    assert BareBackend(drop_tol="anything").params["drop_tol"] == "anything"
    with pytest.raises(StudyFileError, match="epsilon"):  # the inherited Options still check
        BareBackend(epsilon=0)


def test_describe_all_gives_each_options_default_and_what_it_accepts():
    entries = {e["name"]: e for e in describe_all()}
    cz = entries["constrained_zonotope"]["options"]
    assert cz["headroom"] == {"default": 0.25, "accepts": "a number >= 0 and < 1"}
    assert cz["max_generators"]["default"] == "auto"
    assert entries["zonotope"]["options"]["epsilon"]["accepts"] == "a number > 0 and <= 1"
