"""A catalogue of bad input: each case must raise its specific error class from setreps.errors
(exactly that class) with a message that names the cause."""

from __future__ import annotations

import copy
import re
from typing import Callable

import numpy as np
import pytest

from setreps import errors as E
from setreps.backend import Tag, check_contract
from setreps.boxes import Box, corollary1_R, lemma2_H
from setreps.linearization import linearize
from setreps.registry import get_backend
from setreps.spec import ReachAvoidSpec
from setreps.studyfile import load_study, parse_study
from setreps.system import System
from setreps.trajectory import NominalTrajectory
from setreps.tubes import compute_tubes
from tests.conftest import external_study, needs_external
from tests.integrator import integrator_spec, integrator_system, straight_path

# ---------------------------------------------------------------------------------------------
# A small valid problem (planar integrator) to break in one way at a time
# ---------------------------------------------------------------------------------------------


system = integrator_system
spec = integrator_spec
path = straight_path


def traj_of(x: np.ndarray) -> NominalTrajectory:
    return NominalTrajectory(x, np.diff(x, axis=0))


def validate(x: np.ndarray, **spec_changes) -> None:
    traj_of(x).validate(system(), spec(**spec_changes))


def with_(x: np.ndarray, fn: Callable[[np.ndarray], None]) -> np.ndarray:
    x = x.copy()
    fn(x)
    return x


# ---------------------------------------------------------------------------------------------
# A minimal valid study file (as parsed TOML)
# ---------------------------------------------------------------------------------------------

STUDY = {
    "name": "tiny",
    "system": {"states": ["x1", "x2"], "inputs": ["u1"], "parameters": {"tau": 0.1, "k": "2*tau"},
               "dynamics": ["x1 + tau*x2", "x2 + k*u1"]},
    "spec": {"operating": [[0, 10], [-5, 5]], "unsafe": [[[4, 6], [-5, -1]]],
             "target": [[8, 9], [-1, 1]], "initial": [[1, 1], [0, 0]], "inputs": [[-1, 1]],
             "disturbance": [0.001, "0.01*tau"]},
    "nominal": {"file": "nominal.npz"},
    "backward": {"alpha": 0.99},
}


def study_with(edit: Callable[[dict], None]) -> dict:
    data = copy.deepcopy(STUDY)
    edit(data)
    return data


def _set(path: str, value):
    def edit(d: dict) -> None:
        keys = path.split(".")
        for k in keys[:-1]:
            d = d[k]
        d[keys[-1]] = value

    return edit


def _delete(path: str):
    def edit(d: dict) -> None:
        keys = path.split(".")
        for k in keys[:-1]:
            d = d[k]
        del d[keys[-1]]

    return edit


def test_the_base_study_is_valid():
    study = parse_study(STUDY)
    assert study.system.n == 2 and study.spec.m == 1


# ---------------------------------------------------------------------------------------------
# Backends that break the contract
# ---------------------------------------------------------------------------------------------


def _zonotope_subclass(**attrs):
    from setreps_backends.zonotope import ZonotopeBackend

    return type("Broken", (ZonotopeBackend,), {"name": "broken", **attrs})


def outer_backend():
    from setreps_backends.zonotope import ZonotopeBackend

    cls = _zonotope_subclass(tags={**ZonotopeBackend.tags, "reduce": Tag.OUTER})
    check_contract(cls())


def untagged_backend():
    from setreps_backends.zonotope import ZonotopeBackend

    tags = dict(ZonotopeBackend.tags)
    del tags["minkowski_sum"]
    check_contract(_zonotope_subclass(tags=tags)())


def inner_affine_map_backend():
    from setreps_backends.zonotope import ZonotopeBackend

    get_backend(_zonotope_subclass(tags={**ZonotopeBackend.tags, "affine_map": Tag.INNER}))


