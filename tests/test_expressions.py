"""The whitelist parser (setreps.expressions) and the code generators (setreps.codegen).

Parser: what is accepted becomes the right sympy expression; everything else is an
``ExpressionError`` that names the cause, and nothing is ever executed.
Codegen: ``compile_numpy`` matches sympy's evalf, ``compile_interval`` encloses every value
(200-bit mpmath at sample points, and float sampling) on random boxes, constant entries are
broadcast.
"""

from __future__ import annotations

import builtins
import os
from fractions import Fraction

import mpmath
import numpy as np
import pytest
import sympy as sp
from mpmath import mp

from setreps import codegen
from setreps.errors import ExpressionError, ModelError
from setreps.expressions import (
    CONSTANTS,
    FUNCTIONS,
    MAX_DEPTH,
    MAX_LENGTH,
    number_to_sympy,
    parse_expression,
)
from setreps.interval import Interval

X, Y, Z = sp.symbols("x y z", real=True)
NAMES = {"x": X, "y": Y, "z": Z, "tau": sp.Rational(1, 100)}

# ---------------------------------------------------------------------------------------------
# What the whitelist accepts
# ---------------------------------------------------------------------------------------------

ACCEPTED = [
    ("3", sp.Integer(3)),
    ("0.01", sp.Rational(1, 100)),
    ("1e-3", sp.Rational(1, 1000)),
    ("2.5e2", sp.Integer(250)),
    ("9.81", sp.Rational(981, 100)),
    ("x", X),
    ("tau", sp.Rational(1, 100)),
    ("pi", sp.pi),
    ("e", sp.E),
    ("e**x", sp.exp(X)),
    ("-pi/2", -sp.pi / 2),
    ("x + y", X + Y),
    ("x - y", X - Y),
    ("x * y", X * Y),
    ("x / y", X / Y),
    ("x ** 2", X**2),
    ("x ** -1", 1 / X),
    ("2 ** 0.5", sp.sqrt(2)),
    ("-x", -X),
    ("+x", X),
    ("--x", X),
    ("-x**2", -(X**2)),
    ("(x + y) * z", (X + Y) * Z),
    ("x + tau*y*cos(z)", X + Y * sp.cos(Z) / 100),
    ("1/3", sp.Rational(1, 3)),
    ("  x + y ", X + Y),
    ("\n(x +\n y)\n", X + Y),
    ("(sin)(x)", sp.sin(X)),
    ("sqrt(1 + x**2) * atan(y) / cosh(z)", sp.sqrt(1 + X**2) * sp.atan(Y) / sp.cosh(Z)),
    ("abs(x - 1)", sp.Abs(X - 1)),
    ("log(exp(x))", X),  # sympy simplifies for real x
] + [(f"{name}(x)", fn(X)) for name, fn in FUNCTIONS.items()]


@pytest.mark.parametrize("text,expected", ACCEPTED, ids=[t for t, _ in ACCEPTED])
def test_accepts(text, expected):
    got = parse_expression(text, NAMES)
    assert sp.simplify(got - expected) == 0, (text, got, expected)
    assert type(got) is type(expected) or got.free_symbols == expected.free_symbols


def test_every_listed_function_and_constant_is_accepted():
    assert set(FUNCTIONS) == {"sin", "cos", "tan", "exp", "log", "sqrt", "abs", "atan", "tanh",
                              "sinh", "cosh"}
    assert set(CONSTANTS) == {"pi", "e"}


def test_numbers_are_exact_decimals():
    assert number_to_sympy(0.01) == sp.Rational(1, 100)
    assert number_to_sympy(7) == sp.Integer(7)
    assert number_to_sympy(1e300) == sp.Integer(10) ** 300
    assert parse_expression(0.1, {}) == sp.Rational(1, 10)
    assert parse_expression(2, {}) == 2
    for bad in (True, False):
        with pytest.raises(ExpressionError, match="boolean"):
            number_to_sympy(bad)


# ---------------------------------------------------------------------------------------------
# What the whitelist refuses
# ---------------------------------------------------------------------------------------------

