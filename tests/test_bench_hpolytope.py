"""The exact-growth probe of the H-polytope backend (setreps.bench_hpolytope)."""

import re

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
    assert (exact.candidates >= 1).all()
    assert exact.facets.iloc[-1] > 12  # the cap is binding, else this test shows nothing
    # the capped chain is inner: never larger than the exact one at the same k (+ rounding)
    assert (capped.radius_fraction_of_exact <= 1 + 1e-9).all()
    assert (capped.radius_fraction_of_exact > 0).all()
    page = growth_markdown("dubins", table, stopped)
    assert "| cap 12/16" in page and "all 4 steps done" in page


def test_budgets_stop_the_exact_chain_and_say_why():
    table, stopped = exact_growth("dubins", steps=5, total_budget=0.0, caps=())
    assert len(table) == 1 and stopped["exact"].endswith("in all > 0 s")
    # a step is interrupted, not waited for
    table, stopped = exact_growth("dubins", steps=5, step_budget=1e-3, caps=(("cap", 12, 16),))
    assert table.empty and stopped["cap"] == "all 0 steps done"
    assert re.fullmatch(r"step k=258 not done after 0.001 s \(\d+ candidates built\)", stopped["exact"])
    assert "not done after 0.001 s" in growth_markdown("dubins", table, stopped)


def test_caps_can_go_further_than_the_exact_chain():
    table, stopped = exact_growth("dubins", steps=6, total_budget=0.0, cap_steps=3, caps=(("cap", 12, 16),))
    capped = table[table.configuration == "cap"]
    assert stopped["exact"].endswith("in all > 0 s") and list(capped.k) == [258]  # the same budget stops it
    table, stopped = exact_growth("dubins", steps=1, cap_steps=3, caps=(("cap", 12, 16),))
    capped = table[table.configuration == "cap"]
    assert list(capped.k) == [258, 257, 256] and capped.radius_fraction_of_exact.isna().tolist() == [False, True, True]


def test_cli_writes_the_growth_page(tmp_path, capsys):
    from setreps.cli import main

    assert main(["bench", "--exact-growth", "dubins", "--total-budget", "0", "--cap", "40/80",
                 "--out", str(tmp_path)]) == 0
    page = (tmp_path / "hpolytope_growth_dubins.md").read_text()
    assert "in all > 0 s" in page and "cap 40 facets / 80 vertices" in page
    assert "`setreps bench --exact-growth dubins --step-budget 30 --total-budget 0 --cap 40/80`" in page
    assert "saved to" in capsys.readouterr().out
    assert main(["bench", "--exact-growth", "dubins", "--cap", "40"]) == 2  # FACETS/VERTICES
