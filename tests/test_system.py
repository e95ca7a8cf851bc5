"""The system of eq. (1) (setreps.system): f, A = D_x f, B = D_u f (eq. (7)), the Hessian
bounds H_bar of Lemma 5, the affine-in-control split under eq. (15), and the model errors.

Models: the paper's Dubins car (Section V-A, tau = 0.01) and planar quadrotor (eq. (17) with the
misprint fixed: the last row updates x6; g = 9.81, m = 0.486, l = 0.25, J = 0.00383), and
two larger ones whose Hessians sympy cannot simplify quickly: a two-link arm (rational
dynamics: the inverse of its 2x2 mass matrix) and a 12-state quadrotor (ARCH-COMP style:
roll, pitch, yaw with products of sin, cos and tan, 4 inputs).
"""

from __future__ import annotations

import re

import numpy as np
import pytest
import sympy as sp
from mpmath import mp

from setreps import system as system_module
from setreps.codegen import compile_interval
from setreps.errors import (
    BoxError,
    ExpressionError,
    ModelError,
    NonFiniteError,
    NotAffineInControlError,
    ShapeError,
)
from setreps.interval import Interval
from setreps.system import System

#: Random boxes for the Hessian-bound tests (default run and slow run).
BOXES = 150
BOXES_SLOW = 2000


def dubins() -> System:
    return System.from_strings(
        ["x1", "x2", "x3"], ["u1", "u2"],
        ["x1 + tau*u1*cos(x3)", "x2 + tau*u1*sin(x3)", "x3 + tau*u2"],
        {"tau": 0.01}, name="dubins")


QUAD_PARAMS = {"tau": 0.01, "g": 9.81, "m": 0.486, "l": 0.25, "J": 0.00383}
QUAD_DYNAMICS = [
    "x1 + tau*(x4*cos(x3) - x5*sin(x3))",
    "x2 + tau*(x4*sin(x3) + x5*cos(x3))",
    "x3 + tau*x6",
    "x4 + tau*(x5*x6 - g*sin(x3))",
    "x5 + tau*(-x4*x6 - g*cos(x3) + (u1 + u2)/m)",
    "x6 + tau*l*(u1 - u2)/J",
]


#: The quadrotor's non-zero Hessian entries (i, p, q), z = (x1..x6, u1, u2), 0-based:
#: x3 = 2, x4 = 3, x5 = 4, x6 = 5.
QUAD_HESSIAN_ENTRIES = [(0, 2, 2), (0, 2, 3), (0, 2, 4), (1, 2, 2), (1, 2, 3), (1, 2, 4),
                        (3, 2, 2), (3, 4, 5), (4, 2, 2), (4, 3, 5)]


def quadrotor() -> System:
    return System.from_strings([f"x{i}" for i in range(1, 7)], ["u1", "u2"], QUAD_DYNAMICS,
                               QUAD_PARAMS, name="quadrotor")


MODELS = {"dubins": dubins, "quadrotor": quadrotor}


def arm_strings() -> tuple[list[str], list[str], list[str], dict[str, float]]:
    """A two-link planar arm (states q1, q2, dq1, dq2; torques u1, u2), Euler-discretized:
    ddq = M(q)^{-1} (u - C(q, dq) dq - G(q)) with the 2x2 inverse written out."""
    m11 = "(m1*lc1**2 + m2*(l1**2 + lc2**2 + 2*l1*lc2*cos(x2)) + I1 + I2)"
    m12 = "(m2*(lc2**2 + l1*lc2*cos(x2)) + I2)"
    m22 = "(m2*lc2**2 + I2)"
    h = "(m2*l1*lc2*sin(x2))"
    r1 = f"(u1 + {h}*(2*x3*x4 + x4**2) - (m1*lc1 + m2*l1)*g*cos(x1) - m2*lc2*g*cos(x1 + x2))"
    r2 = f"(u2 - {h}*x3**2 - m2*lc2*g*cos(x1 + x2))"
    det = f"({m11}*{m22} - {m12}**2)"
    dynamics = ["x1 + tau*x3", "x2 + tau*x4",
                f"x3 + tau*({m22}*{r1} - {m12}*{r2})/{det}",
                f"x4 + tau*({m11}*{r2} - {m12}*{r1})/{det}"]
    params = {"tau": 0.01, "g": 9.81, "m1": 1.0, "m2": 1.0, "l1": 1.0, "lc1": 0.5, "lc2": 0.5,
              "I1": 0.083, "I2": 0.083}
    return ["x1", "x2", "x3", "x4"], ["u1", "u2"], dynamics, params


