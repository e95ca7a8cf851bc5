"""The formats a user reads or writes are documented, name by name.

- docs/steps_columns.md: every column of steps.csv and every key of summary.json. Two real runs
  of the main study write the outputs: a passing zonotope run, and a box run whose recursion
  empties (which writes the failure keys).
- docs/comparisons.md: every key a comparison file (`setreps compare`) and its [[runs]] accept.

A name that the code writes or accepts and the page does not name fails here, with its name.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pandas as pd
import pytest

from setreps.cli import main

DOCS = Path(__file__).resolve().parent.parent / "docs"
PAGE = DOCS / "steps_columns.md"
#: A documented name: a backticked word in the first cell of a table row.
ROW = re.compile(r"^\|([^|]*)\|")
NAME = re.compile(r"`([\w*]+)`")
#: An indexed column (state i or input j, from 1) is documented with its index letter.
INDEXED = re.compile(r"^(.*_)(\d+)$")


def documented(section: str) -> set[str]:
    """The names in the first column of the tables under the heading that mentions ``section``."""
    names: set[str] = set()
    inside = False
    for line in PAGE.read_text(encoding="utf-8").splitlines():
        if line.startswith("## "):
            inside = section in line
            continue
        m = ROW.match(line)
        if inside and m:
            names.update(NAME.findall(m.group(1)))
    return names


def undocumented(names: list[str], docs: set[str], index_letters: str = "ij") -> list[str]:
    missing = []
    for name in names:
        m = INDEXED.match(name)
        forms = {name} | ({m.group(1) + c for c in index_letters} if m else set())
        if name.endswith("_unreduced"):
            forms.add("*_unreduced")
        if not forms & docs:
            missing.append(name)
    return missing


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    assert main(["run", "dubins", "--backend", "zonotope", "--rollouts", "3", "--out", str(out / "ok")]) == 0
    assert main(["run", "dubins", "--backend", "box", "--rollouts", "3", "--out", str(out / "failed")]) != 0
    return out


def test_the_page_has_both_tables():
    assert {"k", "size", "inscribed_radius_exact", "rx_i"} <= documented("steps.csv")
    assert {"brs_seconds", "failed_step", "diagnosis"} <= documented("summary.json")


@pytest.mark.parametrize("run", ["ok", "failed"])
def test_every_steps_column_is_documented(runs, run):
    columns = list(pd.read_csv(runs / run / "steps.csv").columns)
    complexity = {"parameters", "generators", "constraints", "facets"}
    missing = undocumented([c for c in columns if c.removesuffix("_unreduced") not in complexity],
                           documented("steps.csv"))
    assert not missing, f"steps.csv columns missing from {PAGE.name}: {missing}"


@pytest.mark.parametrize("run", ["ok", "failed"])
def test_every_summary_key_is_documented(runs, run):
    summary = json.loads((runs / run / "summary.json").read_text())
    missing = undocumented(list(summary), documented("summary.json"))
    assert not missing, f"summary.json keys missing from {PAGE.name}: {missing}"


def test_a_missing_name_is_found():
    assert undocumented(["k", "rx_2", "brand_new"], {"k", "rx_i"}) == ["brand_new"]


def test_every_comparison_key_is_documented():
    from setreps.study import COMPARISON_KEYS, RUN_KEYS

    text = (DOCS / "comparisons.md").read_text(encoding="utf-8")
    keys = set(re.findall(r"^\s*(?:\[\[?)?(\w+)(?:\]\]?)?\s*=", text, re.MULTILINE))
    keys |= set(re.findall(r"^\s*\[\[?(\w+)\]\]?", text, re.MULTILINE))
    missing = sorted((COMPARISON_KEYS | RUN_KEYS) - keys)
    assert not missing, f"comparison-file keys missing from comparisons.md: {missing}"
