"""Hyper-rectangles [[a, b]] and the tube lemmas of Section IV-A.

``Box`` is the value type used for Xo, Xu, Xt, Xi, U, W and for the tubes. The functions
``lemma2_H``, ``lemma3_S`` and ``corollary1_R`` implement eq. (4), eq. (5) and eq. (6).
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import product
from typing import Iterable, Sequence

import numpy as np

from .arrays import finite_array
from .errors import BoxError, ShapeError


@dataclass(frozen=True, eq=False)
class Box:
    """The closed hyper-interval [[lo, hi]] = {x : lo <= x <= hi} (Section II).

    Degenerate boxes (lo_i == hi_i, e.g. a singleton initial set) are allowed; inverted ones
    (lo_i > hi_i) raise ``BoxError``. Bounds may be infinite only if ``allow_inf`` was given
    (the half-infinite slabs of Lemma 3).
    """

    lo: np.ndarray
    hi: np.ndarray

    def __init__(self, lo: object, hi: object, *, name: str = "box", allow_inf: bool = False):
        lo_a = finite_array(lo, f"{name}.lo", (None,), allow_inf=allow_inf)
        hi_a = finite_array(hi, f"{name}.hi", (None,), allow_inf=allow_inf)
        if lo_a.shape != hi_a.shape:
            raise ShapeError(f"{name}: lower bound has shape {lo_a.shape}, upper {hi_a.shape}")
        if lo_a.size == 0:
            raise ShapeError(f"{name}: a box needs at least one dimension")
        bad = np.flatnonzero(lo_a > hi_a)
        if bad.size:
            i = int(bad[0])
            raise BoxError(
                f"{name} is inverted in coordinate {i + 1}: lower {lo_a[i]} > upper {hi_a[i]}"
            )
        object.__setattr__(self, "lo", lo_a)
        object.__setattr__(self, "hi", hi_a)

    @classmethod
    def _of(cls, lo: np.ndarray, hi: np.ndarray) -> "Box":
        """Wrap bounds computed by setreps itself (finite, lo <= hi by construction) without
        re-validating them: the candidate boxes of Algorithm 1."""
        box = object.__new__(cls)
        object.__setattr__(box, "lo", lo)
        object.__setattr__(box, "hi", hi)
        return box

    # -- construction --------------------------------------------------------------------------
    @classmethod
    def from_center_radius(cls, center: object, radius: object, *, name: str = "box") -> "Box":
        c = finite_array(center, f"{name}.center", (None,))
        r = finite_array(radius, f"{name}.radius", c.shape)
        if (r < 0).any():
            raise BoxError(f"{name}: negative radius {r}")
        return cls(c - r, c + r, name=name)

    @classmethod
    def from_pairs(cls, pairs: Sequence[Sequence[float]], *, name: str = "box") -> "Box":
        """Build from per-dimension [lo, hi] pairs, as written in study files."""
        arr = finite_array(pairs, name, (None, 2))
        return cls(arr[:, 0], arr[:, 1], name=name)

    # -- geometry ------------------------------------------------------------------------------
    @property
    def dim(self) -> int:
        return int(self.lo.size)

    @property
    def center(self) -> np.ndarray:
        """center([[a, b]]) = (a + b) / 2."""
        return (self.lo + self.hi) / 2.0

    @property
    def radius(self) -> np.ndarray:
        """radius([[a, b]]) = (b - a) / 2."""
        return (self.hi - self.lo) / 2.0

    @property
    def is_singleton(self) -> bool:
        return bool(np.all(self.lo == self.hi))

    def contains(self, x: object, tol: float = 0.0) -> np.ndarray | bool:
        """Membership of one point (returns bool) or of a batch of points (..., n)."""
        pts = np.asarray(x, dtype=float)
        inside = np.all((pts >= self.lo - tol) & (pts <= self.hi + tol), axis=-1)
        return bool(inside) if inside.ndim == 0 else inside

    def contains_in_interior(self, x: object) -> np.ndarray | bool:
        pts = np.asarray(x, dtype=float)
        inside = np.all((pts > self.lo) & (pts < self.hi), axis=-1)
        return bool(inside) if inside.ndim == 0 else inside

    def contains_box(self, other: "Box", tol: float = 0.0) -> bool:
        return bool(np.all(other.lo >= self.lo - tol) and np.all(other.hi <= self.hi + tol))

    def intersects(self, other: "Box") -> bool:
        """True if the two closed boxes share a point."""
        return bool(np.all(self.lo <= other.hi) and np.all(other.lo <= self.hi))

    def vertices(self) -> np.ndarray:
        """All 2^n vertices, shape (2^n, n) (exactly the corners: lo_i or hi_i)."""
        signs = np.array(list(product((-1.0, 1.0), repeat=self.dim)))
        return np.where(signs > 0, self.hi, self.lo)

    def sample(self, rng: np.random.Generator, count: int) -> np.ndarray:
        return rng.uniform(self.lo, self.hi, size=(count, self.dim))

    def project(self, dims: Sequence[int]) -> "Box":
        idx = list(dims)
        return Box(self.lo[idx], self.hi[idx])

    def to_pairs(self) -> list[list[float]]:
        return [[float(a), float(b)] for a, b in zip(self.lo, self.hi)]

    def __repr__(self) -> str:
        return f"Box(lo={self.lo.tolist()}, hi={self.hi.tolist()})"

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, Box)
            and np.array_equal(self.lo, other.lo)
            and np.array_equal(self.hi, other.hi)
        )

    __hash__ = None  # type: ignore[assignment]


# ---------------------------------------------------------------------------------------------
# Lemmas 2, 3 and Corollary 1 (batched over points: v has shape (..., p))
# ---------------------------------------------------------------------------------------------


def lemma2_H_radius(v: np.ndarray, box: Box) -> np.ndarray:
    """Radius of H(v, [[a, b]]) of eq. (4): r = radius([[a, b]]) - |center([[a, b]]) - v|.

    Negative entries mean v is outside the box; the caller decides whether that is an error.
    Computed as min(v - a, b - v) (the same number in exact arithmetic) with each difference
    rounded down, so that v + [[-r, r]] lies inside [[a, b]] in exact arithmetic; the rounded
    centre and radius of the box could exceed it by an ulp.
    """
    v = np.asarray(v, dtype=float)
    return np.minimum(_sub_down(v, box.lo), _sub_down(box.hi, v))


def _sub_down(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """p - q rounded toward -inf: the rounded difference, one ulp lower where its exact
    rounding error (Knuth's TwoSum) shows it was rounded up."""
    s = p - q
    bq = s - p
    err = (p - (s - bq)) + (-q - bq)  # p - q = s + err exactly
    return np.where(err < 0, np.nextafter(s, -np.inf), s)


def lemma2_H(v: np.ndarray, box: Box) -> Box:
    """Lemma 2, eq. (4): H(v, [[a, b]]) = v + [[-r, r]] is inside [[a, b]] when v is."""
    v = finite_array(v, "v", (box.dim,))
    r = lemma2_H_radius(v, box)
    if (r < 0).any():
        raise BoxError(f"Lemma 2: point {v.tolist()} lies outside {box}")
    return Box(v - r, v + r, name="H(v, box)")


def lemma3_S(x: np.ndarray, box: Box, alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """Lemma 3, eq. (5): the slab S(x, [[a, b]], alpha) = {z : |z_i~ - x_i~| <= alpha M}.

    Batched over points x of shape (..., p). Returns ``(i_tilde, half_width)``: the
    coordinate of largest max-norm distance to the box (first maximiser, as MATLAB's max) and
    alpha * M. Points inside the box have M = 0.
    """
    x = np.asarray(x, dtype=float)
    # |x_i - y*_i| = max(a_i - x_i, x_i - b_i, 0), from the bounds themselves: through the
    # rounded c + r sgn(x - c) a point an ulp outside the box got up to twice its distance
    dist = np.maximum(np.maximum(box.lo - x, x - box.hi), 0.0)
    i_tilde = np.argmax(dist, axis=-1)
    m = np.take_along_axis(dist, i_tilde[..., None], axis=-1)[..., 0]
    # alpha M rounded down, so that alpha M < M holds in exact arithmetic (alpha < 1 - 2^-52)
    return i_tilde, np.nextafter(alpha * m, 0.0)


def corollary1_R_radius(
    y: np.ndarray, operating: Box, unsafe: Iterable[Box], alpha: float
) -> np.ndarray:
    """Radius of R(y, Xo, Xu, alpha) of eq. (6), batched over points y of shape (..., n).

    R is the box about y whose radius is the elementwise minimum of the radius of H(y, Xo)
    and, for every unsafe box i, alpha * M_i in coordinate i~_i (infinite elsewhere).
    """
    y = np.asarray(y, dtype=float)
    radius = lemma2_H_radius(y, operating)
    for box in unsafe:
        i_tilde, half = lemma3_S(y, box, alpha)
        current = np.take_along_axis(radius, i_tilde[..., None], axis=-1)[..., 0]
        np.put_along_axis(radius, i_tilde[..., None], np.minimum(current, half)[..., None], -1)
    return radius


def corollary1_R(y: np.ndarray, operating: Box, unsafe: Iterable[Box], alpha: float) -> Box:
    """Corollary 1, eq. (6): R(y, Xo, Xu, alpha) is inside Xo \\ Xu for y in Xo \\ Xu."""
    y = finite_array(y, "y", (operating.dim,))
    if not 0.0 <= alpha < 1.0:
        raise BoxError(f"Corollary 1 needs alpha in [0, 1), got {alpha}")
    unsafe = list(unsafe)
    for i, box in enumerate(unsafe):
        if box.contains(y):
            raise BoxError(f"Corollary 1: point {y.tolist()} lies in unsafe box {i + 1}")
    r = corollary1_R_radius(y, operating, unsafe, alpha)
    if (r < 0).any():
        raise BoxError(f"Corollary 1: point {y.tolist()} lies outside the operating domain")
    # y +- r rounded to nearest may land on an unsafe box that the exact R misses by less
    # than half an ulp: round the corners inward (the result still contains y)
    return Box(-_sub_down(r, y), _sub_down(y, -r), name="R(y, Xo, Xu, alpha)")