def quad12_strings() -> tuple[list[str], list[str], list[str], dict[str, float]]:
    """The 12-state quadrotor (positions x1..x3, velocities x4..x6, roll/pitch/yaw x7..x9,
    body rates x10..x12; thrust u1 and torques u2..u4), Euler-discretized. Jx = Jy, so the
    x10*x11 term of the yaw rate vanishes."""
    rates = [
        "cos(x8)*cos(x9)*x4 + (sin(x7)*sin(x8)*cos(x9) - cos(x7)*sin(x9))*x5"
        " + (cos(x7)*sin(x8)*cos(x9) + sin(x7)*sin(x9))*x6",
        "cos(x8)*sin(x9)*x4 + (sin(x7)*sin(x8)*sin(x9) + cos(x7)*cos(x9))*x5"
        " + (cos(x7)*sin(x8)*sin(x9) - sin(x7)*cos(x9))*x6",
        "sin(x8)*x4 - sin(x7)*cos(x8)*x5 - cos(x7)*cos(x8)*x6",
        "x12*x5 - x11*x6 - g*sin(x8)",
        "x10*x6 - x12*x4 + g*cos(x8)*sin(x7)",
        "x11*x4 - x10*x5 + g*cos(x8)*cos(x7) - g - u1/m",
        "x10 + sin(x7)*tan(x8)*x11 + cos(x7)*tan(x8)*x12",
        "cos(x7)*x11 - sin(x7)*x12",
        "sin(x7)/cos(x8)*x11 + cos(x7)/cos(x8)*x12",
        "(Jy - Jz)/Jx*x11*x12 + u2/Jx",
        "(Jz - Jx)/Jy*x10*x12 + u3/Jy",
        "(Jx - Jy)/Jz*x10*x11 + u4/Jz",
    ]
    states = [f"x{i}" for i in range(1, 13)]
    dynamics = [f"{x} + tau*({r})" for x, r in zip(states, rates)]
    params = {"tau": 0.01, "g": 9.81, "m": 1.4, "Jx": 0.054, "Jy": 0.054, "Jz": 0.104}
    return states, ["u1", "u2", "u3", "u4"], dynamics, params


def arm() -> System:
    states, inputs, dynamics, params = arm_strings()
    return System.from_strings(states, inputs, dynamics, params, name="arm")


def quad12() -> System:
    states, inputs, dynamics, params = quad12_strings()
    return System.from_strings(states, inputs, dynamics, params, name="quad12")


#: Boxes of z = (x, u) for the larger models: (centre low, centre high, largest radius) per
#: coordinate; the quadrotor's pitch x8 stays clear of the poles of tan and 1/cos at +-pi/2.
LARGE_MODELS = {
    "arm": (arm, [(-3, 3)] * 4 + [(-8, 8)] * 2, 1.0),
    "quad12": (quad12, [(-3, 3)] * 7 + [(-0.8, 0.8)] + [(-3, 3)] * 4 + [(-5, 5)] * 4, 0.3),
}


@pytest.fixture(scope="module", params=sorted(MODELS))
def model(request) -> System:
    return MODELS[request.param]()


