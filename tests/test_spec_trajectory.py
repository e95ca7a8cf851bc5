"""The reach-avoid specification (setreps.spec: Assumptions 2 and 3) and nominal trajectories
(setreps.trajectory: eq. (2), .npz and the MATLAB files of the authors' group)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from setreps.boxes import Box
from setreps.errors import (
    BoxError,
    InputError,
    NominalTrajectoryError,
    NonFiniteError,
    ShapeError,
    SpecError,
)
from setreps.spec import ReachAvoidSpec
from setreps.system import System
from tests.integrator import N_STEPS, from_states, integrator_spec, integrator_system, straight_path
from setreps.trajectory import DYNAMICS_TOL, NominalTrajectory, load_mat
from tests.conftest import EXTERNAL, EXTERNAL_FILES, external_study, needs_external

# ---------------------------------------------------------------------------------------------
# A planar integrator x+ = x + u: any state path is a trajectory with u_k = x_{k+1} - x_k
# ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def integrator() -> System:
    return integrator_system()


def test_valid_trajectory_passes(integrator):
    traj = from_states(straight_path())
    traj.validate(integrator, integrator_spec())
    assert traj.N == N_STEPS and traj.n == 2 and traj.m == 2


def expect(traj, system, spec, step, condition, message):
    with pytest.raises(NominalTrajectoryError) as info:
        traj.validate(system, spec)
    err = info.value
    assert err.step == step and err.condition == condition, (err.step, err.condition, str(err))
    assert message in str(err), str(err)


def test_dynamics_residual(integrator):
    traj = from_states(straight_path())
    x = traj.x.copy()
    x[50, 1] += 1e-6
    expect(NominalTrajectory(x, traj.u), integrator, integrator_spec(), 49, "dynamics",
           "x~_50 != f(x~_49, u~_49)")
    # within the relative tolerance (1 + |x~_50|) DYNAMICS_TOL it passes
    x = traj.x.copy()
    x[50, 1] += 0.5 * DYNAMICS_TOL
    NominalTrajectory(x, traj.u).validate(integrator, integrator_spec())


def test_dynamics_nan_residual_is_a_violation():
    """f undefined at a nominal state (sqrt of a negative) gives a NaN residual: a violation."""
    s = System.from_strings(["x1"], ["u1"], ["x1 + 0.1*sqrt(x1) + u1"])
    spec = ReachAvoidSpec(Box([-10.0], [10.0]), [], Box([0.5], [2.0]), Box([-1.0], [-1.0]),
                          Box([-5.0], [5.0]), Box([0.0], [0.0]))
    traj = NominalTrajectory(np.array([[-1.0], [1.0]]), np.array([[2.0]]))
    expect(traj, s, spec, 0, "dynamics", "x~_1 != f(x~_0, u~_0)")


def test_input_outside_U(integrator):
    x = straight_path()
    x[30:, 1] += 1.5  # a jump of 1.5 > 1 in x2 at step 29 -> 30
    x[60:, 1] -= 1.5
    expect(from_states(x), integrator, integrator_spec(), 29, "input", "u~_29 = [")
    expect(from_states(x), integrator, integrator_spec(), 29, "input", "lies outside U")


def test_state_not_in_interior_of_Xo(integrator):
    x = straight_path()
    x[80:90, 1] = np.linspace(5.0, 10.0, 10)  # up to the upper face of Xo at step 89
    x[90:100, 1] = np.linspace(10.0, 5.0, 10)
    expect(from_states(x), integrator, integrator_spec(inputs=Box([-1, -1], [1, 1])), 89,
           "operating", "x~_89 = [")
    expect(from_states(x), integrator, integrator_spec(), 89, "operating",
           "is not in the interior of Xo")
    x = straight_path()
    x[10, 0] = -1e-3  # outside (with a large U, so that the jump is an allowed input)
    expect(from_states(x), integrator, integrator_spec(inputs=Box([-9, -9], [9, 9])), 10,
           "operating", "x~_10")


def test_state_in_unsafe_box(integrator):
    x = straight_path()
    # detour upwards into unsafe box 2 = [4, 6] x [7, 10] at step 137 only
    assert 4.0 < x[137, 0] < 6.0
    x[120:137, 1] = np.linspace(5.0, 6.9, 17)  # y above 7 only at step 137
    x[137, 1] = 7.2
    x[138:155, 1] = np.linspace(6.9, 5.0, 17)
    spec = integrator_spec()
    assert spec.unsafe[1].contains(x[137]) and not spec.unsafe[1].contains(x[136])
    expect(from_states(x), integrator, spec, 137, "unsafe", "x~_137 lies in unsafe box 2")
    # on the boundary of an unsafe box counts (the unsafe boxes are closed)
    x = straight_path()
    assert 4.0 < x[100, 0] < 6.0
    x[90:101, 1] = np.linspace(5.0, 3.0, 11)  # exactly on the upper face y = 3 at step 100
    x[100:111, 1] = np.linspace(3.0, 5.0, 11)
    assert x[100, 1] == 3.0
    traj = NominalTrajectory(x, np.diff(x, axis=0))  # residuals of one rounding, within tol
    expect(traj, integrator, spec, 100, "unsafe", "x~_100 lies in unsafe box 1")


def test_initial_state_not_in_Xi(integrator):
    x = straight_path() + np.array([0.0, 0.1])
    expect(from_states(x), integrator, integrator_spec(), 0, "initial", "x~_0 = [1.0, 5.1]")
    expect(from_states(x), integrator, integrator_spec(), 0, "initial", "is not in Xi")


def test_final_state_not_in_interior_of_Xt(integrator):
    t = np.linspace(0.0, 1.0, N_STEPS + 1)[:, None]
    x = np.array([1.0, 5.0]) + t * np.array([7.0, 0.0])  # ends at (8, 5): on the face of Xt
    expect(from_states(x), integrator, integrator_spec(), N_STEPS, "target",
           f"x~_{N_STEPS} = [8.0, 5.0] is not in the interior of Xt")
    x = np.array([1.0, 5.0]) + t * np.array([6.0, 0.0])  # ends at (7, 5): outside
    expect(from_states(x), integrator, integrator_spec(), N_STEPS, "target", "interior of Xt")


def test_first_violation_is_reported(integrator):
    """Two violations: the first check in eq. (2)'s order (dynamics) and its first step."""
    x = straight_path()
    x[10, 1] += 1e-3
    x[20, 1] += 1e-3
    traj = NominalTrajectory(x, from_states(straight_path()).u)
    expect(traj, integrator, integrator_spec(), 9, "dynamics", "x~_10")


