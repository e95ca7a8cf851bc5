"""Interval arithmetic of ``setreps.interval`` (the Hessian bounds of Lemma 5).

Oracle: ``mpmath.iv`` at 200 bits (and ``mpmath.mp`` at 200 bits with the monotonicity of
atan, tanh, sinh, cosh where ``mpmath.iv`` has no such function). Every enclosure must contain
the high-precision range (soundness), must not be absurdly loose (a few ulps plus a relative
1e-12 of the true width), and must contain the values at many sample points.
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import Callable

import mpmath
import numpy as np
import pytest
from mpmath import iv, mp

from setreps import interval as ivl
from setreps.interval import E, PI, Interval, ipow

#: Bits of the oracle.
ORACLE_PREC = 200
#: Relative error of an oracle value (mpmath.mp rounds to nearest at 200 bits; mpmath.iv
#: rounds outward): a miss smaller than this is the oracle's, not ours.
ORACLE_REL = mpmath.mpf(2) ** -190
#: Ulps (of the true endpoint) by which an enclosure may exceed the true range.
TIGHT_ULPS = 16
#: Relative (to the true width) looseness allowed on top of the ulps.
TIGHT_REL = 1e-12
#: Random intervals per kind in the default run, and in the slow run.
PER_KIND = 50
PER_KIND_SLOW = 1000
DBL_MAX = mpmath.mpf(np.finfo(float).max)
KINDS = ("moderate", "wide", "straddle", "extrema", "tiny", "huge")


@pytest.fixture(autouse=True)
def _oracle_precision():
    old = (mp.prec, iv.prec)
    mp.prec = ORACLE_PREC
    iv.prec = ORACLE_PREC
    yield
    mp.prec, iv.prec = old


# ---------------------------------------------------------------------------------------------
# Random intervals
# ---------------------------------------------------------------------------------------------


def random_intervals(rng: np.random.Generator, kind: str, count: int) -> tuple[np.ndarray, np.ndarray]:
    """``count`` float intervals of one kind, as (lo, hi) arrays."""
    if kind == "moderate":
        c = rng.uniform(-10, 10, count)
        w = 10.0 ** rng.uniform(-6, 1, count)
        lo, hi = c - w / 2, c + w / 2
    elif kind == "wide":
        c = rng.uniform(-50, 50, count)
        w = rng.uniform(5, 100, count)
        lo, hi = c - w / 2, c + w / 2
    elif kind == "straddle":
        lo = -(10.0 ** rng.uniform(-8, 1, count))
        hi = 10.0 ** rng.uniform(-8, 1, count)
    elif kind == "extrema":
        # around k*pi/2: straddling it, or with an endpoint exactly at float(k*pi/2)
        p = rng.integers(-12, 13, count) * (math.pi / 2)
        d1 = 10.0 ** rng.uniform(-15, -1, count)
        d2 = 10.0 ** rng.uniform(-15, -1, count)
        mode = rng.integers(0, 4, count)
        lo = np.where(mode == 1, p, p - d1)
        hi = np.where(mode == 2, p, p + d2)
        lo = np.where(mode == 3, p, lo)
        hi = np.where(mode == 3, p, hi)
    elif kind == "tiny":
        x = rng.choice([-1.0, 1.0], count) * 10.0 ** rng.uniform(-300, 2, count)
        steps = rng.integers(0, 4, count)
        lo, hi = x.copy(), x.copy()
        for i in range(count):
            for _ in range(steps[i]):
                hi[i] = np.nextafter(hi[i], np.inf)
    elif kind == "huge":
        c = rng.choice([-1.0, 1.0], count) * 10.0 ** rng.uniform(5, 7, count)
        w = 10.0 ** rng.uniform(-6, 0.5, count)
        lo, hi = c, c + w
    else:  # pragma: no cover
        raise ValueError(kind)
    lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
    return lo.astype(float), hi.astype(float)


def positive(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Map intervals into (0, inf): [min |.|, max |.|] (a straddling one keeps its |lo| > 0)."""
    a, b = np.abs(lo), np.abs(hi)
    lo2, hi2 = np.minimum(a, b), np.maximum(a, b)
    lo2 = np.where(lo2 == 0, 1e-300, lo2)
    return lo2, np.maximum(hi2, lo2)