def reference_f(name: str, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The dynamics written out by hand in NumPy (independent of sympy)."""
    tau = 0.01
    if name == "dubins":
        return np.stack([x[..., 0] + tau * u[..., 0] * np.cos(x[..., 2]),
                         x[..., 1] + tau * u[..., 0] * np.sin(x[..., 2]),
                         x[..., 2] + tau * u[..., 1]], axis=-1)
    g, m, ll, J = 9.81, 0.486, 0.25, 0.00383
    x1, x2, x3, x4, x5, x6 = (x[..., i] for i in range(6))
    u1, u2 = u[..., 0], u[..., 1]
    R = [x4 * np.cos(x3) - x5 * np.sin(x3), x4 * np.sin(x3) + x5 * np.cos(x3), x6,
         x5 * x6 - g * np.sin(x3), -x4 * x6 - g * np.cos(x3) + (u1 + u2) / m, ll * (u1 - u2) / J]
    return np.stack([xi + tau * Ri for xi, Ri in zip((x1, x2, x3, x4, x5, x6), R)], axis=-1)


def random_points(rng: np.random.Generator, system: System, count: int):
    x = rng.uniform(-3, 3, (count, system.n))
    u = rng.uniform(-8, 8, (count, system.m))
    return x, u


# ---------------------------------------------------------------------------------------------
# f and its Jacobians
# ---------------------------------------------------------------------------------------------


def test_f_matches_hand_written_dynamics(model):
    rng = np.random.default_rng(1)
    x, u = random_points(rng, model, 200)
    assert np.allclose(model.f(x, u), reference_f(model.name, x, u), rtol=1e-14, atol=1e-14)
    for k in range(5):
        assert np.allclose(model.f_point(x[k], u[k]), reference_f(model.name, x[k], u[k]),
                           rtol=1e-14, atol=1e-14)
    # batch shapes: (K, L, n)
    fx = model.f(x.reshape(10, 20, -1), u.reshape(10, 20, -1))
    assert fx.shape == (10, 20, model.n)
    assert np.allclose(fx.reshape(200, -1), model.f(x, u))


def test_jacobians_vs_finite_differences_and_sympy(model):
    rng = np.random.default_rng(2)
    x, u = random_points(rng, model, 30)
    A, B = model.jacobians(x, u)
    assert A.shape == (30, model.n, model.n) and B.shape == (30, model.n, model.m)
    h = 1e-6
    for j in range(model.n):
        e = np.zeros(model.n)
        e[j] = h
        fd = (reference_f(model.name, x + e, u) - reference_f(model.name, x - e, u)) / (2 * h)
        assert np.allclose(A[:, :, j], fd, rtol=1e-7, atol=1e-8)
    for j in range(model.m):
        e = np.zeros(model.m)
        e[j] = h
        fd = (reference_f(model.name, x, u + e) - reference_f(model.name, x, u - e)) / (2 * h)
        assert np.allclose(B[:, :, j], fd, rtol=1e-7, atol=1e-8)
    z = model.states + model.inputs
    jx = sp.Matrix(model.f_exprs).jacobian(model.states)
    ju = sp.Matrix(model.f_exprs).jacobian(model.inputs)
    for k in range(3):
        subs = dict(zip(z, [*x[k], *u[k]]))
        assert np.allclose(A[k], np.array(jx.evalf(subs=subs), dtype=float), rtol=1e-13, atol=1e-15)
        assert np.allclose(B[k], np.array(ju.evalf(subs=subs), dtype=float), rtol=1e-13, atol=1e-15)


def test_dubins_jacobian_values():
    s = dubins()
    A, B = s.jacobians(np.array([1.0, 2.0, 0.3]), np.array([2.0, -1.0]))
    assert np.allclose(A, [[1, 0, -0.01 * 2 * np.sin(0.3)], [0, 1, 0.01 * 2 * np.cos(0.3)], [0, 0, 1]])
    assert np.allclose(B, [[0.01 * np.cos(0.3), 0], [0.01 * np.sin(0.3), 0], [0, 0.01]])


def test_evaluation_shape_errors(model):
    with pytest.raises(ShapeError, match="expected x"):
        model.f(np.zeros(model.n + 1), np.zeros(model.m))
    with pytest.raises(ShapeError):
        model.jacobians(np.zeros(model.n), np.zeros(model.m + 1))


# ---------------------------------------------------------------------------------------------
# Hessian bounds (Lemma 5)
# ---------------------------------------------------------------------------------------------


def test_hessian_structure():
    """The non-zero Hessian entries of the two models (docs/operators.md#hessian-bounds)."""
    d = dubins()
    # z = (x1, x2, x3, u1, u2): F1, F2 have (x3, x3) and (x3, u1); F3 is linear
    assert sorted(d.hessian_entries) == [(0, 2, 2), (0, 2, 3), (1, 2, 2), (1, 2, 3)]
    assert d.hessian_variables == (2, 3)
    q = quadrotor()
    assert sorted(q.hessian_entries) == QUAD_HESSIAN_ENTRIES
    assert q.hessian_variables == (2, 3, 4, 5)


def random_z_boxes(rng: np.random.Generator, system: System, count: int):
    d = system.n + system.m
    c = np.concatenate([rng.uniform(-3, 3, (count, system.n)), rng.uniform(-8, 8, (count, system.m))], 1)
    r = 10.0 ** rng.uniform(-6, 0.5, (count, d))
    r[rng.uniform(size=(count, d)) < 0.1] = 0.0
    return c - r, c + r


def large_model_boxes(rng: np.random.Generator, name: str, count: int):
    _, ranges, rmax = LARGE_MODELS[name]
    c = np.stack([rng.uniform(a, b, count) for a, b in ranges], axis=1)
    r = rmax * 10.0 ** rng.uniform(-6, 0, c.shape)
    r[rng.uniform(size=c.shape) < 0.1] = 0.0
    return c - r, c + r


def run_hessian_enclosure(system: System, rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray,
                          points: int) -> None:
    """H_bar of Lemma 5 on the boxes [lo, hi] encloses the exact Hessian (a sympy Hessian of f,
    not the one System compiled) at sampled points, and at the corners in 200-bit arithmetic."""
    boxes = lo.shape[0]
    hbar = system.hessian_bounds(lo, hi)
    d = system.n + system.m
    assert hbar.shape == (boxes, system.n, d, d)
    assert np.all(hbar >= 0) and np.array_equal(hbar, np.swapaxes(hbar, 2, 3))
    z = system.states + system.inputs
    hess = [sp.hessian(e, z) for e in system.f_exprs]
    fn = sp.lambdify(z, [list(h) for h in hess], modules="numpy")
    t = rng.uniform(size=(boxes, points, d))
    t[:, 0], t[:, 1] = 0.0, 1.0
    pts = np.clip(lo[:, None] + t * (hi - lo)[:, None], lo[:, None], hi[:, None])
    vals = fn(*(pts[..., j] for j in range(d)))
    for i in range(system.n):
        for pq in range(d * d):
            p, q = divmod(pq, d)
            v = np.broadcast_to(np.asarray(vals[i][pq], dtype=float), (boxes, points))
            bound = hbar[:, i, p, q][:, None]
            ok = np.abs(v) <= bound * (1 + 1e-13) + 1e-300
            assert ok.all(), (system.name, i, p, q)
    # exact values (200 bits) at the box corners lo, hi
    old = mp.prec
    mp.prec = 200
    try:
        exact = sp.lambdify(z, [list(h) for h in hess], modules="mpmath")
        for b in range(0, boxes, max(1, boxes // 10)):
            for corner in (lo[b], hi[b]):
                vals_mp = exact(*(mp.mpf(float(c)) for c in corner))
                for i in range(system.n):
                    for pq in range(d * d):
                        p, q = divmod(pq, d)
                        assert abs(vals_mp[i][pq]) <= mp.mpf(float(hbar[b, i, p, q]))
    finally:
        mp.prec = old


def test_hessian_bounds_enclose_dense_samples(model):
    rng = np.random.default_rng(3)
    run_hessian_enclosure(model, rng, *random_z_boxes(rng, model, BOXES), 64)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(MODELS))
def test_hessian_bounds_enclose_dense_samples_long(name):
    rng = np.random.default_rng(4)
    system = MODELS[name]()
    run_hessian_enclosure(system, rng, *random_z_boxes(rng, system, BOXES_SLOW), 128)


@pytest.fixture(scope="module", params=sorted(LARGE_MODELS))
def large_model(request) -> System:
    return LARGE_MODELS[request.param][0]()


def test_large_models_hessian_bounds_enclose_samples(large_model):
    rng = np.random.default_rng(11)
    run_hessian_enclosure(large_model, rng, *large_model_boxes(rng, large_model.name, 40), 16)


def test_large_models_hessian_structure(large_model):
    """The kept entries are exactly those where the exact Hessian is non-zero at some random
    point: none that is not identically zero is dropped, and the zero ones are found."""
    s = large_model
    z = s.states + s.inputs
    d = len(z)
    fn = sp.lambdify(z, [list(sp.hessian(e, z)) for e in s.f_exprs], modules="numpy")
    lo, hi = large_model_boxes(np.random.default_rng(12), s.name, 20)
    vals = fn(*(0.5 * (lo + hi)).T)
    nonzero = {(i, p, q) for i in range(s.n) for p in range(d) for q in range(p, d)
               if np.any(np.abs(np.asarray(vals[i][p * d + q], dtype=float)) > 1e-12)}
    assert set(s.hessian_entries) == nonzero
    assert len(s.hessian_entries) == len(set(s.hessian_entries)) == len(s.hessian_exprs)
    if s.name == "quad12":  # Jx = Jy: the yaw rate x12 has no x10*x11 term
        assert (11, 9, 10) not in s.hessian_entries
        assert (10, 9, 11) in s.hessian_entries
    else:  # the arm's Hessians couple q2 with every coordinate; q1 only through gravity
        assert {(i, p, q) for i, p, q in s.hessian_entries if p == 0} == {(2, 0, 0), (2, 0, 1),
                                                                          (3, 0, 0), (3, 0, 1)}


def test_large_models_affine_in_control(large_model):
    s = large_model
    assert s.is_affine_in_control
    lo, hi = large_model_boxes(np.random.default_rng(13), s.name, 30)
    x, u = lo[:, : s.n], lo[:, s.n :]
    f0, f1 = s.f0_f1(x)
    assert np.allclose(f0 + np.einsum("kij,kj->ki", f1, u), s.f(x, u), rtol=1e-12, atol=1e-12)
    assert np.allclose(f1, s.jacobians(x, u)[1], rtol=1e-12, atol=1e-15)


def simplified_reference(system: System) -> tuple[list[tuple[int, int, int]], list[sp.Expr]]:
    """The Hessian entries that sp.simplify does not reduce to 0, simplified."""
    z = system.states + system.inputs
    keys, exprs = [], []
    for i, e in enumerate(system.f_exprs):
        h = sp.hessian(e, z)
        for p in range(len(z)):
            for q in range(p, len(z)):
                entry = sp.simplify(h[p, q])
                if entry != 0:
                    keys.append((i, p, q))
                    exprs.append(entry)
    return keys, exprs


def test_hessian_bounds_as_tight_as_simplified(model):
    """For the paper's models, H_bar equals (to 1e-12) or improves on the interval evaluation
    of the sp.simplify'd Hessian entries, on random boxes of all sizes."""
    keys, exprs = simplified_reference(model)
    assert sorted(model.hessian_entries) == sorted(keys)
    z = model.states + model.inputs
    reference = compile_interval(exprs, z)
    lo, hi = random_z_boxes(np.random.default_rng(14), model, 400)
    ours = model.hessian_bounds(lo, hi)
    encs = reference([Interval(lo[:, j], hi[:, j]) for j in range(len(z))])
    for (i, p, q), enc in zip(keys, encs):
        assert np.all(ours[:, i, p, q] <= enc.mag * (1 + 1e-12)), (model.name, i, p, q)


@pytest.mark.parametrize("dyn,dropped", [
    # (tan(x2)*cos(x2) - sin(x2)) is 0; sympy keeps its derivatives
    ("x1 + 0.01*u1*(tan(x2)*cos(x2) - sin(x2)) + 0.01*x2**2", [(0, 1, 2)]),
    # (x2**2 - 1)/(x2 - 1) - x2 = 1: a rational cancellation
    ("x1 + u1*((x2**2 - 1)/(x2 - 1) - x2) + x2**3", [(0, 1, 2)]),
    # the same zero multiplies u1: affine in control once its derivatives are dropped
    ("x1 + u1*(tan(u2)*cos(u2) - sin(u2)) + u2", [(0, 2, 3), (0, 3, 3)]),
    # D_u f mentions u2 but does not depend on it
    ("x1 + u1*(cosh(u2)**2 - sinh(u2)**2) + u2", []),
])
def test_hidden_zero_hessian_entries_are_dropped(dyn, dropped):
    """z = (x1, x2, u1, u2): entries of f1 that sympy leaves as unreduced zeros are proved
    zero and dropped; the others stay."""
    s = System.from_strings(["x1", "x2"], ["u1", "u2"], [dyn, "x2 + u1"])
    z = s.states + s.inputs
    raw = {(0, p, q) for p in range(4) for q in range(p, 4) if sp.diff(s.f_exprs[0], z[p], z[q]) != 0}
    assert set(dropped) <= raw
    assert set(s.hessian_entries) == raw - set(dropped)
    assert s.is_affine_in_control
    x = np.array([[0.3, 0.7], [-0.4, 0.2]])
    u = np.array([[1.5, -0.5], [0.2, 2.0]])
    f0, f1 = s.f0_f1(x)
    assert np.allclose(f0 + np.einsum("kij,kj->ki", f1, u), s.f(x, u), rtol=1e-13, atol=1e-13)


def test_unproved_zero_entries_are_kept(monkeypatch):
    """Without probes every entry goes to the symbolic test, which drops none of the
    quadrotor's; with the symbolic test switched off a hidden zero stays (a rigorous, looser
    bound) and the system counts as not affine in control."""
    monkeypatch.setattr(system_module, "ZERO_PROBES", 0)
    assert sorted(quadrotor().hessian_entries) == QUAD_HESSIAN_ENTRIES
    hidden = "x1 + u1*(tan(u2)*cos(u2) - sin(u2)) + u2"
    assert System.from_strings(["x1"], ["u1", "u2"], [hidden]).is_affine_in_control
    monkeypatch.setattr(system_module, "ZERO_TEST_MAX_OPS", -1)
    s = System.from_strings(["x1"], ["u1", "u2"], [hidden])
    assert (0, 1, 2) in s.hessian_entries and (0, 2, 2) in s.hessian_entries
    assert not s.is_affine_in_control
    h = s.hessian_bounds(np.array([[0.0, 1.0, 0.1]]), np.array([[1.0, 2.0, 0.2]]))
    assert np.all(np.isfinite(h)) and np.all(h >= 0)


def test_hessian_bounds_values_dubins():
    """For Dubins, H_bar(x3, x3) of F1 = tau sup|u1 cos x3| etc. (naive interval form)."""
    s = dubins()
    lo = np.array([[0, 0, -0.1, 1.0, -1.0]])
    hi = np.array([[1, 1, 0.2, 2.0, 1.0]])
    h = s.hessian_bounds(lo, hi)[0]
    assert h[0, 2, 2] == pytest.approx(0.01 * 2.0 * 1.0, rel=1e-12)  # u1 in [1, 2], cos <= 1
    assert h[0, 2, 3] == pytest.approx(0.01 * np.sin(0.2), rel=1e-12)
    assert h[1, 2, 2] == pytest.approx(0.01 * 2.0 * np.sin(0.2), rel=1e-12)
    assert h[1, 2, 3] == pytest.approx(0.01 * 1.0, rel=1e-12)
    assert np.all(h[2] == 0)


def test_constant_hessian_entry_broadcasts():
    """The quadrotor's (x5, x6) entry of F4 is the constant tau: one bound per box."""
    q = quadrotor()
    lo, hi = random_z_boxes(np.random.default_rng(5), q, 7)
    h = q.hessian_bounds(lo, hi)
    assert np.all(h[:, 3, 4, 5] >= 0.01) and np.all(h[:, 3, 4, 5] <= 0.01 * (1 + 1e-15))
    assert np.all(h[:, 4, 3, 5] >= 0.01)


def test_hessian_bounds_input_errors():
    s = dubins()
    with pytest.raises(ShapeError):
        s.hessian_bounds(np.zeros((2, 4)), np.ones((2, 4)))
    with pytest.raises(ShapeError):
        s.hessian_bounds(np.zeros((2, 5)), np.ones((3, 5)))
    with pytest.raises(NonFiniteError):
        s.hessian_bounds(np.full((1, 5), np.nan), np.ones((1, 5)))
    with pytest.raises(BoxError, match="inverted"):
        s.hessian_bounds(np.ones((1, 5)), np.zeros((1, 5)))


def test_unbounded_hessian_is_a_model_error():
    s = System.from_strings(["x1"], ["u1"], ["x1 + 0.01*u1/x1"], name="pole")
    with pytest.raises(ModelError, match="unbounded"):
        s.hessian_bounds(np.array([[-1.0, 0.0]]), np.array([[1.0, 1.0]]))
    h = s.hessian_bounds(np.array([[1.0, 0.0]]), np.array([[2.0, 1.0]]))
    assert np.all(np.isfinite(h))


def test_hessian_undefined_on_box_is_a_model_error():
    s = System.from_strings(["x1"], ["u1"], ["x1 + 0.1*sqrt(x1)*u1"], name="root")
    with pytest.raises(ModelError, match="root: a Hessian entry of f is undefined on a candidate box"):
        s.hessian_bounds(np.array([[-2.0, 0.0]]), np.array([[-1.0, 1.0]]))
    assert np.all(np.isfinite(s.hessian_bounds(np.array([[1.0, 0.0]]), np.array([[2.0, 1.0]]))))


def test_linear_system_has_zero_hessian():
    s = System.from_strings(["x1", "x2"], ["u1"], ["x1 + 0.1*x2", "x2 + 0.1*u1"])
    assert s.hessian_entries == [] and s.hessian_variables == ()
    assert np.all(s.hessian_bounds(np.zeros((3, 3)), np.ones((3, 3))) == 0)


# ---------------------------------------------------------------------------------------------
# Affine in control
# ---------------------------------------------------------------------------------------------


def test_affine_in_control_models(model):
    assert model.is_affine_in_control
    rng = np.random.default_rng(6)
    x, u = random_points(rng, model, 50)
    f0, f1 = model.f0_f1(x)
    assert f0.shape == (50, model.n) and f1.shape == (50, model.n, model.m)
    assert np.allclose(f0 + np.einsum("kij,kj->ki", f1, u), model.f(x, u), rtol=1e-13, atol=1e-13)
    _, B = model.jacobians(x, u)
    assert np.allclose(f1, B, rtol=0, atol=1e-15)
    p0, p1 = model.f0_f1_point(x[0])
    assert np.allclose(p0, f0[0], atol=1e-14) and np.allclose(p1, f1[0], atol=1e-14)


@pytest.mark.parametrize("dyn", ["x1 + u1**2", "x1 + sin(u1)", "x1 + u1*u2", "x1 + exp(u2)*x1",
                                 "x1 + abs(u1)*0 + u1**3"])
def test_not_affine_in_control(dyn):
    s = System.from_strings(["x1"], ["u1", "u2"], [dyn])
    assert not s.is_affine_in_control
    with pytest.raises(NotAffineInControlError, match="not affine in control"):
        s.f0_f1(np.zeros((1, 1)))


@pytest.mark.parametrize("dyn", ["x1 + u1*cos(x1)", "x1*u1 + u2", "sin(x1) + 2*u1 - u2/3", "x1"])
def test_affine_in_control(dyn):
    s = System.from_strings(["x1"], ["u1", "u2"], [dyn])
    assert s.is_affine_in_control


# ---------------------------------------------------------------------------------------------
# Model errors
# ---------------------------------------------------------------------------------------------


def test_parameters_as_expressions():
    s = System.from_strings(["x1"], ["u1"], ["x1 + tau*(u1 - 2*m*g)"],
                            {"tau": 0.01, "g": 9.81, "m": 0.486, "w": "2*m*g"}, name="hover")
    assert s.f_exprs[0] == sp.Symbol("x1", real=True) + sp.Rational(1, 100) * (
        sp.Symbol("u1", real=True) - 2 * sp.Rational(486, 1000) * sp.Rational(981, 100))
    s2 = System.from_strings(["x1"], ["u1"], ["x1 + w*u1"], {"g": 9.81, "m": 0.486, "w": "2*m*g"})
    assert s2.f(np.array([0.0]), np.array([1.0]))[0] == pytest.approx(2 * 0.486 * 9.81, rel=1e-15)
    with pytest.raises(ExpressionError, match="unknown name 'later'"):
        System.from_strings(["x1"], ["u1"], ["x1"], {"a": "2*later", "later": 1})
    with pytest.raises(ExpressionError, match="unknown name 'x1'"):
        System.from_strings(["x1"], ["u1"], ["x1"], {"a": "2*x1"})


@pytest.mark.parametrize("kwargs,error,match", [
    (dict(dynamics=["x1 + y", "x2"]), ExpressionError, "unknown name 'y'"),
    (dict(dynamics=["x1"]), ModelError, "2 states but 1 dynamics expressions"),
    (dict(dynamics=["x1", "x2", "u1"]), ModelError, "2 states but 3 dynamics"),
    (dict(states=["x1", "x1"], dynamics=["x1", "x1 + u1"]), ModelError, "distinct"),
    (dict(inputs=["x2"], dynamics=["x1 + x2", "x2"]), ModelError, "distinct"),
    (dict(states=["x1", "2x"]), ModelError, "'2x' is not a valid identifier"),
    (dict(states=["x1", "lambda"]), ModelError, "'lambda' is not a valid identifier"),
    (dict(states=["x1", "x-2"]), ModelError, "not a valid identifier"),
    (dict(inputs=["_u"]), ModelError, "must not start with an underscore"),
    (dict(parameters={"2a": 1}), ModelError, "parameter name '2a'"),
    (dict(parameters={"x1": 1}), ModelError, "declared both as parameter and state"),
    (dict(parameters={"sin": 1}), ExpressionError, "reserved"),
    (dict(states=["x1", "sin"]), ExpressionError, "reserved"),
    (dict(inputs=[], dynamics=["x1", "x2"]), ModelError, "at least one state and one input"),
    (dict(dynamics=["x1 + abs(x2)", "x2 + u1"]), ModelError, "DiracDelta\\(x2\\)"),
    (dict(dynamics=["x1 + u1*abs(x2)", "x2"]), ModelError, "Hessian of f"),
    (dict(dynamics=["x1 + x2.real", "x2"]), ExpressionError, "Attribute"),
    (dict(dynamics=["x1 + __import__('os')", "x2"]), ExpressionError, "not allowed"),
])
def test_model_errors(kwargs, error, match):
    args = dict(states=["x1", "x2"], inputs=["u1"], dynamics=["x1 + x2", "x2 + u1"],
                parameters=None)
    args.update(kwargs)
    try:
        System.from_strings(args["states"], args["inputs"], args["dynamics"], args["parameters"],
                            name="model")
    except (ModelError, ExpressionError) as exc:
        assert isinstance(exc, error), (type(exc), exc)
        if match is not None:
            assert re.search(match, str(exc)), str(exc)
    else:
        pytest.fail("no error raised")


def test_direct_constructor_errors():
    x, y, u = sp.symbols("x y u", real=True)
    with pytest.raises(ModelError, match="unknown symbols \\['y'\\]"):
        System([x], [u], [x + y])
    with pytest.raises(ModelError, match="1 states but 2"):
        System([x], [u], [x, u])
    with pytest.raises(ModelError, match="Hessian"):
        System([x], [u], [x + sp.Abs(u)])
    assert repr(System([x], [u], [x + u], name="lin")) == "System('lin', n=1, m=1)"
