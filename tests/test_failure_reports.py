"""A run that fails says why: what it computed, at which step, and per coordinate."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from setreps.cli import main
from setreps.errors import ContractError, EmptyBackwardSetError
from setreps.run import run_study
from tests.conftest import STUDIES


def test_empty_chain_writes_what_it_computed_and_why(tmp_path):
    """The box backend empties the Dubins chain (README): steps.csv holds k+1..N, summary.json
    the step, the BRS seconds and the per-coordinate diagnosis."""
    with pytest.raises(EmptyBackwardSetError) as info:
        run_study(STUDIES / "dubins.toml", "box", rollouts_count=2, out=tmp_path, figure=False,
                  on_error="raise")
    exc = info.value
    k = exc.step
    assert exc.partial is not None and exc.partial.sets[k] is None and exc.partial.sets[k + 1] is not None
    diag = exc.diagnosis
    assert diag["step"] == k and diag["limiting"] in ("x1", "x2", "x3")
    assert diag["term"] in ("linearization error", "disturbance W") and diag["limiting"] in str(exc)
    worst = max(diag["coordinates"], key=lambda c: c["w_bar_over_hull_most_scaled"])
    assert worst["coordinate"] == diag["limiting"] and worst["w_bar_over_hull_most_scaled"] > 0.5
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["failed_step"] == k and summary["brs_seconds"] > 0 and not summary["ok"]
    assert summary["diagnosis"]["limiting"] == diag["limiting"]
    steps = pd.read_csv(tmp_path / "steps.csv")
    assert steps["k"].min() == k + 1 and steps["k"].max() == exc.partial.N


def test_contract_error_mid_run_names_the_step_and_writes_the_summary(tmp_path, monkeypatch, capsys):
    from setreps_backends.zonotope import ZonotopeBackend

    real = ZonotopeBackend.intersect_box
    calls = {"n": 0}

    def breaks_late(self, s, box, *, final=False):
        calls["n"] += 1
        if calls["n"] > 40:
            raise ContractError("eq. (12) needs co-centred sets; the centres differ by 0.1")
        return real(self, s, box, final=final)

    monkeypatch.setattr(ZonotopeBackend, "intersect_box", breaks_late)
    code = main(["run", str(STUDIES / "dubins.toml"), "--backend", "zonotope", "--rollouts", "2",
                 "--out", str(tmp_path)])
    assert code == 2
    summary = json.loads((tmp_path / "summary.json").read_text())
    k = summary["failed_step"]
    assert f"step k={k}" in summary["error"] and "ContractError" in summary["error"]
    assert pd.read_csv(tmp_path / "steps.csv")["k"].min() == k + 1


def test_a_lossy_difference_is_named_as_the_backends_loss(monkeypatch):
    """A difference that gives up on a fat Lambda_{k+1} is the backend's loss, not the system's:
    the diagnosis says that the exact difference is not empty."""
    from setreps_backends.zonotope import ZonotopeBackend

    real = ZonotopeBackend.difference
    calls = {"n": 0}

    def gives_up_late(self, minuend):
        exact = real(self, minuend)
        calls["n"] += 1
        if calls["n"] < 30:
            return exact
        return lambda w_bar, *, final=False: None

    monkeypatch.setattr(ZonotopeBackend, "difference", gives_up_late)
    with pytest.raises(EmptyBackwardSetError) as info:
        run_study(STUDIES / "dubins.toml", "zonotope", rollouts_count=2, figure=False, on_error="raise")
    diag = info.value.diagnosis
    assert diag["backend_lost_it"] and diag["inscribed_radius_next"] > 0
    assert "the exact difference is not empty" in str(info.value)