def clipped(limit: float) -> Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """Scale intervals into [-limit, limit] (exp, sinh, cosh overflow beyond ~710)."""

    def clip(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mag = np.maximum(np.abs(lo), np.abs(hi))
        s = np.maximum(1.0, mag / limit)
        return lo / s, hi / s

    return clip


# ---------------------------------------------------------------------------------------------
# Oracle
# ---------------------------------------------------------------------------------------------


def _ends(r) -> tuple[mpmath.mpf, mpmath.mpf]:
    a, b = r._mpi_
    return mp.make_mpf(a), mp.make_mpf(b)


def _monotone_mp(fn):
    def range_(a: float, b: float):
        return fn(mp.mpf(a)), fn(mp.mpf(b))

    return range_


def _cosh_mp(a: float, b: float):
    lo = 0.0 if a <= 0.0 <= b else min(abs(a), abs(b))
    return mp.cosh(mp.mpf(lo)), mp.cosh(mp.mpf(max(abs(a), abs(b))))


def _tan_mp(a: float, b: float):
    """tan is increasing between its poles (mpmath.iv.tan is a loose enclosure, no oracle)."""
    ja = mp.floor((mp.mpf(a) - mp.pi / 2) / mp.pi)
    jb = mp.floor((mp.mpf(b) - mp.pi / 2) / mp.pi)
    if ja != jb:
        return mp.ninf, mp.inf
    return mp.tan(mp.mpf(a)), mp.tan(mp.mpf(b))


def _iv_fn(name: str):
    fn = getattr(iv, name)

    def range_(a: float, b: float):
        return _ends(fn(iv.mpf([a, b])))

    return range_


def _abs_iv(a: float, b: float):
    return _ends(abs(iv.mpf([a, b])))


#: name -> (our function, oracle range, domain transform, point function for sampling,
#:          mpmath point function)
UNARY = {
    "sqrt": (ivl.isqrt, _iv_fn("sqrt"), positive, np.sqrt, mp.sqrt),
    "exp": (ivl.iexp, _iv_fn("exp"), clipped(700.0), np.exp, mp.exp),
    "log": (ivl.ilog, _iv_fn("log"), positive, np.log, mp.log),
    "sin": (ivl.isin, _iv_fn("sin"), None, np.sin, mp.sin),
    "cos": (ivl.icos, _iv_fn("cos"), None, np.cos, mp.cos),
    "tan": (ivl.itan, _tan_mp, None, np.tan, mp.tan),
    "atan": (ivl.iatan, _monotone_mp(mp.atan), None, np.arctan, mp.atan),
    "tanh": (ivl.itanh, _monotone_mp(mp.tanh), None, np.tanh, mp.tanh),
    "sinh": (ivl.isinh, _monotone_mp(mp.sinh), clipped(700.0), np.sinh, mp.sinh),
    "cosh": (ivl.icosh, _cosh_mp, clipped(700.0), np.cosh, mp.cosh),
    "abs": (ivl.iabs, _abs_iv, None, np.abs, abs),
}


def _ulp(v: mpmath.mpf) -> mpmath.mpf:
    if not mp.isfinite(v) or abs(v) >= DBL_MAX:
        return mp.mpf(0)
    return mp.mpf(float(np.spacing(abs(float(v)))))


def check_enclosure(name: str, lo: float, hi: float, true_lo, true_hi, *, tight: bool,
                    extra_slack: float = 0.0, ulps: int = TIGHT_ULPS) -> None:
    """Soundness (always) and tightness (if ``tight``) of [lo, hi] against the true range
    (known to ORACLE_REL: a float that misses it misses by far more)."""
    got_lo, got_hi = mp.mpf(lo), mp.mpf(hi)
    sound_lo = not mp.isfinite(true_lo) or got_lo <= true_lo + abs(true_lo) * ORACLE_REL
    sound_hi = not mp.isfinite(true_hi) or true_hi - abs(true_hi) * ORACLE_REL <= got_hi
    sound_lo = sound_lo and (mp.isfinite(true_lo) or got_lo <= true_lo)
    sound_hi = sound_hi and (mp.isfinite(true_hi) or true_hi <= got_hi)
    assert sound_lo and sound_hi, (
        f"{name}: [{lo!r}, {hi!r}] misses the true range [{true_lo}, {true_hi}]")
    if not tight or not (mp.isfinite(true_lo) and mp.isfinite(true_hi)):
        return
    # a real endpoint beyond the float range may be enclosed by +-inf / +-DBL_MAX
    true_lo = min(max(true_lo, -DBL_MAX), DBL_MAX)
    true_hi = min(max(true_hi, -DBL_MAX), DBL_MAX)
    if abs(true_lo) < DBL_MAX:
        assert math.isfinite(lo), f"{name}: infinite lower end of a finite range"
    if abs(true_hi) < DBL_MAX:
        assert math.isfinite(hi), f"{name}: infinite upper end of a finite range"
    got_lo = max(got_lo, -DBL_MAX)
    got_hi = min(got_hi, DBL_MAX)
    width = true_hi - true_lo
    slack_lo = ulps * _ulp(true_lo) + TIGHT_REL * width + extra_slack + mp.mpf(2) ** -1070
    slack_hi = ulps * _ulp(true_hi) + TIGHT_REL * width + extra_slack + mp.mpf(2) ** -1070
    assert true_lo - got_lo <= slack_lo, f"{name}: lower end {lo!r} too loose (true {true_lo})"
    assert got_hi - true_hi <= slack_hi, f"{name}: upper end {hi!r} too loose (true {true_hi})"


def _periodic_slack(lo: float, hi: float) -> float:
    """The extremum test of sin/cos uses a slack of PERIOD_SLACK * max(1, |x|) in x: near an
    extremum that may add up to (slack)^2 / 2 to the value."""
    s = ivl.PERIOD_SLACK * max(1.0, abs(lo), abs(hi))
    return s * s


def _near_pole(lo: float, hi: float) -> bool:
    """Within twice the test slack of a pole of tan (an infinite answer is then allowed)."""
    s = 2 * ivl.PERIOD_SLACK * max(1.0, abs(lo), abs(hi))
    j = math.floor((lo - s - math.pi / 2) / math.pi) + 1
    return math.pi / 2 + j * math.pi <= hi + s


def run_unary(name: str, rng: np.random.Generator, per_kind: int) -> int:
    ours, oracle, domain, _, _ = UNARY[name]
    checked = 0
    for kind in KINDS:
        lo, hi = random_intervals(rng, kind, per_kind)
        if domain is not None:
            lo, hi = domain(lo, hi)
        res = ours(Interval(lo, hi))
        for a, b, rl, rh in zip(lo, hi, res.lo, res.hi):
            true_lo, true_hi = oracle(float(a), float(b))
            tight = True
            extra = 0.0
            if name in ("sin", "cos"):
                extra = _periodic_slack(a, b)
            if name == "tan" and _near_pole(a, b):
                tight = False
            check_enclosure(f"{name}[{a!r}, {b!r}] ({kind})", float(rl), float(rh), true_lo,
                            true_hi, tight=tight, extra_slack=extra)
            checked += 1
    return checked


# ---------------------------------------------------------------------------------------------
# Unary functions against mpmath
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(UNARY))
def test_unary_against_mpmath(name):
    rng = np.random.default_rng(sorted(UNARY).index(name) + 1)
    assert run_unary(name, rng, PER_KIND) == PER_KIND * len(KINDS)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(UNARY))