def test_validate_shape_mismatches(integrator):
    traj = from_states(straight_path())
    other = System.from_strings(["x1", "x2", "x3"], ["u1", "u2"], ["x1 + u1", "x2 + u2", "x3"])
    with pytest.raises(ShapeError, match="the system n=3"):
        traj.validate(other, integrator_spec())
    spec3 = ReachAvoidSpec(Box([0, 0, 0], [1, 1, 1]), [], Box([0, 0, 0], [1, 1, 1]),
                           Box([0, 0, 0], [0, 0, 0]), Box([0, 0], [1, 1]), Box([0, 0, 0], [0, 0, 0]))
    with pytest.raises(ShapeError, match="spec has n=3"):
        traj.validate(integrator, spec3)


# ---------------------------------------------------------------------------------------------
# NominalTrajectory construction
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("x,u,error,match", [
    (np.zeros(5), np.zeros((4, 1)), ShapeError, r"nominal states x~: expected shape \(\?, \?\)"),
    (np.zeros((5, 2)), np.zeros(4), ShapeError, r"nominal inputs u~: expected shape"),
    (np.zeros((5, 2)), np.zeros((5, 1)), ShapeError, "5 states need 4 inputs, got 5"),
    (np.zeros((1, 2)), np.zeros((0, 1)), ShapeError, "need N >= 1 steps"),
    (np.array([[0.0, np.nan], [1.0, 1.0]]), np.zeros((1, 1)), NonFiniteError, "nominal states x~: contains NaN"),
    (np.zeros((2, 2)), np.array([[np.inf]]), NonFiniteError, "nominal inputs u~: contains an infinity"),
    ([["a", "b"], ["c", "d"]], np.zeros((1, 1)), ShapeError, "cannot be read as an array"),
])
def test_trajectory_construction_errors(x, u, error, match):
    with pytest.raises(error, match=match):
        NominalTrajectory(x, u)


