"""The largest-disturbance search (setreps.disturbance): an honest bracket on a cheap problem
(the external Dubins trajectory, whose W is nonzero), the bracketing and monotonicity logic on
known feasibility functions, the quadrotor study with the unit disturbance, bad arguments."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import setreps.disturbance as dist
from setreps.disturbance import (
    DECADE,
    OUTCOMES,
    evaluate_scale,
    largest_disturbance,
    main,
    summary_table,
    unit_disturbance,
    verdict_spread,
)
from setreps.errors import InputError, ShapeError, StudyFileError, UnknownBackendError
from setreps.studyfile import load_study

from .conftest import EXTERNAL, EXTERNAL_FILES, STUDIES, external_study, needs_external


@pytest.fixture(scope="module")
def dubins():
    if EXTERNAL is None:
        pytest.skip("shared/external is not beside this checkout")
    return external_study("dubins_xu_61")


@pytest.fixture(scope="module")
def dubins_search(dubins):
    return largest_disturbance(dubins, "zonotope", s_max=100.0, tol=0.3, rollouts=2, seed=0)


# ---------------------------------------------------------------------------------------------
# The real pipeline on the 61-step external Dubins problem
# ---------------------------------------------------------------------------------------------


@needs_external
def test_bracket_endpoints_rerun(dubins, dubins_search):
    """s_ok is feasible and s_fail is not, each checked by running it again (a fresh
    evaluation, other rollout seed), and the bracket is as narrow as asked."""
    res = dubins_search
    assert res.s_star is not None and res.s_fail is not None
    assert 0 < res.s_star < res.s_fail <= 1.3 * res.s_star * (1 + 1e-12)
    assert res.monotone and res.violations == []
    ok = evaluate_scale(dubins, "zonotope", res.s_star, rollouts=3, seed=7)
    bad = evaluate_scale(dubins, "zonotope", res.s_fail, rollouts=3, seed=7)
    assert ok["feasible"] and ok["outcome"] == "ok"
    assert ok["rollouts"] == 6 and ok["unsafe"] == ok["missed_target"] == ok["infeasible"] == 0
    assert ok["inscribed_radius"] > 0
    assert not bad["feasible"] and bad["outcome"] in OUTCOMES and bad["outcome"] != "ok"
    # the recorded failure of the search is the one seen again (the chain is deterministic)
    assert bad["outcome"] == res.at(res.s_fail)["outcome"]


@needs_external
def test_search_table_and_summary(dubins_search, tmp_path):
    res = dubins_search
    ev = res.evaluations
    assert ev["s"].iloc[0] == 0.0 and ev["s"].iloc[1] == 100.0  # s = 0, then s_max
    assert set(ev["outcome"]) <= set(OUTCOMES)
    good = ev[ev["feasible"]]
    assert (good["brs_seconds"] > 0).all() and (good["run_cpu_seconds"] > 0).all()
    broke = ev[ev["outcome"] == "empty_set"]
    assert len(broke) and broke["step"].notna().all()
    assert ((broke["step"] >= 0) & (broke["step"] < 61)).all()
    # the monotonicity check point s_ok / 2 was evaluated
    assert np.isclose(ev["s"], res.s_star / 2).any()
    row = res.summary()
    assert row["largest_s"] == res.s_star and row["s_fail"] == res.s_fail
    assert row["stopped_by"].startswith(res.at(res.s_fail)["outcome"])
    assert math.isclose(row["w_max_at_s_star"], res.s_star * 5e-3)
    files = res.write(tmp_path / "out")
    assert json.loads(files["json"].read_text())["largest_s"] == res.s_star
    assert "largest s" in files["md"].read_text()
    assert summary_table([res, res]).shape[0] == 2


@needs_external
def test_command_line(tmp_path, capsys):
    out = tmp_path / "cli"
    assert main([str(STUDIES / "external" / "dubins_xu_61.toml"), "--nominal",
                 str(EXTERNAL / EXTERNAL_FILES["dubins_xu_61"]), "--backend", "zonotope",
                 "--s-max", "10", "--tol", "1.0", "--rollouts", "1", "--checks", "0",
                 "--backward", "nsc_max=200", "--out", str(out)]) == 0
    row = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert row["largest_s"] is not None and row["s_fail"] <= 2.0 * row["largest_s"] * (1 + 1e-12)
    assert json.loads((out / "search.json").read_text())["settings"]["backward"]["nsc_max"] == 200


@needs_external
def test_unit_overrides_the_study_w(dubins):
    """A per-coordinate unit (here: heading only) is what gets scaled."""
    row = evaluate_scale(dubins, "zonotope", 2.0, unit=[0.0, 0.0, 5e-3], rollouts=1)
    assert row["w_max"] == pytest.approx(1e-2)
    assert row["feasible"] in (True, False) and row["outcome"] in OUTCOMES


@needs_external
def test_verdict_spread_is_stable_on_a_regular_chain(dubins, dubins_search):
    """The Dubins chain is well conditioned: perturbing W by ~1e-12 (relative) changes no
    verdict, inside the good range and beyond s_fail alike."""
    inside = verdict_spread(dubins, "zonotope", dubins_search.s_star / 2, count=3)
    outside = verdict_spread(dubins, "zonotope", 10 * dubins_search.s_fail, count=2)
    assert list(inside.columns[:4]) == ["s", "good", "outcome", "step"]
    assert inside["good"].all() and (inside["outcome"] == "ok").all()
    assert not outside["good"].any() and (outside["outcome"] == "empty_set").all()
    assert inside["s"].is_monotonic_increasing and inside["s"].iloc[-1] > inside["s"].iloc[0]
    with pytest.raises(InputError):
        verdict_spread(dubins, "zonotope", 1.0, count=0)
    with pytest.raises(InputError):
        verdict_spread(dubins, "zonotope", 0.0, count=1)


# ---------------------------------------------------------------------------------------------
# Bracketing and the monotonicity verdict on known feasibility functions
# ---------------------------------------------------------------------------------------------


def _fake(monkeypatch, feasible):
    """Replace the pipeline by ``feasible(s)``; returns the list of evaluated s."""
    seen: list[float] = []

    def fake(study, backend, s, **kwargs):
        seen.append(s)
        good = bool(feasible(s))
        return {"s": s, "outcome": "ok" if good else "empty_set", "feasible": good,
                "step": None if good else 3, "brs_seconds": 1.0, "run_cpu_seconds": 1.0,
                "inscribed_radius": 0.1 if good else None}

    monkeypatch.setattr(dist, "evaluate_scale", fake)
    return seen


@pytest.fixture(scope="module")
def quad():
    return load_study(STUDIES / "quadrotor_disturbed.toml")


@pytest.mark.parametrize("threshold", [0.37, 3.7e-4, 99.0])
def test_bisection_finds_threshold(monkeypatch, quad, threshold):
    seen = _fake(monkeypatch, lambda s: s <= threshold)
    res = largest_disturbance(quad, "zonotope", s_max=100.0, tol=0.05, rollouts=1, seed=0)
    assert res.s_star <= threshold < res.s_fail <= 1.05 * res.s_star * (1 + 1e-12)
    assert res.monotone and res.violations == []
    assert seen[:2] == [0.0, 100.0]
    # downward decade steps, then geometric bisection: few evaluations
    assert len(seen) <= 2 + math.ceil(math.log(100 / threshold, DECADE)) + 8 + 1


def test_non_monotone_is_detected(monkeypatch, quad):
    """Good for s <= 0.37 except a bad band around s_ok / 2: the check finds it, and s* is
    the largest good s below the smallest bad one (not the bisection's s_ok)."""
    band = (0.12, 0.25)
    _fake(monkeypatch, lambda s: s <= 0.37 and not band[0] < s < band[1])
    res = largest_disturbance(quad, "zonotope", s_max=100.0, tol=0.05, rollouts=1, seed=0, checks=1)
    assert not res.monotone and res.violations
    assert all(g > b for g, b in res.violations)
    assert band[0] < res.s_fail < band[1]
    assert res.s_star < res.s_fail


def test_grid_points_enter_the_verdict(monkeypatch, quad):
    """A scan (``grid``) that hits a bad s below the bisection's s_ok lowers s* to the
    largest good s below it and is reported as a violation."""
    _fake(monkeypatch, lambda s: s <= 0.37 and not 0.01 < s < 0.02)
    res = largest_disturbance(quad, "zonotope", s_max=1.0, tol=0.1, rollouts=1, seed=0, checks=0,
                              grid=[0.005, 0.015])
    assert res.s_fail == 0.015 and res.s_star == 0.005 and not res.monotone
    assert res.summary()["largest_good_s"] > 0.3
    with pytest.raises(InputError):
        largest_disturbance(quad, "zonotope", s_max=1.0, tol=0.1, rollouts=1, seed=0, grid=[-1.0])


def test_w0_failure_gives_none(monkeypatch, quad):
    seen = _fake(monkeypatch, lambda s: False)
    res = largest_disturbance(quad, "zonotope", s_max=1.0, tol=0.1, rollouts=1, seed=0)
    assert seen == [0.0] and res.s_star is None and res.s_fail == 0.0
    assert res.summary()["largest_s"] is None and "empty_set at k = 3" in res.summary()["stopped_by"]


def test_s_max_feasible_is_not_bracketed(monkeypatch, quad):
    seen = _fake(monkeypatch, lambda s: True)
    res = largest_disturbance(quad, "zonotope", s_max=1.0, tol=0.1, rollouts=1, seed=0)
    assert seen == [0.0, 1.0] and res.s_star == 1.0 and res.s_fail is None
    assert res.summary()["stopped_by"].startswith("not bracketed")


def test_nothing_above_s_min(monkeypatch, quad):
    seen = _fake(monkeypatch, lambda s: s == 0.0)
    res = largest_disturbance(quad, "zonotope", s_max=1.0, s_min=1e-3, tol=0.1, rollouts=1, seed=0)
    assert res.s_star == 0.0 and res.s_fail == pytest.approx(1e-3)
    assert min(s for s in seen if s > 0) >= 1e-3 * (1 - 1e-12)


# ---------------------------------------------------------------------------------------------
# The quadrotor study with the unit disturbance
# ---------------------------------------------------------------------------------------------


def test_quadrotor_disturbed_is_quadrotor_with_unit_w(quad):
    base = load_study(STUDIES / "quadrotor.toml")
    tau = 0.01
    assert np.array_equal(quad.spec.w, np.full(6, tau))
    assert np.array_equal(base.spec.w, np.zeros(6))
    for name in ("operating", "target", "initial", "inputs"):
        a, b = getattr(quad.spec, name), getattr(base.spec, name)
        assert np.array_equal(a.lo, b.lo) and np.array_equal(a.hi, b.hi)
    assert quad.backward == base.backward and quad.controller == base.controller
    assert quad.nominal == base.nominal
    assert quad.raw["system"] == base.raw["system"]
    assert quad.raw["nominal"] == base.raw["nominal"]
    # the study runner's grid key disturbance_scale = s gives W = tau s [-1, 1]^6
    from setreps.registry import load_class
    from setreps.study import RunSpec, _apply_overrides

    spec = RunSpec("r", "r", str(quad.path), "zonotope", {}, {"disturbance_scale": 3e-5}, 1, 0, "", 0, 0)
    study = load_study(quad.path)
    _apply_overrides(study, spec, load_class("zonotope"))
    assert np.allclose(study.spec.w, tau * 3e-5, rtol=1e-15, atol=0)


# ---------------------------------------------------------------------------------------------
# Bad arguments
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kwargs, error", [
    ({"s_max": 0.0}, InputError),
    ({"s_max": -1.0}, InputError),
    ({"s_max": float("nan")}, InputError),
    ({"s_max": float("inf")}, InputError),
    ({"s_max": True}, InputError),
    ({"tol": 0.0}, InputError),
    ({"rollouts": 0}, InputError),
    ({"rollouts": 2.5}, InputError),
    ({"seed": -1}, InputError),
    ({"checks": -1}, InputError),
    ({"s_min": 2.0}, InputError),
    ({"unit": [0.0] * 6}, InputError),
    ({"unit": [-1.0] + [0.0] * 5}, InputError),
    ({"unit": [1.0, 1.0]}, ShapeError),
    ({"unit": [float("nan")] * 6}, InputError),
])
def test_bad_arguments(monkeypatch, quad, kwargs, error):
    seen = _fake(monkeypatch, lambda s: True)
    args = {"s_max": 1.0, "tol": 0.1, "rollouts": 1, "seed": 0, **kwargs}
    with pytest.raises(error):
        largest_disturbance(quad, "zonotope", **args)
    assert seen == []  # rejected before anything ran


def test_bad_backend_fails_before_any_run(monkeypatch, quad):
    seen = _fake(monkeypatch, lambda s: True)
    with pytest.raises(UnknownBackendError):
        largest_disturbance(quad, "no_such_backend", s_max=1.0, tol=0.1, rollouts=1, seed=0)
    with pytest.raises(StudyFileError, match="unknown option"):
        largest_disturbance(quad, "zonotope", {"nonsense": 1}, s_max=1.0, tol=0.1, rollouts=1, seed=0)
    with pytest.raises(InputError):
        largest_disturbance(quad, object(), s_max=1.0, tol=0.1, rollouts=1, seed=0)
    assert seen == []


def test_zero_w_study_needs_a_unit():
    base = load_study(STUDIES / "quadrotor.toml")
    with pytest.raises(InputError, match="W = \\{0\\}"):
        unit_disturbance(base)
    assert np.array_equal(unit_disturbance(base, [0, 0, 0, 1, 1, 1]), [0, 0, 0, 1, 1, 1])


@pytest.mark.parametrize("s", [-1.0, float("nan"), float("inf"), "1"])
def test_evaluate_scale_rejects_bad_s(quad, s):
    with pytest.raises(InputError):
        evaluate_scale(quad, "zonotope", s)