def test_unary_against_mpmath_long(name):
    rng = np.random.default_rng(1000 + sorted(UNARY).index(name))
    run_unary(name, rng, PER_KIND_SLOW)


@pytest.mark.parametrize("name", sorted(UNARY))
def test_unary_dense_sampling(name):
    """Values at 513 points of each of 300 intervals (float evaluation) lie inside, and so
    do the 200-bit values at 6 points of each."""
    ours, _, domain, point_np, point_mp = UNARY[name]
    rng = np.random.default_rng(77 + sorted(UNARY).index(name))
    for kind in KINDS:
        lo, hi = random_intervals(rng, kind, PER_KIND)
        if domain is not None:
            lo, hi = domain(lo, hi)
        res = ours(Interval(lo, hi))
        t = np.concatenate([np.linspace(0, 1, 257), rng.uniform(0, 1, 256)])
        pts = np.clip(lo[:, None] + t[None, :] * (hi - lo)[:, None], lo[:, None], hi[:, None])
        with np.errstate(over="ignore", invalid="ignore"):
            vals = point_np(pts)
        finite = np.isfinite(vals)
        inside = (res.lo[:, None] <= vals) & (vals <= res.hi[:, None])
        bad = np.argwhere(finite & ~inside)
        assert bad.size == 0, (
            f"{name} ({kind}): value {vals[tuple(bad[0])]!r} at {pts[tuple(bad[0])]!r} outside "
            f"[{res.lo[bad[0][0]]!r}, {res.hi[bad[0][0]]!r}]")
        for i in range(0, PER_KIND, 5):
            for x in pts[i, [0, 128, 256, 300, 400, 500]]:
                v = point_mp(mp.mpf(float(x)))
                assert mp.mpf(res.lo[i]) <= v <= mp.mpf(res.hi[i]), (
                    f"{name}({x!r}) = {v} outside [{res.lo[i]!r}, {res.hi[i]!r}]")


