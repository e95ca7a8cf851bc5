"""Batched interval arithmetic with outward rounding (for the Hessian bounds of Lemma 5).

An ``Interval`` holds two float64 arrays ``lo`` and ``hi`` of the same shape: one interval per
entry, so one evaluation covers every candidate box of Algorithm 1 at once.

Rounding. NumPy cannot switch the FPU rounding mode, so outward rounding is emulated: after
every correctly rounded IEEE operation (+, -, *, /, sqrt) the lower end moves one ulp down and
the upper end one ulp up (``np.nextafter``). libm's exp/log/sin/cos/... are only faithful to a
few ulps, so their results are widened by ``LIBM_ULPS`` ulps (and clamped to their range).
Constants that are not exactly representable (0.01, pi, 1/3) enter as one-ulp intervals.
The resulting enclosure is rigorous: for every real point of the input intervals, the exact
real value of the expression lies in the output interval.
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import Callable, TypeVar

import numpy as np

#: Ulps by which results of libm functions (exp, log, sin, cos, tan, atan, ...) are widened.
LIBM_ULPS = 4
#: Relative slack in the extremum tests of sin/cos/tan (include the extremum when in doubt).
PERIOD_SLACK = 1e-12

_NEG = -np.inf
_POS = np.inf


#: A float array or a NumPy float scalar: _down and _up return the same kind.
_Float = TypeVar("_Float", np.ndarray, np.float64)


def _down(x: _Float, ulps: int = 1) -> _Float:
    with np.errstate(over="ignore"):  # -max float -> -inf is the right outward step
        for _ in range(ulps):
            x = np.nextafter(x, _NEG)
    return x


def _up(x: _Float, ulps: int = 1) -> _Float:
    with np.errstate(over="ignore"):  # max float -> inf is the right outward step
        for _ in range(ulps):
            x = np.nextafter(x, _POS)
    return x


#: Integers above this round to inf, not to the largest float (half an ulp above it).
_MAX_FLOAT_INT = int(np.finfo(np.float64).max) + 2 ** (1023 - 53)


def _beyond_float(positive: bool) -> "Interval":
    """A real constant beyond the float range: [max float, inf] (or its negative)."""
    big = np.finfo(np.float64).max
    return Interval(big, _POS) if positive else Interval(_NEG, -big)


class Interval:
    """A batch of closed intervals [lo, hi] (NumPy arrays of a common shape)."""

    __slots__ = ("lo", "hi")
    __array_priority__ = 1000  # NumPy scalars defer to our operators

    def __init__(self, lo: object, hi: object | None = None) -> None:
        lo_a = np.asarray(lo, dtype=np.float64)
        hi_a = lo_a if hi is None else np.asarray(hi, dtype=np.float64)
        lo_a, hi_a = np.broadcast_arrays(lo_a, hi_a)
        self.lo = lo_a
        self.hi = hi_a

    @classmethod
    def _of(cls, lo: np.ndarray, hi: np.ndarray) -> "Interval":
        """Wrap float arrays of one shape (results of the operators below) without copying."""
        out = object.__new__(cls)
        out.lo, out.hi = lo, hi
        return out

    # -- constants ----------------------------------------------------------------------------
    @staticmethod
    def const(value: float | int) -> "Interval":
        """Enclosure of a real constant given as a Python number.

        Integers below 2^53 are exact; any other float is taken as the decimal it stands for
        (e.g. 0.01) and widened by one ulp each side, which encloses that decimal.
        """
        if isinstance(value, (int, np.integer)) and abs(int(value)) < 2**53:
            return Interval(float(value))
        if isinstance(value, (int, np.integer)) and abs(int(value)) > _MAX_FLOAT_INT:
            return _beyond_float(int(value) > 0)  # np.float64(10**400) is an OverflowError
        v = np.float64(value)
        if float(v).is_integer() and abs(v) < 2**53:
            return Interval(v)
        return Interval(_down(v), _up(v))

    @staticmethod
    def rational(p: int, q: int) -> "Interval":
        """Enclosure of p/q."""
        try:
            v = np.float64(int(p) / int(q))  # Python's int / int is correctly rounded
        except OverflowError:  # |p/q| beyond the float range
            return _beyond_float((int(p) > 0) == (int(q) > 0))
        if Fraction(float(v)) == Fraction(int(p), int(q)):  # exact test: fl(1/3) * 3 == 1
            return Interval(v)
        return Interval(_down(v), _up(v))

    @staticmethod
    def _coerce(other: object) -> "Interval":
        return other if isinstance(other, Interval) else Interval.const(other)  # type: ignore[arg-type]

    # -- basic arithmetic ---------------------------------------------------------------------
    def __add__(self, other: object) -> "Interval":
        o = Interval._coerce(other)
        return Interval._of(_down(self.lo + o.lo), _up(self.hi + o.hi))

    __radd__ = __add__

    def __sub__(self, other: object) -> "Interval":
        o = Interval._coerce(other)
        return Interval._of(_down(self.lo - o.hi), _up(self.hi - o.lo))

    def __rsub__(self, other: object) -> "Interval":
        return Interval._coerce(other) - self

    def __neg__(self) -> "Interval":
        return Interval._of(-self.hi, -self.lo)

    def __pos__(self) -> "Interval":
        return self

    def __mul__(self, other: object) -> "Interval":
        o = Interval._coerce(other)
        with np.errstate(invalid="ignore"):
            a, b, c, d = self.lo * o.lo, self.lo * o.hi, self.hi * o.lo, self.hi * o.hi
        # fmin/fmax skip the NaN of 0 * inf (the product of a zero endpoint is 0); a NaN left
        # means all four products were 0 * inf
        lo = np.fmin(np.fmin(a, b), np.fmin(c, d))
        hi = np.fmax(np.fmax(a, b), np.fmax(c, d))
        if np.isnan(lo).any() or np.isnan(hi).any():
            lo, hi = np.nan_to_num(lo, nan=0.0), np.nan_to_num(hi, nan=0.0)
        return Interval._of(_down(lo), _up(hi))

    __rmul__ = __mul__

    def reciprocal(self) -> "Interval":
        """1 / [lo, hi]; the whole real line if 0 is inside, [1/hi, inf] for [0, hi] and
        [-inf, 1/lo] for [lo, 0] (1/x on the part where it is defined)."""
        line = ((self.lo < 0.0) & (self.hi > 0.0)) | ((self.lo == 0.0) & (self.hi == 0.0))
        with np.errstate(divide="ignore", over="ignore"):  # 1 / subnormal overflows to inf
            lo = np.where(line | (self.hi == 0.0), _NEG, _down(1.0 / self.hi))
            hi = np.where(line | (self.lo == 0.0), _POS, _up(1.0 / self.lo))
        return Interval(lo, hi)

    def __truediv__(self, other: object) -> "Interval":
        return self * Interval._coerce(other).reciprocal()

    def __rtruediv__(self, other: object) -> "Interval":
        return Interval._coerce(other) * self.reciprocal()

    def __pow__(self, k: int) -> "Interval":
        return ipow(self, k)

    # -- queries ------------------------------------------------------------------------------
    @property
    def mag(self) -> np.ndarray:
        """max(|lo|, |hi|): the bound on |x| used for H_bar of Lemma 5."""
        return np.maximum(np.abs(self.lo), np.abs(self.hi))

    def contains(self, x: object) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        return (self.lo <= x) & (x <= self.hi)

    def __repr__(self) -> str:
        return f"Interval(lo={self.lo!r}, hi={self.hi!r})"


# ---------------------------------------------------------------------------------------------
# Powers and elementary functions
# ---------------------------------------------------------------------------------------------


def _pow_nonneg(a: np.ndarray, k: int, upward: bool) -> np.ndarray:
    """a**k for a >= 0 by repeated multiplication, rounded in one direction at every step."""
    step = _up if upward else _down
    result = np.ones_like(a)
    base = a.copy()
    while k:
        if k & 1:
            result = step(result * base)
        k >>= 1
        if k:
            base = step(base * base)
    return np.maximum(result, 0.0) if not upward else result


def ipow(x: Interval, k: int) -> Interval:
    """Integer power x**k (k may be negative; an even power of an interval containing 0 has
    lower end 0)."""
    if int(k) != k:
        raise TypeError(f"ipow needs an integer exponent, got {k!r}")
    k = int(k)
    if k == 0:
        return Interval(np.ones_like(x.lo))
    if k < 0:
        return ipow(x, -k).reciprocal()
    if k == 1:
        return x
    if k % 2 == 0:
        absmin = np.where((x.lo <= 0) & (x.hi >= 0), 0.0, np.minimum(np.abs(x.lo), np.abs(x.hi)))
        return Interval(_pow_nonneg(absmin, k, False), _pow_nonneg(x.mag, k, True))
    lo = np.where(x.lo >= 0, _pow_nonneg(np.abs(x.lo), k, False), -_pow_nonneg(np.abs(x.lo), k, True))
    hi = np.where(x.hi >= 0, _pow_nonneg(np.abs(x.hi), k, True), -_pow_nonneg(np.abs(x.hi), k, False))
    return Interval(lo, hi)


def isqrt(x: Interval) -> Interval:
    """Square root on the part of the interval where it is defined (lo clipped at 0)."""
    if np.any(x.hi < 0):
        raise ValueError("sqrt of an interval that is entirely negative")
    lo = np.maximum(x.lo, 0.0)
    return Interval(np.maximum(_down(np.sqrt(lo)), 0.0), _up(np.sqrt(x.hi)))


def _monotone(x: Interval, fn: Callable[[np.ndarray], np.ndarray], lower: float, upper: float) -> Interval:
    with np.errstate(over="ignore"):
        lo = np.maximum(_down(fn(x.lo), LIBM_ULPS), lower)
        hi = np.minimum(_up(fn(x.hi), LIBM_ULPS), upper)
    return Interval(lo, hi)


def iexp(x: Interval) -> Interval:
    return _monotone(x, np.exp, 0.0, _POS)


def ilog(x: Interval) -> Interval:
    if np.any(x.hi <= 0):
        raise ValueError("log of an interval that is entirely non-positive")
    with np.errstate(divide="ignore"):
        lo = np.where(x.lo > 0, _down(np.log(np.where(x.lo > 0, x.lo, 1.0)), LIBM_ULPS), _NEG)
    return Interval(lo, _up(np.log(x.hi), LIBM_ULPS))


def iatan(x: Interval) -> Interval:
    return _monotone(x, np.arctan, -math.pi / 2 - 1e-15, math.pi / 2 + 1e-15)


def itanh(x: Interval) -> Interval:
    return _monotone(x, np.tanh, -1.0, 1.0)


def isinh(x: Interval) -> Interval:
    return _monotone(x, np.sinh, _NEG, _POS)


def icosh(x: Interval) -> Interval:
    absmin = np.where((x.lo <= 0) & (x.hi >= 0), 0.0, np.minimum(np.abs(x.lo), np.abs(x.hi)))
    with np.errstate(over="ignore"):
        lo = np.maximum(_down(np.cosh(absmin), LIBM_ULPS), 1.0)
        hi = _up(np.cosh(x.mag), LIBM_ULPS)
    return Interval(lo, hi)


def iabs(x: Interval) -> Interval:
    absmin = np.where((x.lo <= 0) & (x.hi >= 0), 0.0, np.minimum(np.abs(x.lo), np.abs(x.hi)))
    return Interval(absmin, x.mag)


def _hits(lo: np.ndarray, hi: np.ndarray, phase: float, period: float) -> np.ndarray:
    """Does [lo, hi] contain a point phase + j * period (j integer)? Decided with a slack so
    that a doubtful case counts as a hit (which only widens the enclosure)."""
    slack = PERIOD_SLACK * np.maximum(1.0, np.maximum(np.abs(lo), np.abs(hi)))
    j = np.ceil((lo - slack - phase) / period)
    return phase + j * period <= hi + slack


def _periodic(x: Interval, fn: Callable[[np.ndarray], np.ndarray], max_phase: float, min_phase: float) -> Interval:
    """sin/cos: values at the endpoints, plus +-1 where the interval contains an extremum."""
    two_pi = 2.0 * math.pi
    with np.errstate(invalid="ignore"):  # sin(+-inf) is NaN; such an interval is `wide`
        a, b = fn(x.lo), fn(x.hi)
    lo = _down(np.minimum(a, b), LIBM_ULPS)
    hi = _up(np.maximum(a, b), LIBM_ULPS)
    wide = (x.hi - x.lo) >= two_pi
    hi = np.where(wide | _hits(x.lo, x.hi, max_phase, two_pi), 1.0, np.minimum(hi, 1.0))
    lo = np.where(wide | _hits(x.lo, x.hi, min_phase, two_pi), -1.0, np.maximum(lo, -1.0))
    return Interval(lo, hi)


def icos(x: Interval) -> Interval:
    return _periodic(x, np.cos, 0.0, math.pi)


def isin(x: Interval) -> Interval:
    return _periodic(x, np.sin, math.pi / 2, -math.pi / 2)


def itan(x: Interval) -> Interval:
    """tan is increasing between its poles; an interval containing a pole gives the line."""
    pole = _hits(x.lo, x.hi, math.pi / 2, math.pi) | ((x.hi - x.lo) >= math.pi)
    with np.errstate(over="ignore", invalid="ignore"):  # tan(+-inf): such an interval has a pole
        lo = np.where(pole, _NEG, _down(np.tan(x.lo), LIBM_ULPS))
        hi = np.where(pole, _POS, _up(np.tan(x.hi), LIBM_ULPS))
    return Interval(lo, hi)


PI = Interval(np.float64(math.pi), _up(np.float64(math.pi)))  # float pi is below the real pi
E = Interval(_down(np.float64(math.e)), _up(np.float64(math.e)))

#: Interval versions of the elementary functions of the expression whitelist.
FUNCTIONS: dict[str, Callable[[Interval], Interval]] = {
    "sin": isin,
    "cos": icos,
    "tan": itan,
    "exp": iexp,
    "log": ilog,
    "sqrt": isqrt,
    "abs": iabs,
    "atan": iatan,
    "tanh": itanh,
    "sinh": isinh,
    "cosh": icosh,
}