def test_arrays_are_read_only():
    traj = NominalTrajectory(np.zeros((3, 2)), np.zeros((2, 1)))
    with pytest.raises(ValueError):
        traj.x[0, 0] = 1.0


# ---------------------------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["traj.npz", "traj_without_suffix"])
def test_npz_round_trip(tmp_path, name):
    rng = np.random.default_rng(0)
    meta = {"planner": "rrt", "seed": 44, "nested": {"a": [1, 2.5, None]}, "text": "ü"}
    traj = NominalTrajectory(rng.normal(size=(11, 3)), rng.normal(size=(10, 2)), meta)
    path = tmp_path / name
    traj.save(path)
    back = NominalTrajectory.load(path)
    assert np.array_equal(back.x, traj.x) and np.array_equal(back.u, traj.u)
    assert back.meta == meta


def test_npz_without_meta(tmp_path):
    path = tmp_path / "plain.npz"
    np.savez(path, x=np.zeros((3, 2)), u=np.zeros((2, 1)))
    assert NominalTrajectory.load(path).meta == {}


def test_load_errors(tmp_path):
    with pytest.raises(InputError, match="cannot read a nominal trajectory"):
        NominalTrajectory.load(tmp_path / "missing.npz")
    p = tmp_path / "no_u.npz"
    np.savez(p, x=np.zeros((3, 2)))
    with pytest.raises(InputError, match="cannot read"):
        NominalTrajectory.load(p)
    p = tmp_path / "pickled.npz"
    np.savez(p, x=np.array([{"a": 1}], dtype=object), u=np.zeros((2, 1)))
    with pytest.raises(InputError, match="cannot read"):
        NominalTrajectory.load(p)
    p = tmp_path / "nan.npz"
    np.savez(p, x=np.array([[0.0], [np.nan]]), u=np.zeros((1, 1)))
    with pytest.raises(NonFiniteError, match="contains NaN"):
        NominalTrajectory.load(p)
    p = tmp_path / "shape.npz"
    np.savez(p, x=np.zeros((3, 2)), u=np.zeros((3, 1)))
    with pytest.raises(ShapeError, match="3 states need 2 inputs"):
        NominalTrajectory.load(p)
    p = tmp_path / "badmeta.npz"
    np.savez(p, x=np.zeros((2, 1)), u=np.zeros((1, 1)), meta=np.array("{not json"))
    with pytest.raises(InputError, match="cannot read"):
        NominalTrajectory.load(p)
    (tmp_path / "bad.mat").write_text("not a mat file")
    with pytest.raises(InputError, match="cannot read MATLAB file"):
        NominalTrajectory.load(tmp_path / "bad.mat")
    with pytest.raises(InputError, match="cannot read MATLAB file"):
        load_mat(tmp_path / "missing.mat")


def test_load_mat_missing_variables(tmp_path):
    from scipy.io import savemat

    p = tmp_path / "partial.mat"
    savemat(p, {"X": np.zeros((3, 4)), "Trajectory_input": np.zeros((2, 3))})
    with pytest.raises(InputError, match="missing variables"):
        load_mat(p)


def test_committed_dubins_nominal(dubins_study):
    """The paper's Dubins study and its committed nominal trajectory satisfy eq. (2)."""
    path = dubins_study.nominal["file"]
    if not path.exists():
        pytest.skip("studies/data/dubins_nominal.npz not produced yet")
    traj = NominalTrajectory.load(path)
    traj.validate(dubins_study.system, dubins_study.spec)
    assert traj.n == 3 and traj.m == 2


STEPS = {"dubins_xu_61": 61, "dubins_xu_67_111_ll": 67, "dubins_xu_73_222_lu": 73}