def test_sin_cos_at_the_extrema():
    """Intervals with an endpoint at float(k pi/2) or straddling it: +-1 is reached exactly
    where the real k pi/2 lies inside, and the enclosure is sound everywhere."""
    for k in range(-40, 41):
        p = k * math.pi / 2
        for lo, hi in [(p, p), (np.nextafter(p, -np.inf), np.nextafter(p, np.inf)),
                       (p - 1e-9, p + 1e-9), (p, p + 0.5), (p - 0.5, p)]:
            for name in ("sin", "cos"):
                ours, oracle, *_ = UNARY[name]
                r = ours(Interval(lo, hi))
                true_lo, true_hi = oracle(float(lo), float(hi))
                check_enclosure(f"{name}[{lo!r}, {hi!r}]", float(r.lo), float(r.hi), true_lo,
                                true_hi, tight=True, extra_slack=_periodic_slack(lo, hi))
    # a straddled maximum gives exactly 1
    r = ivl.isin(Interval(math.pi / 2 - 1e-3, math.pi / 2 + 1e-3))
    assert float(r.hi) == 1.0 and float(r.lo) < 1.0


def test_sin_cos_huge_arguments():
    """sin and cos of intervals about 1e6 .. 1e15 (argument reduction): sound and tight."""
    rng = np.random.default_rng(5)
    for mag in (1e6, 1e8, 1e10, 1e13, 1e15):
        c = mag * rng.uniform(1, 2, 40)
        for w in (0.0, 1e-6, 1e-2, 1.0):
            lo, hi = c, c + w * mag * 1e-16 + w
            for name in ("sin", "cos"):
                ours, oracle, *_ = UNARY[name]
                res = ours(Interval(lo, hi))
                for a, b, rl, rh in zip(lo, hi, res.lo, res.hi):
                    true_lo, true_hi = oracle(float(a), float(b))
                    check_enclosure(f"{name}[{a!r}, {b!r}]", float(rl), float(rh), true_lo,
                                    true_hi, tight=mag <= 1e10, extra_slack=_periodic_slack(a, b))


