"""The exact-growth probe of the H-polytope backend (setreps.bench_hpolytope)."""

import numpy as np

from setreps.bench_hpolytope import exact_growth, growth_markdown


def test_exact_chain_then_caps_over_the_same_steps():
    caps = (("cap 12/16", 12, 16),)
    table, stopped = exact_growth("dubins", steps=4, caps=caps)
    exact = table[table.configuration == "exact"]
    capped = table[table.configuration == "cap 12/16"]
    assert list(exact.k) == list(capped.k) == [258, 257, 256, 255]
    assert stopped == {"exact": "all 4 steps done", "cap 12/16": "all 4 steps done"}
    np.testing.assert_allclose(exact.radius_fraction_of_exact, 1.0)
    # the facet cap is a ceiling; the vertex cap applies first, and the facet cap's cuts then
    # have whatever vertices their rows have (hpolytope_ops.cap_polytope)
    assert (capped.facets <= 12).all()
    assert exact.facets.iloc[-1] > 12  # the cap is binding, else this test shows nothing
    # the capped chain is inner: never larger than the exact one at the same k (+ rounding)
    assert (capped.radius_fraction_of_exact <= 1 + 1e-9).all()
    assert (capped.radius_fraction_of_exact > 0).all()
    page = growth_markdown("dubins", table, stopped)
    assert "| cap 12/16" in page and "all 4 steps done" in page


def test_a_step_over_budget_stops_the_exact_chain_and_says_why():
    table, stopped = exact_growth("dubins", steps=5, step_budget=0.0, caps=())
    assert len(table) == 1 and stopped["exact"].startswith("step k=258 took")


def test_cli_writes_the_growth_page(tmp_path, capsys):
    from setreps.cli import main

    assert main(["bench", "--exact-growth", "dubins", "--step-budget", "0", "--out", str(tmp_path)]) == 0
    page = (tmp_path / "hpolytope_growth_dubins.md").read_text()
    assert "step k=258 took" in page and "cap 100 facets / 200 vertices" in page
    assert "saved to" in capsys.readouterr().out