REFUSED = [
    ("__import__('os')", "__import__"),
    ("__import__('os').system('ls')", "not allowed"),
    ("().__class__.__bases__", "Attribute"),
    ("x.real", "Attribute"),
    ("x[0]", "Subscript"),
    ("lambda: 1", "Lambda"),
    ("[x for x in (1, 2)]", "ListComp"),
    ("{x for x in (1,)}", "SetComp"),
    ("(x for x in (1,))", "GeneratorExp"),
    ("f'{x}'", "JoinedStr"),
    ("x < y", "Compare"),
    ("x == y", "Compare"),
    ("x and y", "BoolOp"),
    ("x or y", "BoolOp"),
    ("not x", "Not"),
    ("x if y else z", "IfExp"),
    ("x @ y", "MatMult"),
    ("x // y", "FloorDiv"),
    ("x % y", "Mod"),
    ("x ^ y", "BitXor"),
    ("x << 1", "LShift"),
    ("~x", "Invert"),
    ("sin(x=1)", "one positional argument"),
    ("sin(x, y)", "one positional argument"),
    ("sin()", "one positional argument"),
    ("sin(*x)", "Starred"),
    ("eval('1')", "'eval'"),
    ("exec('1')", "'exec'"),
    ("open('f')", "'open'"),
    ("getattr(x, 'real')", "'getattr'"),
    ("Symbol('x')", "'Symbol'"),
    ("sympify('x')", "'sympify'"),
    ("x(1)", "'x'"),
    ("foo", "unknown name 'foo'"),
    ("x + E", "unknown name 'E'"),
    ("'x'", "not a number"),
    ("b'x'", "not a number"),
    ("True", "not a number"),
    ("None", "not a number"),
    ("...", "not a number"),
    ("1j", "not a number"),
    ("(y := 1)", "NamedExpr"),
    ("[x]", "List"),
    ("(x, y)", "Tuple"),
    ("{'a': x}", "Dict"),
    ("await x", "Await"),
    ("x; y", "cannot parse"),
    ("import os", "cannot parse"),
    ("x = 1", "cannot parse"),
    ("", "cannot parse"),
    ("x +", "cannot parse"),
    ("x\x00", "null"),
    ("1/0", "division by zero"),
    ("x/(y - y)", "division by zero"),
    ("log(0)", "not a finite real"),
    ("0**-1", "not a finite real"),
    ("(x - x)**-1", "not a finite real"),
    ("sqrt(-1)", "not a finite real"),
    ("log(-1)", "not a finite real"),
    ("x * (-8)**(1/3)", "not a finite real"),
    ("1e999", "finite"),
    ("x + 1e999", "finite"),
    ("9**9**9", "exponent"),
    ("((((((9**9)**9)**9)**9)**9)**9)", "too large"),
    ("sqrt(2)**(10**9)", "exponent"),
    ("x+" * (MAX_LENGTH // 2) + "x", "longer than"),
    ("(" * 250 + "x" + ")" * 250, "nested parentheses"),
    ("sin(" * (MAX_DEPTH + 5) + "x" + ")" * (MAX_DEPTH + 5), "nested too deeply"),
    ("-" * 9000 + "x", "nested too deeply"),
    ("+".join(["1"] * 3000), "nested too deeply"),
]


@pytest.mark.parametrize("text,cause", REFUSED, ids=[t[:40] for t, _ in REFUSED])
def test_refuses(text, cause):
    with pytest.raises(ExpressionError) as info:
        parse_expression(text, NAMES, where="[system] dynamics[0]")
    msg = str(info.value)
    assert msg.startswith("[system] dynamics[0]"), msg
    if cause is not None:
        assert cause in msg, msg


def test_refuses_non_finite_numbers_naming_the_place():
    for value in (float("inf"), float("-inf"), float("nan")):
        with pytest.raises(ExpressionError, match=r"^\[spec\] target\[0\]\[1\]: .*finite"):
            parse_expression(value, {}, where="[spec] target[0][1]")


@pytest.mark.parametrize("value", [[1], {"a": 1}, None, b"x", (1, 2)])
def test_refuses_non_string_values(value):
    with pytest.raises(ExpressionError, match="expected an expression string or a number"):
        parse_expression(value, NAMES)


@pytest.mark.parametrize("reserved", ["sin", "pi", "e", "sqrt"])
def test_reserved_names(reserved):
    with pytest.raises(ExpressionError, match="reserved"):
        parse_expression("1", {reserved: sp.Symbol("q")})


ATTACKS = [
    "__import__('os').system('touch {p}')",
    "open('{p}', 'w')",
    "exec(\"open('{p}', 'w')\")",
    "eval(\"open('{p}', 'w')\")",
    "(lambda: open('{p}', 'w'))()",
    "[open('{p}', 'w') for _ in (1,)]",
    "f\"{{open('{p}', 'w')}}\"",
    "(q := open('{p}', 'w'))",
    "x if open('{p}', 'w') else y",
    "sin(open('{p}', 'w'))",
    "sin(x=open('{p}', 'w'))",
    "x + open('{p}', 'w').write('1')",
    "().__class__.__base__.__subclasses__()[0]('{p}')",
    "getattr(__builtins__, 'open')('{p}', 'w')",
    "x.__class__('{p}')",
    "- open('{p}', 'w')",
    "not open('{p}', 'w')",
]


def test_nothing_is_executed(tmp_path, monkeypatch):
    """Code injected into an expression never runs: no file appears, and open / os.system /
    eval / exec are never called with it (sympify is never used on user text)."""
    calls: list[str] = []

    def spy(name, real):
        def wrapper(*args, **kwargs):
            text = " ".join(map(str, args))
            if "pwned" in text:
                calls.append(f"{name}: {text}")
            return real(*args, **kwargs)

        return wrapper

    monkeypatch.setattr(builtins, "open", spy("open", builtins.open))
    monkeypatch.setattr(builtins, "eval", spy("eval", builtins.eval))
    monkeypatch.setattr(builtins, "exec", spy("exec", builtins.exec))
    monkeypatch.setattr(os, "system", spy("os.system", os.system))
    monkeypatch.setattr(sp, "sympify", spy("sympify", sp.sympify))
    for i, attack in enumerate(ATTACKS):
        target = tmp_path / f"pwned{i}"
        with pytest.raises(ExpressionError):
            parse_expression(attack.format(p=target), NAMES)
        assert not target.exists(), attack
    assert calls == []
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------------------------
# codegen.compile_numpy
# ---------------------------------------------------------------------------------------------


def random_expr(rng: np.random.Generator, syms, depth: int) -> sp.Expr:
    """A random composition of the whitelisted functions, defined and finite on all of R^3
    (so that any box is a valid domain)."""
    if depth == 0 or rng.uniform() < 0.2:
        r = rng.uniform()
        if r < 0.7:
            return syms[int(rng.integers(len(syms)))]
        if r < 0.8:
            return sp.Rational(int(rng.integers(-9, 10)), int(rng.integers(1, 12)))
        if r < 0.9:
            return sp.Float(float(rng.uniform(-3, 3)))
        return sp.pi if rng.uniform() < 0.5 else sp.E
    a = random_expr(rng, syms, depth - 1)
    ops = [
        lambda: sp.sin(a), lambda: sp.cos(a), lambda: sp.atan(a), lambda: sp.tanh(a),
        lambda: sp.Abs(a), lambda: sp.exp(sp.sin(a)), lambda: sp.sinh(sp.atan(a)),
        lambda: sp.cosh(sp.tanh(a)), lambda: sp.sqrt(1 + a**2), lambda: sp.log(2 + sp.cos(a)),
        lambda: sp.tan(sp.atan(a) / 2), lambda: (1 + a**2) ** sp.Rational(-1, 2),
        lambda: (2 + sp.sin(a)) ** sp.Rational(3, 2),
        lambda: a + random_expr(rng, syms, depth - 1),
        lambda: a - random_expr(rng, syms, depth - 1),
        lambda: a * random_expr(rng, syms, depth - 1),
        lambda: a / (1 + random_expr(rng, syms, depth - 1) ** 2),
        lambda: a ** int(rng.integers(2, 5)),
        lambda: (2 + sp.cos(a)) ** -int(rng.integers(1, 3)),
    ]
    return ops[int(rng.integers(len(ops)))]()


def test_compile_numpy_matches_evalf():
    rng = np.random.default_rng(2024)
    syms = [X, Y, Z]
    exprs = [random_expr(rng, syms, 4) for _ in range(40)]
    fn = codegen.compile_numpy(exprs, syms)
    pts = rng.uniform(-3, 3, (10, 3))
    vals = fn(pts[:, 0], pts[:, 1], pts[:, 2])
    assert vals.shape == (10, len(exprs))
    for k, p in enumerate(pts):
        subs = dict(zip(syms, map(sp.Float, p)))
        for i, e in enumerate(exprs):
            want = float(e.evalf(30, subs=subs))
            assert vals[k, i] == pytest.approx(want, rel=1e-11, abs=1e-12), (e, p)
    scalar = codegen.compile_scalar(exprs, syms)(*pts[0])
    assert np.allclose(scalar, vals[0], rtol=1e-13, atol=1e-14)


def test_compile_numpy_broadcasts_constant_entries():
    fn = codegen.compile_numpy([sp.Integer(2), X * Y, sp.Integer(0), sp.pi], [X, Y])
    out = fn(np.arange(5.0), np.ones(5))
    assert out.shape == (5, 4)
    assert np.all(out[:, 0] == 2.0) and np.all(out[:, 2] == 0.0)
    assert np.allclose(out[:, 3], np.pi)
    assert np.array_equal(out[:, 1], np.arange(5.0))
    one = fn(1.5, 2.0)
    assert one.shape == (4,) and one[1] == 3.0
    grid = fn(np.zeros((2, 3)), np.zeros((1, 3)))
    assert grid.shape == (2, 3, 4)


# ---------------------------------------------------------------------------------------------
# codegen.compile_interval
# ---------------------------------------------------------------------------------------------


def random_boxes(rng: np.random.Generator, count: int, dim: int) -> tuple[np.ndarray, np.ndarray]:
    c = rng.uniform(-3, 3, (count, dim))
    w = 10.0 ** rng.uniform(-8, 0.5, (count, dim))
    w[rng.uniform(size=(count, dim)) < 0.1] = 0.0  # some degenerate coordinates
    return c - w / 2, c + w / 2


def check_interval_enclosure(exprs, syms, rng, boxes: int, points: int, mp_points: int) -> None:
    fn = codegen.compile_interval(exprs, syms)
    lo, hi = random_boxes(rng, boxes, len(syms))
    res = fn([Interval(lo[:, j], hi[:, j]) for j in range(len(syms))])
    assert len(res) == len(exprs)
    for r in res:
        assert r.lo.shape == (boxes,) and r.hi.shape == (boxes,)
        assert np.all(r.lo <= r.hi)
    # float sampling (a small relative slack for the float evaluation's own error)
    num = codegen.compile_numpy(exprs, syms)
    t = rng.uniform(size=(boxes, points, len(syms)))
    t[:, 0], t[:, 1] = 0.0, 1.0
    pts = np.clip(lo[:, None, :] + t * (hi - lo)[:, None, :], lo[:, None, :], hi[:, None, :])
    vals = num(*(pts[..., j] for j in range(len(syms))))  # (boxes, points, len(exprs))
    for i, r in enumerate(res):
        v = vals[..., i]
        slack = 1e-13 * (1 + np.abs(v))
        ok = (r.lo[:, None] - slack <= v) & (v <= r.hi[:, None] + slack)
        bad = np.argwhere(~ok)
        assert bad.size == 0, (exprs[i], lo[bad[0][0]], hi[bad[0][0]], v[tuple(bad[0])])
    # 200-bit values at a few points: rigorous, no slack
    old = mp.prec
    mp.prec = 200
    try:
        exact = sp.lambdify(syms, exprs, modules="mpmath")
        for b in range(0, boxes, max(1, boxes // 8)):
            for p in pts[b, :mp_points]:
                got = exact(*(mp.mpf(float(c)) for c in p))
                for i, r in enumerate(res):
                    assert mp.mpf(float(r.lo[b])) <= got[i] <= mp.mpf(float(r.hi[b])), (
                        exprs[i], p, got[i], r.lo[b], r.hi[b])
    finally:
        mp.prec = old


def test_compile_interval_random_compositions():
    rng = np.random.default_rng(7)
    syms = [X, Y, Z]
    exprs = [random_expr(rng, syms, 4) for _ in range(40)]
    check_interval_enclosure(exprs, syms, rng, boxes=60, points=200, mp_points=3)


@pytest.mark.slow
def test_compile_interval_random_compositions_long():
    rng = np.random.default_rng(8)
    syms = [X, Y, Z]
    for _ in range(10):
        exprs = [random_expr(rng, syms, 5) for _ in range(40)]
        check_interval_enclosure(exprs, syms, rng, boxes=200, points=400, mp_points=4)


def dubins_and_quadrotor_hessian_entries():
    tau = sp.Rational(1, 100)
    x1, x2, x3, u1, u2 = sp.symbols("x1 x2 x3 u1 u2", real=True)
    dubins = [x1 + tau * u1 * sp.cos(x3), x2 + tau * u1 * sp.sin(x3), x3 + tau * u2]
    zd = [x1, x2, x3, u1, u2]
    q = sp.symbols("q1:7", real=True)
    v1, v2 = sp.symbols("v1 v2", real=True)
    g, m, ll, J = (sp.Rational(s) for s in ("9.81", "0.486", "0.25", "0.00383"))
    R = [q[3] * sp.cos(q[2]) - q[4] * sp.sin(q[2]), q[3] * sp.sin(q[2]) + q[4] * sp.cos(q[2]),
         q[5], q[4] * q[5] - g * sp.sin(q[2]), -q[3] * q[5] - g * sp.cos(q[2]) + (v1 + v2) / m,
         ll * (v1 - v2) / J]
    quad = [q[i] + tau * R[i] for i in range(6)]
    zq = list(q) + [v1, v2]
    out = []
    for f, z in ((dubins, zd), (quad, zq)):
        entries = []
        for fi in f:
            h = sp.hessian(fi, z)
            entries += [h[p, r] for p in range(len(z)) for r in range(p, len(z)) if h[p, r] != 0]
        out.append((entries, z))
    return out


def test_compile_interval_model_hessians():
    """The Dubins and planar-quadrotor Hessian entries: enclosure on random boxes."""
    rng = np.random.default_rng(17)
    for entries, z in dubins_and_quadrotor_hessian_entries():
        assert entries, "the models have non-zero Hessian entries"
        check_interval_enclosure(entries, z, rng, boxes=80, points=100, mp_points=2)


def test_compile_interval_broadcasts_constant_entries():
    """A constant entry (the quadrotor's (x5, x6) entry tau) comes back with one interval per
    box, like the others, and encloses the exact constant."""
    fn = codegen.compile_interval([sp.Rational(1, 100), X * Y, sp.Integer(-3), sp.pi, X],
                                  [X, Y])
    boxes = [Interval(np.zeros(4), np.ones(4)), Interval(-np.ones(4), np.ones(4))]
    res = fn(boxes)
    for r in res:
        assert r.lo.shape == (4,) and r.hi.shape == (4,)
    assert all(Fraction(float(a)) <= Fraction(1, 100) <= Fraction(float(b))
               for a, b in zip(res[0].lo, res[0].hi))
    assert np.all(res[2].lo == -3.0) and np.all(res[2].hi == -3.0)
    assert np.all(mpmath.mpf(float(res[3].lo[0])) <= mpmath.pi)
    assert np.all(mpmath.mpf(float(res[3].hi[0])) >= mpmath.pi)
    grid = fn([Interval(np.zeros((2, 3)), np.ones((2, 3))), Interval(np.zeros((2, 3)), np.ones((2, 3)))])
    assert all(r.lo.shape == (2, 3) for r in grid)


def test_compile_interval_exact_rationals_and_powers():
    fn = codegen.compile_interval([X / 3, X ** sp.Rational(3, 2), X ** sp.Rational(-1, 2),
                                   sp.sqrt(X), sp.Float("0.1") * X, sp.E * X], [X])
    one = Interval(np.array([1.0]), np.array([1.0]))
    r = fn([one])
    assert Fraction(float(r[0].lo[0])) <= Fraction(1, 3) <= Fraction(float(r[0].hi[0]))
    for k in (1, 2, 3):
        assert r[k].lo[0] <= 1.0 <= r[k].hi[0]
    assert r[4].lo[0] <= 0.1 <= r[4].hi[0]
    assert mpmath.mpf(float(r[5].lo[0])) <= mpmath.e <= mpmath.mpf(float(r[5].hi[0]))


def test_compile_interval_renames_symbols():
    """Argument names that would clash with the generated code's namespace are renamed."""
    weird = sp.symbols("_K _F _ipow lambda", real=True)
    fn = codegen.compile_interval([weird[0] * weird[1] + weird[2] - weird[3]], list(weird))
    boxes = [Interval(np.array([v]), np.array([v])) for v in (1.0, 2.0, 3.0, 4.0)]
    r = fn(boxes)[0]
    assert r.lo[0] <= 1.0 <= r.hi[0]


@pytest.mark.parametrize("expr", [sp.sign(X), sp.DiracDelta(X), sp.Heaviside(X), sp.Min(X, Y),
                                  sp.atan2(X, Y), sp.floor(X), sp.I * X, sp.zoo * X])
def test_compile_interval_refuses_non_arithmetic(expr):
    with pytest.raises(ModelError, match="cannot bound"):
        codegen.compile_interval([expr], [X, Y])