def singular_problem():
    s = System.from_strings(["x1", "x2"], ["u1", "u2"], ["x1 + u1", "x2**3 + u2"])
    x2 = np.array([0.5, 0.3, 0.1, 0.0, 0.1, 0.3])
    x1 = np.linspace(1.0, 2.0, x2.size)
    x = np.stack([x1, x2], axis=1)
    u = np.stack([np.diff(x1), x2[1:] - x2[:-1] ** 3], axis=1)
    sp_ = ReachAvoidSpec(Box([0, -1], [3, 1]), [], Box([1.5, 0], [2.5, 0.5]), Box([1, 0.5], [1, 0.5]),
                         Box([-1, -1], [1, 1]), Box([0, 0], [0, 0]))
    linearize(s, NominalTrajectory(x, u), sp_)


def bad_toml(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('name = "x"\n[system\nstates = 1\n')
    load_study(p)


def toml_with_unknown_key(tmp_path):
    p = tmp_path / "study.toml"
    p.write_text('name = "x"\ncolour = "red"\n')
    load_study(p)


@needs_external
def _state_outside_lambda():
    from setreps.controller import TrackingController
    from setreps.recursion import backward_recursion
    from setreps.run import backward_options, build_problem, make_backend

    study = external_study("dubins_xu_61")
    problem = build_problem(study)
    result = backward_recursion(problem, make_backend(study, "zonotope"), backward_options(study, progress=False))
    TrackingController(result).solve(problem.traj.x[0] + np.array([1.0, 0.0, 0.0]), 0)


# ---------------------------------------------------------------------------------------------
# The catalogue: (id, action, error class, regex the message must match)
# ---------------------------------------------------------------------------------------------

P = path()

CATALOGUE: list[tuple[str, Callable, type[Exception], str]] = [
    # -- NaN / inf in arrays ------------------------------------------------------------------
    ("nan-box", lambda: Box([0.0, np.nan], [1.0, 1.0], name="Xo"), E.NonFiniteError, r"Xo\.lo: contains NaN"),
    ("inf-box", lambda: Box([0.0, 0.0], [np.inf, 1.0], name="U"), E.NonFiniteError, r"U\.hi: contains an infinity"),
    ("nan-states", lambda: traj_of(with_(P, lambda x: x.__setitem__((3, 0), np.nan))), E.NonFiniteError,
     r"nominal states x~: contains NaN"),
    ("inf-inputs", lambda: NominalTrajectory(P, with_(np.diff(P, axis=0), lambda u: u.__setitem__((0, 1), -np.inf))),
     E.NonFiniteError, r"nominal inputs u~: contains an infinity"),
    ("nan-hessian-box", lambda: system().hessian_bounds(np.full((1, 4), np.nan), np.ones((1, 4))),
     E.NonFiniteError, r"hessian_bounds\.lo: contains NaN"),
    ("nan-point", lambda: lemma2_H([np.nan, 1.0], Box([0.0, 0.0], [2.0, 2.0])), E.NonFiniteError, r"v: contains NaN"),
    ("nan-center", lambda: Box.from_center_radius([np.nan], [1.0], name="T"), E.NonFiniteError, r"T\.center"),
    ("inf-study-number", lambda: parse_study(study_with(_set("spec.target", [[8, float("inf")], [-1, 1]]))),
     E.ExpressionError, r"\[spec\] target\[0\]\[1\].*finite"),
    # -- shapes ---------------------------------------------------------------------------------
    ("box-shape-mismatch", lambda: Box([0.0, 0.0], [1.0], name="Xt"),
     E.ShapeError, r"Xt: lower bound has shape \(2,\), upper \(1,\)"),
    ("box-2d", lambda: Box([[0.0]], [[1.0]], name="Xi"), E.ShapeError, r"Xi\.lo: expected shape"),
    ("traj-input-count", lambda: NominalTrajectory(P, np.zeros((3, 2))),
     E.ShapeError, r"251 states need 250 inputs, got 3"),
    ("traj-1d", lambda: NominalTrajectory(np.zeros(4), np.zeros((3, 1))),
     E.ShapeError, r"nominal states x~: expected shape"),
    ("f-shape", lambda: system().f(np.zeros(3), np.zeros(2)), E.ShapeError, r"integrator: expected x \(\.\.\., 2\)"),
    ("spec-dimension", lambda: spec(target=Box([8.0, 4.0, 0.0], [9.5, 6.0, 1.0])), E.ShapeError,
     r"target Xt has dimension 3, the operating domain 2"),
    ("validate-system-mismatch",
     lambda: traj_of(P).validate(System.from_strings(["x1"], ["u1"], ["x1 + u1"]), spec()), E.ShapeError,
     r"nominal trajectory has n=2, m=2; the system n=1, m=1"),
    # -- empty or inverted boxes ---------------------------------------------------------------
    ("empty-box", lambda: Box([], [], name="W"), E.ShapeError, r"W: a box needs at least one dimension"),
    ("inverted-box", lambda: Box([0.0, 3.0], [1.0, 2.0], name="Xo"), E.BoxError,
     r"Xo is inverted in coordinate 2: lower 3\.0 > upper 2\.0"),
    ("negative-radius", lambda: Box.from_center_radius([0.0], [-1.0], name="T_x,3"),
     E.BoxError, r"T_x,3: negative radius"),
    ("inverted-study-box", lambda: parse_study(study_with(_set("spec.target", [[9, 8], [-1, 1]]))),
     E.BoxError, r"\[spec\] target is inverted in coordinate 1"),
    ("inverted-hessian-box", lambda: system().hessian_bounds(np.ones((1, 4)), np.zeros((1, 4))), E.BoxError,
     r"box 0 is inverted in coordinate 1"),
    ("point-in-unsafe-box", lambda: corollary1_R([5.0, 8.0], spec().operating, spec().unsafe, 0.9), E.BoxError,
     r"lies in unsafe box 2"),
    # -- eq. (2) ---------------------------------------------------------------------------------
    ("eq2-dynamics", lambda: NominalTrajectory(with_(P, lambda x: x.__setitem__((17, 0), x[17, 0] + 1e-3)),
                                               np.diff(P, axis=0)).validate(system(), spec()),
     E.NominalTrajectoryError, r"x~_17 != f\(x~_16, u~_16\)"),
    ("eq2-input", lambda: validate(with_(P, lambda x: x.__setitem__((slice(30, 60), 1), 6.5))),
     E.NominalTrajectoryError, r"u~_29 = .* lies outside U"),
    ("eq2-not-interior", lambda: validate(with_(P, lambda x: x.__setitem__((0, 0), 0.0)),
                                          initial=Box([0.0, 5.0], [0.0, 5.0]), inputs=Box([-3, -3], [3, 3])),
     E.NominalTrajectoryError, r"x~_0 = \[0\.0, 5\.0\] is not in the interior of Xo"),
    ("eq2-unsafe", lambda: validate(with_(P, lambda x: x.__setitem__((137, 1), 7.2)), inputs=Box([-3, -3], [3, 3])),
     E.NominalTrajectoryError, r"x~_137 lies in unsafe box 2"),
    ("eq2-initial", lambda: validate(P + np.array([0.0, 0.25])),
     E.NominalTrajectoryError, r"x~_0 = \[1\.0, 5\.25\] is not in Xi"),
    ("eq2-target", lambda: validate(with_(P, lambda x: x.__setitem__((-1, 0), 9.5)), inputs=Box([-3, -3], [3, 3])),
     E.NominalTrajectoryError, r"x~_250 = \[9\.5, 5\.0\] is not in the interior of Xt"),
    # -- Assumption 1 --------------------------------------------------------------------------
    ("singular-A", singular_problem, E.SingularJacobianError, r"Assumption 1: A_3 = D_x f\(x~_3, u~_3\) is singular"),
    ("non-C2", lambda: System.from_strings(["x1"], ["u1"], ["x1 + abs(u1)"], name="kink"), E.ModelError,
     r"kink: the Hessian of f .*cannot bound DiracDelta\(u1\)"),
    ("not-affine", lambda: System.from_strings(["x1"], ["u1"], ["x1 + u1**2"], name="sq").f0_f1(np.zeros(1)),
     E.NotAffineInControlError, r"sq is not affine in control"),
    ("dynamics-count", lambda: System.from_strings(["x1", "x2"], ["u1"], ["x1 + u1"], name="short"), E.ModelError,
     r"short: 2 states but 1 dynamics expressions"),
    ("bad-identifier", lambda: System.from_strings(["x 1"], ["u1"], ["u1"]),
     E.ModelError, r"'x 1' is not a valid identifier"),
    ("hessian-undefined", lambda: System.from_strings(["x1"], ["u1"], ["x1 + sqrt(x1)*u1"], name="root").hessian_bounds(
        np.array([[-2.0, 0.0]]), np.array([[-1.0, 1.0]])), E.ModelError, r"root: a Hessian entry of f is undefined"),
    ("alpha-zero", lambda: compute_tubes(traj_of(P), spec(), 0.0), E.SpecError, r"alpha = 0 and unsafe boxes"),
    ("alpha-one", lambda: compute_tubes(traj_of(P), spec(), 1.0),
     E.SpecError, r"Theorem 4 needs alpha in \[0, 1\), got 1\.0"),
    # -- Assumptions 2 and 3 ---------------------------------------------------------------------
    ("Xi-outside-Xo", lambda: spec(initial=Box([-1.0, 5.0], [-1.0, 5.0])),
     E.SpecError, r"Assumption 3: Xi = .* is not inside Xo"),
    ("Xt-outside-Xo", lambda: spec(target=Box([8.0, 4.0], [11.0, 6.0])),
     E.SpecError, r"Assumption 3: Xt = .* is not inside Xo"),
    ("Xi-in-Xu", lambda: spec(initial=Box([5.0, 1.0], [5.0, 1.0])),
     E.SpecError, r"Assumption 3: Xi = .* meets unsafe box 1"),
    ("Xt-meets-Xu", lambda: spec(target=Box([5.5, 6.0], [9.0, 8.0])),
     E.SpecError, r"Assumption 3: Xt = .* meets unsafe box 2"),
    ("W-not-centred", lambda: spec(disturbance=Box([0.0, -0.01], [0.02, 0.01])),
     E.SpecError, r"Assumption 2: W must be centred at 0"),
    ("Xt-thin", lambda: spec(target=Box([8.0, 5.0], [9.0, 5.0])), E.SpecError, r"target Xt must be full-dimensional"),
    # -- backends ----------------------------------------------------------------------------------
    ("unknown-backend", lambda: get_backend("nope"), E.UnknownBackendError, r"unknown backend 'nope'; registered: "),
    ("outer-tag", outer_backend, E.ContractError, r"'reduce' is declared outer; the recursion accepts only"),
    ("missing-tag", untagged_backend, E.ContractError, r"declares no tag for 'minkowski_sum'"),
    ("inner-affine-map", inner_affine_map_backend, E.ContractError, r"'affine_map' is declared inner"),
    ("not-a-backend", lambda: check_contract(object()), E.ContractError, r"is not a setreps\.backend\.SetBackend"),
    ("unknown-backend-option", lambda: get_backend("zonotope", colour="red"), E.StudyFileError,
     r"backend 'zonotope': unknown option\(s\) \['colour'\]"),
    # -- study files -------------------------------------------------------------------------------
    ("study-unknown-key", lambda: parse_study(study_with(_set("spec.obstacles", []))), E.StudyFileError,
     r"unknown key 'obstacles' in \[spec\]"),
    ("study-unknown-top-key", lambda: parse_study(study_with(_set("colour", "red"))), E.StudyFileError,
     r"unknown key 'colour' in the top level"),
    ("study-wrong-type", lambda: parse_study(study_with(_set("system.states", "x1 x2"))), E.StudyFileError,
     r"\[system\] states must be list, got str"),
    ("study-bool-number", lambda: parse_study(study_with(_set("backward.alpha", True))), E.StudyFileError,
     r"\[backward\] alpha must be int or float, got bool"),
    ("study-missing-key", lambda: parse_study(study_with(_delete("spec.target"))), E.StudyFileError,
     r"\[spec\] needs the key 'target'"),
    ("study-not-whitelisted",
     lambda: parse_study(study_with(_set("system.dynamics", ["x1 + __import__('os').getpid()", "x2"]))),
     E.ExpressionError, r"dynamics\[0\] \(x1\): call of .*getpid.* is not allowed"),
    ("study-attribute", lambda: parse_study(study_with(_set("spec.operating", [[0, "pi.real"], [-5, 5]]))),
     E.ExpressionError, r"\[spec\] operating\[0\]\[1\]: Attribute is not allowed"),
    ("study-parameter-expression",
     lambda: parse_study(study_with(_set("system.parameters", {"k": "2*tau", "tau": 0.1}))),
     E.ExpressionError, r"parameter k: unknown name 'tau'"),
    ("study-pair-count", lambda: parse_study(study_with(_set("spec.inputs", [[-1, 1], [0, 1]]))), E.StudyFileError,
     r"\[spec\] inputs: expected 1 \[lo, hi\] pairs"),
    ("study-no-nominal", lambda: parse_study(study_with(_delete("nominal.file"))), E.StudyFileError,
     r"\[nominal\] needs 'file' \(a trajectory\) or 'planner'"),
    ("study-negative-disturbance", lambda: parse_study(study_with(_set("spec.disturbance", [-0.1, 0]))),
     E.StudyFileError, r"disturbance radii must be >= 0"),
    ("study-plot-dims", lambda: parse_study(study_with(_set("plot", {"dims": [1, 5]}))), E.StudyFileError,
     r"\[plot\] dims must be two state indices in 1\.\.2"),
    ("study-symbolic-bound", lambda: parse_study(study_with(_set("spec.target", [[8, "9 + x1"], [-1, 1]]))),
     E.ExpressionError, r"unknown name 'x1'"),
    ("study-invalid-toml", bad_toml, E.StudyFileError, r"not valid TOML"),
    ("study-toml-unknown-key", toml_with_unknown_key, E.StudyFileError, r"unknown key 'colour'"),
    ("study-missing-file", lambda: load_study("/nonexistent/study.toml"), E.StudyFileError, r"does not exist"),
    ("study-unknown-builtin", lambda: load_study("no_such_study"), E.StudyFileError,
     r"no study file 'no_such_study' and no built-in study of that name"),
    # -- files -------------------------------------------------------------------------------------
    ("missing-nominal", lambda: NominalTrajectory.load("/nonexistent/nominal.npz"), E.InputError,
     r"cannot read a nominal trajectory from /nonexistent/nominal\.npz"),
    # -- controller --------------------------------------------------------------------------------
    ("state-outside-lambda", _state_outside_lambda,
     E.StateOutsideSetError, r"controller at k=0: the state .* is not in Lambda_0"),
]


def test_catalogue_is_large_and_unique():
    ids = [c[0] for c in CATALOGUE]
    assert len(ids) == len(set(ids))
    assert len({c[2] for c in CATALOGUE}) >= 14
    assert len(CATALOGUE) >= 20


@pytest.mark.parametrize("case_id,action,error,pattern", CATALOGUE, ids=[c[0] for c in CATALOGUE])
def test_bad_input(case_id, action, error, pattern, tmp_path):
    import inspect

    args = [tmp_path] if inspect.signature(action).parameters else []
    with pytest.raises(E.SetrepsError) as info:
        action(*args)
    exc = info.value
    assert type(exc) is error, f"{case_id}: expected {error.__name__}, got {type(exc).__name__}: {exc}"
    assert re.search(pattern, str(exc)), f"{case_id}: message {str(exc)!r} does not match {pattern!r}"
    if isinstance(exc, E.InputError):
        assert isinstance(exc, ValueError)  # generic handlers still work


def test_nominal_errors_carry_step_and_condition():
    for x, changes, step, cond in [
        (with_(P, lambda x: x.__setitem__((137, 1), 7.2)), {"inputs": Box([-3, -3], [3, 3])}, 137, "unsafe"),
        (P + np.array([0.0, 0.25]), {}, 0, "initial"),
        (with_(P, lambda x: x.__setitem__((-1, 0), 9.5)), {"inputs": Box([-3, -3], [3, 3])}, 250, "target"),
    ]:
        with pytest.raises(E.NominalTrajectoryError) as info:
            validate(x, **changes)
        assert info.value.step == step and info.value.condition == cond
