"""Study files (setreps.studyfile): an unsafe box of [spec] unsafe given on a few coordinates
(a table keyed by state names, the rest from Xo), its errors, and the length of
[backward] delta_sc (n + m factors of Algorithm 1, states then inputs)."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from setreps.errors import BoxError, ExpressionError, SpecError, StudyFileError
from setreps.studyfile import builtin_studies_dir, load_study, parse_study

DUBINS = builtin_studies_dir() / "dubins.toml"
DUBINS_FULL_UNSAFE = """unsafe = [
    [[1.5, 3.0], [0.0, 0.5], ["-pi/2", "pi/2"]],
    [[1.5, 2.5], [1.0, 2.0], ["-pi/2", "pi/2"]],
    [[3.5, 4.5], [0.0, 1.0], ["-pi/2", "pi/2"]],
]"""


def write_dubins(tmp_path: Path, unsafe: str) -> Path:
    """studies/dubins.toml with its [spec] unsafe replaced, written to tmp_path (the nominal
    file stays the repository's)."""
    text = DUBINS.read_text()
    assert DUBINS_FULL_UNSAFE in text
    text = text.replace(DUBINS_FULL_UNSAFE, unsafe)
    text = text.replace('file = "data/', f'file = "{DUBINS.parent.as_posix()}/data/')
    path = tmp_path / "dubins_shorthand.toml"
    path.write_text(text)
    return path


def twelve_state_study(unsafe: list, delta_sc: list | None = None) -> dict:
    """A 12-state chain of integrators with 3 inputs, as parsed TOML."""
    states = [f"x{i}" for i in range(1, 13)]
    dynamics = [f"x{i} + tau*x{i + 3}" for i in range(1, 10)] + [f"x{i} + tau*u{i - 9}"
                                                                 for i in range(10, 13)]
    data = {
        "name": "chain12",
        "system": {"states": states, "inputs": ["u1", "u2", "u3"], "parameters": {"tau": 0.1},
                   "dynamics": dynamics},
        "spec": {"operating": [[-5, 5]] * 3 + [[-2, 2]] * 9, "unsafe": unsafe,
                 "target": [[3, 4]] * 3 + [[-1, 1]] * 9, "initial": [[0, 0]] * 12,
                 "inputs": [[-1, 1]] * 3},
        "nominal": {"file": "chain12.npz"},
    }
    if delta_sc is not None:
        data["backward"] = {"delta_sc": delta_sc}
    return data


def test_shorthand_obstacles_equal_the_full_boxes(tmp_path):
    """The Dubins obstacles span Xo in x3: given on (x1, x2) only they are the same boxes."""
    short = write_dubins(tmp_path, """unsafe = [
    { x1 = [1.5, 3.0], x2 = [0.0, 0.5] },
    { x2 = [1.0, 2.0], x1 = [1.5, 2.5] },
    [[3.5, 4.5], [0.0, 1.0], ["-pi/2", "pi/2"]],
]""")
    ours, paper = load_study(short), load_study("dubins")
    assert len(ours.spec.unsafe) == len(paper.spec.unsafe) == 3
    for a, b in zip(ours.spec.unsafe, paper.spec.unsafe):
        assert np.array_equal(a.lo, b.lo) and np.array_equal(a.hi, b.hi)
    assert np.array_equal(ours.spec.operating.lo, paper.spec.operating.lo)
    assert ours.system.n == 3 and ours.nominal["file"] == paper.nominal["file"]


def test_shorthand_takes_the_other_coordinates_from_xo():
    study = parse_study(twelve_state_study([
        {"x1": [1.5, 2.5], "x2": ["0", "tau*5"]},
        {"x12": [1.5, 2.0]},
        [[-5, -4]] + [[-1, 1]] * 11,
    ]))
    xo = study.spec.operating
    assert study.system.n == 12 and len(study.spec.unsafe) == 3
    first, second, third = study.spec.unsafe
    lo, hi = xo.lo.copy(), xo.hi.copy()
    lo[:2], hi[:2] = [1.5, 0.0], [2.5, 0.5]
    assert np.array_equal(first.lo, lo) and np.array_equal(first.hi, hi)
    lo, hi = xo.lo.copy(), xo.hi.copy()
    lo[11], hi[11] = 1.5, 2.0
    assert np.array_equal(second.lo, lo) and np.array_equal(second.hi, hi)
    assert np.array_equal(third.lo, [-5] + [-1] * 11) and np.array_equal(third.hi, [-4] + [1] * 11)


@pytest.mark.parametrize("unsafe,error,match", [
    ([{"x1": [1, 2]}, {"x13": [0, 1]}], StudyFileError, "unsafe box 2: unknown state 'x13'"),
    ([{"u1": [0, 1]}], StudyFileError, "unsafe box 1: unknown state 'u1'"),
    ([{"x2": [1]}], StudyFileError, r"unsafe box 1 x2: expected a \[lo, hi\] pair, got \[1\]"),
    ([{"x2": [1, 2, 3]}], StudyFileError, r"unsafe box 1 x2: expected a \[lo, hi\] pair"),
    ([[[-5, -4]] + [[-1, 1]] * 11, {"x3": 2}], StudyFileError,
     r"unsafe box 2 x3: expected a \[lo, hi\] pair, got 2"),
    ([{}], StudyFileError, "unsafe box 1: the table names no state"),
    ([5], StudyFileError, "unsafe box 1: expected a list of 12 .*or a table"),
    ([[[0, 1]] * 11], StudyFileError, r"unsafe box 1: expected 12 \[lo, hi\] pairs"),
    ([{"x1": ["foo", 1]}], ExpressionError, r"unsafe box 1 x1\[0\]: .*unknown name 'foo'"),
    ([{"x1": [2, 1]}], BoxError, "unsafe box 1 is inverted in coordinate 1"),
])
def test_obstacle_errors_name_the_box_and_key(unsafe, error, match):
    with pytest.raises(error, match=match):
        parse_study(twelve_state_study(unsafe))


def test_shorthand_obstacle_still_checked_against_xi():
    """Assumption 3 applies to the completed box: here it contains x0 = 0."""
    with pytest.raises(SpecError, match="meets unsafe box 1"):
        parse_study(twelve_state_study([{"x1": [-1, 1]}]))


def test_state_named_twice_is_a_study_file_error(tmp_path):
    path = write_dubins(tmp_path, "unsafe = [ { x1 = [1.5, 3.0], x1 = [0.0, 0.5] } ]")
    with pytest.raises(StudyFileError) as info:
        load_study(path)
    text = str(info.value)
    assert "not valid TOML" in text and "x1" in text
    assert "{ x1 = [1.5, 3.0], x1 = [0.0, 0.5] }" in text  # the offending line


def test_shorthand_in_toml_round_trip(tmp_path):
    """The TOML inline-table form of the docstring parses to the same boxes as the dict form."""
    text = (DUBINS.read_text().replace(DUBINS_FULL_UNSAFE,
                                       'unsafe = [ { x1 = [1.5, 3.0], x2 = [0.0, 0.5] } ]'))
    data = tomllib.loads(text)
    assert data["spec"]["unsafe"] == [{"x1": [1.5, 3.0], "x2": [0.0, 0.5]}]
    box = parse_study(data, DUBINS).spec.unsafe[0]
    assert np.allclose(box.lo, [1.5, 0.0, -np.pi / 2]) and np.allclose(box.hi, [3.0, 0.5, np.pi / 2])


@pytest.mark.parametrize("delta_sc", [[0.9] * 12, [0.9] * 16, []])
def test_delta_sc_of_the_wrong_length(delta_sc):
    with pytest.raises(StudyFileError, match=re.escape(
            f"delta_sc needs n + m = 15 entries (states x1.., then inputs u1..), got {len(delta_sc)}")):
        parse_study(twelve_state_study([], delta_sc))


def test_delta_sc_of_the_right_length():
    study = parse_study(twelve_state_study([], [0.9] * 12 + [1, 1, "1/2"]))
    assert study.backward["delta_sc"] == [0.9] * 12 + [1.0, 1.0, 0.5]
