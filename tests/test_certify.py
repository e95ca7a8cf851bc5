"""setreps.certify: an independent certificate of a computed chain.

A real run (the 61-step external Dubins problem, zonotope backend) is certified with no
violation; the certifier has teeth (an inflated Lambda_k, and a Lambda_k moved into an unsafe
box, are caught at their k with witness points that are checked here against the sets); the
non-polyhedral path (ellipsoids, through the run's controller) certifies too; its LPs are
checked against independent oracles (setreps.geometry.gauge, brute force over inputs, an
ellipsoid's closed-form gauge); bad input gets typed errors.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from setreps_backends.ellipsoid import EllipsoidBackend
from setreps_backends.zonotope import Zonotope, ZonotopeBackend
from setreps.boxes import Box
from setreps.certify import (BOX_TOL, EXTREME_DIRECTIONS, GAUGE_TOL, BisectionGauge, LinearGauge, box_vertices,
                             certify_run, format_report, load_run, robust_step)
from setreps.certify.checks import separating_direction
from setreps.errors import InputError, StudyFileError, UnknownBackendError
from setreps.geometry import gauge as lp_gauge
from setreps.run import run_study
from tests.conftest import EXTERNAL, EXTERNAL_FILES, STUDIES, needs_external

#: Rollouts and extra samples per step in these tests (the command line's default is 10000).
ROLLOUTS = 21
SAMPLES = 2


def external_study_file(folder: Path, trajectory: str = EXTERNAL_FILES["dubins_xu_61"]) -> Path:
    """studies/external/dubins_xu_61.toml with its trajectory path pointing at shared/external.
    Another trajectory file stores other boxes (Xi, U) than this study's [spec]: it is read
    with ``spec_from_file = "ignore"``."""
    text = (STUDIES / "external" / "dubins_xu_61.toml").read_text()
    line = f'file = "{EXTERNAL / trajectory}"'
    if trajectory != EXTERNAL_FILES["dubins_xu_61"]:
        line += '\nspec_from_file = "ignore"'
    text = text.replace('file = "../../../shared/external/Trajectory_Dubin_Car.mat"', line)
    path = folder / "dubins_xu_61.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def study_file(tmp_path_factory) -> Path:
    if EXTERNAL is None:
        pytest.skip("shared/external (someone else's trajectories) is not beside this checkout")
    return external_study_file(tmp_path_factory.mktemp("study"))


@pytest.fixture(scope="module")
def zono_run(study_file, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("zonotope_run")
    run_study(study_file, "zonotope", rollouts_count=4, out=out, figure=False, progress=False)
    return out


@pytest.fixture(scope="module")
def clean_report(zono_run) -> dict:
    return certify_run(zono_run, rollouts=ROLLOUTS, samples_per_step=SAMPLES, progress=False)


def tampered(run_dir: Path, folder: Path, change) -> Path:
    """A copy of a run folder whose sets.npz arrays went through ``change`` (in place)."""
    out = folder / "tampered"
    shutil.copytree(run_dir, out)
    with np.load(out / "sets.npz") as data:
        arrays = {key: np.array(data[key]) for key in data.files}
    change(arrays)
    np.savez_compressed(out / "sets.npz", **arrays)
    return out


# -- a real chain ------------------------------------------------------------------------------


@needs_external
def test_a_real_run_is_certified(clean_report, zono_run):
    r = clean_report
    assert r["certified"] and r["violations"] == 0 and r["violation_list"] == []
    n, N = 3, 61
    assert r["N"] == N and r["backend"] == "zonotope"
    assert r["points_checked"] == N * (2 * n + EXTREME_DIRECTIONS + SAMPLES)
    assert r["points_by_method"] == {"exact_lp": r["points_checked"], "controller": 0}
    assert r["rollouts"] == ROLLOUTS and r["violating_rollouts"] == 0
    assert r["rollouts_by_disturbance"] == {"uniform": 7, "vertex": 7, "adversarial": 7}
    margins = r["margins"]
    for key in ("steps", "rollouts", "initial"):
        assert margins[key] >= -GAUGE_TOL, key
    for key in ("operating", "state_box", "target", "input_box"):
        assert margins[key] >= -BOX_TOL, key
    assert margins["unsafe"] > 0
    # the adversary pushes at least as hard as uniform noise (its worst state is no deeper inside)
    assert margins["rollouts_adversarial"] <= margins["rollouts_uniform"]
    assert r["worst_margin"] == min(margins["steps"], margins["rollouts"]) >= -GAUGE_TOL
    assert set(r["seconds"]) >= {"load", "sets", "steps", "rollouts", "total"}
    on_disk = json.loads((zono_run / "certificate.json").read_text())
    assert set(on_disk) == set(r)
    assert (on_disk["certified"], on_disk["points_checked"]) == (True, r["points_checked"])
    text = format_report(r)
    assert "CERTIFIED" in text and f"points checked: {r['points_checked']}" in text


@needs_external
def test_an_inflated_set_is_caught_at_its_k(zono_run, tmp_path):
    k = 30

    def inflate(arrays):
        arrays[f"k{k}_G"] = 1.5 * arrays[f"k{k}_G"]

    out = tampered(zono_run, tmp_path, inflate)
    r = certify_run(out, rollouts=3, samples_per_step=0, progress=False)
    assert not r["certified"] and r["violations"] > 0
    static = [v for v in r["violation_list"] if "rollout" not in v]
    assert static and {v["k"] for v in static} == {k}
    assert r["violations_by_check"]["step"] > 0 and r["margins"]["steps"] < 0
    original, inflated = load_run(zono_run).sets[k], load_run(out).sets[k]
    for v in static:
        if v["check"] != "step":
            continue
        p = np.array(v["point"])
        # a witness is a point of the tampered set that the true Lambda_k does not contain
        # (Theorem 8: every point of the true Lambda_k has a robust input)
        assert lp_gauge(inflated.encoding(), p) <= 1 + 1e-7
        assert lp_gauge(original.encoding(), p) > 1
    assert "VIOLATION" in format_report(r) and f"k={k} step" in format_report(r)


@needs_external
def test_a_set_moved_into_an_unsafe_box_is_caught(zono_run, tmp_path, study_file):
    k = 20
    from setreps.studyfile import load_study

    bad = load_study(study_file).spec.unsafe[0]

    def move(arrays):
        arrays[f"k{k}_c"] = bad.center.copy()

    out = tampered(zono_run, tmp_path, move)
    r = certify_run(out, rollouts=3, samples_per_step=0, progress=False)
    assert not r["certified"]
    unsafe = [v for v in r["violation_list"] if v["check"] == "unsafe"]
    assert [v["k"] for v in unsafe] == [k]
    moved = load_run(out).sets[k]
    p = np.array(unsafe[0]["point"])
    assert bad.contains(p, tol=1e-9) and lp_gauge(moved.encoding(), p) <= 1 + 1e-7
    steps = {v["k"] for v in r["violation_list"] if v["check"] == "step"}
    assert {k - 1, k} <= steps  # Lambda_19 cannot reach it, it cannot reach Lambda_21
    assert r["violating_rollouts"] == 3  # every closed loop is refused an input at k - 1
    assert {v["k"] for v in r["violation_list"] if v["check"] == "rollout_controller"} == {k - 1}


@needs_external
def test_a_non_polyhedral_chain_is_certified_through_the_controller(study_file, tmp_path):
    out = tmp_path / "ellipsoid_run"
    run_study(study_file, "ellipsoid", rollouts_count=2, out=out, figure=False, progress=False)
    r = certify_run(out, rollouts=6, samples_per_step=0, progress=False)
    assert r["certified"], r["violation_list"]
    # Lambda_N is a parallelotope (exact LP from k = N-1), the ellipsoids go through the controller
    assert r["points_by_method"]["controller"] > 0 and r["points_by_method"]["exact_lp"] > 0
    assert r["worst_margin"] >= -GAUGE_TOL


# -- the LPs against independent oracles --------------------------------------------------------


def random_zonotope(rng, n: int, thin: bool = False) -> Zonotope:
    p = int(rng.integers(n, 3 * n + 1))
    G = rng.normal(size=(n, p))
    if thin:
        G[-1] *= 1e-6
    return Zonotope(rng.normal(size=n), G)


def zonotope_gauge(z: Zonotope) -> LinearGauge:
    return LinearGauge(z.encoding(), z.c, np.abs(z.G).sum(axis=1))


def test_gauge_lp_matches_the_membership_lp_and_its_gradient(rng):
    checked = 0
    for case in range(60):
        n = 2 + case % 2
        z = random_zonotope(rng, n, thin=case % 5 == 4)
        g = zonotope_gauge(z)
        for _ in range(4):
            x = z.c + z.G @ rng.uniform(-1.5, 1.5, size=z.G.shape[1]) * rng.uniform(0.1, 1.0)
            value, grad = g.exact(x)
            ref = lp_gauge(z.encoding(), x)
            assert value == pytest.approx(ref, rel=1e-6, abs=1e-9)
            h = 1e-6 * np.abs(z.G).sum(axis=1)
            fd = np.array([(g(x + h[i] * e) - g(x - h[i] * e)) / (2 * h[i]) for i, e in enumerate(np.eye(n))])
            if value > 1e-3 and np.allclose(fd, grad, rtol=1e-3, atol=1e-6 * np.abs(fd).max()):
                checked += 1
            elif value > 1e-3:  # a kink of the gauge: the gradient is one of its subgradients
                assert g(x + 1e-4 * grad / np.linalg.norm(grad)) >= value - 1e-9
    assert checked > 150  # most points are where the gauge is differentiable
    box = Box(np.array([-1.0, 0.0]), np.array([3.0, 0.5]))
    from setreps_backends.box import BoxBackend

    gb = LinearGauge(BoxBackend().linear_encoding(box), box.center, box.radius)
    x = np.array([2.0, 0.4])
    assert gb(x) == pytest.approx(max(1.0 / 2.0, 0.15 / 0.25))  # max_i |x_i - c_i| / r_i
    assert gb(box.center) <= 1e-6  # the centre: reported at the LP's floor MIN_GAUGE


def test_robust_step_is_the_best_input_for_the_worst_vertex(rng):
    hits = {"inside": 0, "outside": 0}
    for case in range(16):
        n, m = 2, 2
        target = random_zonotope(rng, n)
        g = zonotope_gauge(target)
        w = rng.uniform(0.0, 0.6, size=n) * np.abs(target.G).sum(axis=1)
        if case % 4 == 0:
            w[0] = 0.0  # a zero radius: fewer distinct vertices
        V = box_vertices(w)
        assert len(V) == (2 if case % 4 == 0 else 4)
        U = Box(-rng.uniform(0.1, 1.0, size=m), rng.uniform(0.1, 1.0, size=m))
        f0 = target.c + rng.normal(size=n) * np.abs(target.G).sum(axis=1)
        f1 = rng.normal(size=(n, m)) * 0.5
        s_star, u = robust_step(g, U, V)(f0, f1)
        assert U.contains(u, tol=1e-9)
        worst = max(lp_gauge(target.encoding(), f0 + f1 @ u + v) for v in V)
        assert worst == pytest.approx(s_star, rel=1e-6, abs=1e-9)
        trial = np.vstack([U.vertices(), U.sample(rng, 60)])
        best = min(max(g(f0 + f1 @ uu + v) for v in V) for uu in trial)
        assert best >= s_star - 1e-7  # no input does better than the LP's optimum
        hits["inside" if s_star <= 1 else "outside"] += 1
    assert min(hits.values()) > 0  # both verdicts occur


def test_bisection_gauge_matches_the_ellipsoids_closed_form(rng):
    be = EllipsoidBackend()
    for _ in range(10):
        L = np.tril(rng.normal(size=(3, 3))) + 2 * np.eye(3)
        s = be.from_arrays({"q": rng.normal(size=3), "L": L})
        g = BisectionGauge(be, s)
        for x in s.q + rng.normal(size=(5, 3)) * 2:
            assert g(x) == pytest.approx(float(s.gauge(x)), rel=1e-9)
            assert g(x) >= float(s.gauge(x)) * (1 - 1e-15)  # an upper bound: never certifies an outside point
    zb = ZonotopeBackend()
    z = random_zonotope(rng, 3)
    x = z.c + z.G @ rng.uniform(-1, 1, size=z.G.shape[1])
    assert BisectionGauge(zb, z)(x) == pytest.approx(lp_gauge(z.encoding(), x), rel=1e-6)


def test_separating_hyperplanes_for_non_polyhedral_sets():
    be = EllipsoidBackend()
    ball = be.from_arrays({"q": np.zeros(2), "L": np.eye(2)})
    corner = Box(np.array([0.8, 0.8]), np.array([2.0, 2.0]))  # meets the hull [-1, 1]^2, not the disc
    assert separating_direction(be, ball, corner) > 0
    touching = Box(np.array([0.5, 0.5]), np.array([2.0, 2.0]))  # (0.6, 0.6) is in both
    assert separating_direction(be, ball, touching) <= 0


# -- bad input ----------------------------------------------------------------------------------


def test_a_folder_that_is_not_a_run_is_refused(tmp_path):
    with pytest.raises(InputError, match="is not a folder"):
        certify_run(tmp_path / "nowhere")
    with pytest.raises(InputError, match="has no summary.json"):
        certify_run(tmp_path)
    (tmp_path / "summary.json").write_text("{not json")
    with pytest.raises(InputError, match="cannot read"):
        certify_run(tmp_path)


@needs_external
def test_runs_with_errors_or_missing_sets_are_refused(zono_run, tmp_path):
    summary = json.loads((zono_run / "summary.json").read_text())
    failed = tmp_path / "failed"
    failed.mkdir()
    (failed / "summary.json").write_text(json.dumps({**summary, "error": "EmptyBackwardSetError: k=12"}))
    with pytest.raises(InputError, match="stopped with an error"):
        certify_run(failed)
    no_sets = tmp_path / "no_sets"
    no_sets.mkdir()
    (no_sets / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(InputError, match="has no sets.npz"):
        certify_run(no_sets)
    unknown = tmp_path / "unknown"
    shutil.copytree(zono_run, unknown)
    (unknown / "summary.json").write_text(json.dumps({**summary, "backend": "no_such_sets"}))
    with pytest.raises(UnknownBackendError):
        certify_run(unknown)
    with pytest.raises(InputError, match=">= 0"):
        certify_run(zono_run, rollouts=-1)


@needs_external
def test_a_mismatched_study_is_refused(zono_run, tmp_path):
    summary = json.loads((zono_run / "summary.json").read_text())
    other = tmp_path / "other_study"
    shutil.copytree(zono_run, other)
    (other / "summary.json").write_text(json.dumps({**summary, "study_path": str(STUDIES / "dubins.toml")}))
    with pytest.raises(StudyFileError, match="is a run of study 'dubins_xu_61'"):
        certify_run(other)
    longer = tmp_path / "longer"
    shutil.copytree(zono_run, longer)
    study = external_study_file(tmp_path, EXTERNAL_FILES["dubins_xu_67_111_ll"])  # same name, N = 67
    (longer / "summary.json").write_text(json.dumps({**summary, "study_path": str(study)}))
    with pytest.raises(StudyFileError, match="has N = 61 steps"):
        certify_run(longer)

    def shift(arrays):
        arrays["x_nominal"] = arrays["x_nominal"] + 1e-6

    with pytest.raises(StudyFileError, match="x_nominal .* is not the nominal trajectory"):
        certify_run(tampered(zono_run, tmp_path, shift))


def _margin_report(wm):
    return {"certified": True, "violations": 0, "run_dir": "runs/x", "study": "dubins", "N": 3,
            "backend": "zonotope", "backend_params": {}, "points_checked": 10,
            "points_by_method": {"exact_lp": 4, "controller": 6}, "rollouts": 2,
            "rollouts_by_disturbance": {"uniform": 2}, "violating_rollouts": 0,
            "worst_margin": wm, "margins": {"steps": wm}, "seconds": {"total": 1.0}}


def test_worst_margin_says_how_rounding_counts():
    from setreps.certify import format_margin, format_report

    assert format_margin(-4.44e-16) == "-4.44e-16 (within the rounding tolerance 1e-07: counts as inside)"
    assert format_margin(-GAUGE_TOL).endswith("(within the rounding tolerance 1e-07: counts as inside)")
    assert format_margin(-2 * GAUGE_TOL) == "-2e-07 (beyond the rounding tolerance 1e-07: a violation)"
    assert format_margin(0.0123) == "0.0123" and format_margin(0.0) == "0" and format_margin(None) == "n/a"
    lines = format_report(_margin_report(-4.44e-16)).splitlines()
    assert lines[0].endswith(": CERTIFIED")
    assert "  worst margin (1 - gauge): -4.44e-16 (within the rounding tolerance 1e-07: counts as inside)" in lines
