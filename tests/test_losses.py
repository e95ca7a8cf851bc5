"""Loss attribution (setreps.losses): exact operators measure 1, inner ones at most 1 (and the
closed-form loss of Lemma 6 on a hexagon), the sets never change, and the CLI writes its files."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from matplotlib.image import imread

from setreps.cli import main
from setreps.losses import chain_losses, exact_difference, exact_intersection, loss_directions, supports
from setreps.problem import prepare_problem
from setreps.recursion import backward_recursion
from setreps.registry import get_backend
from setreps.run import save_sets
from tests.integrator import from_states, integrator_spec, integrator_system, straight_path


@pytest.fixture(scope="module")
def integrator_problem():
    return prepare_problem(integrator_system(), integrator_spec(), from_states(straight_path(12)), 0.99)


@pytest.fixture(scope="module")
def losses_of(integrator_problem):
    cache: dict[str, tuple] = {}

    def run(name: str):
        if name not in cache:
            result = backward_recursion(integrator_problem, get_backend(name))
            cache[name] = (result, chain_losses(result))
        return cache[name]

    return run


def rows(report, operator: str) -> pd.DataFrame:
    return report.table[report.table["operator"] == operator]


@pytest.mark.parametrize("name", ["zonotope", "box", "hpolytope"])
def test_exact_operators_measure_one(losses_of, name):
    _, report = losses_of(name)
    for op in ("affine_map", "reduce") + (("minkowski_sum",) if name != "box" else ()):
        t = rows(report, op)
        assert len(t) == 12 and t["exact_available"].all()
        assert np.allclose(t[["ratio_min", "ratio_median"]].to_numpy(float), 1.0, rtol=0, atol=1e-9)
    if name == "hpolytope":  # exact difference and intersection, measured by LP
        for op in ("difference", "intersect_box"):
            assert np.allclose(rows(report, op)["ratio_min"], 1.0, rtol=0, atol=1e-6)


def test_inner_operators_measure_at_most_one(losses_of):
    _, report = losses_of("box")
    summed = rows(report, "minkowski_sum")  # the inner box of box + zonotope
    assert (summed["ratio_min"] <= 1.0 + 1e-9).all() and (summed["ratio_min"] < 0.99).any()
    t = report.table[report.table["exact_available"]]
    assert (t["ratio_min"] <= 1.0 + 1e-6).all()
    summary = report.summary.set_index("operator")
    assert summary.loc["minkowski_sum", "cumulative_min"] < 1.0
    assert summary.loc["affine_map", "cumulative_min"] == pytest.approx(1.0, abs=1e-9)


def test_lemma6_on_a_hexagon_loses_its_closed_form():
    """<0, [e1, e2, (1, 1)]> minus [[-w, w]]^2: Lemma 6 scales the generators by
    (1 - w, 1 - w, 1 - 2w/3), so h(e1) = 2 - 5w/3, while the exact difference has h(e1) = 2 - w."""
    from setreps_backends.zonotope import Zonotope

    be = get_backend("zonotope")
    S = Zonotope(np.zeros(2), np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0]]))
    w = 0.3
    w_bar = np.array([w, w])
    phi = be.difference(S)(w_bar)
    d = np.array([[1.0, 0.0]])
    inner = supports(be, phi, d, np.zeros(2))
    exact = exact_difference(be, S, w_bar, d, np.zeros(2))
    assert exact[0] == pytest.approx(2 - w, rel=1e-9)
    assert inner[0] / exact[0] == pytest.approx((2 - 5 * w / 3) / (2 - w), rel=1e-9)
    directions = loss_directions(2)
    ratio = supports(be, phi, directions, np.zeros(2)) / exact_difference(be, S, w_bar, directions, np.zeros(2))
    assert ratio.max() <= 1 + 1e-9 and ratio.min() < 0.9


def test_exact_intersection_of_a_diamond_and_a_box():
    """|x1| + |x2| <= 1 with [[-0.5, 0.5]]^2: h((1, 1)) = 1 (the box's corner is outside)."""
    from setreps_backends.zonotope import Zonotope
    from setreps.boxes import Box

    be = get_backend("zonotope")
    S = Zonotope(np.zeros(2), 0.5 * np.array([[1.0, 1.0], [1.0, -1.0]]))
    d = np.array([[1.0, 1.0], [1.0, 0.0]])
    got = exact_intersection(be, S, Box([-0.5, -0.5], [0.5, 0.5]), d, np.zeros(2))
    assert got == pytest.approx([1.0, 0.5], rel=1e-9)


def test_losses_never_change_the_sets(losses_of, integrator_problem, tmp_path):
    for name in ("zonotope", "box"):
        plain = backward_recursion(integrator_problem, get_backend(name))
        save_sets(plain, tmp_path / "plain.npz")
        measured, _ = losses_of(name)
        save_sets(measured, tmp_path / "before.npz")
        chain_losses(measured)
        save_sets(measured, tmp_path / "after.npz")
        assert (tmp_path / "plain.npz").read_bytes() == (tmp_path / "after.npz").read_bytes()
        assert (tmp_path / "before.npz").read_bytes() == (tmp_path / "after.npz").read_bytes()


def test_linearization_share_of_w_bar(losses_of):
    _, report = losses_of("zonotope")
    share = rows(report, "difference")["linearization_share"]
    assert ((share >= 0) & (share < 1e-6)).all()  # a linear system: w_bar is W, up to rounding


def test_ellipsoid_reports_its_in_box_loss_and_why_the_rest_is_missing(losses_of):
    _, report = losses_of("ellipsoid")
    inbox = rows(report, "ellipsoid_in_box")
    # ||G^T d||_2 / ||G^T d||_1 >= 1/sqrt(2) in the plane, equal on the box's diagonals
    assert len(inbox) == 1 and 1 / np.sqrt(2) - 1e-12 <= inbox["ratio_min"].iloc[0] < 0.75
    diff = rows(report, "difference")  # k = N-1: Lambda_N is a parallelotope, with an encoding
    assert diff["exact_available"].iloc[-1] and diff["ratio_min"].iloc[-1] == pytest.approx(1.0, abs=1e-6)
    assert not diff["exact_available"].iloc[0] and "linear encoding" in diff["reason"].iloc[0]


INTEGRATOR_STUDY = """name = "integrator"
title = "planar integrator"
[system]
states = ["x1", "x2"]
inputs = ["u1", "u2"]
dynamics = ["x1 + u1", "x2 + u2"]
[spec]
operating = [[0, 10], [0, 10]]
unsafe = [[[4, 6], [0, 3]], [[4, 6], [7, 10]]]
target = [[8, 9.5], [4, 6]]
initial = [[1, 1], [5, 5]]
inputs = [[-1, 1], [-1, 1]]
disturbance = [0.01, 0.01]
[nominal]
file = "nominal.npz"
[backward]
alpha = 0.99
[simulation]
rollouts = 2
"""


@pytest.fixture
def integrator_study(tmp_path):
    from_states(straight_path(12)).save(tmp_path / "nominal.npz")
    path = tmp_path / "integrator.toml"
    path.write_text(INTEGRATOR_STUDY)
    return path


def test_cli_writes_losses_and_keeps_sets_identical(integrator_study, tmp_path):
    plain, measured = tmp_path / "plain", tmp_path / "losses"
    assert main(["run", str(integrator_study), "--backend", "zonotope", "--out", str(plain)]) == 0
    assert main(["run", str(integrator_study), "--backend", "zonotope", "--out", str(measured), "--losses"]) == 0
    assert (plain / "sets.npz").read_bytes() == (measured / "sets.npz").read_bytes()
    assert not (plain / "losses.csv").exists()
    table = pd.read_csv(measured / "losses.csv")
    assert {"k", "operator", "ratio_min", "ratio_median", "volume_ratio", "exact_available", "reason"} <= set(table)
    assert len(table) == 12 * 5
    summary = pd.read_csv(measured / "losses_summary.csv")
    assert list(summary["operator"]) == ["difference", "affine_map", "minkowski_sum", "intersect_box", "reduce"]
    assert json.loads((measured / "summary.json").read_text())["losses_seconds"] > 0
    img = imread(measured / "losses.png")
    assert img.shape[0] > 300 and img.std() > 0.05


@pytest.mark.slow
def test_compare_puts_the_loss_summaries_side_by_side(integrator_study, tmp_path):
    from concurrent.futures import ThreadPoolExecutor

    from setreps.study import run_comparison

    spec = tmp_path / "cmp.toml"
    spec.write_text('name = "mini"\nstudy = "integrator.toml"\nrollouts = 2\nlosses = true\n'
                    '[[runs]]\nlabel = "box"\nbackend = "box"\n'
                    '[[runs]]\nlabel = "zonotope"\nbackend = "zonotope"\n')
    with ThreadPoolExecutor(max_workers=1) as pool:
        res = run_comparison(spec, tmp_path / "out", executor=pool, progress=False)
    table = pd.read_csv(tmp_path / "out" / "losses.csv")
    assert set(table["label"]) == {"box", "zonotope"} and len(table) == 10
    text = (tmp_path / "out" / "losses.md").read_text()
    assert "### cumulative_min" in text and "zonotope" in text
    assert (res.runs["losses_seconds"] > 0).all()


def test_same_box_yardstick_of_an_exact_chain_is_one(losses_of):
    from setreps.errors import InputError
    from setreps.losses import same_box_yardstick

    result, _ = losses_of("zonotope")  # the integrator: every zonotope operator is exact here
    table = same_box_yardstick(result, get_backend("hpolytope"))
    assert len(table) == 12 and np.allclose(table["ratio_min"], 1.0, atol=1e-9)
    with pytest.raises(InputError, match="no yardstick"):
        same_box_yardstick(result, get_backend("hpolytope", max_facets=10))
