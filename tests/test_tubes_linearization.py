"""State and input tubes of Theorem 4 (eq. (3)) and the linearization of eq. (7) with the error
box of Lemma 5 (eq. (8)).

Problems: the paper's Dubins and quadrotor studies (studies/*.toml with their committed
nominal trajectories) and the external 61-step Dubins trajectory (shared/external).
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
import sympy as sp
from mpmath import mp

from setreps.tolerances import SET_MARGIN
from setreps.boxes import Box, corollary1_R_radius, lemma2_H_radius
from setreps.errors import NominalTrajectoryError, SingularJacobianError, SpecError
from setreps.linearization import MAX_CONDITION, linearize
from setreps.run import build_problem
from setreps.spec import ReachAvoidSpec
from setreps.studyfile import load_study
from setreps.system import System
from setreps.trajectory import NominalTrajectory
from setreps.tubes import compute_tubes
from tests.conftest import STUDIES

#: Candidate boxes per problem for Lemma 5 in the default run, points per box; slow run.
CANDIDATES = 60
POINTS = 40
CANDIDATES_SLOW = 1000
#: Smallest tube scale of the candidate boxes (Algorithm 1 shrinks by delta_sc^j).
MIN_SCALE = 1e-3
#: Relative allowance for the rounding of the float A_k, B_k, c_k themselves: Lemma 5 bounds
#: f - (A x + B u + c) for the exact Jacobians and c_k, and e does not cover the ~1e-16
#: rounding of the stored floats (visible in the linear rows, where e = 0).
LIN_ROUNDING = 1e-15


def F(v: float) -> Fraction:
    return Fraction(float(v))


def _problem(name: str):
    study = load_study(STUDIES / f"{name}.toml")
    if not study.nominal["file"].exists():
        pytest.skip(f"{study.nominal['file']} not produced yet")
    return build_problem(study)


@pytest.fixture(scope="module", params=["dubins", "quadrotor", "external"])
def problem(request):
    if request.param == "external":
        return request.getfixturevalue("ext_problem")
    return _problem(request.param)


# ---------------------------------------------------------------------------------------------
# Tubes (Theorem 4, eq. (3))
# ---------------------------------------------------------------------------------------------


def check_eq3(traj: NominalTrajectory, spec: ReachAvoidSpec, tubes) -> None:
    """eq. (3), in exact arithmetic on the float centres and radii."""
    assert np.array_equal(tubes.x_center, traj.x) and np.array_equal(tubes.u_center, traj.u)
    assert np.all(tubes.x_radius > 0), "radius(T_x,k) > 0"
    assert np.all(tubes.u_radius >= 0), "radius(T_u,k) >= 0"
    N = traj.N
    for k in range(N + 1):
        c, r = traj.x[k], tubes.x_radius[k]
        lo = [F(ci) - F(ri) for ci, ri in zip(c, r)]
        hi = [F(ci) + F(ri) for ci, ri in zip(c, r)]
        outer = spec.target if k == N else spec.operating
        assert all(a >= F(b) for a, b in zip(lo, outer.lo)) and all(
            a <= F(b) for a, b in zip(hi, outer.hi)), f"T_x,{k} not inside {'Xt' if k == N else 'Xo'}"
        for i, u in enumerate(spec.unsafe):
            meets = all(a <= F(ub) and F(ul) <= b for a, b, ul, ub in zip(lo, hi, u.lo, u.hi))
            assert not meets, f"T_x,{k} meets unsafe box {i + 1}"
    for k in range(N):
        c, r = traj.u[k], tubes.u_radius[k]
        assert all(F(ci) - F(ri) >= F(a) and F(ci) + F(ri) <= F(b)
                   for ci, ri, a, b in zip(c, r, spec.inputs.lo, spec.inputs.hi)), f"T_u,{k} not in U"


def test_tubes_satisfy_eq3(problem):
    check_eq3(problem.traj, problem.spec, problem.tubes)
    assert problem.tubes.alpha == pytest.approx(0.99)


def test_tube_sampling(problem):
    """Vertices and random points of the tube boxes lie in Xo \\ Xu (Xt for k = N), U."""
    rng = np.random.default_rng(0)
    spec, tubes, N = problem.spec, problem.tubes, problem.N
    for k in list(range(0, N + 1, max(1, N // 40))) + [N]:
        box = tubes.state_box(k)
        pts = np.vstack([box.vertices(), box.sample(rng, 50)])
        if k == N:
            assert spec.target.contains(pts).all()
        assert spec.is_safe(pts).all(), k
    for k in range(0, N, max(1, N // 40)):
        box = tubes.input_box(k)
        assert spec.inputs.contains(np.vstack([box.vertices(), box.sample(rng, 20)])).all()


def test_tube_radii_are_the_lemmas(problem):
    """T_x,k = R(x~_k, Xo, Xu, alpha) (k < N), T_x,N = H(x~_N, Xt), T_u,k = H(u~_k, U), the
    state tubes shrunk by the factor 1 - SET_MARGIN (``setreps.tolerances``)."""
    traj, spec, tubes = problem.traj, problem.spec, problem.tubes
    shrink = 1.0 - SET_MARGIN
    for k in range(0, traj.N, 7):
        assert np.array_equal(tubes.x_radius[k],
                              shrink * corollary1_R_radius(traj.x[k], spec.operating, spec.unsafe, tubes.alpha))
        assert np.array_equal(tubes.u_radius[k], lemma2_H_radius(traj.u[k], spec.inputs))
    assert np.array_equal(tubes.x_radius[-1], shrink * lemma2_H_radius(traj.x[-1], spec.target))
    assert not tubes.x_radius.flags.writeable and not tubes.u_radius.flags.writeable


def _line_problem():
    system = System.from_strings(["x1", "x2"], ["u1", "u2"], ["x1 + u1", "x2 + u2"])
    spec = ReachAvoidSpec(Box([0.0, 0.0], [10.0, 10.0]), [Box([4.0, 0.0], [6.0, 4.0])],
                          Box([8.0, 4.0], [9.5, 6.0]), Box([1.0, 5.0], [1.0, 5.0]),
                          Box([-1.0, -1.0], [1.0, 1.0]), Box([0.0, 0.0], [0.0, 0.0]))
    x = np.array([1.0, 5.0]) + np.linspace(0, 1, 41)[:, None] * np.array([8.0, 0.0])
    return system, spec, x


def test_tube_errors():
    system, spec, x = _line_problem()
    traj = NominalTrajectory(x, np.diff(x, axis=0))
    for alpha in (1.0, -0.5, 2.0):
        with pytest.raises(SpecError, match="alpha in \\[0, 1\\)"):
            compute_tubes(traj, spec, alpha)
    check_eq3(traj, spec, compute_tubes(traj, spec, 0.5))
    # alpha = 0 makes every slab S of Lemma 3 a hyperplane: zero radius for k < N
    with pytest.raises(SpecError, match="alpha = 0 and unsafe boxes gives tubes of zero radius"):
        compute_tubes(traj, spec, 0.0)
    no_unsafe = ReachAvoidSpec(spec.operating, [], spec.target, spec.initial, spec.inputs,
                               spec.disturbance)
    check_eq3(traj, no_unsafe, compute_tubes(traj, no_unsafe, 0.0))
    # x~_20 on the upper face of the unsafe box (not validated): zero radius
    x2 = x.copy()
    x2[20, 1] = 4.0
    with pytest.raises(NominalTrajectoryError, match="T_x,20 has zero radius") as info:
        compute_tubes(NominalTrajectory(x2, np.diff(x2, axis=0)), spec, 0.9)
    assert info.value.step == 20 and info.value.condition == "tube"
    x3 = x.copy()
    x3[-1] = [8.0, 5.0]  # on the face of Xt
    with pytest.raises(NominalTrajectoryError, match="T_x,40"):
        compute_tubes(NominalTrajectory(x3, np.diff(x3, axis=0)), spec, 0.9)
    u = np.diff(x, axis=0)
    u[5] = [1.5, 0.0]
    with pytest.raises(NominalTrajectoryError, match="u~_5 lies outside U") as info:
        compute_tubes(NominalTrajectory(x, u), spec, 0.9)
    assert info.value.step == 5


# ---------------------------------------------------------------------------------------------
# Linearization (eq. (7))
# ---------------------------------------------------------------------------------------------


def test_linearization_matches_eq7(problem):
    lin, traj, system = problem.lin, problem.traj, problem.system
    A, B = system.jacobians(traj.x[:-1], traj.u)
    assert np.array_equal(lin.A, A) and np.array_equal(lin.B, B)
    c = system.f(traj.x[:-1], traj.u) - np.einsum("kij,kj->ki", A, traj.x[:-1]) - np.einsum(
        "kij,kj->ki", B, traj.u)
    assert np.allclose(lin.c, c, rtol=0, atol=1e-14)
    assert np.allclose(np.einsum("kij,kjl->kil", lin.A_inv, lin.A), np.eye(system.n), atol=1e-10)
    # at the nominal point the affine map reproduces f (and so x~_{k+1})
    pred = np.einsum("kij,kj->ki", lin.A, traj.x[:-1]) + np.einsum("kij,kj->ki", lin.B, traj.u) + lin.c
    assert np.allclose(pred, traj.x[1:], rtol=0, atol=1e-12)
    assert np.array_equal(lin.w, problem.spec.w)
    for arr in (lin.A, lin.B, lin.c, lin.A_inv):
        assert not arr.flags.writeable


def residual(system: System, lin, k: int, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """f(x, u) - (A_k x + B_k u + c_k), batched (float)."""
    return system.f(x, u) - (x @ lin.A[k].T + u @ lin.B[k].T + lin.c[k])


def run_lemma5(problem, rng: np.random.Generator, candidates: int, points: int, mp_checks: int) -> None:
    system, lin, tubes, traj = problem.system, problem.lin, problem.tubes, problem.traj
    n, m = system.n, system.m
    ks = rng.integers(0, traj.N, candidates)
    # scaled tubes: every coordinate scaled by its own factor in [MIN_SCALE, 1]
    sx = 10.0 ** rng.uniform(np.log10(MIN_SCALE), 0, (candidates, n))
    su = 10.0 ** rng.uniform(np.log10(MIN_SCALE), 0, (candidates, m))
    sx[: candidates // 4] = 1.0  # the full tubes
    su[: candidates // 4] = 1.0
    rx_all = sx * tubes.x_radius[ks]
    ru_all = su * tubes.u_radius[ks]
    checked = 0
    for j, k in enumerate(ks):
        rx, ru = rx_all[j], ru_all[j]
        e = lin.error_radius(int(k), rx[None, :], ru[None, :])[0]
        assert e.shape == (n,) and np.all(e >= 0)
        wbar = lin.disturbance_radius(int(k), rx[None, :], ru[None, :])[0]
        assert np.all(wbar >= lin.w + e)
        # random points and vertices of T_x x T_u
        t = rng.uniform(-1, 1, (points, n + m))
        t[: min(points, 2 ** min(n + m, 5))] = np.sign(rng.uniform(-1, 1, (min(points, 2 ** min(n + m, 5)), n + m)))
        x = traj.x[k] + t[:, :n] * rx
        u = traj.u[k] + t[:, n:] * ru
        res = residual(system, lin, int(k), x, u)
        slack = 1e-13 * (1.0 + np.abs(x).max())  # the float evaluation's own error
        assert np.all(np.abs(res) <= e + slack), (k, np.abs(res).max(axis=0), e)
        checked += points
        if j < mp_checks:
            _exact_lemma5(system, lin, int(k), x[:3], u[:3], e)
    assert checked == candidates * points


def _exact_lemma5(system, lin, k, xs, us, e) -> None:
    """The same check at 200 bits: f exactly, the affine map with the float A_k, B_k, c_k."""
    old = mp.prec
    mp.prec = 200
    try:
        z = system.states + system.inputs
        fn = sp.lambdify(z, list(system.f_exprs), modules="mpmath")
        for x, u in zip(xs, us):
            fx = fn(*(mp.mpf(float(v)) for v in (*x, *u)))
            for i in range(system.n):
                aff = (sum(mp.mpf(float(lin.A[k][i, j])) * mp.mpf(float(x[j])) for j in range(system.n))
                       + sum(mp.mpf(float(lin.B[k][i, j])) * mp.mpf(float(u[j])) for j in range(system.m))
                       + mp.mpf(float(lin.c[k][i])))
                allowance = LIN_ROUNDING * (1 + max(abs(float(v)) for v in (*x, *u)))
                assert abs(fx[i] - aff) <= mp.mpf(float(e[i])) + allowance, (k, i, fx[i] - aff, e[i])
    finally:
        mp.prec = old


def test_lemma5_soundness(problem):
    run_lemma5(problem, np.random.default_rng(5), CANDIDATES, POINTS, mp_checks=3)


@pytest.mark.slow
def test_lemma5_soundness_long(problem):
    run_lemma5(problem, np.random.default_rng(6), CANDIDATES_SLOW, POINTS, mp_checks=20)


def test_error_radius_batched_and_monotone(problem):
    lin, tubes = problem.lin, problem.tubes
    rng = np.random.default_rng(7)
    k = problem.N // 2
    s = rng.uniform(0.01, 1, (20, 1))
    rx, ru = s * tubes.x_radius[k], s * tubes.u_radius[k]
    e = lin.error_radius(k, rx, ru)
    assert e.shape == (20, problem.system.n)
    for j in range(0, 20, 5):
        assert np.array_equal(e[j], lin.error_radius(k, rx[j], ru[j])[0])
    order = np.argsort(s[:, 0])
    assert np.all(np.diff(e[order], axis=0) >= 0), "a larger box gives a larger error box"
    # a zero box leaves only the rounding bound of the stored eq. (7) data (a few ulps)
    e0 = lin.error_radius(k, 0 * rx[:1], 0 * ru[:1])[0]
    assert np.all(e0 >= lin.rounding_const[k]) and np.all(e0 <= 1e-12 * (1 + np.abs(problem.traj.x[k]).max()))


def test_error_radius_dubins_closed_form():
    """Dubins: e_1 = 1/2 (H33 r3^2 + 2 H34 r3 r_u1) with H33 = tau sup|u1 cos x3|,
    H34 = tau sup|sin x3| (naive interval bounds), and e_3 = 0."""
    system = System.from_strings(["x1", "x2", "x3"], ["u1", "u2"],
                                 ["x1 + tau*u1*cos(x3)", "x2 + tau*u1*sin(x3)", "x3 + tau*u2"],
                                 {"tau": 0.01})
    x = np.array([[1.0, 1.0, 0.3], [1.0, 1.0, 0.3]])
    u = np.array([[2.0, 0.0]])
    spec = ReachAvoidSpec(Box([0, 0, -1], [5, 5, 1]), [], Box([0.5, 0.5, 0], [1.5, 1.5, 0.5]),
                          Box([1, 1, 0.3], [1, 1, 0.3]), Box([-8, -5], [8, 5]), Box([0, 0, 0], [0, 0, 0]))
    traj = NominalTrajectory(x, u)
    lin = linearize(system, traj, spec)
    rx, ru = np.array([0.1, 0.1, 0.2]), np.array([0.5, 0.1])
    e = lin.error_radius(0, rx, ru)[0]
    h33 = 0.01 * 2.5 * np.cos(0.1)  # sup |u1| on [1.5, 2.5] times sup cos on [0.1, 0.5]
    h34 = 0.01 * np.sin(0.5)
    e1 = 0.5 * (h33 * 0.2**2 + 2 * h34 * 0.2 * 0.5)
    assert e[0] == pytest.approx(e1, rel=1e-12)
    assert e[2] <= 1e-14  # the third row is linear: only the rounding bound of eq. (7) remains


def test_singular_jacobian_names_k():
    """f = (x1 + u1, x2^3 + x2 + u2 ... ): A_k = diag(1, 3 x2^2) is singular where x2 = 0."""
    system = System.from_strings(["x1", "x2"], ["u1", "u2"], ["x1 + u1", "x2**3 + u2"])
    x2 = np.array([0.5, 0.4, 0.3, 0.2, 0.1, 0.05, 0.02, 0.0, 0.1, 0.2, 0.3])
    x1 = np.linspace(1.0, 2.0, x2.size)
    x = np.stack([x1, x2], axis=1)
    u = np.stack([np.diff(x1), x2[1:] - x2[:-1] ** 3], axis=1)
    traj = NominalTrajectory(x, u)
    spec = ReachAvoidSpec(Box([0, -1], [3, 1]), [], Box([1.5, 0], [2.5, 0.5]),
                          Box([1, 0.5], [1, 0.5]), Box([-1, -1], [1, 1]), Box([0, 0], [0, 0]))
    traj.validate(system, spec)
    with pytest.raises(SingularJacobianError, match="A_7 = D_x f") as info:
        linearize(system, traj, spec)
    assert info.value.step == 7
    assert "Assumption 1" in str(info.value)


def test_ill_conditioned_jacobian_is_singular():
    eps = 1.0 / (10 * MAX_CONDITION)
    system = System.from_strings(["x1", "x2"], ["u1"], ["x1 + u1", f"{eps!r}*x2"])
    x = np.array([[0.0, 1.0], [1.0, eps]])
    traj = NominalTrajectory(x, np.array([[1.0]]))
    spec = ReachAvoidSpec(Box([-1, -1], [2, 2]), [], Box([0.5, -0.5], [1.5, 0.5]),
                          Box([0, 1], [0, 1]), Box([-2], [2]), Box([0, 0], [0, 0]))
    with pytest.raises(SingularJacobianError, match="A_0") as info:
        linearize(system, traj, spec)
    assert info.value.step == 0


def test_error_radius_one_step_per_box(problem):
    """Boxes of several steps in one call (``k`` an array) give what each step gives alone."""
    lin, tubes = problem.lin, problem.tubes
    rng = np.random.default_rng(8)
    ks = rng.integers(0, problem.N, size=12)
    s = rng.uniform(0.01, 1, (12, 1))
    rx, ru = s * tubes.x_radius[ks], s * tubes.u_radius[ks]
    e = lin.disturbance_radius(ks, rx, ru)
    for j, k in enumerate(ks):
        alone = lin.disturbance_radius(int(k), rx[j], ru[j])[0]
        np.testing.assert_allclose(e[j], alone, rtol=1e-14, atol=0)
        assert np.all(e[j] >= 0)