def test_full_period_and_infinite_arguments():
    for name in ("sin", "cos"):
        ours = UNARY[name][0]
        r = ours(Interval([0.0, -1.0, -np.inf], [2 * math.pi, 100.0, np.inf]))
        assert np.array_equal(r.lo, [-1.0, -1.0, -1.0]) and np.array_equal(r.hi, [1.0, 1.0, 1.0])
    r = ivl.itan(Interval(-np.inf, np.inf))
    assert r.lo == -np.inf and r.hi == np.inf
    r = ivl.iatan(Interval(-np.inf, np.inf))
    assert r.lo <= -math.pi / 2 and r.hi >= math.pi / 2
    r = ivl.itanh(Interval(-np.inf, np.inf))
    assert r.lo == -1.0 and r.hi == 1.0


def test_tan_poles_give_the_whole_line():
    for k in range(-5, 6):
        p = math.pi / 2 + k * math.pi
        r = ivl.itan(Interval(p - 0.1, p + 0.1))
        assert r.lo == -np.inf and r.hi == np.inf
        r = ivl.itan(Interval(p, p))  # float(p) is within an ulp of the pole
        assert mp.mpf(float(r.lo)) <= mp.tan(mp.mpf(p)) <= mp.mpf(float(r.hi))
    r = ivl.itan(Interval(0.0, 4.0))  # wider than pi
    assert r.lo == -np.inf and r.hi == np.inf


def test_log_and_sqrt_partial_domain():
    """Defined part only: sqrt clips lo at 0, log gets -inf below; wholly outside raises."""
    r = ivl.isqrt(Interval(-1.0, 4.0))
    assert r.lo == 0.0 and r.hi >= 2.0 and r.hi < 2.0 + 1e-15
    r = ivl.ilog(Interval(-1.0, math.e))
    assert r.lo == -np.inf and mp.mpf(float(r.hi)) >= 1
    r = ivl.ilog(Interval(0.0, 1.0))
    assert r.lo == -np.inf and r.hi >= 0.0
    with pytest.raises(ValueError):
        ivl.isqrt(Interval(-2.0, -1.0))
    with pytest.raises(ValueError):
        ivl.ilog(Interval(-2.0, 0.0))


def test_log_of_subnormal_lower_end():
    """log of [5e-324, 1] and [1e-310, 2]: the lower end must be below log(lo) (-744.4 for
    the smallest subnormal), not clamped at log(1e-320)."""
    for a, b in [(5e-324, 1.0), (1e-322, 1.0), (1e-310, 2.0), (2.2250738585072014e-308, 3.0)]:
        r = ivl.ilog(Interval(a, b))
        true_lo, true_hi = _ends(iv.log(iv.mpf([a, b])))
        check_enclosure(f"log[{a!r}, {b!r}]", float(r.lo), float(r.hi), true_lo, true_hi,
                        tight=True)


def test_exp_overflow_and_underflow():
    r = ivl.iexp(Interval([-1000.0, 700.0, 709.0], [-800.0, 720.0, 710.0]))
    assert r.lo[0] == 0.0 and 0.0 <= r.hi[0] and r.hi[0] < 1e-300
    assert r.hi[1] == np.inf and r.hi[2] == np.inf
    assert mp.mpf(float(r.lo[2])) <= mp.exp(709)
    r = ivl.isinh(Interval(-800.0, 800.0))
    assert r.lo == -np.inf and r.hi == np.inf
    r = ivl.icosh(Interval(-800.0, 1.0))
    assert r.lo == 1.0 and r.hi == np.inf


# ---------------------------------------------------------------------------------------------
# Arithmetic and powers
# ---------------------------------------------------------------------------------------------


def _iv_of(a: float, b: float):
    return iv.mpf([float(a), float(b)])


BINARY = {
    "+": (lambda x, y: x + y, lambda x, y: x + y, np.add),
    "-": (lambda x, y: x - y, lambda x, y: x - y, np.subtract),
    "*": (lambda x, y: x * y, lambda x, y: x * y, np.multiply),
    "/": (lambda x, y: x / y, lambda x, y: x / y, np.divide),
}


