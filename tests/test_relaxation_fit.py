"""The controller's relaxation is checked against f when a study is read (not after the
backward recursion)."""

from __future__ import annotations

import pytest

from setreps.errors import NotAffineInControlError
from setreps.studyfile import load_study

CAR = """
name = "car"
[system]
states = ["x1", "x2", "x3"]
inputs = ["u1", "u2"]
parameters = {{ tau = 0.05, L = 0.5 }}
dynamics = ["x1 + tau*u1*cos(x3)", "x2 + tau*u1*sin(x3)", "x3 + tau*u1*tan(u2)/L"]
[spec]
operating = [[0, 5], [0, 2], [-1.5, 1.5]]
target = [[3.5, 5], [1.5, 2], [-0.6, 0.6]]
initial = [[0.5, 0.5], [1.5, 1.5], [0, 0]]
inputs = [[0.1, 2], [-0.5, 0.5]]
[nominal]
planner = "rrt"
{controller}
"""


def _write(tmp_path, controller: str):
    path = tmp_path / "car.toml"
    path.write_text(CAR.format(controller=controller))
    return path


def test_default_relaxation_fits_a_non_affine_input(tmp_path):
    study = load_study(_write(tmp_path, ""))
    assert not study.system.is_affine_in_control
    assert study.controller["relaxation"] == "eq15"


def test_affine_asked_for_on_a_non_affine_input_fails_on_reading(tmp_path):
    with pytest.raises(NotAffineInControlError, match="u2|affine"):
        load_study(_write(tmp_path, '[controller]\nrelaxation = "affine"'))


def test_affine_stays_the_default_where_it_fits(dubins_study):
    assert dubins_study.controller["relaxation"] == "affine"