@needs_external
@pytest.mark.parametrize("name", sorted(EXTERNAL_FILES))
def test_external_mat_files_load_and_validate(name):
    """Someone else's trajectories (shared/external): they load, match their README and
    study file, and satisfy eq. (2) for the system of the study file."""
    traj, boxes = load_mat(EXTERNAL / EXTERNAL_FILES[name])
    assert traj.N == STEPS[name] and traj.x.shape == (STEPS[name] + 1, 3) and traj.u.shape == (STEPS[name], 2)
    study = external_study(name)
    assert boxes["operating"] == study.spec.operating
    assert boxes["target"] == study.spec.target
    assert boxes["inputs"] == study.spec.inputs
    assert boxes["initial"].is_singleton and np.allclose(boxes["initial"].lo, study.spec.initial.lo, atol=1e-15)
    assert len(boxes["unsafe"]) == len(study.spec.unsafe) == 3
    assert all(a == b for a, b in zip(boxes["unsafe"], study.spec.unsafe))
    traj.validate(study.system, study.spec)
    again = NominalTrajectory.load(EXTERNAL / EXTERNAL_FILES[name])
    assert np.array_equal(again.x, traj.x)
    assert again.meta["source"] == EXTERNAL_FILES[name]
    # replaying the inputs reproduces the states to machine precision (README)
    x = traj.x[0].copy()
    for k in range(traj.N):
        x = study.system.f(x, traj.u[k])
    assert np.allclose(x, traj.x[-1], atol=1e-12)


# ---------------------------------------------------------------------------------------------
# The specification: Assumptions 2 and 3
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("changes,match", [
    (dict(disturbance=Box([-0.01, -0.02], [0.01, 0.01])), "Assumption 2: W must be centred at 0"),
    (dict(disturbance=Box([0.0, 0.0], [0.01, 0.01])), "Assumption 2"),
    (dict(operating=Box([0.0, 0.0], [10.0, 0.0])), "operating domain Xo must be full-dimensional"),
    (dict(target=Box([8.0, 5.0], [9.5, 5.0])), "target Xt must be full-dimensional"),
    (dict(initial=Box([-1.0, 5.0], [1.0, 5.0])), "Assumption 3: Xi = .* is not inside Xo"),
    (dict(target=Box([8.0, 4.0], [10.5, 6.0])), "Assumption 3: Xt = .* is not inside Xo"),
    (dict(initial=Box([4.5, 2.0], [4.5, 2.0])), "Assumption 3: Xi = .* meets unsafe box 1"),
    (dict(target=Box([5.0, 7.5], [9.0, 9.0])), "Assumption 3: Xt = .* meets unsafe box 2"),
    (dict(target=Box([6.0, 6.0], [9.0, 9.0])), "meets unsafe box 2"),  # touching counts
])
def test_spec_errors(changes, match):
    with pytest.raises(SpecError, match=match):
        integrator_spec(**changes)


@pytest.mark.parametrize("changes,match", [
    (dict(target=Box([8.0, 4.0, 0.0], [9.5, 6.0, 1.0])), "target Xt has dimension 3, the operating domain 2"),
    (dict(initial=Box([1.0], [1.0])), "initial set Xi has dimension 1"),
    (dict(disturbance=Box([-0.1], [0.1])), "disturbance W has dimension 1"),
    (dict(unsafe=[Box([4.0, 0.0], [6.0, 3.0]), Box([4.0], [6.0])]), "unsafe box 2 has dimension 1"),
])
def test_spec_shape_errors(changes, match):
    with pytest.raises(ShapeError, match=match):
        integrator_spec(**changes)


def test_spec_accessors():
    spec = integrator_spec()
    assert spec.n == 2 and spec.m == 2 and np.array_equal(spec.w, [0.01, 0.01])
    pts = np.array([[1.0, 5.0], [5.0, 1.0], [5.0, 8.0], [11.0, 5.0], [6.0, 3.0]])
    assert np.array_equal(spec.is_safe(pts), [True, False, False, False, False])
    assert bool(spec.is_safe(np.array([1.0, 5.0])))
    s2 = spec.with_disturbance([0.1, 0.2])
    assert np.array_equal(s2.w, [0.1, 0.2]) and s2.operating == spec.operating
    with pytest.raises(BoxError, match="W is inverted"):
        spec.with_disturbance([-0.1, 0.2])


def test_spec_no_unsafe_boxes(integrator):
    spec = integrator_spec(unsafe=[])
    from_states(straight_path()).validate(integrator, spec)
    assert spec.unsafe == ()


def test_meta_is_json(tmp_path):
    traj = NominalTrajectory(np.zeros((2, 1)), np.zeros((1, 1)), {"k": 1})
    traj.save(tmp_path / "t.npz")
    with np.load(tmp_path / "t.npz") as data:
        assert json.loads(str(data["meta"])) == {"k": 1}