def _binary_cases(rng: np.random.Generator, per_kind: int):
    for kx in KINDS:
        for ky in ("moderate", "straddle", "tiny", "huge"):
            xl, xh = random_intervals(rng, kx, per_kind // 5 + 1)
            yl, yh = random_intervals(rng, ky, per_kind // 5 + 1)
            yield xl, xh, yl, yh


@pytest.mark.parametrize("op", sorted(BINARY))
def test_binary_against_mpmath(op):
    ours, exact, np_op = BINARY[op]
    rng = np.random.default_rng(300 + sorted(BINARY).index(op))
    for xl, xh, yl, yh in _binary_cases(rng, PER_KIND):
        res = ours(Interval(xl, xh), Interval(yl, yh))
        for a, b, c, d, rl, rh in zip(xl, xh, yl, yh, res.lo, res.hi):
            if op == "/" and c < 0.0 < d:
                assert rl == -np.inf and rh == np.inf
                continue
            true_lo, true_hi = _ends(exact(_iv_of(a, b), _iv_of(c, d)))
            check_enclosure(f"[{a!r}, {b!r}] {op} [{c!r}, {d!r}]", float(rl), float(rh),
                            true_lo, true_hi, tight=True)
        # dense sampling: random pairs of points (float evaluation)
        t = rng.uniform(0, 1, (xl.size, 64))
        s = rng.uniform(0, 1, (xl.size, 64))
        px = xl[:, None] + t * (xh - xl)[:, None]
        py = yl[:, None] + s * (yh - yl)[:, None]
        px = np.clip(px, xl[:, None], xh[:, None])
        py = np.clip(py, yl[:, None], yh[:, None])
        with np.errstate(all="ignore"):
            vals = np_op(px, py)
        ok = ~np.isfinite(vals) | ((res.lo[:, None] <= vals) & (vals <= res.hi[:, None]))
        assert ok.all(), f"{op}: a sampled value lies outside its enclosure"


@pytest.mark.parametrize("k", [-4, -3, -2, -1, 0, 1, 2, 3, 4, 5, 6, 7, 10])
def test_integer_powers_against_mpmath(k):
    rng = np.random.default_rng(400 + k)
    for kind in KINDS:
        lo, hi = random_intervals(rng, kind, PER_KIND // 2)
        if abs(k) >= 5:
            lo, hi = clipped(1e20)(lo, hi)
        res = ipow(Interval(lo, hi), k)
        res2 = Interval(lo, hi) ** k
        assert np.array_equal(res.lo, res2.lo) and np.array_equal(res.hi, res2.hi)
        for a, b, rl, rh in zip(lo, hi, res.lo, res.hi):
            has_zero = a <= 0.0 <= b
            if k < 0 and has_zero:
                assert rh == np.inf  # sound: unbounded near 0
                continue
            if k == 0:
                assert rl == 1.0 and rh == 1.0
                continue
            true_lo, true_hi = _ends(_iv_of(a, b) ** k)
            check_enclosure(f"[{a!r}, {b!r}]**{k}", float(rl), float(rh), true_lo, true_hi,
                            tight=True, ulps=4 * abs(k) + 8)
        if k % 2 == 0 and k > 0:
            z = (lo <= 0) & (hi >= 0)
            assert np.all(res.lo[z] == 0.0), "an even power of an interval containing 0 starts at 0"
        pts = np.linspace(lo, hi, 101)
        with np.errstate(all="ignore"):
            vals = pts.astype(float) ** k
        ok = ~np.isfinite(vals) | ((res.lo <= vals) & (vals <= res.hi))
        assert ok.all()


def test_power_refuses_non_integer_exponent():
    """``Interval ** 0.5`` must not silently become ``** 0``."""
    with pytest.raises((TypeError, ValueError)):
        Interval(4.0, 9.0) ** 0.5
    with pytest.raises((TypeError, ValueError)):
        ipow(Interval(4.0, 9.0), 1.5)


def test_reciprocal_at_zero():
    """1/x on the part where it is defined: [0, b] -> [1/b, inf], [a, 0] -> [-inf, 1/a],
    0 inside (or [0, 0]) -> the line; also after underflow ([1e-200, 2e-200] ** -2)."""
    r = Interval(np.array([0.0, -4.0, -1.0, 0.0]), np.array([4.0, 0.0, 1.0, 0.0])).reciprocal()
    assert np.array_equal(r.hi, [np.inf, np.nextafter(-0.25, np.inf), np.inf, np.inf])
    assert np.array_equal(r.lo, [np.nextafter(0.25, -np.inf), -np.inf, -np.inf, -np.inf])
    r = ipow(Interval(1e-200, 2e-200), -2)
    assert r.lo >= np.finfo(float).max and r.hi == np.inf
    r = ipow(Interval(-1.0, 2.0), -2)
    assert 0.2 < r.lo <= 0.25 and r.hi == np.inf


def test_zero_times_infinity_is_zero():
    r = Interval(0.0, 0.0) * Interval(-np.inf, np.inf)
    assert r.lo <= 0.0 <= r.hi and r.hi - r.lo < 1e-300
    r = Interval(0.0, 2.0) * Interval(1.0, np.inf)
    assert r.lo <= 0.0 and r.hi == np.inf


def test_mixed_operands_and_numpy_scalars():
    """Python and NumPy scalars on either side give the same enclosure as Interval operands,
    and a NumPy scalar on the left defers to Interval (``__array_priority__``)."""
    x = Interval(np.array([1.0, -2.0]), np.array([2.0, 3.0]))
    for s in (2.0, np.float64(2.0), 3, np.int64(3), 0.1):
        k = Interval.const(s)
        for a, b in [(s + x, k + x), (x + s, x + k), (s - x, k - x), (x - s, x - k),
                     (s * x, k * x), (x * s, x * k), (x / s, x / k)]:
            assert isinstance(a, Interval)
            assert np.array_equal(a.lo, b.lo) and np.array_equal(a.hi, b.hi)
    r = np.float64(1.0) / Interval(2.0, 4.0)
    assert isinstance(r, Interval) and r.lo <= 0.25 and r.hi >= 0.5
    n = -x
    assert np.array_equal(n.lo, -x.hi) and np.array_equal(n.hi, -x.lo)
    assert +x is x


def test_queries():
    x = Interval(np.array([-3.0, 1.0]), np.array([2.0, 5.0]))
    assert np.array_equal(x.mag, [3.0, 5.0])
    assert np.array_equal(x.contains(np.array([2.0, 0.5])), [True, False])
    assert "Interval(" in repr(x)


# ---------------------------------------------------------------------------------------------
# Constants
# ---------------------------------------------------------------------------------------------


def _contains_fraction(x: Interval, q: Fraction) -> bool:
    return Fraction(float(x.lo)) <= q <= Fraction(float(x.hi))


def test_decimal_constants_are_enclosed():
    """``Interval.const(0.01)`` contains the decimal 1/100 (not only the float 0.01)."""
    for text in ["0.01", "0.1", "1e-3", "0.00383", "9.81", "0.486", "0.25", "-2.5", "1e300",
                 "1e-300", "0.3", "3.14159"]:
        x = Interval.const(float(text))
        assert _contains_fraction(x, Fraction(text)), text
        assert float(x.hi) - float(x.lo) <= 4 * np.spacing(abs(float(text)))
    rng = np.random.default_rng(11)
    for _ in range(500):
        digits = int(rng.integers(1, 16))
        mant = int(rng.integers(1, 10**digits))
        exp = int(rng.integers(-30, 30))
        text = f"{'-' if rng.uniform() < 0.5 else ''}{mant}e{exp}"
        assert _contains_fraction(Interval.const(float(text)), Fraction(text)), text


def test_integer_constants():
    for v in [0, 1, -7, 2**52, 2**53 - 1]:
        x = Interval.const(v)
        assert x.lo == x.hi == v
    for v in [2**53 + 1, 10**20 + 1, -(3**40)]:
        x = Interval.const(v)
        assert _contains_fraction(x, Fraction(v)), v
    assert Interval.const(2.0).lo == Interval.const(2.0).hi == 2.0
    # beyond the float range (a sympy Integer such as 10**400 in a model): [max, inf]
    big = np.finfo(float).max
    for v, lo, hi in [(10**400, big, np.inf), (-(10**400), -np.inf, -big),
                      (int(big), np.nextafter(big, 0), np.inf)]:
        x = Interval.const(v)
        assert x.lo <= lo and x.hi == hi, v
    for p, q in [(10**400, 3), (-(10**400), 7), (10**400, -1)]:
        x = Interval.rational(p, q)
        assert (x.hi == np.inf) == (p * q > 0) and (x.lo == -np.inf) == (p * q < 0)
    x = Interval.rational(1, 10**400)
    assert x.lo <= 0.0 <= x.hi and x.hi > 0.0


@pytest.mark.parametrize("p,q", [(1, 3), (2, 3), (1, 100), (1, 10), (-1, 3), (7, 9), (1, 2),
                                 (3, 4), (10**20, 3), (1, 3 * 10**18), (22, 7)])
def test_rational_constants(p, q):
    """``rational(p, q)`` contains p/q exactly (a float product test such as
    fl(1/3) * 3 == 1 does not prove that 1/3 is representable)."""
    x = Interval.rational(p, q)
    assert _contains_fraction(x, Fraction(p, q)), (p, q, x)
    assert float(x.hi) - float(x.lo) <= 4 * np.spacing(abs(p / q))
    if Fraction(p / q) == Fraction(p, q):
        assert x.lo == x.hi  # exact when representable


def test_pi_and_e():
    assert mp.mpf(float(PI.lo)) <= mp.pi <= mp.mpf(float(PI.hi))
    assert mp.mpf(float(E.lo)) <= mp.e <= mp.mpf(float(E.hi))
    assert float(PI.hi) - float(PI.lo) <= 2 * np.spacing(math.pi)
    assert float(E.hi) - float(E.lo) <= 2 * np.spacing(math.e)


# ---------------------------------------------------------------------------------------------
# Batches
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(UNARY))
def test_batched_unary_equals_per_element(name):
    ours, _, domain, _, _ = UNARY[name]
    rng = np.random.default_rng(900 + sorted(UNARY).index(name))
    lo, hi = random_intervals(rng, "moderate", 20)
    if domain is not None:
        lo, hi = domain(lo, hi)
    lo, hi = lo.reshape(4, 5), hi.reshape(4, 5)
    batch = ours(Interval(lo, hi))
    assert batch.lo.shape == (4, 5) and batch.hi.shape == (4, 5)
    for i in range(4):
        for j in range(5):
            one = ours(Interval(lo[i, j], hi[i, j]))
            assert batch.lo[i, j] == one.lo and batch.hi[i, j] == one.hi


def test_batched_arithmetic_equals_per_element():
    rng = np.random.default_rng(901)
    xl, xh = random_intervals(rng, "straddle", 12)
    yl, yh = random_intervals(rng, "moderate", 12)
    X = Interval(xl.reshape(3, 4), xh.reshape(3, 4))
    Y = Interval(yl.reshape(3, 4), yh.reshape(3, 4))
    for fn in (lambda a, b: a + b, lambda a, b: a - b, lambda a, b: a * b, lambda a, b: a / b,
               lambda a, b: ipow(a, 3) * b - 2.5, lambda a, b: ipow(b, -2) + ipow(a, 2)):
        batch = fn(X, Y)
        for i in range(3):
            for j in range(4):
                one = fn(Interval(X.lo[i, j], X.hi[i, j]), Interval(Y.lo[i, j], Y.hi[i, j]))
                assert batch.lo[i, j] == one.lo and batch.hi[i, j] == one.hi


def test_broadcast_of_scalar_and_batch():
    x = Interval(np.zeros((2, 3)), np.ones((2, 3)))
    r = x * Interval(2.0) + 1
    assert r.lo.shape == (2, 3)
    assert Interval(1.0, np.array([2.0, 3.0])).lo.shape == (2,)
