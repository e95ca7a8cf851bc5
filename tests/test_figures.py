"""`setreps figs` on small stand-in comparisons: every file is produced, the figures have the
paper's artists, the tables their columns and rows."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from matplotlib.image import imread

from setreps.figures import FILES, OPTIONAL_FILES, make_figures, zono_vs_cz_table
from setreps.plotting import figure_sets
from tests.conftest import EXTERNAL, STUDIES

RUNS = {
    "zono_vs_cz": [("zonotope (paper)", "zonotope", ""), ("CZ, no reduction (paper)", "constrained_zonotope", ""),
                   ("CZ, inner reduction", "constrained_zonotope",
                    "options = { max_generators = 60, max_constraints = 30 }")],
    "all_backends": [("zonotope", "zonotope", ""), ("box", "box", "")],
    "exact_yardstick": [("zonotope", "zonotope", ""),
                        ("zonotope merge", "zonotope", 'options = { reduction = "merge" }')],
}


@pytest.fixture(scope="module")
def figs(tmp_path_factory):
    if EXTERNAL is None:
        pytest.skip("shared/external is not beside this checkout")
    tmp = tmp_path_factory.mktemp("figs")
    for name in ("dubins_xu_61", "dubins_xu_67_111_ll"):
        text = (STUDIES / "external" / f"{name}.toml").read_text()
        (tmp / f"{name}.toml").write_text(text.replace("../../../shared/external", str(EXTERNAL)))
    specs = {}
    for name, runs in RUNS.items():
        body = "".join(f'[[runs]]\nlabel = "{label}"\nbackend = "{backend}"\n{opts}\n' for label, backend, opts in runs)
        specs[name] = tmp / f"{name}.toml"
        exact = 'exact = "zonotope"\n' if name == "exact_yardstick" else ""
        specs[name].write_text(f'name = "{name}"\nstudy = "dubins_xu_61.toml"\nrollouts = 3\nvolume_every = 30\n'
                               f'volume_samples = 40\n{exact}{body}')
    paths = make_figures(tmp / "paper_figs", tmp / "runs", jobs=2, quad_rollouts=3, zono_vs_cz=specs["zono_vs_cz"],
                         all_backends=specs["all_backends"], quadrotor=tmp / "dubins_xu_67_111_ll.toml",
                         planning=False, exact_yardstick=specs["exact_yardstick"])
    return tmp, paths


@pytest.mark.slow  # the figures module's runs: an end-to-end `setreps figs`
def test_every_file_is_produced_and_non_trivial(figs):
    tmp, paths = figs
    assert [p.name for p in paths] == list(FILES) + list(OPTIONAL_FILES)
    for p in paths:
        assert p.exists() and p.stat().st_size > 500
        if p.suffix == ".png":
            img = imread(p)
            assert img.shape[0] > 300 and img.shape[1] > 500 and img.std() > 0.05


@pytest.mark.slow  # the figures module's runs: an end-to-end `setreps figs`
def test_tables_have_their_columns_and_rows(figs):
    tmp, _ = figs
    table = (tmp / "paper_figs" / "table_comparison.md").read_text().splitlines()
    assert table[2].startswith("| quantity | paper (MATLAB) | setreps |")
    assert len([row for row in table if row.startswith("| ")]) == 17  # header + 9 Dubins + 7 quadrotor rows
    steps = pd.read_csv(tmp / "runs" / "zono_vs_cz" / "steps.csv")
    per_k = zono_vs_cz_table(steps)
    assert len(per_k) == len(range(0, 62, 20)) + 1  # every 20th k and the last
    assert {"k", "zonotope: radius", "CZ, no reduction (paper) / zonotope"} <= set(per_k.columns)
    assert (tmp / "paper_figs" / "all_backends.md").read_text().count("\n| ") == 3  # rule + 2 runs
    runs = pd.read_csv(tmp / "runs" / "exact_yardstick" / "runs.csv").set_index("label")
    assert runs.loc["zonotope", "fraction_of_exact_radius"] == 1.0  # the yardstick itself
    merge = runs.loc["zonotope merge", "fraction_of_exact_radius"]
    assert 0 < merge == (runs.loc["zonotope merge", "inscribed_radius_exact_lambda0"]
                         / runs.loc["zonotope", "inscribed_radius_exact_lambda0"])
    page = (tmp / "paper_figs" / "fraction_of_exact.md").read_text()
    assert "| label " in page and "## Radius fraction over k" in page and page.count("\n| ") >= 3 + 8


@pytest.mark.slow  # the figures module's runs: an end-to-end `setreps figs`
def test_the_figure_has_the_papers_artists(figs, tmp_path):
    from setreps.run import build_problem
    from setreps.studyfile import load_study

    tmp, _ = figs
    study = load_study(tmp / "dubins_xu_61.toml")
    problem = build_problem(study)
    polygons = [np.array([[1, 1], [2, 1], [2, 2]]), np.array([[3, 3], [4, 3], [4, 4]])]
    fig = figure_sets(problem, (0, 1), polygons, problem.traj.x, "t", tmp_path / "f.png")
    ax = fig.axes[0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == ["unsafe set", "target set", "state tube", "backward reachable sets",
                      "nominal trajectory", "closed-loop trajectory"]
    assert len(ax.patches) == len(problem.spec.unsafe) + 1  # obstacles and the target
    assert len(ax.collections) == 2 and len(ax.lines) == 2  # tube and sets; nominal and rollout


def test_paper_figs_holds_exactly_what_setreps_figs_makes():
    committed = {p.name for p in (STUDIES.parent / "paper_figs").iterdir()}
    assert set(FILES) <= committed <= set(FILES) | set(OPTIONAL_FILES)
