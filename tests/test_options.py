"""setreps.options: choices declared once, one validator, errors that name the cause."""
import numpy as np
import pytest

from setreps.errors import StudyFileError
from setreps.options import Option, checked, defaults, one_of


def test_one_of_names_what_and_the_choices():
    assert one_of("controller objective", "inf", ("inf", "tracking")) == "inf"
    with pytest.raises(StudyFileError, match=r"controller objective 'max': expected one of \['inf', 'tracking'\]"):
        one_of("controller objective", "max", ("inf", "tracking"))
    with pytest.raises(StudyFileError):  # True == 1, but a bool is not the choice 1
        one_of("order", True, (1, 2))


@pytest.mark.parametrize("value, ok", [(0.5, True), (1, True), (1.0, True), (0, False), (1.5, False),
                                       (True, False), ("0.5", False), (np.float64(0.2), True)])
def test_a_number_in_a_half_open_interval(value, ok):
    eps = Option(0.2, number=float, low=0.0, low_open=True, high=1.0)
    assert eps.accepted(value) is ok
    assert eps.describe() == "a number > 0 and <= 1"


def test_integers_with_special_strings():
    budget = Option("auto", choices=("auto", "none", None), number=int, low=0)
    for v in (0, 200, np.int64(3), "auto", "none", None):
        assert budget.accepted(v), v
    for v in (-1, 2.5, "all", False):
        assert not budget.accepted(v), v
    with pytest.raises(StudyFileError, match=r"constrained_zonotope option max_generators = -1: expected "
                                             r"an integer >= 0 or one of \['auto', 'none', None\]"):
        budget.check("constrained_zonotope", "max_generators", -1)


def test_checked_fills_defaults_and_refuses_unknown_names():
    table = {"reduction": Option("sum", choices=("sum", "merge")), "anything": [1, 2]}
    assert checked("zonotope", table, {}) == {"reduction": "sum", "anything": [1, 2]}
    assert checked("zonotope", table, {"anything": "x"})["anything"] == "x"  # a bare default accepts any value
    assert defaults(table) == {"reduction": "sum", "anything": [1, 2]}
    with pytest.raises(StudyFileError,
                       match=r"zonotope: unknown option\(s\) \['oder'\]; known: \['anything', 'reduction'\]"):
        checked("zonotope", table, {"oder": 3})
    with pytest.raises(StudyFileError, match="reduction = 'girard'"):
        checked("zonotope", table, {"reduction": "girard"})


def test_a_predicate_for_values_neither_choices_nor_numbers_describe():
    offsets = Option(None, choices=(None,), accepts=lambda v: isinstance(v, list) and all(x >= 0 for x in v),
                     accepts_text="a list of non-negative numbers")
    assert offsets.accepted([0, 0, 3]) and offsets.accepted(None)
    assert not offsets.accepted([0, -1])
    assert "a list of non-negative numbers" in offsets.describe()
